"""What the model says inside: quasi-static and collisional stresses and r_c (Figs. 11, 13),
stored energies (Fig. 12), constant-volume tests (Fig. 14)."""
from __future__ import annotations

import numpy as np
from matplotlib.lines import Line2D

from figures import style
from figures.derived import elastic_kinetic, energetic_transition_Je, invariants
from figures.drawn import Drawn, kpa, num
from figures.panels import JE_LABEL, band, band_handles, curves, describe_missing, legend

RATE = ("H_0-10_1", "H_0-100_2")
LOW_PRESSURE = "H_0-10_10"
CV = ("H_0-10_1_CV", "H_0-100_2_CV")


def _component_panel(ax, inp, name) -> None:
    """J_s of the model's total, quasi-static and collisional stress against J_e (the total's
    posterior band shaded where the report has it), and the DEM's total J_s (thin solid) for
    reference."""
    m = inp.model(name, "cal")
    je = np.asarray(m["J_e"], float)
    for part, prefix in (("total", "sig"), ("qs", "sigqs"), ("col", "sigcol")):
        ax.plot(je, invariants(m, prefix)[1], color=style.colour(name), **style.COMPONENTS[part])
    band(ax, inp, name, "J_s")
    d = inp.dem(name)
    if d is not None:
        ax.plot(d["J_e"], d["J_s"], color="0.55", lw=1.0, zorder=1)
    ax.set_xlabel(JE_LABEL)
    ax.set_ylabel(r"$J_s$ [kPa]")
    style.kpa_axis(ax.yaxis)
    ax.set_title(name, loc="right")


def _component_handles(dem=True) -> list:
    h = [Line2D([], [], color="k", **{k: v for k, v in s.items()}) for s in style.COMPONENTS.values()]
    if dem:
        h.append(Line2D([], [], color="0.55", lw=1.0, label="DEM total"))
    return h


def qs_share(table: dict) -> np.ndarray:
    """Quasi-static share of the mean stress, I1^qs / I1 [-]."""
    return invariants(table, "sigqs")[0] / np.asarray(table["I1"], float)


def rc_drop(table: dict) -> tuple[float, float]:
    """(peak r_c [Pa], final r_c / peak r_c [-])."""
    rc = np.asarray(table["r_c"], float)
    peak = float(np.nanmax(rc))
    return peak, float(rc[-1] / peak)


def fig11(inp) -> Drawn:
    """Fig. 11: quasi-static and collisional stress at 10/s and 100/s; stress paths; r_c."""
    fig, axes = style.figure(2, 2, height=6.6)
    for ax, name in zip(axes[:2], RATE):
        _component_panel(ax, inp, name)
    ax = axes[2]
    for name, tag in zip(RATE, "ab"):
        m = inp.model(name, "cal")
        for prefix, k, part in (("sigqs", 1, "qs"), ("sigcol", 2, "col")):
            i1, js = invariants(m, prefix)
            ax.plot(i1, js, color=style.colour(name), **style.COMPONENTS[part])
            ax.annotate(f"{tag}{k}", (i1[-1], js[-1]), textcoords="offset points", xytext=(4, 4),
                        color=style.colour(name), fontsize=9, fontweight="bold")
    ax.set_xlabel(r"$I_{1\sigma}$ of the part [kPa]")
    ax.set_ylabel(r"$J_s$ of the part [kPa]")
    style.kpa_axis(ax.xaxis)
    style.kpa_axis(ax.yaxis)
    curves(axes[3], inp, RATE, "r_c", sources=("cal",), logy=True)
    style.panel_letters(axes)
    style.figure_legend(fig, style.test_handles(RATE), _component_handles(), band_handles(fig))
    facts = {}
    for name in RATE:
        m = inp.model(name, "cal")
        peak, ratio = rc_drop(m)
        facts[name] = {"qs_share_end": float(qs_share(m)[-1]), "rc_peak": peak, "rc_end_over_peak": ratio}
    a, b = facts[RATE[0]], facts[RATE[1]]
    caption = ("Calibrated model only (the DEM cannot split its stress; its total J_s is the thin grey line): "
               "J_s of the total, quasi-static and collisional stress at 10/s (A) and 100/s (B); (C) the "
               "quasi-static (a1, b1) and collisional (a2, b2) stress paths, a = 10/s, b = 100/s; (D) the cap "
               "size r_c (log scale). Look at the quasi-static part giving way to "
               f"the collisional one at 100/s. At the end, I1^qs/I1 = {a['qs_share_end']:.1%} at 10/s and "
               f"{b['qs_share_end']:.1%} at 100/s; r_c ends at {a['rc_end_over_peak']:.1%} of its peak "
               f"({kpa(a['rc_peak'])}) at 10/s and {b['rc_end_over_peak']:.2%} of its peak "
               f"({kpa(b['rc_peak'])}) at 100/s.")
    return Drawn("fig11_stress_parts", "Fig. 11: quasi-static and collisional stress, r_c", fig, caption, facts)


def fig12(inp, name: str = "H_0-100_2") -> Drawn:
    """Fig. 12: stored energies in H_0-100_2, DEM and model."""
    fig, axes = style.figure(1, 2)
    el_c, kf_c = "#1b9e77", "#d95f02"
    ax = axes[0]
    trans = {}
    for src in ("dem", "cal", "paper"):
        t = inp.dem(name) if src == "dem" else inp.model(name, src)
        if t is None:
            continue
        el, kf = elastic_kinetic(t)
        st = el + kf
        je = np.asarray(t["J_e"], float)
        keep = je > 0
        ax.plot(je[keep], (el / st)[keep], color=el_c, **style.line(src))
        ax.plot(je[keep], (kf / st)[keep], color=kf_c, **style.line(src))
        trans[src] = energetic_transition_Je(t)
        if trans[src] is not None:
            ax.axvline(trans[src], color="0.4", lw=0.8, **{"ls": style.SOURCES[src]["ls"]})
    ax.set_xscale("log")
    ax.set_xlabel(JE_LABEL + " (log)")
    ax.set_ylabel(r"energy / $E_{st}$ [-]")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title("elastic and kinetic fluctuating", loc="right")
    ax = axes[1]
    m = inp.model(name, "cal")
    st = np.asarray(m["E_qs_el"]) + np.asarray(m["E_f_el"]) + np.asarray(m["E_f_k"])
    je = np.asarray(m["J_e"], float)
    keep = je > 0
    parts = (("E_qs_el", r"$E_{qs,el}$", "#7570b3"), ("E_f_el", r"$E_{f,el}$", "#e7298a"),
             ("E_f_k", r"$E_{f,k}$", kf_c))
    for col, _lab, c in parts:
        ax.plot(je[keep], (np.asarray(m[col]) / st)[keep], color=c, **style.line("cal"))
    ax.set_xscale("log")
    ax.set_xlabel(JE_LABEL + " (log)")
    ax.set_ylabel(r"energy / $E_{st}$ [-]")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title("model's parts (calibrated)", loc="right")
    style.panel_letters(axes)
    energy = [Line2D([], [], color=el_c, lw=3, label=r"$E_{el}$ (model: $E_{qs,el}+E_{f,el}$)"),
              Line2D([], [], color=kf_c, lw=3, label=r"$E_{kf}$ (model: $E_{f,k}$)")]
    energy += [Line2D([], [], color=c, lw=3, label=lab) for col, lab, c in parts[:2]]
    style.figure_legend(fig, energy, style.source_handles())
    el_end = {}
    for src in ("dem", "cal"):
        t = inp.dem(name) if src == "dem" else inp.model(name, src)
        if t is not None:
            el, kf = elastic_kinetic(t)
            el_end[src] = float(el[-1] / (el[-1] + kf[-1]))
    caption = (f"Stored energies in {name} (loose, 150 kPa, 100/s), each over the total stored energy E_st: "
               "(A) elastic and kinetic fluctuating energy, DEM against the model; the thin vertical lines mark "
               "the energetic transition E_kf = E_el (same line style as the source); (B) the calibrated model's "
               "three parts. The paper reports the transition at J_e = 0.007 and an elastic energy that never "
               f"vanishes. Here the transition comes at J_e = {num(trans.get('dem'), '.4f')} (DEM), "
               f"{num(trans.get('cal'), '.4f')} (calibrated model), {num(trans.get('paper'), '.4f')} "
               f"(paper's parameters); the final elastic share is {num(el_end.get('dem'), '.1%')} (DEM) and "
               f"{num(el_end.get('cal'), '.1%')} (model).")
    return Drawn("fig12_energies", "Fig. 12: stored energies", fig, caption, {"transition": trans})


def fig13(inp) -> Drawn:
    """Fig. 13: 15 kPa at 10/s, model parts; (B) quasi-static share of I1 beside the 150 kPa tests."""
    fig, axes = style.figure(1, 2)
    _component_panel(axes[0], inp, LOW_PRESSURE)
    ax = axes[1]
    names = (LOW_PRESSURE,) + RATE
    shares = {}
    for name in names:
        m = inp.model(name, "cal")
        share = qs_share(m)
        shares[name] = float(share[-1])
        ax.plot(m["J_e"], share, color=style.colour(name), **style.line("cal"))
    ax.set_xlabel(JE_LABEL)
    ax.set_ylabel(r"$I_{1\sigma}^{qs}/I_{1\sigma}$ [-]")
    ax.set_ylim(-0.02, 1.02)
    style.panel_letters(axes)
    labels = {LOW_PRESSURE: f"{LOW_PRESSURE} (15 kPa, 10/s)", RATE[0]: f"{RATE[0]} (150 kPa, 10/s)",
              RATE[1]: f"{RATE[1]} (150 kPa, 100/s)"}
    style.figure_legend(fig, style.test_handles(names, labels), _component_handles(), band_handles(fig))
    near = min(RATE, key=lambda n: abs(shares[n] - shares[LOW_PRESSURE]))
    caption = ("Calibrated model at 15 kPa and 10/s (H_0-10_10): (A) J_s of the total, quasi-static and "
               "collisional stress with the DEM's total J_s (grey); (B) the quasi-static share of the mean stress "
               "beside the two 150 kPa tests. The paper says the 15 kPa test behaves like the 100/s one. Final "
               f"I1^qs/I1: {', '.join(f'{n} {shares[n]:.1%}' for n in names)}; the 15 kPa test is closest to "
               f"{near}.")
    return Drawn("fig13_low_pressure", "Fig. 13: 15 kPa", fig, caption, {"qs_share_end": shares, "closest": near})


def _peak(table: dict) -> tuple[int, float, float]:
    """(row, J_e, J_s) of the J_s peak (point H of Fig. 14)."""
    js = np.asarray(table["J_s"], float)
    k = int(np.nanargmax(js))
    return k, float(np.asarray(table["J_e"], float)[k]), float(js[k])


#: I1 / I1(0) below which a constant-volume test has liquefied (Section 5.1.4, static liquefaction)
LIQUEFIED = 0.1


def pa(v: float) -> str:
    """A stress in Pa as 'x Pa' below 1 kPa, else as `kpa` does."""
    return f"{v:.3g} Pa" if abs(v) < 1e3 else kpa(v)


def liquefaction(table) -> dict:
    """Of a constant-volume table (DEM or model): the first row where I1 falls below LIQUEFIED
    times its start and its J_e (None, None if never), and the mean I1 [Pa] over the last 0.2 of J_e."""
    je, i1 = np.asarray(table["J_e"], float), np.asarray(table["I1"], float)
    below = np.flatnonzero(i1 < LIQUEFIED * i1[0])
    row = int(below[0]) if below.size else None
    return {"liquefied_row": row, "liquefied_Je": None if row is None else float(je[row]),
            "I1_tail": float(np.mean(i1[je >= je[-1] - 0.2]))}


def fig14(inp) -> Drawn:
    """Fig. 14: constant-volume tests at 10/s and 100/s."""
    fig, axes = style.figure(2, 2, height=6.6)
    missing = curves(axes[0], inp, CV, "J_s")
    peaks = {n: _peak(inp.model(n, "cal")) for n in CV}
    zoom = 3.0 * max(p[1] for p in peaks.values())
    missing += curves(axes[1], inp, CV, "J_s", xmax=zoom)
    axes[1].set_title(f"magnified, J_e < {zoom:.3g}", loc="right")
    ax = axes[2]
    for name in CV:
        for src in ("dem", "cal", "paper"):
            t = inp.dem(name) if src == "dem" else inp.model(name, src)
            if t is None:
                continue
            ax.plot(t["I1"], t["J_s"], color=style.colour(name), **style.line(src))
        k, _je, js = peaks[name]
        m = inp.model(name, "cal")
        ax.plot(m["I1"][k], js, "o", color=style.colour(name), ms=6, mfc="white")
        ax.annotate("H", (m["I1"][k], js), textcoords="offset points", xytext=(5, 5), color=style.colour(name))
    ax.set_xlabel(r"$I_{1\sigma}$ [kPa]")
    ax.set_ylabel(r"$J_s$ [kPa]")
    style.kpa_axis(ax.xaxis)
    style.kpa_axis(ax.yaxis)
    curves(axes[3], inp, CV, "r_c", sources=("cal", "paper"), logy=True)
    style.panel_letters(axes)
    legend(fig, CV, {CV[0]: f"{CV[0]} (10/s)", CV[1]: f"{CV[1]} (100/s)"})
    facts = {}
    for name in CV:
        m = inp.model(name, "cal")
        k, je, js = peaks[name]
        rc = np.asarray(m["r_c"], float)
        growing = bool(k + 1 < len(rc) and rc[k + 1] > rc[k]) if k + 1 < len(rc) else False
        facts[name] = {"peak_Je": je, "peak_Js": js, "rc_growing_at_peak": growing,
                       "rc_end_over_peak": rc_drop(m)[1], "I1_end": float(m["I1"][-1]), **liquefaction(m)}
        d = inp.dem(name)
        if d is not None:
            facts[name]["dem"] = dict(zip(("peak_Je", "peak_Js"), _peak(d)[1:]), **liquefaction(d))

    def liq(f):
        return (f"I1 below {LIQUEFIED:.0%} of its start from J_e = {f['liquefied_Je']:.2g}"
                if f["liquefied_Je"] is not None else f"I1 never below {LIQUEFIED:.0%} of its start")
    txt = "; ".join(f"{n}: peak J_s {kpa(f['peak_Js'])} at J_e = {f['peak_Je']:.2g}, r_c "
                    f"{'still growing' if f['rc_growing_at_peak'] else 'not growing'} there, final r_c "
                    f"{f['rc_end_over_peak']:.2%} of its peak, {liq(f)}, final I1 {kpa(f['I1_end'])}"
                    for n, f in facts.items())
    dem = "; ".join(f"{n}: peak J_s {kpa(f['dem']['peak_Js'])} at J_e = {f['dem']['peak_Je']:.2g}, {liq(f['dem'])}, "
                    f"I1 over the last 0.2 of J_e {pa(f['dem']['I1_tail'])}" for n, f in facts.items() if "dem" in f)
    caption = ("Constant-volume heating at 10/s and 100/s: (A) J_s-J_e, (B) the same magnified around the peak, "
               "(C) the stress path I1-J_s with the peak H (loss of controllability) of the calibrated model, "
               "(D) r_c (model; log scale). The paper expects the peak while r_c still grows, then a collapse of "
               "r_c, and the two rates coinciding before the transition and differing after it. Calibrated model: "
               + txt + "." + (f" DEM: {dem}." if dem else "") + describe_missing(missing))
    return Drawn("fig14_constant_volume", "Fig. 14: constant volume", fig, caption, facts)


FIGURES = (fig11, fig12, fig13, fig14)

"""Section 2: steady states against the inertial number (Fig. 1) and the phase diagram
E_el/E_kf against Z (Fig. 2).

DEM points come from the post-processing's steady table (data/dem/<preset>/steady.csv) and
phase series (phase_diagram.csv); the model's steady curve from model heating tests at the
sweep's conditions and a little beyond, read with the same steady detection as the DEM
(pipeline.postprocess.detect_steady).
"""
from __future__ import annotations

import dataclasses

import numpy as np
from matplotlib.lines import Line2D

from constitutive.tensors import inertial_number
from figures import style
from figures.derived import transition_Z
from figures.drawn import Drawn, num
from pipeline.campaign import Heating
from pipeline.postprocess import detect_steady

#: the Fig. 1 sweep in campaign.toml, and the families it holds
SWEEP_GROUP = "sweep"
BASE = "H_0-10_1"  # 150 kPa, 10/s, loose, compression: the point both families share
#: model-only conditions extending the sweep at each end: rates [1/s] at 150 kPa, I1 [Pa] at 10/s
EXTRA_RATES = (1.0, 1000.0)
EXTRA_I1 = (5.0e3, 1.5e6)


def _family(inp, test) -> str | None:
    """'rate' (the base I1, varying rate), 'pressure' (the base rate, varying I1), both -> 'base'."""
    b = inp.test(BASE)
    same_I1, same_rate = test.I1 == b.I1, test.Je_dot_f == b.Je_dot_f
    if same_I1 and same_rate:
        return "base"
    return "rate" if same_I1 else "pressure" if same_rate else None


def sweep_tests(inp) -> list[Heating]:
    """The campaign's Fig. 1 sweep (drained, compression)."""
    return [t for t in inp.campaign.in_group(SWEEP_GROUP) if isinstance(t, Heating) and t.control == "drained"]


def model_curve_tests(inp) -> dict[str, list[Heating]]:
    """Model tests of the two families, in increasing I: the sweep plus EXTRA_* conditions."""
    b = inp.test(BASE)
    fam = {"rate": [], "pressure": []}
    for t in sweep_tests(inp):
        f = _family(inp, t)
        if f == "base":
            fam["rate"].append(t)
            fam["pressure"].append(t)
        elif f:
            fam[f].append(t)
    for r in () if inp.quick else EXTRA_RATES:
        fam["rate"].append(dataclasses.replace(b, name=f"F_S_{r:g}_{b.I1 / 1e3:g}kPa", Je_dot_f=r,
                                               stop_when_steady=False, groups=("figures",)))
    for i1 in () if inp.quick else EXTRA_I1:
        spec = dataclasses.replace(b.specimen, name=f"{b.specimen.name}_{i1 / 1e3:g}kPa", I1=i1)
        fam["pressure"].append(dataclasses.replace(b, name=f"F_S_{b.Je_dot_f:g}_{i1 / 1e3:g}kPa", specimen=spec,
                                                   stop_when_steady=False, groups=("figures",)))
    fam["rate"].sort(key=lambda t: t.Je_dot_f)
    fam["pressure"].sort(key=lambda t: -t.I1)  # I grows as I1 falls
    return fam


def model_steady(inp, test, which="cal") -> dict | None:
    """Steady I, eta, e, T of a model run (window means of detect_steady) and whether steady;
    None if that model-only run failed."""
    table = inp.model(test, which)
    if table is None:
        return None
    r = detect_steady(table)
    m = r.means
    micro = inp.campaign.micro
    return {"I": float(inertial_number(m["Je_dot"], micro.d, micro.rho_p, m["I1"])), "eta": m["eta"], "e": m["e"],
            "T": m["T"], "steady": r.steady}


def dem_steady_rows(inp) -> list[dict]:
    """Rows of the DEM steady table for the sweep's tests (those present)."""
    st = inp.steady
    if st is None:
        return []
    names = {t.name: t for t in sweep_tests(inp)}
    rows = st[st["test"].isin(list(names))]
    return [row | {"family": _family(inp, names[row["test"]])} for row in rows.to_dict("records")]


def fig01(inp) -> Drawn:
    """Fig. 1: steady stress ratio and void ratio against the inertial number."""
    fig, axes = style.figure(1, 2, height=3.8)
    fam_style = {"rate": dict(marker="o", mfc=None), "pressure": dict(marker="s", mfc="white")}
    fam_colour = {"rate": "#1f77b4", "pressure": "#d62728"}
    curves = model_curve_tests(inp)
    model_pts = {}
    for fam, tests in curves.items():
        for which in ("cal", "paper"):
            pts = [p for p in (model_steady(inp, t, which) for t in tests) if p is not None]
            model_pts[(fam, which)] = pts
            for ax, q in zip(axes, ("eta", "e")):
                ax.plot([p["I"] for p in pts], [p[q] for p in pts], color=fam_colour[fam], **style.line(which))
    rows = dem_steady_rows(inp)
    for r in rows:
        fams = ("rate", "pressure") if r["family"] == "base" else (r["family"],)
        for fam in fams:
            c = fam_colour[fam]
            mfc = c if fam == "rate" else "white"
            for ax, q in zip(axes, ("eta", "e")):
                ax.plot(r["I"], r[q], ls="none", marker=fam_style[fam]["marker"], ms=7, mec=c, mfc=mfc,
                        mew=1.5, alpha=1.0 if r["steady"] else 0.45, zorder=5)
    for ax, lab in zip(axes, (r"steady stress ratio $\eta$ [-]", r"steady void ratio $e$ [-]")):
        ax.set_xscale("log")
        ax.set_xlabel(r"inertial number $I = \dot J_e d \sqrt{\rho_p/p}$ [-] (log)")
        ax.set_ylabel(lab)
    style.panel_letters(axes)
    b = inp.test(BASE)
    handles = [Line2D([], [], color=fam_colour["rate"], marker="o", mfc=fam_colour["rate"], ls="none", ms=7,
                      label=f"DEM, I1 = {b.I1 / 1e3:g} kPa, rates vary"),
               Line2D([], [], color=fam_colour["pressure"], marker="s", mfc="white", ls="none", ms=7,
                      label=f"DEM, {b.Je_dot_f:g}/s, I1 varies"),
               Line2D([], [], color="0.5", marker="o", alpha=0.45, ls="none", ms=7, label="DEM, not steady at its end")]
    style.figure_legend(fig, handles, style.source_handles(("cal", "paper")))
    # model vs DEM at the DEM's own conditions (the model curve passes through them)
    diffs = {"eta": [], "e": []}
    for r in rows:
        if r["steady"]:
            m = model_steady(inp, inp.test(r["test"]), "cal")
            diffs["eta"].append(m["eta"] - r["eta"])
            diffs["e"].append(m["e"] - r["e"])
    n_steady = sum(1 for r in rows if r["steady"])
    not_steady = [r["test"] for r in rows if not r["steady"]]
    model_unsteady = sorted({t.name for ts in curves.values() for t in ts
                             if (p := model_steady(inp, t, "cal")) is not None and not p["steady"]})
    failed = sorted({t.name for t, _w in inp.failed} & {t.name for ts in curves.values() for t in ts})
    if diffs["eta"]:
        agree = (f"At the {n_steady} steady DEM points the calibrated model's eta differs by "
                 f"{np.mean(np.abs(diffs['eta'])):.3f} on average (largest {np.max(np.abs(diffs['eta'])):.3f}) "
                 "and its e by "
                 f"{np.mean(np.abs(diffs['e'])):.4f} (largest {np.max(np.abs(diffs['e'])):.4f}).")
    else:
        agree = "No steady DEM point to compare with."
    caption = ("Steady states of the loose specimen in compression against the inertial number: (A) stress ratio, "
               "(B) void ratio. DEM points from the post-processing's steady table (filled circles: "
               f"{b.I1 / 1e3:g} kPa at several rates; open squares: {b.Je_dot_f:g}/s at several pressures; faded: "
               "the steady criterion was not met by the end of the test); lines: the model's steady states for the "
               "same two families" + ("" if inp.quick else ", extended beyond the DEM range (model-only runs at "
               f"{', '.join(f'{r:g}/s' for r in EXTRA_RATES)} and {', '.join(f'{p / 1e3:g} kPa' for p in EXTRA_I1)})")
               + ". "
               "The paper sees e and eta flat in I only in a transitional range. " + agree
               + (f" DEM not steady: {', '.join(not_steady)}." if not_steady else "")
               + (f" Model runs not steady by their end: {', '.join(model_unsteady)}." if model_unsteady else "")
               + (f" Model runs that failed (left out): {', '.join(failed)}." if failed else ""))
    return Drawn("fig01_steady_states", "Fig. 1: steady states against I", fig, caption,
                 {"d_eta": diffs["eta"], "d_e": diffs["e"], "n_steady": n_steady})


def z_transition(inp) -> tuple[float | None, int]:
    """Z_T from the DEM steady points (heating tests, steady ones): (Z_T, points used)."""
    st = inp.steady
    if st is None:
        return None, 0
    steady = st[st["steady"] > 0]
    return transition_Z(steady["Z"].to_numpy(), steady["E_el_over_E_kf"].to_numpy()), len(steady)


def fig02(inp) -> Drawn:
    """Fig. 2: the phase diagram E_el/E_kf against Z."""
    fig, axes = style.figure(1, 1, height=4.6)
    ax = axes[0]
    ph = inp.phase
    names = []
    if ph is not None:
        heating = [t for t in inp.campaign.tests.values() if isinstance(t, Heating)]
        paths = ph.groupby("test", sort=False)
        for t in heating:
            if t.name not in paths.groups:
                continue
            path = paths.get_group(t.name)
            r = path["E_el_over_E_kf"]
            path = path[np.isfinite(r) & (r > 0)]
            ax.plot(path["Z"].to_numpy(), path["E_el_over_E_kf"].to_numpy(), color=style.colour(t.name), lw=1.0,
                    alpha=0.9)
            names.append(t.name)
    else:
        style.no_data(ax, "phase_diagram.csv")
    st = inp.steady
    zt, n_pts = z_transition(inp)
    if st is not None:
        locus = st[(st["steady"] > 0) & np.isfinite(st["E_el_over_E_kf"])].sort_values("Z", kind="stable")
        ax.plot(locus["Z"].to_numpy(), locus["E_el_over_E_kf"].to_numpy(), color="k", ls=":", lw=1.6, marker="D",
                ms=5, zorder=5)
    ax.axhline(1.0, color="k", lw=1.0)
    if zt is not None:
        ax.axvline(zt, color="k", lw=1.0, ls="-.")
        ax.annotate(f"$Z_T$ = {zt:.2f}", (zt, 1.0), textcoords="offset points", xytext=(6, 8))
    ax.set_yscale("log")
    ax.set_xlabel(r"coordination number $Z$ [-]")
    ax.set_ylabel(r"$E_{el}/E_{kf}$ [-] (log)")
    handles = style.test_handles(names, {n: f"{n} (CV)" if inp.test(n).control == "constant_volume" else n
                                         for n in names})
    extra = [Line2D([], [], color="k", ls=":", marker="D", ms=5, label="steady locus (DEM steady points)"),
             Line2D([], [], color="k", lw=1.0, label=r"$E_{el}/E_{kf} = 1$"),
             Line2D([], [], color="k", lw=1.0, ls="-.", label=r"$Z = Z_T$")]
    style.figure_legend(fig, handles[: (len(handles) + 1) // 2], handles[(len(handles) + 1) // 2:], extra)
    caption = ("Phase diagram of the DEM heating tests (drained and constant volume, CV): stored-energy ratio "
               "E_el/E_kf against the coordination number Z along each test (from the post-processing's phase "
               "series), the steady locus through the steady points (dotted), the line E_el/E_kf = 1 and the "
               "line Z = Z_T. Z_T is obtained, as Section 2 states that the crossing of the two lines lies on the "
               "steady locus, by interpolating log(E_el/E_kf) linearly in Z between the two steady points that "
               f"bracket E_el/E_kf = 1: Z_T = {num(zt, '.2f')} (from {n_pts} steady points"
               + ("" if zt is not None else "; no two steady points bracket 1, so no Z_T is drawn") + ").")
    return Drawn("fig02_phase_diagram", "Fig. 2: phase diagram", fig, caption, {"Z_T": zt})


def model_plan(inp) -> list:
    """The model runs Fig. 1 needs."""
    return [(t, w) for tests in model_curve_tests(inp).values() for t in tests for w in ("cal", "paper")]


FIGURES = (fig01, fig02)

"""Cooling tests: Figs. 15-16 (from 100/s), 17 (arrest time, model), 18 (from 10/s) and 19
(stress ratio at rest against arrest time, a model sweep of heating rates x decelerations)."""
from __future__ import annotations

import dataclasses
import math
import re
import textwrap

import numpy as np
from matplotlib.lines import Line2D

from constitutive.critical_state import M_cs
from constitutive.tensors import ETA_FACTOR
from figures import style
from figures.derived import at_rest, invariants, since_start
from figures.drawn import Drawn, kpa, num
from figures.panels import DJE_LABEL, curves, describe_missing, legend
from pipeline.campaign import Cooling, Heating

FROM_100 = ("C_100-0_7", "C_100-0_8")
FROM_10 = ("C_10-0_6", "C_10-0_9")
#: Fig. 17: a third deceleration between the campaign's 1e4 and 1e6 s^-2 (model only)
EXTRA_DECEL = 1.0e5
#: Fig. 19 sweep: initial strain rates [1/s] and arrest times t1 [s] (Eq. 38: decel = Je_dot_h / t1)
SWEEP_RATES = (10.0, 30.0, 100.0, 300.0)
SWEEP_T1 = (1e-5, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 1e-1)
QUICK_RATES = (10.0, 100.0)  # --quick: the sweep reduced to the campaign's own rates
QUICK_T1 = (1e-4, 1e-2)
#: Fig. 19: compression and extension, each from the campaign's 10/s heating test at that angle
SWEEP_BASES = ("H_0-10_1", "H_0-10_5")


def _labels(inp, names):
    out = {}
    for n in names:
        t = inp.test(n)
        out[n] = f"{n} (from {t.Je_dot_0:g}/s, {t.lode_deg:g} deg, {t.decel:.0e} s$^{{-2}}$)"
    return out


def _rest_summary(inp, names, quantities) -> str:
    """'name: DEM q start -> at rest, ...; model ...' for the quantities shown."""
    def fmt(q, v):
        return kpa(v) if q == "J_s" else f"{v:.3f}"

    parts = []
    for n in names:
        for src, table in (("DEM", inp.dem(n)), ("model", inp.model(n, "cal"))):
            if table is None:
                parts.append(f"{n} {src} n/a")
                continue
            ends = {q: np.asarray(table[q], float)[[0, -1]] for q in quantities}
            qs = ", ".join(f"{q} {fmt(q, float(a))} -> {fmt(q, float(b))}" for q, (a, b) in ends.items())
            parts.append(f"{n} {src}: {qs}, eta at rest {at_rest(table)['eta']:.3f}")
    return "; ".join(parts)


def _cooling_grid(inp, names, quantities, stem, title, intro) -> Drawn:
    """A row per quantity, a column per test, against J_e since the start of cooling."""
    fig, axes = style.figure(len(quantities), len(names))
    missing = []
    for r, q in enumerate(quantities):
        for c, n in enumerate(names):
            ax = axes[r * len(names) + c]
            missing += curves(ax, inp, [n], q, relative=True)
            ax.set_title(n, loc="right")
    style.panel_letters(axes)
    legend(fig, names, _labels(inp, names))
    caption = (intro + " From the start of cooling to rest: " + _rest_summary(inp, names, quantities) + "."
               + describe_missing(missing))
    return Drawn(stem, title, fig, caption)


def fig15(inp) -> Drawn:
    return _cooling_grid(
        inp, FROM_100, ("J_s", "e"), "fig15_cooling_100", "Fig. 15: cooling from 100/s",
        "Cooling from the steady state of H_0-100_2 at two decelerations (1e6 and 1e4 s^-2, Eq. 38), then rest: "
        "(A, B) J_s and (C, D) e against the deviatoric strain accumulated since cooling began (the vertical "
        "segment at the end of a curve is the rest phase, where J_e no longer moves). The paper "
        "expects most of the stress drop at the end of cooling and little change of volume.")


def fig16(inp) -> Drawn:
    return _cooling_grid(
        inp, FROM_100, ("chi_xx",), "fig16_cooling_fabric", "Fig. 16: fabric during cooling",
        "chi_xx during the two cooling tests from 100/s: the model's back-stress is frozen while the material is "
        "collisional, whereas the DEM fabric relaxes during the arrest; look at the agreement at rest.")


def fig18(inp) -> Drawn:
    return _cooling_grid(
        inp, FROM_10, ("J_s", "e"), "fig18_cooling_10", "Fig. 18: cooling from 10/s",
        "Cooling from the steady state of the 10/s tests, compression C_10-0_6 (the paper's Fig. 18) and "
        "extension C_10-0_9 (ERRATA A6), at 1e6 s^-2: J_s (top) and e (bottom). The paper expects J_s to fall "
        "while e stays constant.")


def extra_cooling(inp, source: str, decel: float) -> Cooling:
    """A model-only cooling test from campaign heating test `source` at `decel` [1/s^2]."""
    ref = next(t for t in inp.campaign.tests.values() if isinstance(t, Cooling))
    return Cooling(name=f"F_C_{source}_{decel:.0e}", source=inp.test(source), decel=decel,
                   rest_time=ref.rest_time, groups=("figures",))


def fig17_tests(inp) -> list:
    """The three cooling tests of Fig. 17, fastest arrest first."""
    tests = [inp.test(n) for n in FROM_100] + [extra_cooling(inp, "H_0-100_2", EXTRA_DECEL)]
    return sorted(tests, key=lambda t: t.t1)


def fig17(inp) -> Drawn:
    """Fig. 17: quasi-static stress paths and r_c for three arrest times (model)."""
    fig, axes = style.figure(1, 2, height=3.8)
    heat = inp.model("H_0-100_2", "cal")
    ax = axes[0]
    i1, js = invariants(heat, "sigqs")
    hc = style.colour("H_0-100_2")
    ax.plot(i1, js, color=hc, **style.line("cal"))
    for lab, k in (("A", 0), ("B", -1)):
        ax.annotate(lab, (i1[k], js[k]), textcoords="offset points", xytext=(5, 3), fontweight="bold", color=hc)
    cols = ("#1b9e77", "#7570b3", "#e6ab02")
    tests = fig17_tests(inp)
    gamma = inp.params["cal"].quasi_static.gamma
    facts = {}
    for t, c, lab in zip(tests, cols, "CDE"):
        m = inp.model(t, "cal")
        if m is None:  # a failed model-only run: named in the caption
            facts[lab] = {"t1": t.t1, "failed": True}
            continue
        a, b = invariants(m, "sigqs")
        ax.plot(a, b, color=c, **style.line("cal"))
        ax.plot(a[-1], b[-1], "o", color=c, ms=5)
        ax.annotate(lab, (a[-1], b[-1]), textcoords="offset points", xytext=(5, -10), fontweight="bold", color=c)
        axes[1].plot(since_start(m)[1:], np.asarray(m["r_c"], float)[1:], color=c, **style.line("cal"))
        rest = at_rest(m)
        facts[lab] = {"t1": t.t1, "eta_rest": rest["eta"], "ratio": rest["eta"] / M_cs(0.0, gamma),
                      "rc_end": float(m["r_c"][-1])}
    xmax = ax.get_xlim()[1]
    x = np.linspace(0.0, xmax, 2)
    ax.plot(x, M_cs(0.0, gamma) * x / ETA_FACTOR, color="k", ls=(0, (6, 3)), lw=1.0)
    ax.set_xlim(0.0, xmax)
    ax.set_xlabel(r"$I_{1\sigma}^{qs}$ [kPa]")
    ax.set_ylabel(r"$J_s^{qs}$ [kPa]")
    style.kpa_axis(ax.xaxis)
    style.kpa_axis(ax.yaxis)
    axes[1].set_xscale("log")
    axes[1].set_yscale("log")
    axes[1].set_xlabel(DJE_LABEL + " (log)")
    axes[1].set_ylabel(r"$r_c$ [kPa] (log)")
    style.kpa_axis(axes[1].yaxis)
    style.panel_letters(axes)
    handles = [Line2D([], [], color=hc, lw=3, label="heating H_0-100_2 (A-B)")]
    handles += [Line2D([], [], color=c, lw=3, label=f"{lab}: t1 = {t.t1:.0e} s ({t.name})")
                for t, c, lab in zip(tests, cols, "CDE")]
    handles.append(Line2D([], [], color="k", ls=(0, (6, 3)), lw=1.0, label="critical state line"))
    style.figure_legend(fig, handles[:2] + handles[4:], handles[2:4])
    txt = ", ".join(f"{lab} (t1 = {f['t1']:.0e} s) " + ("model run failed" if f.get("failed") else f"{f['ratio']:.3f}")
                    for lab, f in facts.items())
    caption = ("Calibrated model: the quasi-static stress path of the 100/s heating test (A-B, the dry liquefaction) "
               "and of its arrest at three decelerations (B-C, B-D, B-E; the middle one is model-only), with the "
               "critical state line J_s = M_cs(0) I1 / (3 sqrt(3/2)); (B) r_c during the arrest. The paper expects "
               "the end points off the critical state line, the final obliquity depending on the arrest time. "
               f"eta/M_cs(0) at rest: {txt}.")
    return Drawn("fig17_arrest_time", "Fig. 17: arrest time", fig, caption, facts)


def _same_heating(a: Heating, b: Heating) -> bool:
    """Same loading as far as the model is concerned (name and groups aside)."""
    return dataclasses.replace(a, name="", groups=()) == dataclasses.replace(b, name="", groups=())


def sweep_heating(inp, base: str, rate: float) -> Heating:
    """The heating test like campaign test `base` but ending at `rate`: the campaign's own
    test when one matches (its model run is shared), else a model-only test."""
    h = dataclasses.replace(inp.test(base), Je_dot_f=rate, stop_when_steady=False)
    for t in inp.campaign.tests.values():
        if isinstance(t, Heating) and _same_heating(t, h):
            return t
    return dataclasses.replace(h, name=f"F_H_{rate:g}_{h.lode_deg:g}deg", groups=("figures",))


def sweep_axes(inp) -> tuple[tuple, tuple]:
    """(initial rates, arrest times) of the Fig. 19 sweep."""
    return (QUICK_RATES, QUICK_T1) if inp.quick else (SWEEP_RATES, SWEEP_T1)


def sweep_tests(inp) -> dict:
    """Fig. 19 grid: {(base, rate, t1): Cooling}."""
    ref = next(t for t in inp.campaign.tests.values() if isinstance(t, Cooling))
    rates, t1s = sweep_axes(inp)
    out = {}
    for base in SWEEP_BASES:
        for rate in rates:
            h = sweep_heating(inp, base, rate)
            for t1 in t1s:
                out[(base, rate, t1)] = Cooling(name=f"F_C_{h.name}_{t1:.0e}s", source=h, decel=rate / t1,
                                                rest_time=ref.rest_time, groups=("figures",))
    return out


#: characters per line of a Fig. 19 stop note (inside the upper-left corner of a panel, which
#: the sweep leaves empty: the ratio at rest grows with t1 and with the rate)
NOTE_WIDTH = 36


def stop_note(rate: float, t1: float, reason: str) -> str:
    """The panel note of a Fig. 19 run stopped before rest, from its Result's stop_reason (a loss
    of uniqueness: the criterion, its value, where and when; the equations it cites, without the
    state figures that follow them), wrapped to NOTE_WIDTH characters without breaking the
    criterion or a time inside a line."""
    head, _, tail = reason.partition(" (")
    cite = f" ({tail.split(';')[0].rstrip(')')})" if tail.startswith("Eq") else ""
    text = f"from {rate:g}/s, t1 = {t1:.0e} s: stopped, {head}{cite}"
    keep = re.sub(r"m : D_el : n \+ H = \S+ [<>]=? 0|\bt1? = \S+ s|Eqs?\. \S+",
                  lambda m: m.group(0).replace(" ", "\xa0"), text)
    return textwrap.fill(keep, NOTE_WIDTH, break_long_words=False, break_on_hyphens=False).replace("\xa0", " ")


def cap_floor() -> float:
    """The smallest cap size [Pa] the integrator lets r_c shrink to, exp(LNRC_MIN)."""
    from constitutive.integrator import LNRC_MIN  # the model is imported only where a figure needs it

    return math.exp(LNRC_MIN)


def at_floor(inp, base: str, rate: float) -> bool:
    """Whether the heating of the Fig. 19 sweep from `rate` left its cap at the integrator's floor
    (`cap_floor`): Eq. 31 has no floor, so its arrests then regrow a cap from a numerical depth,
    and the compaction at rest depends on it (constitutive/NUMERICS.md, "Collapsed caps")."""
    tb = inp.model(sweep_heating(inp, base, rate), "cal")
    return tb is not None and "r_c" in tb and float(np.min(tb["r_c"])) <= cap_floor() * (1.0 + 1e-9)


def fig19(inp) -> Drawn:
    """Fig. 19: eta/M_cs(alpha) at rest against the arrest time t1, compression and extension."""
    fig, axes = style.figure(1, 2, height=3.8)
    gamma = inp.params["cal"].quasi_static.gamma
    grid = sweep_tests(inp)
    rates, t1s = sweep_axes(inp)
    cmap = style.plt.get_cmap("viridis")
    rate_col = {r: cmap(k / max(1, len(rates) - 1) * 0.9) for k, r in enumerate(rates)}
    facts, floored = {}, {}
    stopped = getattr(inp.runner, "stopped", {})
    for ax, base in zip(axes, SWEEP_BASES):
        lode = inp.test(base).lode_deg
        mcs = M_cs(math.radians(lode), gamma)
        notes = []
        for rate in rates:
            tables = [inp.model(grid[(base, rate, t1)], "cal") for t1 in t1s]
            why = [stopped.get(grid[(base, rate, t1)].name) for t1 in t1s]
            ratio = [math.nan if t is None or w else at_rest(t)["eta"] / mcs for t, w in zip(tables, why)]
            facts[(lode, rate)] = ratio
            floored[(lode, rate)] = at_floor(inp, base, rate)
            ax.plot(t1s, ratio, marker="o", ms=4, color=rate_col[rate],
                    mfc="white" if floored[(lode, rate)] else rate_col[rate], **style.line("cal"))
            notes += [stop_note(rate, t1, w) for t1, w in zip(t1s, why) if w]
        if notes:  # runs stopped by a loss of uniqueness (constitutive.uniqueness): no state at rest
            ax.text(0.03, 0.97, "\n".join(notes), transform=ax.transAxes, fontsize=7, va="top", ha="left",
                    bbox={"boxstyle": "round,pad=0.3", "fc": "white", "ec": "0.6", "alpha": 0.9}, zorder=6)
        for t in inp.campaign.tests.values():  # the DEM's own arrests at this Lode angle
            if isinstance(t, Cooling) and t.lode_deg == lode and inp.dem(t.name) is not None:
                r = at_rest(inp.dem(t.name))["eta"] / mcs
                ax.plot(t.t1, r, marker="s", ms=8, mfc=style.colour(t.name), mec="k", ls="none", zorder=5)
                ax.annotate(t.name, (t.t1, r), textcoords="offset points", xytext=(6, -3), fontsize=8)
        ax.set_xscale("log")
        ax.set_xlabel(r"arrest time $t_1$ [s] (log)")
        ax.set_ylabel(rf"$\eta / M_{{cs}}({lode:g}^\circ)$ at rest [-]")
        ax.set_title(f"{'compression' if lode == 0 else 'extension'} ({lode:g} deg)", loc="right")
    style.panel_letters(axes)
    handles = [Line2D([], [], color=rate_col[r], marker="o", ms=4, label=f"model, from {r:g}/s", **style.line("cal"))
               for r in rates]
    if any(floored.values()):
        handles.append(Line2D([], [], color="0.3", marker="o", ms=4, mfc="white", ls="none",
                              label="open: the heating's cap at the floor"))
    handles.append(Line2D([], [], color="0.5", marker="s", mec="k", ms=8, ls="none",
                          label="DEM (campaign cooling tests)"))
    style.figure_legend(fig, handles)
    parts = []
    for (lode, rate), ratio in facts.items():
        parts.append(f"{lode:g} deg from {rate:g}/s: {num(ratio[0])} at t1 = {t1s[0]:.0e} s to "
                     f"{num(ratio[-1])} at {t1s[-1]:.0e} s")
    failed = sum(1 for t in grid.values() if (t, "cal") in inp.failed)
    stops = [f"{t.name}: {stopped[t.name]}" for t in grid.values() if t.name in stopped]
    at = [f"{r:g}/s at {lo:g} deg" for (lo, r), f in floored.items() if f]
    floor_note = (f" Open markers: the heating ({', '.join(at)}) left the cap at the integrator's floor, r_c = "
                  f"{cap_floor():.0e} Pa (Eq. 31 has none), so the arrest regrows it from that numerical depth: "
                  "the compaction at rest, and with it the ratio of the slower arrests, depends on the floor "
                  "(constitutive/NUMERICS.md, \"Collapsed caps\")." if at else "")
    caption = ("Stress ratio at rest over the critical stress ratio M_cs(alpha) (Eq. 36, calibrated gamma) against the "
               "arrest time t1 of Eq. 38, for several initial strain rates: calibrated-model sweep (lines; "
               f"{len(grid)} cooling runs, each from the steady end of its heating test, then "
               f"{grid[next(iter(grid))].rest_time:g} s "
               "at rest) and the DEM's cooling tests (squares). The paper expects fast arrests from high rates to "
               "leave an almost isotropic stress (small ratio) and the effect to fade at low rates. "
               + "; ".join(parts) + "." + floor_note
               + (f" {failed} model runs failed and are left out." if failed else "")
               + (f" Stopped before rest (left out, named on the panel): {'; '.join(stops)}." if stops else ""))
    return Drawn("fig19_rest_ratio", "Fig. 19: stress ratio at rest", fig, caption,
                 {"ratio": {f"{k[0]:g}deg_{k[1]:g}": v for k, v in facts.items()},
                  "cap_at_floor": {f"{k[0]:g}deg_{k[1]:g}": v for k, v in floored.items()}})


def model_plan(inp) -> list:
    """Every model run the cooling figures need beyond the campaign's tests."""
    plan = [(t, "cal") for t in fig17_tests(inp)]
    plan += [(t, "cal") for t in sweep_tests(inp).values()]
    return plan


FIGURES = (fig15, fig16, fig17, fig18, fig19)

"""Heating tests, DEM beside the model: Figs. 5 (calibration), 7 (Lode angle), 8 (initial void
ratio), 9 (strain rate) and 10 (fabric at two strain rates)."""
from __future__ import annotations

import numpy as np

from figures import style
from figures.derived import strain_lode_deg, tail_mean
from figures.drawn import Drawn, kpa, num, order_word, steady
from figures.panels import JE_LABEL, curves, describe_missing, legend
from pipeline.calibrate.spec import calibration_tests

LODE = ("H_0-10_1", "H_0-10_4", "H_0-10_5")
VOID = ("H_0-10_1", "H_0-10_3")
RATE = ("H_0-10_1", "H_0-100_2")


def _labels(inp, names) -> dict:
    """Legend labels: the test name and what distinguishes it from the others shown."""
    tests = [inp.test(n) for n in names]
    keys = {
        "e0": lambda t: f"e0 {t.specimen.e0:g}",
        "lode": lambda t: f"{t.lode_deg:g} deg",
        "I1": lambda t: f"{t.I1 / 1e3:g} kPa",
        "rate": lambda t: f"{t.Je_dot_f:g}/s",
        "control": lambda t: "CV" if t.control == "constant_volume" else "drained",
    }
    varying = [f for f in keys.values() if len({f(t) for t in tests}) > 1]
    return {n: f"{n} ({', '.join(f(t) for f in varying)})" if varying else n for n, t in zip(names, tests)}


def _finals(inp, names, q, which):
    vals = []
    for n in names:
        table = inp.dem(n) if which == "dem" else inp.model(n, which)
        s = steady(table)
        vals.append(None if s is None else s[q])
    return vals


def fig05(inp) -> Drawn:
    """Fig. 5: the calibration tests (compression and extension: data/calibration/stages.toml [tests])."""
    fig, axes = style.figure(2, 3)
    missing = []
    names = calibration_tests()
    for row, name in enumerate(names):
        for col, q in enumerate(("J_s", "e", "chi_xx")):
            ax = axes[3 * row + col]
            missing += curves(ax, inp, [name], q)
            ax.set_title(f"({chr(65 + 3 * row + col)}) {name}", loc="left", fontweight="bold")
    legend(fig, names, _labels(inp, names))
    caption = ("The two calibration tests of Section 4 (loose, 150 kPa, 10/s; compression and extension): "
               "J_s, e and chi_xx against J_e, DEM (solid) against the model calibrated on them (dashed) "
               "and the model with the paper's Table 3 parameters (dotted). Look at how closely the dashed "
               "lines follow the solid ones; the table 'Fit per test' gives the normalised RMSE."
               + describe_missing(missing))
    return Drawn("fig05_calibration", "Fig. 5: calibration", fig, caption)


def fig07(inp) -> Drawn:
    """Fig. 7: influence of the Lode angle (0, 30, 60 deg)."""
    fig, axes = style.figure(1, 3)
    missing = curves(axes[0], inp, LODE, "J_s") + curves(axes[1], inp, LODE, "e")
    ax = axes[2]
    for name in LODE:
        for src in ("dem", "cal", "paper"):
            table = inp.dem(name) if src == "dem" else inp.model(name, src)
            if table is None:
                continue
            je = np.asarray(table["J_e"], float)
            keep = je >= 0.005  # the strain Lode angle is undefined at J_e = 0
            ax.plot(je[keep], strain_lode_deg(table)[keep], color=style.colour(name),
                    **style.line(src))
        ax.axhline(inp.test(name).lode_deg, color=style.colour(name), lw=0.8, alpha=0.6)
    ax.set_xlabel(JE_LABEL)
    ax.set_ylabel(r"strain Lode angle $\alpha_\varepsilon$ [deg]")
    ax.set_ylim(-5, 65)
    style.panel_letters(axes)
    legend(fig, LODE, _labels(inp, LODE))
    dem_js = _finals(inp, LODE, "J_s", "dem")
    cal_js = _finals(inp, LODE, "J_s", "cal")
    caption = ("Influence of the Lode angle (loose, 150 kPa, 10/s): (A) J_s-J_e, (B) e-J_e, (C) the Lode "
               "angle of the total strain against J_e, with the imposed stress Lode angle as a thin "
               "horizontal line (a gap between them is non-coaxiality). "
               f"Steady J_s at 0/30/60 deg: DEM {', '.join(kpa(v) for v in dem_js)} (decreasing: "
               f"{order_word(dem_js)}); calibrated model {', '.join(kpa(v) for v in cal_js)} (decreasing: "
               f"{order_word(cal_js)})." + describe_missing(missing))
    return Drawn("fig07_lode_angle", "Fig. 7: Lode angle", fig, caption,
                 {"dem_Js": dem_js, "cal_Js": cal_js})


def fig08(inp) -> Drawn:
    """Fig. 8: influence of the initial void ratio (loose 0.727, dense 0.657)."""
    fig, axes = style.figure(1, 3)
    missing = []
    for ax, q in zip(axes, ("J_s", "e", "chi_xx")):
        missing += curves(ax, inp, VOID, q)
    style.panel_letters(axes)
    legend(fig, VOID, _labels(inp, VOID))
    parts = []
    for which, word in (("dem", "DEM"), ("cal", "calibrated model")):
        e_end = _finals(inp, VOID, "e", which)
        e_0 = [inp.test(n).specimen.e0 for n in VOID]
        if None in e_end:
            parts.append(f"{word}: n/a")
            continue
        trend = ["compacts" if e1 < e0 else "dilates" for e0, e1 in zip(e_0, e_end)]
        parts.append(f"{word}: loose {trend[0]} to e = {e_end[0]:.3f}, dense {trend[1]} to "
                     f"e = {e_end[1]:.3f} (difference {abs(e_end[0] - e_end[1]):.3f})")
    caption = ("Influence of the initial void ratio (compression, 150 kPa, 10/s): (A) J_s-J_e, (B) e-J_e, "
               "(C) chi_xx-J_e. Look at whether the loose specimen compacts and the dense one dilates toward "
               "one steady void ratio. " + "; ".join(parts) + "." + describe_missing(missing))
    return Drawn("fig08_void_ratio", "Fig. 8: initial void ratio", fig, caption)


def fig09(inp) -> Drawn:
    """Fig. 9: influence of the strain rate (10/s and 100/s)."""
    fig, axes = style.figure(1, 2)
    missing = curves(axes[0], inp, RATE, "J_s") + curves(axes[1], inp, RATE, "e")
    style.panel_letters(axes)
    legend(fig, RATE, _labels(inp, RATE))
    parts = []
    for which, word in (("dem", "DEM"), ("cal", "calibrated model"), ("paper", "paper-parameter model")):
        js = _finals(inp, RATE, "J_s", which)
        e = _finals(inp, RATE, "e", which)
        if None in js:
            parts.append(f"{word}: n/a")
            continue
        parts.append(f"{word} J_s {kpa(js[0])} -> {kpa(js[1])}, e {e[0]:.3f} -> {e[1]:.3f}")
    caption = ("Influence of the strain rate (loose, compression, 150 kPa): (A) J_s-J_e, (B) e-J_e at 10/s "
               "and 100/s. The paper expects larger steady J_s and e at 100/s. Steady values, 10/s -> 100/s: "
               + "; ".join(parts) + "." + describe_missing(missing))
    return Drawn("fig09_strain_rate", "Fig. 9: strain rate", fig, caption)


def fig10(inp) -> Drawn:
    """Fig. 10: chi_xx at 10/s (A) and 100/s (B)."""
    fig, axes = style.figure(1, 2)
    missing = []
    for ax, name in zip(axes, RATE):
        missing += curves(ax, inp, [name], "chi_xx")
    style.panel_letters(axes)
    for ax, name in zip(axes, RATE):
        ax.set_title(name, loc="right")
    legend(fig, RATE, _labels(inp, RATE))
    dem = _finals_chi(inp, "dem")
    cal = _finals_chi(inp, "cal")
    caption = ("Fabric (DEM: chi = F/|F|) and back-stress (model) component chi_xx against J_e at 10/s (A) "
               "and 100/s (B). The paper notes that the DEM fabric grows more anisotropic with the strain "
               "rate while the model's back-stress does not follow. Final chi_xx, 10/s and 100/s: DEM "
               f"{num(dem[0])}, {num(dem[1])}; calibrated model {num(cal[0])}, {num(cal[1])}."
               + describe_missing(missing))
    return Drawn("fig10_fabric_rate", "Fig. 10: fabric and back-stress", fig, caption)


def _finals_chi(inp, which):
    tables = [inp.dem(n) if which == "dem" else inp.model(n, which) for n in RATE]
    return [None if t is None else tail_mean(t, "chi_xx") for t in tables]


FIGURES = (fig05, fig07, fig08, fig09, fig10)

"""Panels shared by the figures: one quantity against J_e for several tests, DEM solid,
calibrated model dashed, paper-parameter model dotted, one colour per test; the calibrated
model's posterior-predictive 5-95% band shaded where the report has it (`band`)."""
from __future__ import annotations

from typing import Callable

import numpy as np
from matplotlib.patches import Patch

from figures import style
from figures.derived import since_start

#: quantity -> (axis label, function of a table returning the y values, kPa axis?)
QUANTITIES: dict[str, tuple[str, Callable[[dict], np.ndarray], bool]] = {
    "J_s": (r"$J_s$ [kPa]", lambda t: t["J_s"], True),
    "e": (r"void ratio $e$ [-]", lambda t: t["e"], False),
    "chi_xx": (r"$\chi_{xx}$ [-]", lambda t: t["chi_xx"], False),
    "I1": (r"$I_{1\sigma}$ [kPa]", lambda t: t["I1"], True),
    "r_c": (r"$r_c$ [kPa]", lambda t: t["r_c"], True),
    "eta": (r"$\eta = q/p$ [-]", lambda t: t["eta"], False),
}

#: the gid of a band's PolyCollection: this and the test's name
BAND_GID = "posterior band: "

JE_LABEL = r"$J_e$ [-]"
DJE_LABEL = r"$J_e - J_{e,0}$ since the start of cooling [-]"


def x_of(table: dict, relative: bool) -> np.ndarray:
    """The x values: J_e, or J_e counted from the table's first row (cooling tests)."""
    return since_start(table, "J_e") if relative else np.asarray(table["J_e"], float)


def curves(ax, inp, names, quantity: str, *, sources=("dem", "cal", "paper"), relative=False,
           xmax: float | None = None, logx=False, logy=False) -> list[str]:
    """Draw `quantity` against J_e for the tests `names` from each of `sources`.

    Returns what was missing (e.g. "DEM H_0-10_3"), so the caption can say so; a panel with
    nothing at all gets a visible 'no data' mark.
    """
    label, fn, kpa = QUANTITIES[quantity]
    missing, drawn, lo, hi = [], 0, np.inf, 0.0
    for name in names:
        for src in sources:
            table = inp.dem(name) if src == "dem" else inp.model(name, src)
            if table is None:
                missing.append(f"DEM {name}")
                continue
            if quantity not in table and quantity in ("r_c",):
                continue
            x = x_of(table, relative)
            y = np.asarray(fn(table), float)
            keep = np.ones(x.shape, bool) if xmax is None else x <= xmax
            if logx:
                keep &= x > 0
            x, y = x[keep], y[keep]
            ax.plot(x, y, color=style.colour(name), **style.line(src))
            if src == "cal":
                band(ax, inp, name, quantity, xmax=xmax)
            drawn += 1
            pos = y[np.isfinite(y) & (y > 0)]
            if pos.size:
                lo, hi = min(lo, pos.min()), max(hi, pos.max())
    if drawn == 0:
        style.no_data(ax, ", ".join(missing) or quantity)
    if logx:
        ax.set_xscale("log")
    logy = logy and hi > 10.0 * lo  # a log axis only where the values span a decade or more
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel((DJE_LABEL if relative else JE_LABEL) + (" (log)" if logx else ""))
    ax.set_ylabel(label + (" (log)" if logy else ""))
    if kpa:
        style.kpa_axis(ax.yaxis)
    return missing


def band(ax, inp, name: str, quantity: str, xmax: float | None = None) -> None:
    """Shade the calibrated model's posterior-predictive 5-95% band of `quantity` of test `name`
    (inp.bands: pipeline.validation_bands, on the figures' axis of the test: J_e, or J_e since the
    start of cooling), up to xmax, when the report has it and some draw ran."""
    b = inp.bands.bands
    if b is None or (name, quantity) not in b.q or not b.ok[name]:
        return
    x, q = b.grid[name], b.q[(name, quantity)]
    keep = np.ones(x.shape, bool) if xmax is None else x <= xmax
    shade = ax.fill_between(x[keep], q[0][keep], q[2][keep], color=style.colour(name),
                            label=style.band_label(b.ok[name]), **style.BAND)
    shade.set_gid(BAND_GID + name)


def bands_drawn(fig) -> dict[str, str]:
    """{test: label} of the bands shaded on the figure's panels, in drawing order."""
    return {c.get_gid()[len(BAND_GID):]: c.get_label() for ax in fig.axes for c in ax.collections
            if (c.get_gid() or "").startswith(BAND_GID)}


def band_handles(fig) -> list:
    """Legend entries of the bands on the figure: one per test (named when there are several)."""
    drawn = bands_drawn(fig)
    return [Patch(color=style.colour(n), alpha=style.BAND["alpha"], label=lab if len(drawn) == 1 else f"{n}: {lab}")
            for n, lab in drawn.items()]


def band_caption(fig, bands) -> str:
    """' Shaded: ...' for the caption of a figure with bands (`bands`: their ValidationBands), or ''."""
    drawn = bands_drawn(fig)
    return (" Shaded: the calibrated model's posterior-predictive 5-95% band (the posterior's parameter "
            "uncertainty, not the DEM's scatter) of "
            + ", ".join(f"{n} ({bands.ok[n]} draws, {bands.failed[n]} failed)" for n in drawn) + ".") if drawn else ""


def legend(fig, names, labels=None, sources=("dem", "cal", "paper"), extra=()) -> None:
    """The figure's legend: a row of the tests' colours, a row of the sources' line styles
    (and `extra` handles after them), a row of the bands shaded, if any."""
    style.figure_legend(fig, style.test_handles(names, labels), style.source_handles(sources) + list(extra),
                        band_handles(fig))


def describe_missing(missing) -> str:
    """' Missing: ...' for a caption, or ''."""
    missing = sorted(set(missing))
    return f" Missing (not drawn): {', '.join(missing)}." if missing else ""

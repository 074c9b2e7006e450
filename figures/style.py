"""One look for every figure: a colour per test, a line style per source, kPa on stress axes.

Sources: DEM solid, calibrated model dashed, model with the paper's parameters (Table 3,
constitutive.params defaults) dotted, as in the paper (DEM solid, model dashed); where the report
has them, the calibrated model's posterior-predictive band shaded in the test's colour. Figures are
drawn with the Agg backend and saved without a software stamp, so the same data give the
same PNG bytes.
"""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.ticker import FuncFormatter, NullFormatter  # noqa: E402

DPI = 110
WIDTH = 10.0  # [in] every figure is this wide; REPORT.md shows it at its natural width
PANEL_HEIGHT = 3.3  # [in] per row of panels

#: source -> line style (DEM solid, model dashed, paper-parameter model dotted)
SOURCES = {
    "dem": dict(ls="-", lw=1.4, label="DEM", zorder=2),
    "cal": dict(ls="--", lw=1.8, label="model, calibrated", zorder=3),
    "paper": dict(ls=":", lw=1.8, label="model, paper's parameters", zorder=3),
}

#: the calibrated model's posterior-predictive 5-95% band (pipeline.validation_bands): the test's
#: colour, shaded under the lines
BAND = dict(alpha=0.25, lw=0.0, zorder=1)


def band_label(draws: int) -> str:
    return f"model, posterior 5-95% ({draws} draws)"


#: one colour per test of campaign.toml (colour-blind-friendlier tab10 order, then extras)
TEST_COLOURS = {
    "H_0-10_1": "#1f77b4",
    "H_0-100_2": "#d62728",
    "H_0-10_3": "#2ca02c",
    "H_0-10_4": "#ff7f0e",
    "H_0-10_5": "#9467bd",
    "H_0-10_10": "#8c564b",
    "H_0-10_1_CV": "#17becf",
    "H_0-100_2_CV": "#e377c2",
    "C_100-0_7": "#67000d",
    "C_100-0_8": "#f768a1",
    "C_10-0_6": "#08306b",
    "C_10-0_9": "#3f007d",
    "S_10_50kPa": "#bcbd22",
    "S_10_500kPa": "#7b4173",
    "S_3_150kPa": "#393b79",
    "S_30_150kPa": "#e7969c",
    "S_300_150kPa": "#637939",
}
FALLBACK = ("#555555", "#a0522d", "#008080", "#b8860b", "#4b0082", "#2f4f4f")

#: components of the model stress (Figs. 11, 13): the total dashed (it is the model),
#: quasi-static dash-dot, collisional dotted; the DEM total solid beside them
COMPONENTS = {
    "total": dict(ls="--", lw=1.8, label="model total"),
    "qs": dict(ls="-.", lw=1.6, label="model quasi-static"),
    "col": dict(ls=":", lw=2.0, label="model collisional"),
}

RC = {
    "font.size": 10,
    "axes.titlesize": 10,
    "axes.labelsize": 10,
    "legend.fontsize": 8.5,
    "xtick.labelsize": 9,
    "ytick.labelsize": 9,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "grid.linewidth": 0.6,
    "legend.framealpha": 0.85,
    "savefig.dpi": DPI,
    "figure.dpi": DPI,
    "path.simplify": True,
}
plt.rcParams.update(RC)


def line(src: str) -> dict:
    """Plot keywords (ls, lw, zorder) of a source, without its label."""
    return {k: v for k, v in SOURCES[src].items() if k != "label"}


def colour(test_name: str) -> str:
    """The colour of a test (fixed for the campaign's tests, a stable fallback otherwise)."""
    if test_name in TEST_COLOURS:
        return TEST_COLOURS[test_name]
    return FALLBACK[sum(map(ord, test_name)) % len(FALLBACK)]


def figure(nrows: int, ncols: int, *, height: float | None = None, **kw):
    """A figure WIDTH inches wide with nrows x ncols panels (constrained layout)."""
    fig, axes = plt.subplots(nrows, ncols, figsize=(WIDTH, height or PANEL_HEIGHT * nrows),
                             layout="constrained", squeeze=False, **kw)
    return fig, axes.ravel()


def panel_letters(axes) -> None:
    """(A), (B), ... in the upper left corner of each panel, as in the paper."""
    for k, ax in enumerate(axes):
        ax.set_title(f"({chr(65 + k)})", loc="left", fontweight="bold")


#: tick formatter from Pa to kPa (the data stay in Pa; only the axis shows kPa)
KPA = FuncFormatter(lambda v, _pos: f"{v / 1e3:g}")


def kpa_axis(axis) -> None:
    """Show a Pa-valued axis (ax.xaxis or ax.yaxis) in kPa (set a log scale before this)."""
    axis.set_major_formatter(KPA)
    if axis.get_scale() == "log":
        axis.set_minor_formatter(NullFormatter())


def source_handles(sources=("dem", "cal", "paper")) -> list:
    """Black legend entries for the line styles of `sources`."""
    return [Line2D([], [], color="k", **SOURCES[s]) for s in sources]


def test_handles(names, labels=None) -> list:
    """Legend entries for the colours of the tests `names` (thick solid lines)."""
    labels = labels or {}
    return [Line2D([], [], color=colour(n), lw=3, label=labels.get(n, n)) for n in names]


MAX_LEGEND_COLS = 5


def figure_legend(fig, *rows) -> None:
    """One legend for the whole figure below the panels, one row per list of handles
    (e.g. the tests' colours, then the sources' line styles); long rows are wrapped."""
    rows = [list(r[k:k + MAX_LEGEND_COLS]) for r in rows if r for k in range(0, len(r), MAX_LEGEND_COLS)]
    ncol = max(len(r) for r in rows)
    blank = Line2D([], [], color="none", label=" ")
    # matplotlib fills a legend column by column: interleave the rows
    handles = [r[c] if c < len(r) else blank for c in range(ncol) for r in rows]
    fig.legend(handles=handles, loc="outside lower center", ncol=ncol, frameon=False,
               handlelength=2.6, columnspacing=1.4)


def no_data(ax, what: str) -> None:
    """Mark a panel whose data are missing, so a gap is never mistaken for a flat curve."""
    ax.text(0.5, 0.5, f"no data:\n{what}", transform=ax.transAxes, ha="center", va="center",
            color="0.4", fontsize=9)

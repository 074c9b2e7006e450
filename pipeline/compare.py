"""Model-versus-DEM metrics per test: curves compared at common J_e values, steady-state errors.

A curve is one column of a table (DESIGN schema) against an axis column, J_e by default (t
for the rest phase of a cooling test, where J_e stops moving). Both tables are interpolated at
the same axis values; the normalised RMSE divides the root-mean-square difference by the
DEM curve's own range (max - min over the whole DEM test), so that no unit dominates. Used
by the calibration (its residuals) and by the figures report (its table of fit quality).
"""
from __future__ import annotations

import numpy as np

from pipeline.errors import UserError

#: the curves of the paper's comparisons (Figs. 5, 7-10): J_s-J_e, e-J_e, chi_xx-J_e
CURVES = ("J_s", "e", "chi_xx")
#: two tables whose axes end this close (relative) end at the same point: the DEM stops at its first
#: output row at or past Je_end, up to one output interval (campaign.toml [dem] output_dJe = 1e-3) beyond
#: it (H_0-10_1 ends at 1.00056), the model at Je_end to round-off
END_TOL = 1e-3
#: the quantities whose steady (end) values are compared
STEADY = ("J_s", "e", "T")


def _column(table: dict, name: str) -> np.ndarray:
    try:
        return np.asarray(table[name], dtype=float)
    except KeyError:
        raise UserError(f"table has no column {name!r}; columns: {', '.join(table)}") from None


def monotone_axis(table: dict, axis: str = "J_e") -> tuple[np.ndarray, np.ndarray]:
    """(axis values, row indices) with the axis made strictly increasing.

    The axis is replaced by its running maximum (a measured J_e can dip by noise) and, of rows
    sharing one axis value, the last is kept (at rest J_e is constant and the last row is the
    settled state). NaN rows are dropped.
    """
    x = _column(table, axis)
    rows = np.flatnonzero(np.isfinite(x))
    if rows.size == 0:
        raise UserError(f"column {axis!r} has no finite value")
    xr = np.maximum.accumulate(x[rows])
    keep = np.append(xr[1:] > xr[:-1], True)  # last of each run of equal values
    return xr[keep], rows[keep]


def curve_on_grid(table: dict, column: str, grid, axis: str = "J_e") -> np.ndarray:
    """`column` linearly interpolated at the axis values `grid`; NaN outside the table's span."""
    x, rows = monotone_axis(table, axis)
    y = _column(table, column)[rows]
    ok = np.isfinite(y)
    grid = np.asarray(grid, dtype=float)
    if ok.sum() < 2:
        return np.full(grid.shape, np.nan)
    return np.interp(grid, x[ok], y[ok], left=np.nan, right=np.nan)


def curve_range(table: dict, column: str) -> float:
    """max - min of a column (finite values) [its unit]; UserError if it is flat or empty."""
    y = _column(table, column)
    y = y[np.isfinite(y)]
    span = float(y.max() - y.min()) if y.size else 0.0
    if not span > 0.0:
        raise UserError(f"column {column!r} is constant or empty: cannot scale a curve by its range")
    return span


def je_grid(lo: float, hi: float, n: int) -> np.ndarray:
    """n axis values on [lo, hi]: half uniform, half geometric from hi*1e-3 (or lo) up.

    The geometric half resolves the steep start of a heating test (J_s rises within
    J_e ~ 1e-3) that a uniform grid would skip.
    """
    if not (hi > lo >= 0.0) or n < 4:
        raise UserError(f"J_e window [{lo}, {hi}] with {n} points: need 0 <= lo < hi and at least 4 points")
    n_geo = n // 2
    start = max(lo, hi * 1e-3)
    grid = np.concatenate([np.linspace(lo, hi, n - n_geo), np.geomspace(start, hi, n_geo)])
    return np.unique(grid)


def nrmse(model: dict, dem: dict, column: str, lo: float | None = None, hi: float | None = None,
          n: int = 200, axis: str = "J_e") -> float:
    """Normalised RMSE [-] of `column` against `axis` on [lo, hi] (default: the DEM's span).

    Both curves are interpolated at the points of je_grid(lo, hi, n); the RMS difference is
    divided by the DEM curve's range over the whole test. Points beyond the model's span
    count as missing: NaN is returned if the model does not reach the window's end.
    """
    x_dem, _ = monotone_axis(dem, axis)
    lo = float(x_dem[0]) if lo is None else lo
    hi = float(x_dem[-1]) if hi is None else hi
    x_end = float(monotone_axis(model, axis)[0][-1])
    if hi > x_end >= hi - END_TOL * max(abs(hi), 1.0):  # both ended "at J_e = 1", in the last digits apart
        hi = x_end
    grid = je_grid(max(lo, 0.0), hi, n)
    d = curve_on_grid(dem, column, grid, axis)
    m = curve_on_grid(model, column, grid, axis)
    ok = np.isfinite(d)
    if not ok.any():
        raise UserError(f"DEM curve {column!r} has no value on [{lo}, {hi}]")
    diff = (m - d)[ok]
    if not np.isfinite(diff).all():
        return float("nan")
    return float(np.sqrt(np.mean(diff**2)) / curve_range(dem, column))


def steady_values(table: dict, tail: float = 0.1, axis: str = "J_e") -> dict[str, float]:
    """Means of J_s, e, T [Pa, -, m^2/s^2] over the last `tail` fraction of the axis span."""
    x = _column(table, axis)
    finite = x[np.isfinite(x)]
    lo, hi = float(finite.min()), float(finite.max())
    rows = np.isfinite(x) & (x >= hi - tail * (hi - lo))
    return {q: float(np.nanmean(_column(table, q)[rows])) for q in STEADY if q in table}


def steady_errors(model: dict, dem: dict, tail: float = 0.1, axis: str = "J_e") -> dict[str, float]:
    """Steady-state errors: relative for J_s and T ((model - DEM)/|DEM|), absolute for e."""
    m, d = steady_values(model, tail, axis), steady_values(dem, tail, axis)
    out = {}
    for q in STEADY:
        if q in m and q in d:
            out[f"{q}_abs" if q == "e" else f"{q}_rel"] = (m[q] - d[q]) if q == "e" else (m[q] - d[q]) / abs(d[q])
    return out


def compare_test(model: dict, dem: dict, columns=CURVES, n: int = 200, axis: str = "J_e") -> dict[str, float]:
    """All metrics of one test: `nrmse_<column>` per curve and the steady errors."""
    out = {f"nrmse_{c}": nrmse(model, dem, c, n=n, axis=axis) for c in columns}
    out.update(steady_errors(model, dem, axis=axis))
    return out

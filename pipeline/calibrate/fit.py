"""One stage of the calibration: a bounded least-squares fit with a parallel finite-difference
Jacobian, and the statistics of its optimum (standard errors, linearised profiles)."""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares, lsq_linear
from tqdm import tqdm

from pipeline.calibrate.problem import Problem
from pipeline.calibrate.spec import Spec, Stage

#: largest relative change of the other parameters when a profile is linearised
REOPT = 0.5


@dataclass(frozen=True)
class StageResult:
    """Outcome of one stage. Values SI; sigma: standard errors (SI); rise: profile rise at
    +-identify_tol (profile_rise) [-]; rmse_* and curve_nrmse [-]; runs: model runs used."""

    name: str
    note: str
    names: tuple
    start: tuple
    lower: tuple
    upper: tuple
    x: tuple
    rmse_start: float
    rmse: float
    curves: tuple
    curve_nrmse: tuple
    sigma: tuple
    rise: tuple
    identifiable: tuple
    runs: int
    failures: int
    nfev: int
    njev: int
    seconds: float
    message: str


def standard_errors(J: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Standard errors relative to each parameter's value: sqrt(s^2 [(J^T J)^-1]_ii), with J
    the Jacobian of the residuals per relative change of each parameter at the optimum and
    s^2 = r.r/(m - n) the residual variance. [(J^T J)^-1]_ii = 1/|J_i - P J_i|^2, P the
    projection on the other columns; a column the others explain gives inf."""
    m, n = J.shape
    c = np.empty(n)
    for i in range(n):
        others = np.delete(J, i, axis=1)
        resid = J[:, i] - others @ np.linalg.lstsq(others, J[:, i], rcond=1e-10)[0] if n > 1 else J[:, i]
        norm2 = float(resid @ resid)
        c[i] = 1.0 / norm2 if norm2 > 1e-24 * max(float(J[:, i] @ J[:, i]), 1e-300) else math.inf
    return np.sqrt(float(r @ r) / max(m - n, 1) * c)


def profile_rise(J: np.ndarray, tol: float, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Linearised profile of each parameter: the rise of sqrt(sum r^2) (in quadrature, i.e.
    the NRMSE one curve would gain) when parameter i is moved by +-tol of its value and the
    others are re-optimised within [lower, upper] (relative changes: their bounds, capped to
    +-REOPT so that the linearisation is not stretched). The flatter side is returned;
    J: residuals per relative change of each parameter at the optimum."""
    n = J.shape[1]
    out = np.empty(n)
    for i in range(n):
        rises = []
        for step in (tol, -tol):
            if not lower[i] <= step <= upper[i]:
                continue  # that side lies beyond the bound
            b = -step * J[:, i]
            if n == 1:
                rises.append(float(np.linalg.norm(b)))
                continue
            lo, hi = np.delete(lower, i), np.delete(upper, i)
            fit = lsq_linear(np.delete(J, i, axis=1), b, bounds=(lo, hi))
            rises.append(float(np.linalg.norm(np.delete(J, i, axis=1) @ fit.x - b)))
        out[i] = min(rises) if rises else 0.0
    return out


def fit_stage(problem: Problem, stage: Stage, x0: np.ndarray, lower: np.ndarray, upper: np.ndarray,
              spec: Spec, label: str, progress: bool = True) -> StageResult:
    """Bounded least squares (trf) of one stage, in variables scaled by the start values."""
    t0, runs0, fail0 = time.perf_counter(), problem.pool.runs, problem.pool.failures
    scale = np.abs(x0)
    cache: dict[bytes, np.ndarray] = {}
    best = [math.inf]
    bar = tqdm(desc=label, unit="run", file=sys.stderr, disable=not progress, leave=True)

    def note(rs):
        for r in rs:
            best[0] = min(best[0], problem.rmse(r))
        bar.update(problem.pool.runs - runs0 - bar.n)
        bar.set_postfix_str(f"best RMSE {best[0]:.4f}")

    def fun(u):
        key = u.tobytes()
        if key not in cache:
            cache[key] = problem.residuals([u * scale])[0]
            note([cache[key]])
        return cache[key]

    def jac(u):
        r0 = fun(u)
        h = spec.diff_step * np.maximum(np.abs(u), 1.0)
        hi = upper / scale
        h = np.where(u + h > hi, -h, h)  # step inwards at an upper bound
        us = [u + h[i] * np.eye(len(u))[i] for i in range(len(u))]
        rs = problem.residuals([v * scale for v in us])
        note(rs)
        return np.column_stack([(r - r0) / step for r, step in zip(rs, h)])

    u0 = x0 / scale
    r_start = fun(u0)
    res = least_squares(fun, u0, jac=jac, bounds=(lower / scale, upper / scale), method="trf",
                        x_scale=1.0, max_nfev=stage.max_nfev, ftol=1e-8, xtol=1e-8, gtol=1e-10)
    bar.close()
    x = res.x * scale
    r = fun(res.x)
    J = jac(res.x) * (np.abs(x) / scale)  # per relative change of each parameter at x
    sigma = standard_errors(J, r) * np.abs(x)
    rel_lo = np.maximum((lower - x) / np.abs(x), -REOPT)
    rel_hi = np.minimum((upper - x) / np.abs(x), REOPT)
    rise = profile_rise(J, spec.identify_tol, rel_lo, rel_hi)
    ident = tuple(bool(v >= spec.profile_rmse) for v in rise)
    return StageResult(stage.name, stage.note, problem.names, tuple(x0), tuple(lower), tuple(upper), tuple(x),
                       problem.rmse(r_start), problem.rmse(r), tuple(c.label() for c in problem.curves),
                       tuple(problem.curve_nrmse(r)), tuple(sigma), tuple(rise), ident,
                       problem.pool.runs - runs0, problem.pool.failures - fail0, int(res.nfev),
                       int(res.njev or 0), time.perf_counter() - t0, str(res.message))

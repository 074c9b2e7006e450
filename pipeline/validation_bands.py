"""Posterior-predictive bands on the validation figures (issue 20, item 4): the 5-50-95% quantiles
of the model's curves of the held-out tests over posterior draws.

A draw is one row of the posterior's samples (the rows pipeline.posterior.draw_rows picks, the
same as the calibration tests' bands), the rest of the set from the posterior's base set. Each
held-out test of pipeline.validation_tests.PANELS runs as `phasebench figures` runs it (the DEM
specimen's e0, the preset's Je_end, the driver's step factor FIGURES_REFINE, a retry at halved
steps): a cooling test from its heating test's end state, each of the two runs within the spec's
run_cpu_limit [s of CPU time] (model_run.cpu_limit; a worker past both limits and
KILL_GRACE is killed from outside, pipeline.workers). The band is the posterior of the model
curve (parameter uncertainty), without a noise term.

A draw fails for a test when its run fails (the model's non-convergence or a run past its limit,
model_run.MODEL_FAILURES), stops early (the driver's stop_reason: a loss of uniqueness) or does
not reach the end of the grid; it is left out of that test's quantiles and counted per test with
its cause. Axis: J_e for a heating test, J_e since the start of cooling for a cooling test (the
figures' axes); grid: GRID_POINTS points on [0, end], half uniform, half geometric from
GEO_FROM x end (Fig. 14 (B) magnifies J_e < 1e-3), end = Je_end for heating, the strain of the
arrest Je_dot_0 t1 / 2 (Eq. 38) for cooling; its last point is the state at rest.

The file and the check that it belongs to the current calibration: pipeline.validation_bands_file.
"""
from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from constitutive.params import Params
from pipeline.calibrate.problem import KILL_GRACE
from pipeline.campaign import Cooling, Heating
from pipeline.compare import END_TOL, monotone_axis
from pipeline.curveset import failure_cause
from pipeline.model_run import MODEL_FAILURES, cpu_limit, run_test, with_retry
from pipeline.posterior_file import QUANTILES
from pipeline.workers import Workers

#: the driver's step factor of the figures' model runs (figures.sources.DriverRunner: its default)
FIGURES_REFINE = 1.0
GRID_POINTS = 160
GEO_FROM = 1e-5
#: draws whose runs go to the workers at once (the progress bar moves by this many)
CHUNK_DRAWS = 5


@dataclass(frozen=True)
class Plan:
    """What the bands are of: each test as the report runs it (tests, by name), the columns its
    panels plot (columns, by name), the driver's step factor and one run's CPU-time limit [s]."""

    tests: dict
    columns: dict
    refine: float
    cpu_limit: float


@dataclass(frozen=True)
class ValidationBands:
    """Per test: grid [its axis] and, per (test, column), q (3, points) at QUANTILES; ok and failed
    draws, failure causes {cause: draws}, mean CPU time of a draw's runs [s]; rows: the posterior
    sample rows drawn."""

    grid: dict
    q: dict
    ok: dict
    failed: dict
    causes: dict
    cpu_seconds: dict
    rows: np.ndarray


@dataclass(frozen=True)
class BandJob:
    """One draw of one test: `test` with `params`, the `columns` read at `grid`."""

    params: Params
    test: Heating | Cooling
    columns: tuple
    grid: np.ndarray
    refine: float
    cpu_limit: float


def axis_end(test: Heating | Cooling) -> float:
    """The end of a test's band axis: Je_end (heating), Je_dot_0 t1 / 2 (cooling, Eq. 38) [-]."""
    return 0.5 * test.Je_dot_0 * test.t1 if isinstance(test, Cooling) else test.Je_end


def grid_of(test: Heating | Cooling) -> np.ndarray:
    """GRID_POINTS axis values on [0, axis_end]: half uniform, half geometric from GEO_FROM x end."""
    end = axis_end(test)
    half = GRID_POINTS // 2
    return np.unique(np.concatenate([np.linspace(0.0, end, GRID_POINTS - half),
                                     np.geomspace(GEO_FROM * end, end, half)]))


def on_grid(table: dict, column: str, grid: np.ndarray, relative: bool) -> np.ndarray | str:
    """`column` at the axis values `grid` (J_e, or J_e since the first row), or why not: the run
    ends short of the grid (by more than compare.END_TOL) or has a non-finite value on it."""
    x, rows = monotone_axis(table)
    x = x - x[0] if relative else x
    if x[-1] < grid[-1] * (1.0 - END_TOL):
        return f"ended at {'Delta J_e' if relative else 'J_e'} = {x[-1]:.4g}, before the grid's end {grid[-1]:.4g}"
    y = np.interp(grid, x, np.asarray(table[column], float)[rows])
    return y if np.all(np.isfinite(y)) else f"{column} not finite on the grid"


def run_band_job(job: BandJob) -> tuple[float, dict | str]:
    """Worker: (CPU seconds, {column: values at the grid}) of the job's run, or (CPU seconds, why
    it failed). A failure outside MODEL_FAILURES is a bug and propagates."""
    from constitutive.driver import run_cooling

    def limited(run):
        def go(refine):
            with cpu_limit(job.cpu_limit):
                return run(refine)

        return go

    t0 = time.process_time()
    cooling = isinstance(job.test, Cooling)
    try:
        result = with_retry(limited(lambda r: run_test(job.test.source if cooling else job.test, job.params, r)),
                            job.refine)
        if cooling and not result.stop_reason:
            start = result
            result = with_retry(limited(lambda r: run_cooling(job.params, start, job.test.decel, job.test.rest_time,
                                                              refine=r)), job.refine)
    except MODEL_FAILURES as exc:
        return time.process_time() - t0, f"{type(exc).__name__}: {exc}"
    if result.stop_reason:
        return time.process_time() - t0, f"stopped: {result.stop_reason}"
    values = {c: on_grid(result.table, c, job.grid, cooling) for c in job.columns}
    bad = next((v for v in values.values() if isinstance(v, str)), None)
    return time.process_time() - t0, bad if bad is not None else values


def _killed(job: BandJob, seconds: float) -> tuple[float, str]:
    return seconds, (f"RunTimeout: killed after {seconds:.0f} s of CPU time (a compiled kernel did not return to take "
                     f"the signal of the {job.cpu_limit:g} s limit)")


def with_values(base: Params, names, x) -> Params:
    """`base` with the quasi-static parameters `names` set to x (SI)."""
    qs = dataclasses.replace(base.quasi_static, **dict(zip(names, map(float, x))))
    return dataclasses.replace(base, quasi_static=qs)


def compute(plan: Plan, samples: np.ndarray, names, base: Params, rows, jobs: int, progress: bool) -> ValidationBands:
    """The bands of every test of `plan` over the posterior sample rows `rows` (parameters `names`,
    the rest from `base`), `jobs` runs at a time, a progress bar on stderr."""
    rows = np.asarray(rows, dtype=int)
    grids = {t: grid_of(test) for t, test in plan.tests.items()}
    values = {t: [] for t in plan.tests}
    failed = {t: {} for t in plan.tests}
    cpu = {t: 0.0 for t in plan.tests}
    # a job is two runs at most (a cooling test and its heating), each within the limit
    workers = Workers(run_band_job, jobs, 2 * plan.cpu_limit + KILL_GRACE, _killed) if jobs > 1 else None
    bar = tqdm(total=len(rows), desc="validation bands", unit="draw", file=sys.stderr, disable=not progress)
    try:
        for k in range(0, len(rows), CHUNK_DRAWS):
            chunk = rows[k:k + CHUNK_DRAWS]
            todo = [BandJob(with_values(base, names, samples[i]), test, plan.columns[t], grids[t], plan.refine,
                            plan.cpu_limit) for i in chunk for t, test in plan.tests.items()]
            done = workers.map(todo) if workers else [run_band_job(j) for j in todo]
            for job, (seconds, out) in zip(todo, done):
                t = job.test.name
                cpu[t] += seconds
                if isinstance(out, str):
                    why = failure_cause(out)
                    failed[t][why] = failed[t].get(why, 0) + 1
                else:
                    values[t].append(out)
            bar.update(len(chunk))
    finally:
        bar.close()
        if workers:
            workers.close()
    q = {}
    for t, cols in plan.columns.items():
        for c in cols:
            q[(t, c)] = (np.quantile(np.array([v[c] for v in values[t]]), QUANTILES, axis=0) if values[t]
                         else np.full((len(QUANTILES), len(grids[t])), np.nan))
    n = max(len(rows), 1)
    return ValidationBands(grids, q, {t: len(v) for t, v in values.items()},
                           {t: sum(f.values()) for t, f in failed.items()}, failed,
                           {t: cpu[t] / n for t in plan.tests}, rows)


def plan_of(campaign, preset: str, dem_dir, spec) -> Plan:
    """The bands of the tests of PANELS that `spec` holds out, each as `phasebench figures
    --preset PRESET --data DEM_DIR` runs it, within the spec's run_cpu_limit."""
    from pipeline.validation_tests import as_reported, banded

    run = as_reported(campaign, preset, dem_dir)
    columns = banded(run, spec)
    return Plan({t: run.test(t) for t in columns}, columns, FIGURES_REFINE, spec.run_cpu_limit)

"""The residuals of a stage: model runs as typed jobs on a process pool, compared with the
reference at common J_e values (pipeline/NOTES.md, "Calibration")."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from constitutive.params import Params
from pipeline.calibrate.reference import Reference, steady_window
from pipeline.calibrate.spec import Spec
from pipeline.campaign import Heating, load_campaign, started_at
from pipeline.compare import curve_on_grid, curve_range, je_grid
from pipeline.errors import UserError
from pipeline.model_run import MODEL_FAILURES, cpu_limit, with_retry
from pipeline.workers import Workers

#: model runs end this far past the last J_e a curve needs, so the interpolation is covered
JE_MARGIN = 1.02
#: scaled residual of a point the model could not reach (its run failed): 100% of the range
PENALTY = 1.0
#: CPU seconds a worker may use past its job's own limit before the parent kills it (`workers`)
KILL_GRACE = 5.0

#: simulate(params, heating test, refine) -> table: the model (reference.model_table) or a stand-in
Simulate = Callable[[Params, Heating, float], dict]


@dataclass(frozen=True)
class RunJob:
    """One model run: `test` (its e0 and Je_end set) with `params` through `simulate` at the
    driver's step factor `refine`, within `cpu_limit` [s of CPU time]; `wanted` {key: (column,
    J_e grid)} names the curves read off its table."""

    simulate: Simulate
    params: Params
    test: Heating
    refine: float
    cpu_limit: float
    wanted: dict


def run_job(job: RunJob) -> dict | str:
    """Worker: {key: column at its grid} of the job's run, or the error text if the model did
    not converge (MODEL_FAILURES: retried once with halved steps) or used more CPU time than
    the job's cpu_limit (a RunTimeout, one of them). Any other exception is a bug and propagates."""
    def run(refine: float):
        with cpu_limit(job.cpu_limit):
            return job.simulate(job.params, job.test, refine)

    try:
        table = with_retry(run, job.refine)
    except MODEL_FAILURES as exc:
        return f"{type(exc).__name__}: {exc}"
    return {key: curve_on_grid(table, column, grid) for key, (column, grid) in job.wanted.items()}


def _killed_run(job: RunJob, seconds: float) -> str:
    return (f"RunTimeout: model run exceeded {job.cpu_limit:g} s of CPU time (killed after {seconds:.0f} s of "
            "CPU time: a compiled kernel did not return to take the signal)")


class Pool:
    """Runs jobs serially (jobs = 1) or on `jobs` worker processes; counts model runs and
    failures. A worker whose job (both attempts, if the first failed) uses more than
    run_cpu_limit + KILL_GRACE seconds of CPU time is killed (pipeline.workers) and the run
    counts as failed, as a run that took the signal of its own limit does."""

    def __init__(self, jobs: int, run_cpu_limit: float = 60.0):
        self.jobs = jobs
        self.runs = 0
        self.failures = 0
        self._ex = Workers(run_job, jobs, run_cpu_limit + KILL_GRACE, _killed_run) if jobs > 1 else None

    def map(self, jobs: list[RunJob]) -> list:
        self.runs += len(jobs)
        out = self._ex.map(jobs) if self._ex else [run_job(j) for j in jobs]
        self.failures += sum(isinstance(o, str) for o in out)
        return out

    def close(self):
        if self._ex:
            self._ex.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class Problem:
    """Scaled residuals of parameters `names` on `curves`, the rest fixed by `base`.

    Residual block of a curve: (model - DEM)/range(DEM)/sqrt(points) at the curve's grid, so
    sum(r^2) = sum over curves of NRMSE^2; a point the model did not reach counts PENALTY.
    Each test runs from its reference's initial void ratio to JE_MARGIN past its last grid point.
    """

    def __init__(self, curves, names, base: Params, reference: Reference, spec: Spec, pool: Pool,
                 simulate: Simulate, campaign_path):
        self.curves, self.names, self.base = tuple(curves), tuple(names), base
        self.pool, self.simulate = pool, simulate
        self.refine, self.cpu_limit = spec.refine, spec.run_cpu_limit
        self.grids, self.dem, self.weights = [], [], []
        for c in self.curves:
            table = reference.tables[c.test]
            Je_max = float(np.nanmax(table["J_e"]))
            lo, hi = steady_window(table) if c.steady else (c.lo, c.hi)
            if lo >= Je_max:
                raise UserError(f"curve {c.label()}: the reference test reaches only J_e = {Je_max:g}")
            grid = je_grid(lo, min(hi, Je_max), spec.n_points)
            d = curve_on_grid(table, c.column, grid)
            ok = np.isfinite(d)
            self.grids.append(grid[ok])
            self.dem.append(d[ok])
            self.weights.append(1.0 / (curve_range(table, c.column) * math.sqrt(ok.sum())))
        campaign = load_campaign(campaign_path)
        self.tests = {}
        for t in dict.fromkeys(c.test for c in self.curves):
            Je_end = JE_MARGIN * max(g[-1] for c, g in zip(self.curves, self.grids) if c.test == t)
            self.tests[t] = dataclasses.replace(started_at(campaign.test(t), reference.e0[t]), Je_end=Je_end)

    def params(self, x) -> Params:
        """The full parameter set with `names` set to x (SI)."""
        qs = dataclasses.replace(self.base.quasi_static, **dict(zip(self.names, map(float, x))))
        return dataclasses.replace(self.base, quasi_static=qs)

    def jobs(self, x) -> list[RunJob]:
        """The model runs of one parameter vector, one per test."""
        p = self.params(x)
        return [RunJob(self.simulate, p, test, self.refine, self.cpu_limit,
                       {i: (c.column, g) for i, (c, g) in enumerate(zip(self.curves, self.grids)) if c.test == t})
                for t, test in self.tests.items()]

    def residuals(self, xs) -> list[np.ndarray]:
        """Scaled residual vectors of several parameter vectors, model runs in parallel."""
        results = iter(self.pool.map([job for x in xs for job in self.jobs(x)]))
        out = []
        for _ in xs:
            values = {}
            for _t in self.tests:
                r = next(results)
                if not isinstance(r, str):
                    values.update(r)
            blocks = []
            for i, (d, w) in enumerate(zip(self.dem, self.weights)):
                r = (values[i] - d) * w if i in values else np.full(d.shape, np.nan)
                blocks.append(np.where(np.isfinite(r), r, PENALTY / math.sqrt(len(d))))
            out.append(np.concatenate(blocks))
        return out

    def curve_nrmse(self, r: np.ndarray) -> list[float]:
        """Normalised RMSE of each curve from a residual vector."""
        sizes = np.cumsum([0] + [len(d) for d in self.dem])
        return [float(np.sqrt(np.sum(r[a:b] ** 2))) for a, b in zip(sizes[:-1], sizes[1:])]

    def rmse(self, r: np.ndarray) -> float:
        """The stage's RMSE: root of the mean over curves of NRMSE^2."""
        return float(np.sqrt(np.sum(r**2) / len(self.curves)))

"""The calibrated set on every campaign test: each run as `phasebench model run` does, and
from the DEM specimens' initial void ratios as the figures do, within a CPU-time limit."""
from __future__ import annotations

import time
from dataclasses import dataclass

from constitutive.params import Params
from pipeline.calibrate.problem import KILL_GRACE
from pipeline.campaign import Cooling, Heating, load_campaign, specimens_started_at
from pipeline.model_run import RunTimeout, cpu_limit, run_test
from pipeline.workers import Workers

#: the label a check row of a test run from the DEM's initial state carries
DEM_START = " (DEM start)"


@dataclass(frozen=True)
class CheckJob:
    """Campaign test `test` run with `params` within `cpu_limit` [s of CPU time], reported as `label`."""

    label: str
    params: Params
    test: Heating | Cooling
    cpu_limit: float


def check_job(job: CheckJob) -> tuple[str, str | None, float]:
    """Worker: (label, None or the error, wall time [s]). A run that does not converge, or whose
    start lies outside the model's domain (a ValueError of the model's checks, e.g. e0 at or
    below e_rcp), fails the check; beyond `cpu_limit` the run counts as failed."""
    t0 = time.perf_counter()
    try:
        with cpu_limit(job.cpu_limit):
            run_test(job.test, job.params)
        error = None
    except RunTimeout:
        error = f"more than {job.cpu_limit:g} s of CPU time"
    except (ArithmeticError, ValueError, RuntimeError) as exc:
        error = f"{type(exc).__name__}: {exc}"
    return job.label, error, time.perf_counter() - t0


def check_campaign(params: Params, campaign_path, jobs: int, cpu_limit: float, names=None, e0=None) -> dict:
    """{label: (error or None, wall time [s])} of every campaign test (or `names`) run with
    `params`, `jobs` at a time: a calibrated set must run all of them, each within `cpu_limit`
    [s of CPU time]. With e0 ({specimen: DEM e0}), each test on those specimens runs from
    there too (label + DEM_START): the figures run them so (pipeline.campaign.measured_start),
    and the two starts do not fail alike."""
    campaign = load_campaign(campaign_path)
    names = list(names or campaign.tests)
    todo = [CheckJob(n, params, campaign.test(n), cpu_limit) for n in names]
    if e0:
        started = specimens_started_at(campaign, e0)
        todo += [CheckJob(n + DEM_START, params, started.test(n), cpu_limit) for n in names
                 if campaign.test(n).specimen.name in e0]
    if jobs > 1:
        def killed(job: CheckJob, seconds: float):
            return job.label, f"more than {cpu_limit:g} s of CPU time (killed after {seconds:.0f} s)", seconds
        with Workers(check_job, jobs, cpu_limit + KILL_GRACE, killed) as ex:
            out = ex.map(todo)
    else:
        out = [check_job(j) for j in todo]
    return {label: (err, wall) for label, err, wall in out}

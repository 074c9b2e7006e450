"""The whole calibration: every stage in order, the joint refinement (kept or not), the
critical-state inputs from the reference's steady states (critical.derive) and the final fit of both tests."""
from __future__ import annotations

import dataclasses
import math
import sys
import time
from dataclasses import dataclass

import numpy as np

from constitutive.params import Micro, Params, QuasiStatic
from pipeline.calibrate.critical import CriticalInputs
from pipeline.calibrate.critical import derive as derive_critical
from pipeline.calibrate.fit import StageResult, fit_stage
from pipeline.calibrate.problem import Pool, Problem, Simulate
from pipeline.calibrate.reference import Reference, model_table
from pipeline.calibrate.spec import Spec, Stage
from pipeline.campaign import Heating, load_campaign, started_at
from pipeline.compare import CURVES, nrmse
from pipeline.errors import UserError
from pipeline.model_run import MODEL_FAILURES, with_retry


@dataclass(frozen=True)
class Result:
    """A finished calibration: the parameters, every stage, the joint refinement (kept or
    not), the critical-state inputs (critical.derive), the final fit per curve and the provenance."""

    params: Params
    staged: dict
    stages: tuple
    joint: StageResult | None
    joint_kept: bool
    joint_checks: dict | None  # check_campaign of the refined set (None: not checked)
    checks: dict | None        # check_campaign of the calibrated set (None: no check given)
    critical: CriticalInputs
    fit: dict
    seconds: float
    runs: int
    jobs: int
    reference: Reference
    spec: Spec
    campaign_e0: dict

    def identifiability(self) -> dict[str, tuple[bool, float, float]]:
        """name -> (identifiable?, profile rise at +-identify_tol, relative standard error), from
        the kept joint refinement if any, else from the stage that fitted the parameter."""
        out = {}
        for st in self.stages + ((self.joint,) if self.joint_kept else ()):
            for n, v, ok, w, s in zip(st.names, st.x, st.identifiable, st.rise, st.sigma):
                out[n] = (ok, w, s / abs(v))
        return out


def calibrate(reference: Reference, spec: Spec, micro: Micro, campaign_path=None, jobs: int = 1,
              simulate: Simulate = model_table, progress: bool = True, final_refine: float = 1.0,
              check=None, prior: Result | None = None) -> Result:
    """Run every stage of `spec` on `reference`, then the joint refinement, then the final fit.

    check: None, or params -> {test: (error or None, wall [s])} (`check.check_campaign`). Given,
    the joint refinement is kept only if its set passes it too, and the calibrated set is
    checked. The final fit runs both calibration tests whole with the driver's step factor
    final_refine (1: its default steps) and gives compare.nrmse of every curve of CURVES.

    prior: a finished calibration whose stages are the same fits as this one's (`same_stages`:
    the same stages, start values, bounds, numerics and reference tables): its stage results
    are taken as they are, and only the joint refinement is run (the extended protocol of
    pipeline.protocols shares the paper's stages).
    """
    t0 = time.perf_counter()
    campaign = load_campaign(campaign_path)
    for t in spec.reference_tests:
        if t not in reference.tables:
            raise UserError(f"{reference.source}: no reference table for calibration test {t}")
        if not isinstance(campaign.test(t), Heating):
            raise UserError(f"calibration test {t} must be a heating test")
    critical = derive_critical(reference, spec, campaign, micro)
    base = critical.params(micro, spec.start)
    x = dataclasses.asdict(base.quasi_static)
    all_stages = spec.stages + ((spec.joint,) if spec.joint else ())
    with Pool(jobs, spec.run_cpu_limit) as pool:
        def run(k: int, stage: Stage) -> StageResult:
            problem = Problem(stage.curves, stage.params, dataclasses.replace(base, quasi_static=QuasiStatic(**x)),
                              reference, spec, pool, simulate, campaign.path)
            bounds = np.array([spec.bounds[n] for n in stage.params], dtype=float)
            return fit_stage(problem, stage, np.array([x[n] for n in stage.params], dtype=float),
                             bounds[:, 0], bounds[:, 1], spec, f"stage {k}/{len(all_stages)} {stage.name}", progress)

        results = []
        if prior is not None and same_stages(prior, spec, reference):
            print(f"calibrate: stages 1-{len(spec.stages)} are those of the prior calibration (same fits): "
                  "taken as they are", file=sys.stderr)
            results = list(prior.stages)
            x.update(prior.staged)
        for k, stage in enumerate(spec.stages[len(results):], len(results) + 1):
            results.append(run(k, stage))
            x.update(zip(stage.params, results[-1].x))
        staged = dict(x)
        joint = run(len(all_stages), spec.joint) if spec.joint else None
        runs = pool.runs
    kept, joint_checks, checks = bool(joint and joint.rmse < joint.rmse_start), None, None
    if kept and check is not None:
        trial = dict(x, **dict(zip(joint.names, joint.x)))
        joint_checks = _checked(check, dataclasses.replace(base, quasi_static=QuasiStatic(**trial)), "joint refinement")
        kept = not any(err for err, _ in joint_checks.values())
    if kept:
        x.update(zip(joint.names, joint.x))
    params = dataclasses.replace(base, quasi_static=QuasiStatic(**x))
    if check is not None:
        checks = joint_checks if kept else _checked(check, params, "calibrated set")
    fit = {}
    for t in spec.calibration_tests:
        test = started_at(campaign.test(t), reference.e0[t])
        try:
            table = with_retry(lambda refine: simulate(params, test, refine), final_refine)
        except MODEL_FAILURES as exc:
            print(f"calibrate: the final run of {t} failed ({type(exc).__name__}: {exc})", file=sys.stderr)
            table = None
        # over [0, Je_end], where the model ends (a DEM test with Je_max goes on until steady)
        fit.update({(t, c): nrmse(table, reference.tables[t], c, hi=test.Je_end) if table is not None else math.nan
                    for c in CURVES})
    return Result(params, staged, tuple(results), joint, kept, joint_checks, checks, critical, fit,
                  time.perf_counter() - t0,
                  runs + 2, jobs, reference, spec,
                  {t: campaign.test(t).specimen.e0 for t in reference.tables})


def same_stages(prior: Result, spec: Spec, reference: Reference) -> bool:
    """Whether `prior`'s stages are the very fits `spec`'s stages would make on `reference` (with
    the same model: the caller's to ensure): the same stages, start values, bounds and numerics,
    and the same reference tables (values) of the stages' tests and of the calibration tests
    (their steady states give e_cc and e_ce)."""
    numerics = ("compression", "extension", "critical", "stages", "start", "bounds", "n_points", "refine",
                "run_cpu_limit",                "diff_step", "profile_rmse", "identify_tol")
    if any(getattr(prior.spec, k) != getattr(spec, k) for k in numerics):
        return False
    tests = {c.test for st in spec.stages for c in st.curves} | set(spec.calibration_tests) | set(spec.critical.tests)
    return all(t in prior.reference.tables and t in reference.tables
               and _same_table(prior.reference.tables[t], reference.tables[t]) for t in tests)


def _same_table(a, b) -> bool:
    return set(a.keys()) == set(b.keys()) and all(
        np.array_equal(np.asarray(a[k], float), np.asarray(b[k], float), equal_nan=True) for k in a.keys())


def _checked(check, params: Params, what: str) -> dict:
    """check(params), with a progress line before and the failures after."""
    print(f"calibrate: the {what} on every campaign test ...", file=sys.stderr)
    out = check(params)
    failed = [f"{n} ({err})" for n, (err, _) in out.items() if err]
    print(f"calibrate: the {what} " + (f"fails on {', '.join(failed)}" if failed else f"runs all {len(out)} tests"),
          file=sys.stderr)
    return out

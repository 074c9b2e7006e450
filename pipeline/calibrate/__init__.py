"""The staged calibration of Section 4 on the DEM (`phasebench calibrate`): e_cc, e_ce and gamma from
the DEM critical states, the other quasi-static parameters fitted stage by stage as the paper does
(data/calibration/stages.toml), an optional joint refinement, their uncertainty and
identifiability, and a check that the calibrated set runs every campaign test. Why it is built
so: pipeline/NOTES.md, "Calibration".

Modules: spec (the stages file), reference (DEM tables, steady points, e_c), critical (e_cc, e_ce
and gamma from the steady states, per the spec's [critical]), problem (model runs
as jobs on a pool, residuals), fit (one stage and its statistics), run (the whole calibration),
check (the set on every campaign test), report (Markdown), cli (the command and its digest).
"""
from pipeline.calibrate.check import DEM_START, check_campaign
from pipeline.calibrate.cli import INPUTS_LINE, PIPELINE_CODE, inputs_digest, recorded_digest
from pipeline.calibrate.fit import REOPT, StageResult, fit_stage, profile_rise, standard_errors
from pipeline.calibrate.problem import PENALTY, Pool, Problem, RunJob
from pipeline.calibrate.reference import (
    Reference,
    critical_void_ratio,
    dem_starts,
    load_reference,
    model_table,
    steady_point,
    steady_window,
    synthetic_reference,
)
from pipeline.calibrate.report import report
from pipeline.calibrate.run import Result, calibrate
from pipeline.calibrate.spec import (
    DEFAULT_SPEC,
    QS_NAMES,
    Curve,
    Spec,
    Stage,
    check_tests,
    load_spec,
    perturbed_start,
    spec_from_dict,
)

__all__ = [
    "DEFAULT_SPEC", "DEM_START", "INPUTS_LINE", "PENALTY", "PIPELINE_CODE", "QS_NAMES", "REOPT", "Curve", "Pool",
    "Problem", "Reference", "Result", "RunJob", "Spec", "Stage", "StageResult", "calibrate", "check_campaign",
    "check_tests", "critical_void_ratio", "dem_starts", "fit_stage", "inputs_digest", "load_reference", "load_spec",
    "model_table", "perturbed_start", "profile_rise", "recorded_digest", "report", "spec_from_dict",
    "standard_errors", "steady_point", "steady_window", "synthetic_reference",
]

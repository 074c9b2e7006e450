"""The calibration spec (data/calibration/stages.toml): the calibration tests, the stages, the
joint refinement, start values and bounds of the 13 quasi-static parameters, the numerics."""
from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from constitutive.params import ParamsError, QuasiStatic, read_toml
from pipeline.compare import CURVES
from pipeline.errors import UserError
from pipeline.tables import ROOT

QS_NAMES = tuple(f.name for f in fields(QuasiStatic))
DEFAULT_SPEC = ROOT / "data" / "calibration" / "stages.toml"


@dataclass(frozen=True)
class Curve:
    """One residual block: `column` of `test` against J_e on [lo, hi] [-]; with `steady`, on the
    reference's steady window instead (the last window of its steady detection,
    reference.steady_window; lo and hi are then unused)."""

    test: str
    column: str
    lo: float
    hi: float
    steady: bool = False

    def label(self) -> str:
        return f"{self.test} {self.column}-J_e [{'steady window' if self.steady else f'{self.lo:g}, {self.hi:g}'}]"


@dataclass(frozen=True)
class Stage:
    """A bounded least-squares fit of `params` on `curves`; max_nfev residual evaluations."""

    name: str
    note: str
    params: tuple[str, ...]
    curves: tuple[Curve, ...]
    max_nfev: int


#: [critical] source values: "steady" (Section 4 as issue 20 item 2 reads it) or "ends"
CRITICAL_SOURCES = ("steady", "ends")


@dataclass(frozen=True)
class Critical:
    """Where e_cc, e_ce (and gamma) come from. source "steady": the steady states (by the
    post-processing's criterion) of the drained `tests` at I <= critical_state_dem.I_QS
    (pipeline.critical_state_dem: e_c of Eq. 22 at Psi = 0, M_cs(0) = eta, gamma from Eq. 36), so
    gamma is fixed and no stage fits it. source "ends": e_cc and e_ce from the last window of the
    compression and extension tests, steady or not, and gamma fitted by a stage (tests empty)."""

    source: str
    tests: tuple[str, ...]

    @property
    def fixed(self) -> tuple[str, ...]:
        """The quasi-static parameters the critical states set, so that no stage may fit them."""
        return ("gamma",) if self.source == "steady" else ()


@dataclass(frozen=True)
class Spec:
    """The whole calibration: the compression and extension tests (their steady states give
    e_cc and e_ce), stages in order, the optional joint refinement, start values and bounds of
    the 13 (SI), and the numerics: n_points J_e values per curve, driver time step refine [-]
    (the driver's step-size factor: its adaptive step limits times this), diff_step (relative
    finite-difference step), run_cpu_limit [s of CPU time] per model run (beyond it the run
    counts as failed), profile_rmse and identify_tol [-]."""

    compression: str
    extension: str
    critical: Critical
    stages: tuple[Stage, ...]
    joint: Stage | None
    start: dict
    bounds: dict
    n_points: int
    refine: float
    run_cpu_limit: float
    diff_step: float
    profile_rmse: float
    identify_tol: float

    def __post_init__(self):
        for st in self.stages + ((self.joint,) if self.joint else ()):
            for name in set(st.params) & set(self.critical.fixed):
                raise UserError(f"{st.name}: {name} is set by the critical states ([critical] source = "
                                f"\"{self.critical.source}\"), so no stage may fit it; remove it from its params")
        for name in QS_NAMES:
            lo, hi = self.bounds[name]
            x0 = self.start[name]
            if not lo < hi:
                raise UserError(f"bounds.{name} = [{lo:g}, {hi:g}]: lower must be below upper")
            if not lo <= x0 <= hi:
                raise UserError(f"start.{name} = {x0:g} lies outside bounds.{name} = [{lo:g}, {hi:g}]")
            if x0 == 0.0:
                raise UserError(f"start.{name} = 0: start values set the parameter scale and must be non-zero")
            for v in (lo, hi):  # every point of the box must be a valid parameter set
                try:
                    QuasiStatic(**dict(self.start, **{name: v}))
                except ParamsError as exc:
                    raise UserError(f"bounds.{name}: {exc}") from None

    @property
    def calibration_tests(self) -> tuple[str, str]:
        """(compression, extension) test names."""
        return self.compression, self.extension

    @property
    def tests(self) -> tuple[str, ...]:
        """Every test a curve of the spec uses, in first-use order."""
        stages = self.stages + ((self.joint,) if self.joint else ())
        return tuple(dict.fromkeys(c.test for s in stages for c in s.curves))

    @property
    def reference_tests(self) -> tuple[str, ...]:
        """Every test the calibration reads: the calibration tests, the curves' and the critical states'."""
        return tuple(dict.fromkeys(self.calibration_tests + self.tests + self.critical.tests))


def _keys(where: str, table, required: set, optional: set = frozenset()) -> dict:
    if not isinstance(table, dict):
        raise UserError(f"{where} must be a table")
    unknown = sorted(set(table) - required - optional)
    if unknown:
        allowed = ", ".join(sorted(required | optional))
        raise UserError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: {allowed}")
    missing = sorted(required - set(table))
    if missing:
        raise UserError(f"{where}: missing key(s) {', '.join(missing)}")
    return table


def _number(where: str, v, lo=-math.inf, hi=math.inf) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
        raise UserError(f"{where} = {v!r}: must be a number in [{lo}, {hi}]")
    return float(v)


def _name(where: str, v) -> str:
    if not (isinstance(v, str) and v):
        raise UserError(f"{where} = {v!r}: must be a test name")
    return v


def _curve(where: str, t: dict) -> Curve:
    _keys(where, t, {"test", "column", "Je"})
    if t["column"] not in CURVES:
        raise UserError(f"{where}.column = {t['column']!r}; allowed: {', '.join(CURVES)}")
    je = t["Je"]
    if je == "steady":
        return Curve(_name(f"{where}.test", t["test"]), t["column"], 0.0, 0.0, steady=True)
    if not (isinstance(je, list) and len(je) == 2):
        raise UserError(f"{where}.Je must be [lo, hi] or \"steady\"")
    lo, hi = (_number(f"{where}.Je", v, 0.0, 10.0) for v in je)
    if not lo < hi:
        raise UserError(f"{where}.Je = {je}: need lo < hi")
    return Curve(_name(f"{where}.test", t["test"]), t["column"], lo, hi)


def _params_list(where: str, names) -> tuple[str, ...]:
    if not (isinstance(names, list) and names and all(n in QS_NAMES for n in names)) or len(set(names)) != len(names):
        raise UserError(f"{where} = {names!r}: a list of distinct names among {', '.join(QS_NAMES)}")
    return tuple(names)


def _critical(where: str, table) -> Critical:
    _keys(where, table, {"source"}, {"tests"})
    source = table["source"]
    if source not in CRITICAL_SOURCES:
        raise UserError(f"{where}.source = {source!r}; allowed: {', '.join(CRITICAL_SOURCES)}")
    if source == "ends":
        if "tests" in table:
            raise UserError(f"{where}.tests: only with source = \"steady\" (\"ends\" reads the calibration tests)")
        return Critical(source, ())
    tests = table.get("tests")
    if not (isinstance(tests, list) and tests) or len(set(tests)) != len(tests):
        raise UserError(f"{where}.tests = {tests!r}: a list of distinct test names (source = \"steady\")")
    return Critical(source, tuple(_name(f"{where}.tests", t) for t in tests))


def spec_from_dict(data: dict, where: str = "calibration spec") -> Spec:
    """Spec from the TOML layout of data/calibration/stages.toml; UserError names the key."""
    _keys(where, data, {"tests", "critical", "settings", "start", "bounds", "stages", "joint"})
    tests = _keys(f"{where} [tests]", data["tests"], {"compression", "extension"})
    critical = _critical(f"{where} critical", data["critical"])
    s = _keys(f"{where} [settings]", data["settings"],
              {"n_points", "refine", "run_cpu_limit", "diff_step", "max_nfev", "profile_rmse", "identify_tol"})
    max_nfev = int(_number(f"{where} settings.max_nfev", s["max_nfev"], 1, 10_000))
    start = {n: _number(f"{where} start.{n}", v)
             for n, v in _keys(f"{where} [start]", data["start"], set(QS_NAMES)).items()}
    bounds = {}
    for n, v in _keys(f"{where} [bounds]", data["bounds"], set(QS_NAMES)).items():
        if not (isinstance(v, list) and len(v) == 2):
            raise UserError(f"{where} bounds.{n} must be [lower, upper]")
        bounds[n] = tuple(_number(f"{where} bounds.{n}", x) for x in v)
    stages = []
    if not (isinstance(data["stages"], list) and data["stages"]):
        raise UserError(f"{where}: [[stages]] must list at least one stage")
    for i, st in enumerate(data["stages"], 1):
        w = f"{where} stages[{i}]"
        _keys(w, st, {"name", "params", "curves"}, {"note", "max_nfev"})
        stages.append(Stage(str(st["name"]), str(st.get("note", "")), _params_list(f"{w}.params", st["params"]),
                            tuple(_curve(f"{w}.curves[{j}]", c) for j, c in enumerate(st["curves"], 1)),
                            int(_number(f"{w}.max_nfev", st.get("max_nfev", max_nfev), 1, 10_000))))
    j = _keys(f"{where} [joint]", data["joint"], {"enabled", "curves"}, {"max_nfev", "params"})
    joint = None
    if not isinstance(j["enabled"], bool):
        raise UserError(f"{where} joint.enabled must be true or false")
    if j["enabled"]:
        fitted = [n for n in QS_NAMES if n not in critical.fixed]
        joint = Stage("joint refinement", "all fitted parameters on every curve; kept only if it lowers the joint RMSE",
                      _params_list(f"{where} joint.params", j.get("params", fitted)),
                      tuple(_curve(f"{where} joint.curves[{k}]", c) for k, c in enumerate(j["curves"], 1)),
                      int(_number(f"{where} joint.max_nfev", j.get("max_nfev", max_nfev), 1, 10_000)))
    return Spec(_name(f"{where} tests.compression", tests["compression"]),
                _name(f"{where} tests.extension", tests["extension"]), critical, tuple(stages), joint, start, bounds,
                n_points=int(_number(f"{where} settings.n_points", s["n_points"], 4, 10_000)),
                refine=_number(f"{where} settings.refine", s["refine"], 0.05, 20.0),
                run_cpu_limit=_number(f"{where} settings.run_cpu_limit", s["run_cpu_limit"], 0.1, 3600.0),
                diff_step=_number(f"{where} settings.diff_step", s["diff_step"], 1e-8, 0.5),
                profile_rmse=_number(f"{where} settings.profile_rmse", s["profile_rmse"], 1e-6, 1.0),
                identify_tol=_number(f"{where} settings.identify_tol", s["identify_tol"], 1e-6, 10.0))


def check_tests(spec: Spec, campaign, where: str = "calibration spec") -> None:
    """UserError (one line) if the spec names a test the campaign does not have."""
    for key, name in (("tests.compression", spec.compression), ("tests.extension", spec.extension)):
        if name not in campaign.tests:
            raise UserError(f"{where}: {key} = {name!r} is not a campaign test ({campaign.path.name})")
    for st in spec.stages + ((spec.joint,) if spec.joint else ()):
        for c in st.curves:
            if c.test not in campaign.tests:
                raise UserError(f"{where}: stage {st.name!r} names test {c.test!r}, not a campaign test "
                                f"({campaign.path.name})")
    for name in spec.critical.tests:
        if name not in campaign.tests:
            raise UserError(f"{where}: critical.tests names {name!r}, not a campaign test ({campaign.path.name})")
        if getattr(campaign.test(name), "control", None) != "drained":
            raise UserError(f"{where}: critical.tests names {name!r}, not a drained heating test: a critical state "
                            "is a steady state at constant pressure")


def load_spec(path: str | os.PathLike = DEFAULT_SPEC) -> Spec:
    """Read and validate a calibration spec (TOML)."""
    path = Path(path)
    data = read_toml(path, "calibration spec", UserError)
    try:
        return spec_from_dict(data, where=str(path))
    except UserError as exc:
        raise UserError(str(exc) if str(exc).startswith(str(path)) else f"{path}: {exc}") from None


def calibration_tests(path: str | os.PathLike = DEFAULT_SPEC) -> tuple[str, str]:
    """(compression, extension) calibration tests of the spec at `path`."""
    return load_spec(path).calibration_tests


def perturbed_start(data: dict, seed: int, lo_frac: float = 0.2, hi_frac: float = 0.5) -> dict:
    """The spec `data` (as read from TOML) with its start values lo_frac-hi_frac off Table 3,
    random sign (seeded), kept strictly inside the spec's bounds: the identifiability check
    (bench/bench_identifiability.py: synthetic data made with Table 3, fitted from these starts)."""
    rng = np.random.default_rng(seed)
    for n, v in dataclasses.asdict(QuasiStatic()).items():
        lo, hi = data["bounds"][n]
        for _ in range(100):
            x = v * (1 + rng.choice([-1, 1]) * rng.uniform(lo_frac, hi_frac))
            if lo < x < hi:
                break
        else:
            raise ValueError(f"no start value {lo_frac:.0%}-{hi_frac:.0%} off {n} = {v:g} "
                             f"inside its bounds ({lo:g}, {hi:g})")
        data["start"][n] = float(x)
    return data

"""`phasebench calibrate --preset P [--out F]`: the staged calibration of Section 4 on the DEM.

Inputs fixed, not fitted: Table 1 (campaign.toml [micro], the DEM's own particles) and e_m
(ERRATA A3). e_cc and e_ce come from the DEM critical states, the steady points of the
compression and extension calibration tests (H_0-10_1, H_0-10_5): at critical state Psi = 0
(Eqs. 22, 34), so e_c = e + 2 I1/(3 a E_p) with a = 0.75 mu_p + 1.23 (Eq. 23). The DEM cannot
split I1 into its quasi-static and collisional parts, so the total I1 is used; the pressure term
is 2 I1/(3 a E_p) = 9e-5 at 150 kPa, so the error this makes in e_c is below 1e-4.

The 13 quasi-static parameters are fitted in the paper's stages (data/calibration/stages.toml),
each a bounded scipy.optimize.least_squares of the model run through the same driver and test
definition (campaign.toml) as the DEM. Residuals compare model and DEM at common J_e values,
each curve divided by its DEM range and by sqrt(points), so a stage's sum of squares is the sum
of its curves' squared normalised RMSEs. The Jacobian is by forward differences, its columns
run in a process pool (both cores). An optional final joint refinement of all 13 is kept only
if it lowers the joint RMSE and the refined set runs every campaign test (`check_campaign`: the
calibrated set must, and a refinement can move the parameters the two tests leave flat to values
on which another test no longer runs); else the staged set is kept. Per parameter, the report gives a standard error (J^T J inverse
scaled by the residual variance) and its linearised profile: how much the fit worsens when the
parameter is moved by `identify_tol` of its value and the others are re-optimised. A rise
below `profile_rmse` is a flat profile: the parameter is named unidentifiable.
"""
from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import sys
import time
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares
from tqdm import tqdm

from constitutive import critical_state
from constitutive.params import Collisional, Micro, Params, ParamsError, QuasiStatic, save_params
from pipeline.campaign import Heating, load_campaign, measured_start, specimens_started_at, started_at
from pipeline.compare import CURVES, curve_on_grid, curve_range, je_grid, nrmse
from pipeline.errors import UserError
from pipeline.model_run import RunTimeout, run_test, time_limit
from pipeline.tables import ROOT, atomic_write, provenance, read_table
from pipeline.workers import Workers

QS_NAMES = tuple(f.name for f in fields(QuasiStatic))
#: compression and extension calibration tests (Section 4): they give e_cc and e_ce
COMPRESSION, EXTENSION = "H_0-10_1", "H_0-10_5"
DEFAULT_SPEC = ROOT / "data" / "calibration" / "stages.toml"
#: model runs end this far past the last J_e a curve needs, so the interpolation is covered
JE_MARGIN = 1.02
#: largest relative change of the other parameters when a profile is linearised
REOPT = 0.5
#: scaled residual of a point the model could not reach (its run failed): 100% of the range
PENALTY = 1.0


# ---------------------------------------------------------------------------------------------
# The specification: stages, start values, bounds, numerics

@dataclass(frozen=True)
class Curve:
    """One residual block: `column` of `test` against J_e on [lo, hi] [-]."""

    test: str
    column: str
    lo: float
    hi: float

    def label(self) -> str:
        return f"{self.test} {self.column}-J_e [{self.lo:g}, {self.hi:g}]"


@dataclass(frozen=True)
class Stage:
    """A bounded least-squares fit of `params` on `curves`; max_nfev residual evaluations."""

    name: str
    note: str
    params: tuple[str, ...]
    curves: tuple[Curve, ...]
    max_nfev: int


@dataclass(frozen=True)
class Spec:
    """The whole calibration: stages in order, the optional joint refinement, start values and
    bounds of the 13 (SI), and the numerics: n_points J_e values per curve, driver time step
    refine [-] (the driver's step-size factor: its adaptive step limits times this), diff_step
    (relative finite-difference step), run_timeout [s] per model run (beyond it the run counts as
    failed), profile_rmse and identify_tol [-]."""

    stages: tuple[Stage, ...]
    joint: Stage | None
    start: dict
    bounds: dict
    n_points: int
    refine: float
    run_timeout: float
    diff_step: float
    profile_rmse: float
    identify_tol: float

    def __post_init__(self):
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
    def tests(self) -> tuple[str, ...]:
        """Every test a curve of the spec uses, in first-use order."""
        stages = self.stages + ((self.joint,) if self.joint else ())
        return tuple(dict.fromkeys(c.test for s in stages for c in s.curves))


def _keys(where: str, table, required: set, optional: set = frozenset()) -> dict:
    if not isinstance(table, dict):
        raise UserError(f"{where} must be a table")
    unknown = sorted(set(table) - required - optional)
    if unknown:
        raise UserError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(sorted(required | optional))}")
    missing = sorted(required - set(table))
    if missing:
        raise UserError(f"{where}: missing key(s) {', '.join(missing)}")
    return table


def _number(where: str, v, lo=-math.inf, hi=math.inf) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
        raise UserError(f"{where} = {v!r}: must be a number in [{lo}, {hi}]")
    return float(v)


def _curve(where: str, t: dict) -> Curve:
    _keys(where, t, {"test", "column", "Je"})
    if t["column"] not in CURVES:
        raise UserError(f"{where}.column = {t['column']!r}; allowed: {', '.join(CURVES)}")
    je = t["Je"]
    if not (isinstance(je, list) and len(je) == 2):
        raise UserError(f"{where}.Je must be [lo, hi]")
    lo, hi = (_number(f"{where}.Je", v, 0.0, 10.0) for v in je)
    if not lo < hi:
        raise UserError(f"{where}.Je = {je}: need lo < hi")
    return Curve(str(t["test"]), t["column"], lo, hi)


def _params_list(where: str, names) -> tuple[str, ...]:
    if not (isinstance(names, list) and names and all(n in QS_NAMES for n in names)) or len(set(names)) != len(names):
        raise UserError(f"{where} = {names!r}: a list of distinct names among {', '.join(QS_NAMES)}")
    return tuple(names)


def spec_from_dict(data: dict, where: str = "calibration spec") -> Spec:
    """Spec from the TOML layout of data/calibration/stages.toml; UserError names the key."""
    _keys(where, data, {"settings", "start", "bounds", "stages", "joint"})
    s = _keys(f"{where} [settings]", data["settings"],
              {"n_points", "refine", "run_timeout", "diff_step", "max_nfev", "profile_rmse", "identify_tol"})
    max_nfev = int(_number(f"{where} settings.max_nfev", s["max_nfev"], 1, 10_000))
    start = {n: _number(f"{where} start.{n}", v) for n, v in _keys(f"{where} [start]", data["start"], set(QS_NAMES)).items()}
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
        joint = Stage("joint refinement", "all parameters on every curve; kept only if it lowers the joint RMSE",
                      _params_list(f"{where} joint.params", j.get("params", list(QS_NAMES))),
                      tuple(_curve(f"{where} joint.curves[{k}]", c) for k, c in enumerate(j["curves"], 1)),
                      int(_number(f"{where} joint.max_nfev", j.get("max_nfev", max_nfev), 1, 10_000)))
    return Spec(tuple(stages), joint, start, bounds,
                n_points=int(_number(f"{where} settings.n_points", s["n_points"], 4, 10_000)),
                refine=_number(f"{where} settings.refine", s["refine"], 0.05, 20.0),
                run_timeout=_number(f"{where} settings.run_timeout", s["run_timeout"], 0.1, 3600.0),
                diff_step=_number(f"{where} settings.diff_step", s["diff_step"], 1e-8, 0.5),
                profile_rmse=_number(f"{where} settings.profile_rmse", s["profile_rmse"], 1e-6, 1.0),
                identify_tol=_number(f"{where} settings.identify_tol", s["identify_tol"], 1e-6, 10.0))


def load_spec(path: str | os.PathLike = DEFAULT_SPEC) -> Spec:
    """Read and validate a calibration spec (TOML)."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise UserError(f"{path}: no such calibration spec") from None
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise UserError(f"{path}: cannot read calibration spec: {exc}") from None
    try:
        return spec_from_dict(data, where=str(path))
    except UserError as exc:
        raise UserError(str(exc) if str(exc).startswith(str(path)) else f"{path}: {exc}") from None


def perturbed_start(data: dict, seed: int, lo_frac: float = 0.2, hi_frac: float = 0.5) -> dict:
    """The spec `data` (as read from TOML) with its start values lo_frac-hi_frac off Table 3,
    random sign (seeded), kept strictly inside the spec's bounds: the identifiability check
    of issue 5 (synthetic data made with Table 3, fitted from these starts)."""
    rng = np.random.default_rng(seed)
    for n, v in dataclasses.asdict(QuasiStatic()).items():
        lo, hi = data["bounds"][n]
        for _ in range(100):
            x = v * (1 + rng.choice([-1, 1]) * rng.uniform(lo_frac, hi_frac))
            if lo < x < hi:
                break
        else:
            raise ValueError(f"no start value {lo_frac:.0%}-{hi_frac:.0%} off {n} = {v:g} inside its bounds ({lo:g}, {hi:g})")
        data["start"][n] = float(x)
    return data


# ---------------------------------------------------------------------------------------------
# The reference data (DEM tables, or model tables standing in for them)

@dataclass(frozen=True)
class Reference:
    """Reference curves per test, the steady point (e [-], I1 [Pa], steady?) of each, and
    where they come from (`source`, per-test `version`: content hash and producer).
    e0: each test's initial void ratio [-] (its first row): the model runs start there, not at
    the campaign's e0 (campaign.started_at)."""

    source: str
    tables: dict
    steady: dict
    version: dict

    @property
    def e0(self) -> dict:
        return {t: float(tb["e"][0]) for t, tb in self.tables.items()}


def steady_point(table: dict) -> tuple[float, float, bool]:
    """(e [-], I1 [Pa], steady?) at the end of a test: the post-processing's steady point
    (pipeline.postprocess.detect_steady, the criterion behind steady.csv: means over the last
    J_e window, steady if no trend or scatter beyond its tolerances)."""
    from pipeline.postprocess import detect_steady
    res = detect_steady(table)
    return res.means["e"], res.means["I1"], bool(res.steady)


def load_reference(dem_dir: str | os.PathLike, tests) -> Reference:
    """The DEM tables data/dem/<preset>/<test>.csv of `tests`; UserError if one is missing."""
    dem_dir = Path(dem_dir)
    tables, steady, version = {}, {}, {}
    for name in tests:
        path = dem_dir / f"{name}.csv"
        if not path.exists():
            raise UserError(f"{path}: no DEM table for calibration test {name} "
                            f"(run `make dem PRESET={dem_dir.name}` or `phasebench dem run {name} --preset {dem_dir.name}`)")
        table, meta = read_table(path)
        for col in ("J_e", "I1", "T") + CURVES:
            if col not in table:
                raise UserError(f"{path}: no column {col!r}")
        tables[name] = table
        steady[name] = steady_point(table)
        digest = hashlib.sha256(path.read_bytes()).hexdigest()[:12]
        producer = meta.get("code_version") or meta.get("postprocess", {}).get("provenance", {}).get("code_version", "?")
        version[name] = f"sha256 {digest}, {meta.get('rows', len(table['J_e']))} rows, N = {meta.get('n_particles', '?')}, produced by {producer}"
    return Reference(str(dem_dir), tables, steady, version)


def synthetic_reference(params: Params, tests, campaign_path=None, simulate=None, refine: float = 1.0) -> Reference:
    """Model tables with `params` standing in for the DEM (identifiability tests), run with
    the driver's step factor `refine`, steady points as for the DEM."""
    simulate = simulate or model_table
    campaign = load_campaign(campaign_path)
    tables = {t: simulate(params, campaign.test(t), refine) for t in tests}
    qs = ", ".join(f"{k} = {v:g}" for k, v in dataclasses.asdict(params.quasi_static).items())
    return Reference(f"synthetic: the model itself ({qs}; e_cc = {params.collisional.e_cc:g}, "
                     f"e_ce = {params.collisional.e_ce:g}), driver refine {refine:g}",
                     tables, {t: steady_point(tb) for t, tb in tables.items()}, {t: "model table" for t in tables})


def critical_void_ratio(e_steady: float, I1: float, micro: Micro) -> float:
    """e_c from a steady (critical) state: Psi = 0 (Eq. 22) => e_c = e + 2 I1/(3 a E_p), a of Eq. 23."""
    return critical_state.Psi(e_steady, 0.0, I1, critical_state.a(micro.mu_p), micro.E_p)


# ---------------------------------------------------------------------------------------------
# Model runs: one job = one parameter set on one test, curves read at the grid points

def model_table(params: Params, test: Heating, refine: float) -> dict:
    """The model's table of heating `test` (constitutive.driver), from the same test definition
    as the DEM; refine scales the driver's adaptive step limits (1: its default)."""
    from constitutive.driver import run_heating
    return run_heating(params, test.specimen.e0, test.I1, test.lode_deg, test.control, test.Je_dot_f, test.accel,
                       test.Je_end, refine=refine).table


_CAMPAIGN = {}


def _run_job(job) -> dict | str:
    """Worker: run one model test, return {column: values at its grid} or the error text.
    A run that fails is retried once with halved steps; one that exceeds `timeout` [s]
    (model_run.time_limit) counts as failed."""
    simulate, campaign_path, params, test_name, e0, Je_end, refine, timeout, wanted = job
    if campaign_path not in _CAMPAIGN:
        _CAMPAIGN[campaign_path] = load_campaign(campaign_path)
    test = dataclasses.replace(started_at(_CAMPAIGN[campaign_path].test(test_name), e0), Je_end=Je_end)
    for attempt in (refine, refine / 2):
        try:
            with time_limit(timeout):
                table = simulate(params, test, attempt)
        except RunTimeout as exc:
            return f"{type(exc).__name__}: {exc}"
        except (ArithmeticError, ValueError, RuntimeError) as exc:  # non-convergence, overflow, invalid state
            error = f"{type(exc).__name__}: {exc}"
            continue
        return {key: curve_on_grid(table, column, grid) for key, (column, grid) in wanted.items()}
    return error


#: seconds a worker may run past its job's own limit before the parent kills it (`workers`)
KILL_GRACE = 5.0


def _killed_run(job, seconds: float) -> str:
    return (f"RunTimeout: model run exceeded {job[7]:g} s (killed after {seconds:.0f} s: "
            "a compiled kernel did not return to take the alarm)")


class Pool:
    """Runs jobs serially (jobs = 1) or on `jobs` worker processes; counts model runs and
    failures. A worker whose job (both attempts, if the first failed) outlives run_timeout +
    KILL_GRACE is killed (pipeline.workers) and the run counts as failed, as a run that took
    the alarm does."""

    def __init__(self, jobs: int, run_timeout: float = 60.0):
        self.jobs = jobs
        self.runs = 0
        self.failures = 0
        self._ex = Workers(_run_job, jobs, run_timeout + KILL_GRACE, _killed_run) if jobs > 1 else None

    def map(self, jobs: list) -> list:
        self.runs += len(jobs)
        out = self._ex.map(jobs) if self._ex else [_run_job(j) for j in jobs]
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
    """

    def __init__(self, curves, names, base: Params, reference: Reference, spec: Spec, pool: Pool,
                 simulate, campaign_path):
        self.curves, self.names, self.base = tuple(curves), tuple(names), base
        self.pool, self.simulate, self.campaign_path = pool, simulate, str(campaign_path)
        self.refine, self.timeout = spec.refine, spec.run_timeout
        self.grids, self.dem, self.weights = [], [], []
        for c in self.curves:
            table = reference.tables[c.test]
            Je_max = float(np.nanmax(table["J_e"]))
            if c.lo >= Je_max:
                raise UserError(f"curve {c.label()}: the reference test reaches only J_e = {Je_max:g}")
            grid = je_grid(c.lo, min(c.hi, Je_max), spec.n_points)
            d = curve_on_grid(table, c.column, grid)
            ok = np.isfinite(d)
            self.grids.append(grid[ok])
            self.dem.append(d[ok])
            self.weights.append(1.0 / (curve_range(table, c.column) * math.sqrt(ok.sum())))
        self.tests = tuple(dict.fromkeys(c.test for c in self.curves))
        self.e0 = {t: reference.e0[t] for t in self.tests}
        self.Je_end = {t: JE_MARGIN * max(g[-1] for c, g in zip(self.curves, self.grids) if c.test == t)
                       for t in self.tests}

    def params(self, x) -> Params:
        """The full parameter set with `names` set to x (SI)."""
        qs = dataclasses.replace(self.base.quasi_static, **dict(zip(self.names, map(float, x))))
        return dataclasses.replace(self.base, quasi_static=qs)

    def residuals(self, xs) -> list[np.ndarray]:
        """Scaled residual vectors of several parameter vectors, model runs in parallel."""
        jobs = []
        for x in xs:
            p = self.params(x)
            for t in self.tests:
                wanted = {i: (c.column, g) for i, (c, g) in enumerate(zip(self.curves, self.grids)) if c.test == t}
                jobs.append((self.simulate, self.campaign_path, p, t, self.e0[t], self.Je_end[t], self.refine, self.timeout,
                             wanted))
        results = iter(self.pool.map(jobs))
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


# ---------------------------------------------------------------------------------------------
# One stage: bounded least squares with a parallel finite-difference Jacobian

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
    from scipy.optimize import lsq_linear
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


# ---------------------------------------------------------------------------------------------
# The whole calibration

@dataclass(frozen=True)
class Result:
    """A finished calibration: the parameters, every stage, the joint refinement (kept or
    not), the critical-state derivation, the final fit per curve and the provenance."""

    params: Params
    staged: dict
    stages: tuple
    joint: StageResult | None
    joint_kept: bool
    joint_checks: dict | None  # check_campaign of the refined set (None: not checked)
    checks: dict | None        # check_campaign of the calibrated set (None: no check given)
    critical: dict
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
              simulate=model_table, progress: bool = True, final_refine: float = 1.0, check=None) -> Result:
    """Run every stage of `spec` on `reference`, then the joint refinement, then the final fit.

    check: None, or params -> {test: (error or None, wall [s])} (`check_campaign`). Given, the
    joint refinement is kept only if its set passes it too, and the calibrated set is checked.
    The final fit runs both calibration tests whole with the driver's step factor final_refine
    (1: its default steps) and gives compare.nrmse of every curve of CURVES.
    """
    t0 = time.perf_counter()
    campaign = load_campaign(campaign_path)
    for t in spec.tests + (COMPRESSION, EXTENSION):
        if t not in reference.tables:
            raise UserError(f"{reference.source}: no reference table for calibration test {t}")
        if not isinstance(campaign.test(t), Heating):
            raise UserError(f"calibration test {t} must be a heating test")
    critical = {}
    for key, test in (("e_cc", COMPRESSION), ("e_ce", EXTENSION)):
        e_ss, I1_ss, steady = reference.steady[test]
        critical[key] = (critical_void_ratio(e_ss, I1_ss, micro), e_ss, I1_ss, steady, test)
    base = Params(micro=micro,
                  collisional=Collisional(e_cc=critical["e_cc"][0], e_ce=critical["e_ce"][0]),  # e_m: ERRATA A3
                  quasi_static=QuasiStatic(**spec.start))
    x = dict(spec.start)
    all_stages = spec.stages + ((spec.joint,) if spec.joint else ())
    with Pool(jobs, spec.run_timeout) as pool:
        def run(k: int, stage: Stage) -> StageResult:
            problem = Problem(stage.curves, stage.params, dataclasses.replace(base, quasi_static=QuasiStatic(**x)),
                              reference, spec, pool, simulate, campaign.path)
            bounds = np.array([spec.bounds[n] for n in stage.params], dtype=float)
            return fit_stage(problem, stage, np.array([x[n] for n in stage.params], dtype=float),
                             bounds[:, 0], bounds[:, 1], spec, f"stage {k}/{len(all_stages)} {stage.name}", progress)

        results = []
        for k, stage in enumerate(spec.stages, 1):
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
    for t in (COMPRESSION, EXTENSION):
        for attempt in (final_refine, final_refine / 2):  # as in _run_job: one retry with halved steps
            try:
                table = simulate(params, started_at(campaign.test(t), reference.e0[t]), attempt)
                break
            except (ArithmeticError, ValueError, RuntimeError) as exc:
                print(f"calibrate: the final run of {t} failed ({type(exc).__name__}: {exc})", file=sys.stderr)
                table = None
        fit.update({(t, c): nrmse(table, reference.tables[t], c) if table else math.nan for c in CURVES})
    return Result(params, staged, tuple(results), joint, kept, joint_checks, checks, critical, fit,
                  time.perf_counter() - t0,
                  runs + 2, jobs, reference, spec,
                  {t: campaign.test(t).specimen.e0 for t in reference.tables})


# ---------------------------------------------------------------------------------------------
# The calibrated set on every campaign test

def _checked(check, params: Params, what: str) -> dict:
    """check(params), with a progress line before and the failures after."""
    print(f"calibrate: the {what} on every campaign test ...", file=sys.stderr)
    out = check(params)
    failed = [f"{n} ({err})" for n, (err, _) in out.items() if err]
    print(f"calibrate: the {what} " + (f"fails on {', '.join(failed)}" if failed else f"runs all {len(out)} tests"),
          file=sys.stderr)
    return out


#: the label a check row of a test run from the DEM's initial state carries
DEM_START = " (DEM start)"


def _check_label(name: str, e0) -> str:
    return name + (DEM_START if e0 else "")


def _check_job(job) -> tuple[str, str | None, float]:
    """Worker: run campaign test `name` with `params` as `phasebench model run` does (e0 None)
    or from the specimens' DEM void ratios e0 {specimen: e0} (as the figures do); returns
    (label, None or the error, wall time [s]); beyond `timeout` [s] the run counts as failed."""
    campaign_path, params, name, timeout, e0 = job
    if campaign_path not in _CAMPAIGN:
        _CAMPAIGN[campaign_path] = load_campaign(campaign_path)
    campaign = _CAMPAIGN[campaign_path]
    test = (specimens_started_at(campaign, e0) if e0 else campaign).test(name)
    label = _check_label(name, e0)
    t0 = time.perf_counter()
    try:
        with time_limit(timeout):
            run_test(test, params)
        error = None
    except RunTimeout:
        error = f"slower than {timeout:g} s"
    except (ArithmeticError, ValueError, RuntimeError) as exc:
        error = f"{type(exc).__name__}: {exc}"
    return label, error, time.perf_counter() - t0


def check_campaign(params: Params, campaign_path, jobs: int, timeout: float, names=None, e0=None) -> dict:
    """{label: (error or None, wall time [s])} of every campaign test (or `names`) run with
    `params`, `jobs` at a time: a calibrated set must run all of them (issue: 'loads and runs
    every test of campaign.toml'), each within `timeout` [s]. With e0 ({specimen: DEM e0}),
    each test on those specimens runs from there too (label + DEM_START): the figures run
    them so (pipeline.campaign.measured_start), and the two starts do not fail alike."""
    campaign = load_campaign(campaign_path)
    names = list(names or campaign.tests)
    todo = [(str(campaign.path), params, n, timeout, None) for n in names]
    if e0:
        todo += [(str(campaign.path), params, n, timeout, e0) for n in names
                 if campaign.test(n).specimen.name in e0]
    if jobs > 1:
        def killed(job, seconds):
            return _check_label(job[2], job[4]), f"slower than {timeout:g} s (killed after {seconds:.0f} s)", seconds
        with Workers(_check_job, jobs, timeout + KILL_GRACE, killed) as ex:
            out = ex.map(todo)
    else:
        out = [_check_job(j) for j in todo]
    return {n: (err, wall) for n, err, wall in out}


def dem_starts(campaign, dem_dir) -> dict:
    """{specimen: e0} of the DEM tables in dem_dir (the first row of each specimen's first
    heating test there; measured_start), the initial states the figures run the model from."""
    tables = {n: read_table(Path(dem_dir) / f"{n}.csv")[0] for n, t in campaign.tests.items()
              if isinstance(t, Heating) and (Path(dem_dir) / f"{n}.csv").exists()}
    return {s: e for s, (_, e) in measured_start(campaign, tables)[1].items()}


# ---------------------------------------------------------------------------------------------
# The report and the command

def _g(v: float) -> str:
    return "inf" if not math.isfinite(v) else f"{v:.4g}"


def _pct(v: float) -> str:
    return "inf" if not math.isfinite(v) else (f"{100 * v:.3g}%" if v < 10 else ">1000%")


def _joint_verdict(result: Result) -> str:
    """Why the joint refinement was kept or not (the report's title of its section)."""
    if result.joint_kept:
        return "kept"
    if result.joint.rmse >= result.joint.rmse_start:
        return "not kept: it did not lower the joint RMSE"
    failed = [n for n, (err, _) in (result.joint_checks or {}).items() if err]
    return f"not kept: it lowered the joint RMSE, but the refined set fails on {', '.join(failed)}"


def _check_table(checks: dict, timeout: float, failed_note: str) -> list[str]:
    failed = [n for n, (err, _) in checks.items() if err]
    return [f"Each test of the campaign run as `phasebench model run` does (and from the DEM specimens' initial "
            f"void ratio, as the figures do: rows marked{DEM_START}), at most {timeout:g} s each: "
            + (f"**{len(failed)} of {len(checks)} fail{failed_note}.**" if failed else f"all {len(checks)} run."),
            "", "| test | result | wall [s] |", "|---|---|---|"] + \
        [f"| {n} | {err or 'ok'} | {wall:.1f} |" for n, (err, wall) in checks.items()]


def report(result: Result, header: dict) -> str:
    """The calibration report (Markdown): provenance, e_c derivation, every stage, the joint
    refinement, the calibrated set beside Table 3, identifiability and the fit per curve."""
    spec, ref, table3 = result.spec, result.reference, dataclasses.asdict(QuasiStatic())
    L = [f"# Calibration on the DEM: {header['title']}", "",
         f"Produced by `{header['command']}` (pipeline/calibrate.py, Section 4 of the paper), code version "
         f"{header['code_version']}, {header['created_utc']} on {header['host']}; spec {header['spec']}. "
         f"Wall time {result.seconds:.0f} s on {result.jobs} process(es), {result.runs} model runs "
         f"(driver step factor refine = {spec.refine:g} in the stages, {header['final_refine']} in the fit report), "
         f"{spec.n_points} J_e points per curve.", "",
         f"Reference data: {ref.source}", ""]
    L += [f"- {t}: {v}" for t, v in ref.version.items()]
    L += ["", "Initial state: every model run starts at its reference test's first-row void ratio "
          "(campaign.started_at), not at the campaign's e0 (the paper's value, which our DEM specimens miss): "
          + ", ".join(f"{t} e0 = {e:.4f} (campaign {result.campaign_e0[t]:g})" for t, e in ref.e0.items()) + "."]
    m = result.params.micro
    col = result.params.collisional
    a = critical_state.a(m.mu_p)
    L += ["", "## Fixed inputs", "",
          f"Table 1 (campaign.toml [micro], the DEM's particles): rho_p = {m.rho_p:g} kg/m^3, d = {m.d:g} m, "
          f"E_p = {m.E_p / 1e6:g} MPa, mu_p = {m.mu_p:g}, eps_n = {m.eps_n:g}; e_m = {col.e_m:g} (ERRATA A3), "
          f"e_rcp = {col.e_rcp:g}, e_f = {col.e_f:g} (Appendix B).", "",
          "## Critical void ratios from the DEM steady states", "",
          f"At critical state Psi = 0 (Eqs. 22, 34): e_c = e + 2 I1/(3 a E_p), a = 0.75 mu_p + 1.23 = {a:.4g} "
          "(Eq. 23). Steady e and I1: the post-processing's steady point (pipeline.postprocess.detect_steady: "
          "means over the last J_e window, steady if trend and scatter are within its tolerances). The DEM gives only the total I1, not its quasi-static part: "
          "the pressure term is below 1e-4 at 150 kPa, so this choice moves e_c by less than 1e-4.", "",
          "| parameter | test | steady e | I1 [kPa] | steady by the criterion | e_c | ERRATA estimate |",
          "|---|---|---|---|---|---|---|"]
    for key, (ec, e_ss, I1, steady, test) in result.critical.items():
        L.append(f"| {key} | {test} | {e_ss:.4f} | {I1 / 1e3:.1f} | {'yes' if steady else 'NO (end window used)'} "
                 f"| {ec:.4f} | {getattr(Collisional(), key):g} |")
    L += ["", "## Stages", "",
          "Each stage: scipy.optimize.least_squares (trf, bounded), variables scaled by their start values, "
          "forward-difference Jacobian (step "
          f"{spec.diff_step:g} relative) with its columns run in parallel. Residuals: model minus DEM at common "
          "J_e, each curve divided by its DEM range and by sqrt(points); RMSE = root of the mean over the "
          "stage's curves of NRMSE^2. Standard error: (J^T J)^-1 scaled by the residual variance (it ignores "
          "the correlation of the residuals along a curve, so read it as a lower bound). Profile rise: the "
          f"parameter moved by {_pct(spec.identify_tol)} of its value, the others re-optimised (linearised, "
          f"within their bounds and +-{_pct(REOPT)}), the root of the rise of the sum of squared NRMSEs; below "
          f"{spec.profile_rmse:g} the profile is flat and the parameter is called unidentifiable.", ""]
    for k, st in enumerate(result.stages + ((result.joint,) if result.joint else ()), 1):
        title = st.name if st is not result.joint else f"{st.name} ({_joint_verdict(result)})"
        L += [f"### {k}. {title}", "", st.note + ".", "", "Curves: " + "; ".join(st.curves) + ".", "",
              f"| parameter | start | bounds | fitted | std. error | profile rise at +-{_pct(spec.identify_tol)} "
              "| identifiable |", "|---|---|---|---|---|---|---|"]
        for n, x0, lo, hi, x, s, w, ok in zip(st.names, st.start, st.lower, st.upper, st.x, st.sigma, st.rise,
                                              st.identifiable):
            L.append(f"| {n} | {_g(x0)} | [{_g(lo)}, {_g(hi)}] | {_g(x)} | {_g(s)} ({_pct(s / abs(x))}) | {w:.4f} "
                     f"| {'yes' if ok else 'no'} |")
        L += ["", f"RMSE {st.rmse_start:.4f} at the start, {st.rmse:.4f} at the end; per curve "
              + ", ".join(f"{c}: {v:.4f}" for c, v in zip(st.curves, st.curve_nrmse))
              + f". {st.runs} model runs ({st.failures} failed), {st.nfev} evaluations, {st.njev} Jacobians, "
              f"{st.seconds:.0f} s; optimizer: {st.message}", ""]
        if st is result.joint and result.joint_checks is not None and not result.joint_kept:
            L += ["The refined set on every campaign test:", ""] + \
                _check_table(result.joint_checks, spec.run_timeout, "; the staged set is kept") + [""]
    ident = result.identifiability()
    cal = dataclasses.asdict(result.params.quasi_static)
    L += ["## The calibrated set beside Table 3", "",
          "Joint refinement " + ("not run." if result.joint is None else
                                 ("kept: the values below are the refined ones." if result.joint_kept else
                                  f"{_joint_verdict(result)}: the values below are the staged ones.")), "",
          "| parameter | calibrated | Table 3 | calibrated / Table 3 | rel. std. error "
          f"| profile rise at +-{_pct(spec.identify_tol)} | identifiable |", "|---|---|---|---|---|---|---|"]
    for n in QS_NAMES:
        ok, w, s = ident.get(n, (False, 0.0, math.inf))
        L.append(f"| {n} | {_g(cal[n])} | {_g(table3[n])} | {cal[n] / table3[n]:.3f} | {_pct(s)} | {w:.4f} "
                 f"| {'yes' if ok else 'no'} |")
    flat = [n for n in QS_NAMES if not ident.get(n, (False,))[0]]
    L += ["", "## Parameters the data do not identify", ""]
    if flat:
        L += [f"- {n}: flat profile: moved by {_pct(spec.identify_tol)}, the others re-optimised, the fit "
              f"worsens by {ident[n][1]:.4f} < {spec.profile_rmse:g} (NRMSE in quadrature)" if n in ident else
              f"- {n}: fitted in no stage" for n in flat]
    else:
        L.append(f"None: moving any parameter by {_pct(spec.identify_tol)} worsens the fit by at least "
                 f"{spec.profile_rmse:g}.")
    L += ["", f"## Fit quality (whole tests, driver step factor {header['final_refine']})", "",
          "Normalised RMSE (pipeline.compare.nrmse: RMS difference at common J_e over the DEM curve's range).", "",
          "| test | " + " | ".join(f"{c}-J_e" for c in CURVES) + " |", "|---|" + "---|" * len(CURVES)]
    for t in (COMPRESSION, EXTENSION):
        L.append(f"| {t} | " + " | ".join(f"{result.fit[(t, c)]:.4f}" for c in CURVES) + " |")
    if result.checks is not None:
        L += ["", "## The calibrated set on every campaign test", ""] + \
            _check_table(result.checks, spec.run_timeout, "; the parameters are not written")
    return "\n".join(L) + "\n"


#: the header line of a calibrated set that records `inputs_digest`
INPUTS_LINE = "# inputs sha256 "
#: the pipeline modules a calibration runs (this one and what it imports; a test keeps the list whole)
PIPELINE_CODE = ("calibrate", "campaign", "compare", "errors", "model_run", "tables", "workers")
#: the checkout holding this code (ROOT, the data's, may be another in tests)
CODE_ROOT = Path(__file__).resolve().parents[1]


def inputs_digest(campaign_path, spec_path, dem_dir) -> str:
    """Short SHA-256 of what a calibration is computed from: the preset's DEM tables and their
    metadata (dem_dir/*.csv, *.json), the stages file, the campaign file and the code (the
    model, constitutive/*.py, and PIPELINE_CODE), each file by a label (dem/NAME, spec, ...,
    the same in every checkout) and its bytes. File contents, not times: a fresh clone has every
    file at its checkout time."""
    dem = sorted(Path(dem_dir).glob("*.csv")) + sorted(Path(dem_dir).glob("*.json"))
    code = sorted((CODE_ROOT / "constitutive").glob("*.py")) + [
        CODE_ROOT / "pipeline" / f"{m}.py" for m in PIPELINE_CODE]
    labelled = [(f"dem/{p.name}", p) for p in dem] + [("spec", Path(spec_path)), ("campaign", Path(campaign_path))] + [
        (f"{p.parent.name}/{p.name}", p) for p in code]  # labels, not paths: the same in every checkout
    h = hashlib.sha256()
    for label, path in labelled:
        h.update(label.encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def recorded_digest(path) -> str | None:
    """The inputs digest in the header of the calibrated set at `path` (None: no file, or no such line)."""
    if not Path(path).exists():
        return None
    for line in Path(path).read_text().splitlines():
        if line.startswith(INPUTS_LINE):
            return line[len(INPUTS_LINE):].strip()
        if not line.startswith("#"):
            return None
    return None


def main(args) -> int:
    """`phasebench calibrate --preset P [--out F] [--if-stale]`: writes F (default
    data/calibration/P.toml) and F's stem + _report.md beside it; nothing is written if the
    input is bad. The calibrated set must then run every campaign test (check_campaign): if
    one fails, the report goes to F's stem + _failed_report.md, F is not written and the exit
    is a one-line error. With --if-stale nothing is done when F records the digest of the
    present inputs (`inputs_digest`)."""
    campaign = load_campaign(args.campaign)
    campaign.preset(args.preset)
    spec_path = Path(getattr(args, "spec", None) or DEFAULT_SPEC)
    spec = load_spec(spec_path)
    out = Path(args.out) if args.out else ROOT / "data" / "calibration" / f"{args.preset}.toml"
    waits = [t for t in spec.tests + (COMPRESSION, EXTENSION) if not (ROOT / "data" / "dem" / args.preset / f"{t}.csv").exists()]
    if getattr(args, "if_stale", False) and waits:
        print(f"calibration of preset {args.preset} waits for its DEM tables: {', '.join(dict.fromkeys(waits))} not in "
              f"data/dem/{args.preset} yet (the campaign: make dem); nothing written", file=sys.stderr)
        return 0
    reference = load_reference(ROOT / "data" / "dem" / args.preset, spec.tests + (COMPRESSION, EXTENSION))
    digest = inputs_digest(campaign.path, spec_path, ROOT / "data" / "dem" / args.preset)
    if getattr(args, "if_stale", False) and recorded_digest(out) == digest:
        print(f"calibration up to date: {out} (inputs sha256 {digest})", file=sys.stderr)
        return 0
    jobs = getattr(args, "jobs", None) or min(2, os.cpu_count() or 1)
    starts = dem_starts(campaign, ROOT / "data" / "dem" / args.preset)
    result = calibrate(reference, spec, campaign.micro, campaign.path, jobs=jobs,
                       check=lambda p: check_campaign(p, campaign.path, jobs, spec.run_timeout, e0=starts))
    checks = result.checks
    failed = [n for n, (err, _) in checks.items() if err]
    prov = provenance()
    header = dict(prov, title=f"preset {args.preset}", command=f"phasebench calibrate --preset {args.preset}",
                  spec=f"{spec_path.relative_to(ROOT) if spec_path.is_relative_to(ROOT) else spec_path} "
                       f"(sha256 {hashlib.sha256(spec_path.read_bytes()).hexdigest()[:12]})",
                  final_refine="1 (the driver's default steps)")
    report_path = out.with_name(out.stem + ("_failed_report.md" if failed else "_report.md"))
    from pipeline import uq_report  # issue 20: the sensitivity and posterior sections, when there
    atomic_write(report_path, report(result, header) + uq_report.sections(out.with_suffix(""), digest))
    if failed:
        raise UserError(f"the calibrated set fails on {', '.join(f'{n} ({checks[n][0][:60]})' for n in failed)}; "
                        f"parameters not written; report: {report_path}")
    save_params(result.params, out, header=(
        f"Calibrated on data/dem/{args.preset} by `phasebench calibrate --preset {args.preset}`\n"
        f"code version {prov['code_version']}, {prov['created_utc']}; report: {report_path.name}\n"
        f"{INPUTS_LINE[2:]}{digest}"))
    print(f"calibrated parameters: {out}\nreport: {report_path}", file=sys.stderr)
    return 0

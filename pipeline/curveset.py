"""The calibration curves of a spec as a function of the parameters (issue 20, items 3 and 4).

The global sensitivity (pipeline.sensitivity) and the Bayesian calibration (pipeline.posterior)
look at the same thing as the staged fit (pipeline.calibrate): the model's curves of the
calibration tests at the spec's J_e grids, beside the reference (DEM) values there. This
module gives them that, through the staged fit's own machinery (calibrate.Problem for the grids,
the reference values and the scales; calibrate.Pool for the runs, with the spec's refine and
run_cpu_limit, a retry at halved steps and the kill of a stuck worker), with one difference: a
run that fails is kept as a failure (None), where Problem.residuals turns it into the fit's
PENALTY. A sensitivity index or a likelihood must not see a made-up value; the callers count
the failures and say what they did with them.

The parameter box: the spec's [bounds]. The scale parameters (LOG_SCALE: the modulus E, the
hardening rates c_pc and c_ppsi, the isotropic hardening modulus B_p), whose plausible values
span decades and act through their order of magnitude, are handled on a log scale (the
sensitivity's unit axis; the posterior's prior is log-uniform in them) when their lower bound is
positive; the shape parameters (nu, beta, gamma, the deltas, the thetas, xi_psi) linearly. With
data/calibration/stages.toml: E (50-750 MPa), c_pc (1-500) and B_p (1e-5-0.05) on a log scale;
c_ppsi, whose range [0, 5000] starts at 0, stays linear (no log scale reaches 0; so its low
values, Table 3's 640 and the ViscElMat calibration's 11, lie within the first of 4 Morris levels).
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass

import numpy as np

from constitutive.params import Params
from pipeline import calibrate as cal
from pipeline.calibrate.critical import derive as derive_critical
from pipeline.errors import UserError
from pipeline.tables import ROOT, rel

#: scale parameters: on a log axis (log-uniform prior) when their lower bound is positive
LOG_SCALE = ("E", "c_pc", "c_ppsi", "B_p")
#: failed runs whose parameters are kept (for the reports)
MAX_EXAMPLES = 20


def failure_cause(error: str) -> str:
    """The first words of a failed run's error, numbers masked: "steps collapsed to dt = # s at
    t = # s" groups alike."""
    return re.sub(r"[-+]?\d+(\.\d*)?(e[-+]?\d+)?", "#", error.split(" (")[0])[:80]


def calibration_curves(spec: cal.Spec) -> tuple[cal.Curve, ...]:
    """Every curve of the spec's stages and joint refinement, each once, in first-use order."""
    stages = spec.stages + ((spec.joint,) if spec.joint else ())
    return tuple(dict.fromkeys(c for s in stages for c in s.curves))


def calibration_params(spec: cal.Spec) -> tuple[str, ...]:
    """The parameters the spec fits (its joint refinement's, else every stage's), in QS order."""
    used = set(spec.joint.params) if spec.joint else {n for s in spec.stages for n in s.params}
    return tuple(n for n in cal.QS_NAMES if n in used)


@dataclass(frozen=True)
class Box:
    """The parameter box of `names` (SI bounds lo, hi) and each one's scale (log: True).

    to_unit/from_unit map a parameter vector to [0, 1]^k and back, linearly in x or in log x."""

    names: tuple
    lo: np.ndarray
    hi: np.ndarray
    log: np.ndarray

    @classmethod
    def from_spec(cls, spec: cal.Spec, names) -> "Box":
        names = tuple(names)
        lo = np.array([spec.bounds[n][0] for n in names], dtype=float)
        hi = np.array([spec.bounds[n][1] for n in names], dtype=float)
        log = np.array([bool(n in LOG_SCALE and a > 0) for n, a in zip(names, lo)])
        return cls(names, lo, hi, log)

    def ends(self):
        """(a, b): the box's ends in the sampling coordinate (log x for the log-scaled, else x)."""
        a = np.where(self.log, np.log(np.where(self.log, self.lo, 1.0)), self.lo)
        b = np.where(self.log, np.log(np.where(self.log, self.hi, 1.0)), self.hi)
        return a, b

    def to_unit(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        a, b = self.ends()
        with np.errstate(divide="ignore", invalid="ignore"):
            v = np.where(self.log, np.log(np.where(self.log, np.abs(x), 1.0)), x)
        return (v - a) / (b - a)

    def from_unit(self, u) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        a, b = self.ends()
        v = a + u * (b - a)
        x = np.where(self.log, np.exp(np.where(self.log, v, 0.0)), v)
        # the ends exactly (exp(log(lo)) may land a rounding below lo)
        return np.where(u <= 0.0, self.lo, np.where(u >= 1.0, self.hi, x))

    def around(self, x0, fraction: float) -> "Box":
        """The sub-box of `fraction` of each (log-)range centred on x0, shifted to lie inside
        this box (fraction 1: this box)."""
        if not 0.0 < fraction <= 1.0:
            raise UserError(f"box fraction {fraction!r}: must be in (0, 1]")
        if fraction == 1.0:
            return self
        a, b = self.ends()
        half = 0.5 * fraction * (b - a)
        v0 = np.clip(np.where(self.log, np.log(np.where(self.log, np.asarray(x0, float), 1.0)), x0), a, b)
        lo_v = np.clip(v0 - half, a, b - 2 * half)
        hi_v = lo_v + 2 * half
        to_x = lambda v: np.where(self.log, np.exp(np.where(self.log, v, 0.0)), v)  # noqa: E731
        return Box(self.names, np.maximum(to_x(lo_v), self.lo), np.minimum(to_x(hi_v), self.hi), self.log)

    def inside(self, x) -> bool:
        x = np.asarray(x, dtype=float)
        return bool(np.all(np.isfinite(x)) and np.all(x >= self.lo) and np.all(x <= self.hi))

    def scale_label(self, name: str) -> str:
        return "log" if self.log[self.names.index(name)] else "linear"


def base_params(reference: cal.Reference, spec: cal.Spec, campaign, quasi_static: dict) -> Params:
    """The parameter set the runs start from: Table 1 (micro), the critical-state inputs of the
    spec on the reference as the staged calibration derives them (calibrate.critical.derive: e_cc,
    e_ce, and gamma when the steady states set it), e_m (ERRATA A3), and `quasi_static` (the 13)."""
    return derive_critical(reference, spec, campaign, campaign.micro).params(campaign.micro, quasi_static)


class CurveSet:
    """The model's values of `curves` at their grids for parameter vectors of `names`.

    Built on calibrate.Problem (grids: je_grid of each curve's window clipped to the reference's
    span, n_points of the spec; reference values there; scale: the reference curve's range over
    its whole test). evaluate(xs) runs each test once per vector through `pool` and returns, per
    vector, a list over curves of the model values (an array) or None where the run failed (or
    did not reach every grid point). `failed_runs` counts failed runs."""

    def __init__(
        self,
        curves,
        names,
        base: Params,
        reference: cal.Reference,
        spec: cal.Spec,
        pool: cal.Pool,
        simulate=cal.model_table,
        campaign_path=None,
    ):
        from pipeline.campaign import load_campaign

        campaign_path = str(load_campaign(campaign_path).path)
        self.problem = cal.Problem(curves, names, base, reference, spec, pool, simulate, campaign_path)
        self.reference = reference
        self.curves, self.names = self.problem.curves, self.problem.names
        self.grids, self.dem = self.problem.grids, self.problem.dem
        # 1/range of each curve (Problem.weights = 1/(range sqrt(points)))
        self.inv_range = [w * math.sqrt(len(d)) for w, d in zip(self.problem.weights, self.dem)]
        self.failed_runs = 0
        self.runs = 0
        self.failure_causes: dict[str, int] = {}  # the first words of each failed run's error -> count
        self.failed_examples: list = []  # (test, parameter vector, error) of the first MAX_EXAMPLES failed runs

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(c.label() for c in self.curves)

    def short_labels(self) -> tuple[str, ...]:
        """'H_0-10_1 J_s [0, 1]' per curve (the heat map's columns)."""
        return tuple(f"{c.test} {c.column} [{c.lo:g}, {c.hi:g}]" for c in self.curves)

    def params(self, x) -> Params:
        return self.problem.params(x)

    def evaluate(self, xs) -> list[list[np.ndarray | None]]:
        """Model values of every curve for each parameter vector of xs (SI), runs in parallel."""
        p = self.problem
        jobs = []
        for x in xs:
            jobs += p.jobs(x)  # one per test, in p.tests' order
        results = iter(p.pool.map(jobs) if jobs else [])
        out = []
        for x in xs:
            values = {}
            for t in p.tests:
                r = next(results)
                self.runs += 1
                if isinstance(r, str):
                    self.failed_runs += 1
                    cause = failure_cause(r)
                    self.failure_causes[cause] = self.failure_causes.get(cause, 0) + 1
                    if len(self.failed_examples) < MAX_EXAMPLES:
                        self.failed_examples.append((t, dict(zip(self.names, map(float, x))), r[:200]))
                else:
                    values.update(r)
            row = []
            for i in range(len(p.curves)):
                v = values.get(i)
                row.append(v if v is not None and np.all(np.isfinite(v)) else None)
            out.append(row)
        return out

    def errors(self, values: list) -> list[np.ndarray | None]:
        """Per curve, (model - reference)/range at its grid points [-] (None: no model curve)."""
        return [None if v is None else (v - d) * s for v, d, s in zip(values, self.dem, self.inv_range)]

    def nrmse(self, values: list) -> np.ndarray:
        """Normalised RMSE of each curve [-] (NaN where the run failed): the staged fit's measure."""
        return np.array([math.nan if e is None else float(np.sqrt(np.mean(e**2))) for e in self.errors(values)])

    def level(self, values: list) -> np.ndarray:
        """Mean of each model curve over its grid, in units of the reference curve's range [-]
        (NaN where the run failed): the curve itself, whatever the data."""
        return np.array([math.nan if v is None else float(np.mean(v)) * s for v, s in zip(values, self.inv_range)])


def start_set(spec: cal.Spec, path) -> tuple[dict, str]:
    """The 13 to start from: the calibrated set at `path` if it exists, else the spec's start
    values (the paper's Table 3); (values, where they come from)."""
    from pathlib import Path

    from constitutive.params import load_params

    path = Path(path) if path else None
    if path is not None and path.exists():
        return dataclasses.asdict(load_params(path).quasi_static), rel(path)
    return dict(spec.start), "the spec's start values (Table 3)"


# ---------------------------------------------------------------------------------------------
# The inputs of a command (phasebench sensitivity / posterior), validated before anything runs


@dataclass(frozen=True)
class Inputs:
    """What `phasebench sensitivity` and `phasebench posterior` read: the campaign, the spec
    (and its path), the reference tables (data dir; `stem` names the outputs, the data dir's
    name: `--data data/dem/paper-viscel` gives paper-viscel_*), the start set and its source,
    the calibration's inputs digest (calibrate.inputs_digest) and the output folder."""

    campaign: object
    spec: cal.Spec
    spec_path: object
    data: object
    stem: str
    reference: cal.Reference
    start: dict
    start_source: str
    start_path: object
    digest: str
    out: object


def positive(name: str, value, kind=int):
    """A budget option: a positive number, else one UserError line."""
    if value is None:
        return None
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise UserError(f"{name} = {value!r}: must be a positive {'integer' if kind is int else 'number'}")
    return kind(value)


def load_inputs(args) -> Inputs:
    """Validate a command's arguments and read its inputs; UserError (one line) on bad input,
    before anything is written."""
    from pathlib import Path

    from pipeline.campaign import load_campaign

    campaign = load_campaign(getattr(args, "campaign", None))
    campaign.preset(args.preset)  # an unknown preset: one line
    spec_path = Path(getattr(args, "spec", None) or cal.DEFAULT_SPEC)
    spec = cal.load_spec(spec_path)
    data = Path(args.data) if getattr(args, "data", None) else ROOT / "data" / "dem" / args.preset
    if not data.is_dir():
        raise UserError(f"{data}: no such DEM data folder")
    stem = data.name
    reference = cal.load_reference(data, spec.reference_tests)
    out = Path(args.out) if getattr(args, "out", None) else ROOT / "data" / "calibration"
    start_path = Path(args.calibration) if getattr(args, "calibration", None) else out / f"{stem}.toml"
    if getattr(args, "calibration", None) and not start_path.exists():
        raise UserError(f"--calibration {start_path}: no such parameter file")
    start, source = start_set(spec, start_path)
    for n in calibration_params(spec):
        lo, hi = spec.bounds[n]
        if not lo <= start[n] <= hi:
            raise UserError(f"{source}: {n} = {start[n]:g} lies outside the spec's bounds.{n} = [{lo:g}, {hi:g}]")
    digest = cal.inputs_digest(campaign.path, spec_path, data)
    return Inputs(
        campaign,
        spec,
        spec_path,
        data,
        stem,
        reference,
        start,
        source,
        start_path if start_path.exists() else None,
        digest,
        out,
    )

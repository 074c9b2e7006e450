"""A Bayesian calibration beside the staged one (issue 20, item 4): emcee on the calibration curves.

The sampler. emcee's EnsembleSampler (Goodman and Weare's affine-invariant stretch move,
Foreman-Mackey et al. 2013), not GrainLearning, for these reasons (from both projects' docs and
code):
- GrainLearning's iterative Bayesian filter is sequential importance sampling: a batch of
  parameter sets (quasi-random, then redrawn from a Gaussian mixture fitted to the weighted
  batch, scikit-learn's BayesianGaussianMixture), each weighted by a Gaussian likelihood whose
  covariance is sigma times the observations' scale, with sigma tuned in every iteration until
  the effective sample size reaches a chosen ess_target. The spread of its posterior thus
  follows a tuning target, not a noise model; its samples are weighted, and with 13 parameters
  and a few hundred runs per iteration the weights concentrate on a handful of sets. It is
  built for models whose runs cost minutes to hours (DEM), where an MCMC chain is out of reach.
- The continuum model runs a calibration test in about a second, so an MCMC chain of a few
  thousand likelihood calls fits in the 30 minutes on two cores; emcee gives unweighted
  samples of a posterior defined by an explicit likelihood and prior, needs no tuning (affine
  invariance), and depends on numpy only. GrainLearning 2.0.5 (PyPI) requires numpy < 2 and
  scikit-learn: installing it would downgrade the numpy the model's numba kernels are built on.
- What emcee does not give within the budget: a converged chain in 13 dimensions (its
  autocorrelation time there is tens to hundreds of steps, and 30 minutes is about 120 steps of
  28 walkers: 117 on data/dem/paper-viscel, two shared cores at load 8). The file records the
  autocorrelation estimate; read short runs as exploratory.

The posterior. Parameters: the spec's fitted ones (all 13 with the repository's spec), sampled
in v = log x for the scale parameters (pipeline.curveset.LOG_SCALE) and v = x otherwise. Prior:
uniform in v on the spec's [bounds] (log-uniform in E, c_pc, B_p). Likelihood: Gaussian on the
staged fit's residual vector, the calibration curves (pipeline.curveset.calibration_curves)
at their grids, each residual (model - reference)/range of the reference curve, independent,
with one noise scale per curve:
    log L = -1/2 sum_c sum_i (e_ci / s_c)^2 - sum_c n_c log s_c.
s_c is fixed, not sampled: the start set's (the staged calibration's) RMS residual of curve c,
floored at the reference's own scatter (reference_scatter: robust second differences of its
rows). The misfit the staged set leaves is mostly model error, not DEM noise, so s_c is the
scale of the model discrepancy, and the staged set has chi^2 = n on every curve. Residuals along
a curve are correlated (a model error is smooth), so treating the n_c = n_points residuals as
independent makes the posterior narrower than the data justify: read it, like the staged
standard errors, as a lower bound of the uncertainty. A run that fails (non-convergence, or past
the spec's run_timeout) has zero likelihood (log L = -inf), and is counted.

Walkers start in a ball around the start set (data/calibration/<stem>.toml, else the spec's
start values), drawn from the linearised posterior there (Gauss-Newton, D extra sets), its width
capped at START_SPREAD of each (log-)range in the directions the data leave flat, reflected into
the box; a walker whose first run fails is drawn again. (A ball of a fixed fraction of the
range is far wider than the posterior of a parameter the curves pin down, and the ensemble
then spends the short chain contracting.) The chain is written (atomically: a temporary file, then
rename) every CHECKPOINT_S seconds and at the end; sampling stops at n_steps or when the
wall-time budget would be exceeded by one more step, whichever first, and `resume` continues a
file from its last state and random state (same inputs digest, names and walkers).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from pipeline import calibrate as cal
from pipeline.calibrate.cli import CODE_ROOT
from pipeline.curveset import Box, CurveSet
from pipeline.errors import UserError

START_SPREAD = 0.01  # initial ball: at most this fraction of each parameter's (log-)range
CHECKPOINT_S = 120.0  # [s] the chain is written at least this often
DEFAULT_MINUTES = 30.0
BURN_FRACTION = 0.5  # the first half of the steps is burn-in (the walkers leave the start ball)
QUANTILES = (0.05, 0.5, 0.95)


def reference_scatter(curveset: CurveSet) -> np.ndarray:
    """The reference's own scatter per curve, over the range [-]: 1.4826 MAD of the second
    differences of its rows within the curve's window, / sqrt(6) (the second difference of iid
    noise has 6 times its variance; the curvature of a smooth curve is small between rows)."""
    out = []
    for c, s in zip(curveset.curves, curveset.inv_range):
        tb = curveset.reference.tables[c.test]
        je, y = np.asarray(tb["J_e"], float), np.asarray(tb[c.column], float)
        sel = np.isfinite(je) & np.isfinite(y) & (je >= c.lo) & (je <= c.hi)
        d2 = np.diff(y[sel], 2)
        out.append(float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / math.sqrt(6)) * s if d2.size >= 3 else 0.0)
    return np.array(out)


@dataclass
class Posterior:
    """log posterior of sampling coordinates v (log x for box.log, else x), vectorised."""

    curveset: CurveSet
    box: Box
    sigma: np.ndarray  # noise scale per curve [-, of the reference range]
    calls: int = 0
    failed_sets: int = 0

    def __post_init__(self):
        self.a, self.b = self.box._ends()
        self.n = np.array([len(d) for d in self.curveset.dem])
        if not np.all(self.sigma > 0):
            raise UserError(f"noise scales must be positive, got {self.sigma}")

    def to_x(self, v) -> np.ndarray:
        v = np.asarray(v, dtype=float)
        return np.where(self.box.log, np.exp(np.where(self.box.log, v, 0.0)), v)

    def to_v(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        return np.where(self.box.log, np.log(np.where(self.box.log, x, 1.0)), x)

    def log_prior(self, v) -> float:
        v = np.asarray(v, dtype=float)
        return 0.0 if np.all(np.isfinite(v)) and np.all(v >= self.a) and np.all(v <= self.b) else -math.inf

    def log_likelihood_of(self, values) -> float:
        errs = self.curveset.errors(values)
        if any(e is None for e in errs):
            return -math.inf
        return float(sum(-0.5 * np.sum((e / s) ** 2) - len(e) * math.log(s) for e, s in zip(errs, self.sigma)))

    def __call__(self, vs) -> np.ndarray:
        """log posterior of each row of vs (emcee's vectorised call): the prior first, then the
        runs of the sets inside the box, in parallel."""
        vs = np.atleast_2d(vs)
        out = np.array([self.log_prior(v) for v in vs])
        inside = np.flatnonzero(np.isfinite(out))
        if inside.size:
            for k, values in zip(inside, self.curveset.evaluate([self.to_x(vs[k]) for k in inside])):
                ll = self.log_likelihood_of(values)
                self.failed_sets += not math.isfinite(ll)
                out[k] += ll
        self.calls += len(vs)
        return out


def gauss_newton_cov(post: Posterior, v0, step: float = 1e-3) -> np.ndarray:
    """Covariance of the linearised posterior at v0: (J^T J + P)^-1, J the Jacobian of the
    residuals e/sigma per unit of v (forward differences of `step` of each (log-)range, inwards
    at an upper bound), P = diag(1/(START_SPREAD (b - a))^2) capping the directions the data
    leave flat at the start ball's width. D extra parameter sets."""
    v0 = np.asarray(v0, dtype=float)
    span = post.b - post.a
    h = step * span
    h = np.where(v0 + h > post.b, -h, h)
    vals = post.curveset.evaluate([post.to_x(v0 + h[i] * np.eye(len(v0))[i]) for i in range(len(v0))] + [post.to_x(v0)])
    base = vals[-1]

    def r(values):
        errs = post.curveset.errors(values)
        return None if any(e is None for e in errs) else np.concatenate([e / s for e, s in zip(errs, post.sigma)])

    r0 = r(base)
    if r0 is None:
        raise UserError("the start set does not run the posterior's curves")
    cols = []
    for i, values in enumerate(vals[:-1]):
        ri = r(values)
        cols.append(np.zeros_like(r0) if ri is None else (ri - r0) / h[i])  # a failed step: no information
    J = np.column_stack(cols)
    return np.linalg.inv(J.T @ J + np.diag(1.0 / (START_SPREAD * span) ** 2))


def start_ball(post: Posterior, x0, walkers: int, rng: np.random.Generator, tries: int = 20):
    """(coords v, log posterior, covariance) of `walkers` walkers around x0: v0 + z, z normal
    with the linearised posterior's covariance (gauss_newton_cov: the posterior's own scale where
    the data identify a parameter, START_SPREAD of its range where they leave it flat), reflected
    into the box; walkers whose log posterior is -inf are drawn again (`tries` times)."""
    v0 = post.to_v(x0)
    cov = gauss_newton_cov(post, v0)
    L = np.linalg.cholesky(cov)
    coords = np.empty((walkers, len(v0)))
    lp = np.full(walkers, -math.inf)
    todo = np.arange(walkers)
    for _ in range(tries):
        v = v0 + rng.standard_normal((todo.size, len(v0))) @ L.T
        v = np.where(v < post.a, 2 * post.a - v, v)
        v = np.where(v > post.b, 2 * post.b - v, v)
        coords[todo] = np.clip(v, post.a, post.b)
        lp[todo] = post(coords[todo])
        todo = np.flatnonzero(~np.isfinite(lp))
        if not todo.size:
            return coords, lp, cov
    raise UserError(
        f"{todo.size} of {walkers} starting walkers around the start set fail in every one of "
        f"{tries} draws: the model does not run near it"
    )


@dataclass
class Chain:
    """What a run produced: chain (steps, walkers, dims) in SI, log_prob (steps, walkers),
    accepted (walkers,) counts, the last state (v, log_prob, emcee random state)."""

    chain: np.ndarray
    log_prob: np.ndarray
    accepted: np.ndarray
    last_v: np.ndarray
    last_lp: np.ndarray
    random_state: tuple
    seconds: float
    stopped_by: str


#: emcee preallocates the chain for the iterations of one `sample` call: run in chunks of this many
CHUNK = 50


def sample(
    post: Posterior,
    x0,
    walkers: int,
    steps: int | None,
    seconds: float,
    seed: int,
    progress: bool = True,
    checkpoint=None,
    resume: Chain | None = None,
) -> Chain:
    """Run emcee for at most `steps` steps (None: until the budget) and `seconds` of wall time;
    checkpoint(chain) is called every CHECKPOINT_S s and at the end. With `resume`, continue
    that chain (its steps count towards `steps`)."""
    import emcee

    k = len(post.box.names)
    if walkers < 2 * k or walkers % 2:
        raise UserError(
            f"--walkers = {walkers}: emcee's stretch move needs an even number of walkers, at least 2 x "
            f"{k} parameters = {2 * k}"
        )
    t0 = time.monotonic()
    sampler = emcee.EnsembleSampler(walkers, k, post, vectorize=True)
    if resume is not None:
        state = emcee.State(resume.last_v, log_prob=resume.last_lp, random_state=resume.random_state)
        prev = resume
    else:
        rng = np.random.default_rng(seed)
        coords, lp, _ = start_ball(post, x0, walkers, rng)
        state = emcee.State(coords, log_prob=lp, random_state=np.random.RandomState(seed).get_state())
        prev = Chain(
            np.empty((0, walkers, k)),
            np.empty((0, walkers)),
            np.zeros(walkers, dtype=int),
            coords,
            lp,
            state.random_state,
            0.0,
            "start",
        )
    done0 = prev.chain.shape[0]
    todo = math.inf if steps is None else max(steps - done0, 0)
    bar = tqdm(total=steps, initial=done0, desc="emcee", unit="step", file=sys.stderr, disable=not progress)
    last_ckpt = time.monotonic()
    stopped = "steps"
    step_times = []

    def current(stop: str) -> Chain:
        n = sampler.iteration
        ch = sampler.get_chain()[:n] if n else np.empty((0, walkers, k))
        lp = sampler.get_log_prob()[:n] if n else np.empty((0, walkers))
        acc = sampler.backend.accepted.astype(int) if n else np.zeros(walkers, dtype=int)
        return Chain(
            np.concatenate([prev.chain, post.to_x(ch)]),
            np.concatenate([prev.log_prob, lp]),
            prev.accepted + acc,
            np.array(state.coords),
            np.array(state.log_prob),
            state.random_state,
            prev.seconds + time.monotonic() - t0,
            stop,
        )

    try:
        ts = time.monotonic()
        while sampler.iteration < todo and stopped == "steps":
            chunk = int(min(CHUNK, todo - sampler.iteration))
            for state in sampler.sample(state, iterations=chunk, store=True, skip_initial_state_check=True):
                now = time.monotonic()
                step_times.append(now - ts)
                ts = now
                bar.update(1)
                left = seconds - (now - t0)
                bar.set_postfix_str(
                    f"acceptance {sampler.acceptance_fraction.mean():.2f}, failed sets "
                    f"{post.failed_sets}, {max(left, 0) / 60:.1f} min of the budget left"
                )
                if checkpoint and now - last_ckpt > CHECKPOINT_S:
                    checkpoint(current("checkpoint"))
                    last_ckpt = now
                if sampler.iteration < todo and left < np.mean(step_times[-5:]):
                    stopped = "wall-time budget"
                    break
    except KeyboardInterrupt:
        stopped = "interrupted"
    finally:
        bar.close()
    out = current(stopped)
    if checkpoint:
        checkpoint(out)
    if stopped == "interrupted":
        raise KeyboardInterrupt
    return out


# ---------------------------------------------------------------------------------------------
# Summaries, the file and its header


def burn_thin(n_steps: int, tau: np.ndarray | None, burn: int | None = None) -> tuple[int, int]:
    """(burn-in steps, thinning): BURN_FRACTION of the steps (or `burn`), thinning 1 (with
    chains this short thinning would only throw information away; tau is recorded)."""
    return (int(BURN_FRACTION * n_steps) if burn is None else min(int(burn), n_steps)), 1


def autocorr(chain_v: np.ndarray) -> np.ndarray:
    """emcee's integrated autocorrelation time per parameter [steps] (tol 0: an estimate even
    when the chain is shorter than 50 tau, emcee's reliability rule); NaN for < 4 steps."""
    import emcee

    if chain_v.shape[0] < 4:
        return np.full(chain_v.shape[2], np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):  # a parameter no walker moved: NaN
        return emcee.autocorr.integrated_time(chain_v, tol=0, quiet=True)


def summarise(post: Posterior, ch: Chain, burn: int | None = None) -> dict:
    """Samples after burn-in and thinning, quantiles, acceptance, autocorrelation."""
    n = ch.chain.shape[0]
    tau = autocorr(post.to_v(ch.chain)) if n else np.full(len(post.box.names), np.nan)
    b, thin = burn_thin(n, tau, burn)
    kept = ch.chain[b::thin]
    samples = kept.reshape(-1, kept.shape[2]) if kept.size else np.empty((0, ch.chain.shape[2]))
    lps = ch.log_prob[b::thin].reshape(-1)
    q = np.quantile(samples, QUANTILES, axis=0) if len(samples) else np.full((3, samples.shape[1]), np.nan)
    acc = ch.accepted / max(n, 1)
    return {
        "samples": samples,
        "samples_log_prob": lps,
        "burn_in": b,
        "thin": thin,
        "tau": tau,
        "quantiles": q,
        "acceptance": acc,
        "n_eff": (len(samples) / np.nanmax(tau)) if np.all(np.isfinite(tau)) and len(samples) else math.nan,
    }


def file_sha(path) -> str | None:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16] if path and Path(path).exists() else None


def code_sha() -> str:
    """sha256 of this module and pipeline/curveset.py (the code the digest does not cover)."""
    h = hashlib.sha256()
    for m in ("posterior", "curveset"):
        h.update((CODE_ROOT / "pipeline" / f"{m}.py").read_bytes())
    return h.hexdigest()[:16]


def write(path, post: Posterior, ch: Chain, meta: dict, burn: int | None = None) -> dict:
    """Write the posterior file (npz, atomically) and its header beside it (JSON); returns the
    header. The npz holds chain, log_prob, accepted, samples (after burn-in and thinning), their
    log_prob, the last state and random state (for resume), names, curves, sigma, header."""
    import emcee

    from constitutive.params import atomic_output, atomic_write

    path = Path(path)
    s = summarise(post, ch, burn)
    n = ch.chain.shape[0]
    head = dict(
        meta,
        **{
            "sampler": f"emcee.EnsembleSampler (emcee {emcee.__version__}), StretchMove a = 2, vectorised",
            "n_walkers": int(ch.chain.shape[1]),
            "n_steps": int(n),
            "burn_in": s["burn_in"],
            "thinning": s["thin"],
            "n_samples": int(len(s["samples"])),
            "wall_time_s": round(ch.seconds, 1),
            "stopped_by": ch.stopped_by,
            "acceptance_mean": float(np.mean(s["acceptance"])) if n else math.nan,
            "autocorr_time_steps": {
                k: (None if not math.isfinite(t) else round(float(t), 2)) for k, t in zip(post.box.names, s["tau"])
            },
            "effective_samples": None if not math.isfinite(s["n_eff"]) else round(float(s["n_eff"]), 1),
            "converged": bool(np.all(np.isfinite(s["tau"])) and n >= 50 * np.nanmax(s["tau"])),
            "likelihood_calls": post.calls,
            "model_runs": post.curveset.runs,
            "failed_runs": post.curveset.failed_runs,
            "failed_sets": post.failed_sets,
            "failure_causes": dict(post.curveset.failure_causes),
            "failed_examples": list(post.curveset.failed_examples),
            "parameters": list(post.box.names),
            "prior": {
                k: f"{'log-uniform' if lg else 'uniform'} on [{lo:g}, {hi:g}]"
                for k, lg, lo, hi in zip(post.box.names, post.box.log, post.box.lo, post.box.hi)
            },
            "curves": list(post.curveset.labels),
            "points_per_curve": [int(v) for v in post.n],
            "sigma": [float(v) for v in post.sigma],
            "median": {k: float(v) for k, v in zip(post.box.names, s["quantiles"][1])},
            "q05": {k: float(v) for k, v in zip(post.box.names, s["quantiles"][0])},
            "q95": {k: float(v) for k, v in zip(post.box.names, s["quantiles"][2])},
        },
    )
    text = json.dumps(head, indent=2, sort_keys=True, default=str)
    rs = ch.random_state
    arrays = {
        "chain": ch.chain,
        "log_prob": ch.log_prob,
        "accepted": ch.accepted,
        "samples": s["samples"],
        "samples_log_prob": s["samples_log_prob"],
        "names": np.array(post.box.names),
        "curves": np.array(post.curveset.labels),
        "sigma": post.sigma,
        "last_v": ch.last_v,
        "last_log_prob": ch.last_lp,
        "rs_key": rs[1],
        "rs_meta": np.array([rs[2], rs[3], rs[4]], dtype=float),
        "header": np.array(text),
    }
    # the npz (which carries the header itself) first: a failure between the two leaves the
    # previous JSON beside a complete new npz, never a JSON describing a file that is not there
    atomic_output(path, lambda fh: np.savez_compressed(fh, **arrays))
    atomic_write(path.with_suffix(".json"), text + "\n")
    return head


def read(path) -> tuple[dict, dict]:
    """(arrays, header) of a posterior file."""
    path = Path(path)
    if not path.exists():
        raise UserError(f"{path}: no such posterior file")
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    return arrays, json.loads(str(arrays["header"]))


def resume_chain(arrays: dict, header: dict) -> Chain:
    m = arrays["rs_meta"]
    rs = ("MT19937", arrays["rs_key"].astype(np.uint32), int(m[0]), int(m[1]), float(m[2]))
    return Chain(
        arrays["chain"],
        arrays["log_prob"],
        arrays["accepted"].astype(int),
        arrays["last_v"],
        arrays["last_log_prob"],
        rs,
        float(header["wall_time_s"]),
        header["stopped_by"],
    )


# ---------------------------------------------------------------------------------------------
# Posterior-predictive bands (for the validation figures)


@dataclass(frozen=True)
class Bands:
    """Quantiles (QUANTILES, rows) of model curves over posterior draws: per (test, column),
    grid [J_e] and q (3, points); draws: sets run, failed: sets whose run failed (left out)."""

    grid: dict
    q: dict
    draws: int
    failed: int


def predictive_bands(
    samples: np.ndarray,
    names,
    base,
    reference: cal.Reference,
    spec: cal.Spec,
    tests,
    columns=("J_s", "e"),
    n_draws: int = 50,
    seed: int = 0,
    n_points: int = 80,
    jobs: int = 1,
    campaign_path=None,
    simulate=cal.model_table,
    Je=(0.0, 1.0),
) -> Bands:
    """5-50-95% bands of the model's `columns` against J_e for each of `tests`, from n_draws
    posterior samples (rows of `samples`, parameters `names`; drawn without replacement, seeded),
    the rest of the set from `base`, each test started at its reference's initial void ratio
    (as the calibration). The band is the posterior of the model curve (parameter uncertainty),
    without the noise term. Figures: plot q[0]..q[2] against grid for each (test, column)."""
    from pipeline.curveset import CurveSet

    rng = np.random.default_rng(seed)
    pick = rng.choice(len(samples), size=min(n_draws, len(samples)), replace=False)
    curves = [cal.Curve(t, c, *Je) for t in tests for c in columns]
    bands_spec = dataclasses.replace(spec, n_points=n_points)
    with cal.Pool(jobs, spec.run_timeout) as pool:
        cs = CurveSet(curves, tuple(names), base, reference, bands_spec, pool, simulate, campaign_path)
        values = cs.evaluate([samples[i] for i in pick])
    ok = [v for v in values if all(x is not None for x in v)]
    grid, q = {}, {}
    for j, c in enumerate(cs.curves):
        grid[(c.test, c.column)] = cs.grids[j]
        q[(c.test, c.column)] = (
            np.quantile(np.array([v[j] for v in ok]), QUANTILES, axis=0)
            if ok
            else np.full((3, len(cs.grids[j])), np.nan)
        )
    return Bands(grid, q, len(pick), len(values) - len(ok))


# ---------------------------------------------------------------------------------------------
# The command (its figures and main are figures/calibration_uq.py: the pipeline draws nothing)


def posterior_curves(spec: cal.Spec) -> tuple:
    """The residual vector's curves: the joint refinement's (every curve of both calibration
    tests once), else every stage's (pipeline.curveset.calibration_curves)."""
    from pipeline.curveset import calibration_curves

    return spec.joint.curves if spec.joint else calibration_curves(spec)


def noise_scales(cs: CurveSet, x0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(sigma, RMS residual at x0, reference scatter) per curve: sigma = max of the two."""
    values = cs.evaluate([x0])[0]
    rms = cs.nrmse(values)
    if not np.all(np.isfinite(rms)):
        bad = [lab for lab, v in zip(cs.labels, rms) if not math.isfinite(v)]
        raise UserError(f"the start set does not run the calibration curves ({'; '.join(bad)}): no noise scale")
    scatter = reference_scatter(cs)
    return np.maximum(np.maximum(rms, scatter), 1e-6), rms, scatter


def run(args, progress: bool = True):
    """Validate, sample, write the posterior file; returns (post, chain, header, paths, inputs, base).
    Bad input raises UserError before anything is written."""
    from pipeline.curveset import base_params, calibration_params, load_inputs, positive, rel
    from pipeline.tables import provenance

    t_start = time.monotonic()  # the budget is the whole command's, from here
    minutes = positive("--minutes", getattr(args, "minutes", DEFAULT_MINUTES), float)
    given = lambda name, default: default if getattr(args, name, None) is None else getattr(args, name)  # noqa: E731
    steps = positive("--steps", getattr(args, "steps", None))  # None: until the budget
    draws = positive("--draws", given("draws", 50))
    jobs = positive("--jobs", given("jobs", 2))
    seed = getattr(args, "seed", 0)
    if seed is None or seed < 0:
        raise UserError(f"--seed = {seed!r}: must be a non-negative integer")
    inp = load_inputs(args)
    names = calibration_params(inp.spec)
    walkers = positive("--walkers", given("walkers", 2 * len(names) + 2))
    if walkers < 2 * len(names) or walkers % 2:
        raise UserError(
            f"--walkers = {walkers}: emcee's stretch move needs an even number of walkers, at least "
            f"2 x {len(names)} parameters = {2 * len(names)}"
        )
    path = inp.out / f"{inp.stem}_posterior.npz"
    resume = None
    if getattr(args, "resume", False) and path.exists():
        arrays, old = read(path)
        if (
            old.get("inputs_digest") != inp.digest
            or old.get("parameters") != list(names)
            or old.get("n_walkers") != walkers
        ):
            raise UserError(
                f"--resume: {path} was sampled from other inputs, parameters or walkers "
                f"(its digest {old.get('inputs_digest')}, now {inp.digest}); run without --resume"
            )
        resume = resume_chain(arrays, old)
        if old.get("seed") != seed:
            raise UserError(f"--resume: {path} was sampled with seed {old.get('seed')}, not {seed}")
    box = Box.from_spec(inp.spec, names)
    base = base_params(inp.reference, inp.campaign.micro, inp.start)
    x0 = np.array([inp.start[n] for n in names])
    pool = cal.Pool(jobs, inp.spec.run_timeout)
    try:
        cs = CurveSet(
            posterior_curves(inp.spec), names, base, inp.reference, inp.spec, pool, campaign_path=inp.campaign.path
        )
        t0 = time.monotonic()
        sigma, rms, scatter = noise_scales(cs, x0)
        t_set = time.monotonic() - t0  # one set: its tests' runs side by side
        post = Posterior(cs, box, sigma)
        # the budget covers the whole command: keep time for the bands' runs (draws sets, their tests
        # jobs at a time), the staged set's two runs and the figures (the 13 x 13 corner plot: ~10 s)
        reserve = 1.5 * draws * t_set * max(1.0, len(cs.problem.tests) / jobs) + 60.0
        budget = minutes * 60.0 - reserve - (time.monotonic() - t_start)
        if budget <= 0:
            raise UserError(
                f"--minutes {minutes:g}: the {draws} predictive draws alone need about {reserve / 60:.1f} "
                "minutes; give more minutes or fewer --draws"
            )
        prov = provenance()
        meta = dict(
            prov,
            command=f"phasebench posterior --preset {args.preset} --data {rel(inp.data)} --minutes {minutes:g} "
            f"--walkers {walkers} --seed {seed}",
            seed=seed,
            rng=(
                "emcee's moves: numpy RandomState(seed); the start ball: numpy default_rng(seed); "
                "the predictive draws: default_rng(seed)"
            ),
            inputs_digest=inp.digest,
            inputs_digest_of="calibrate.inputs_digest: DEM tables, spec, campaign, model and calibration code",
            code_sha256=code_sha(),
            spec=rel(inp.spec_path),
            reference=rel(inp.data),
            start_set=inp.start_source,
            start_set_sha256=file_sha(inp.start_path),
            start={n: float(v) for n, v in zip(names, x0)},
            e_cc=base.collisional.e_cc,
            e_ce=base.collisional.e_ce,
            refine=inp.spec.refine,
            run_timeout=inp.spec.run_timeout,
            jobs=jobs,
            budget_minutes=minutes,
            n_steps_requested=steps if steps is not None else "until the budget",
            start_spread=START_SPREAD,
            rms_at_start=[float(v) for v in rms],
            reference_scatter=[float(v) for v in scatter],
            noise_model="Gaussian, independent points; sigma per curve = max(RMS residual of the start set, "
            "the reference's scatter), fixed",
        )
        chain = sample(
            post,
            x0,
            walkers,
            steps,
            budget,
            seed,
            progress,
            checkpoint=lambda ch: write(path, post, ch, meta),
            resume=resume,
        )
        head = write(path, post, chain, meta)
    finally:
        pool.close()
    return post, chain, head, path, inp, base, draws, jobs


def markdown(head: dict, figures: dict) -> str:
    """The calibration report's section on the Bayesian calibration."""
    names = head["parameters"]
    L = [
        "## Bayesian calibration (emcee)",
        "",
        f"Produced by `{head['command']}` (pipeline/posterior.py), code version {head['code_version']}, "
        f"{head['created_utc']}; inputs sha256 {head['inputs_digest']}; reference {head['reference']}; "
        f"{head['sampler']}, seed {head['seed']}. {head['n_walkers']} walkers x {head['n_steps']} steps "
        f"({head['stopped_by']}) in {head['wall_time_s'] / 60:.1f} min on {head['jobs']} processes, "
        f"{head['model_runs']} model runs ({head['failed_runs']} failed; {head['failed_sets']} proposals with a "
        "failed run, "
        f"rejected); mean acceptance fraction {head['acceptance_mean']:.3f}. Burn-in {head['burn_in']} steps, thinning "
        f"{head['thinning']}: {head['n_samples']} samples. Walkers started around {head['start_set']} "
        "(the linearised posterior there, at most "
        f"{100 * head['start_spread']:g}% of each range wide).",
        "",
        "Why emcee, not GrainLearning: GrainLearning's iterative Bayesian filter weights batches of quasi-random sets "
        "with a likelihood whose width it tunes to an effective-sample-size target (its posterior spread follows that "
        "target, "
        "not a noise model), for models too costly for a chain; our model runs a test in about a second, so an MCMC "
        "chain with an explicit likelihood fits the budget, and GrainLearning 2.0.5 needs numpy < 2 (the model's "
        "kernels "
        "are built on numpy 2). Details: pipeline/posterior.py.",
        "",
        "Prior: uniform on the spec's bounds, log-uniform for "
        + ", ".join(n for n in names if head["prior"][n].startswith("log"))
        + ". Likelihood: Gaussian, each curve's "
        "residuals (model - reference)/range independent with a fixed scale sigma = the start set's RMS residual "
        "of that curve, floored at the reference's own scatter. The residuals along a curve are correlated, so this "
        "posterior is narrower than the data justify (a lower bound of the uncertainty).",
        "",
        "| curve | points | RMS residual of the start set | reference scatter | sigma |",
        "|---|---|---|---|---|",
    ]
    for c, n, r, s, sg in zip(
        head["curves"], head["points_per_curve"], head["rms_at_start"], head["reference_scatter"], head["sigma"]
    ):
        L.append(f"| {c} | {n} | {r:.4f} | {s:.4f} | {sg:.4f} |")
    tau = head["autocorr_time_steps"]
    taus = [t for t in tau.values() if t is not None]
    conv = (
        "converged by emcee's rule (steps >= 50 tau)"
        if head["converged"]
        else f"**not converged**: the chain is {head['n_steps']} steps, the largest autocorrelation estimate "
        f"{max(taus) if taus else float('nan'):.1f} steps (emcee asks for 50 tau); read the bands as exploratory"
    )
    L += [
        "",
        f"Convergence: {conv}; effective samples about {head['effective_samples']}.",
        "",
        "| parameter | prior | start (staged) | median | 5% | 95% | tau [steps] |",
        "|---|---|---|---|---|---|---|",
    ]
    for n in names:
        L.append(
            f"| {n} | {head['prior'][n]} | {head['start'][n]:.4g} | {head['median'][n]:.4g} | {head['q05'][n]:.4g} "
            f"| {head['q95'][n]:.4g} | {tau[n] if tau[n] is not None else '-'} |"
        )
    for title, f in figures.items():
        L += ["", f"![{title}]({f})"]
    return "\n".join(L) + "\n"

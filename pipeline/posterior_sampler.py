"""The posterior of the Bayesian calibration and its emcee sampler: the likelihood on the
calibration curves, the walkers' start ball, and the chain run in chunks with checkpoints
(the model, the prior, the likelihood and the sampler's choice: pipeline/posterior.py).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from pipeline.curveset import Box, CurveSet
from pipeline.errors import UserError

START_SPREAD = 0.01  # initial ball: at most this fraction of each parameter's (log-)range
CHECKPOINT_S = 120.0  # [s] the chain is written at least this often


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
        self.a, self.b = self.box.ends()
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

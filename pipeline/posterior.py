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
the spec's run_cpu_limit) has zero likelihood (log L = -inf), and is counted.

Walkers start in a ball around the start set (data/calibration/<stem>.toml, else the spec's
start values), drawn from the linearised posterior there (Gauss-Newton, D extra sets), its width
capped at START_SPREAD of each (log-)range in the directions the data leave flat, reflected into
the box; a walker whose first run fails is drawn again. (A ball of a fixed fraction of the
range is far wider than the posterior of a parameter the curves pin down, and the ensemble
then spends the short chain contracting.) The chain is written (atomically: a temporary file, then
rename) every CHECKPOINT_S seconds and at the end; sampling stops at n_steps or when the
wall-time budget would be exceeded by one more step, whichever first, and `resume` continues a
file from its last state and random state (same inputs digest, names and walkers).

Modules: pipeline.posterior_sampler (the posterior, the start ball, the sampler),
pipeline.posterior_file (summaries, the file, the report section), this one (the
posterior-predictive bands of the calibration tests and the command), pipeline.validation_bands
and validation_bands_file (the bands of the held-out tests on the validation figures, their file).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from dataclasses import dataclass

import numpy as np

from pipeline import calibrate as cal
from pipeline import validation_bands
from pipeline.curveset import Box, CurveSet
from pipeline.errors import UserError
from pipeline.posterior_file import QUANTILES, code_sha, file_sha, read, resume_chain, write
from pipeline.posterior_sampler import START_SPREAD, Posterior, reference_scatter, sample

DEFAULT_MINUTES = 30.0


# ---------------------------------------------------------------------------------------------
# Posterior-predictive bands of the calibration tests (the validation figures': pipeline.validation_bands)


@dataclass(frozen=True)
class Bands:
    """Quantiles (QUANTILES, rows) of model curves over posterior draws: per (test, column),
    grid [J_e] and q (3, points); draws: sets run, failed: sets whose run failed (left out)."""

    grid: dict
    q: dict
    draws: int
    failed: int


def draw_rows(n_samples: int, n_draws: int, seed: int) -> np.ndarray:
    """The posterior sample rows the bands are of: min(n_draws, n_samples) drawn without
    replacement by default_rng(seed) (the calibration tests' bands and the validation figures')."""
    return np.random.default_rng(seed).choice(n_samples, size=min(n_draws, n_samples), replace=False)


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

    pick = draw_rows(len(samples), n_draws, seed)
    curves = [cal.Curve(t, c, *Je) for t in tests for c in columns]
    bands_spec = dataclasses.replace(spec, n_points=n_points)
    with cal.Pool(jobs, spec.run_cpu_limit) as pool:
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
    """Validate, sample, write the posterior file; returns (post, chain, header, path, inputs, base,
    draws, jobs, the validation bands' plan). Bad input raises UserError before anything is written."""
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
    base = base_params(inp.reference, inp.spec, inp.campaign, inp.start)
    x0 = np.array([inp.start[n] for n in names])
    pool = cal.Pool(jobs, inp.spec.run_cpu_limit)
    try:
        cs = CurveSet(
            posterior_curves(inp.spec), names, base, inp.reference, inp.spec, pool, campaign_path=inp.campaign.path
        )
        t0 = time.monotonic()
        sigma, rms, scatter = noise_scales(cs, x0)
        t_set = time.monotonic() - t0  # one set: its tests' runs side by side
        post = Posterior(cs, box, sigma)
        plan = validation_bands.plan_of(inp.campaign, args.preset, inp.data, inp.spec)
        t0 = time.monotonic()
        at_start = validation_bands.compute(plan, x0[None, :], names, base, [0], jobs, progress=False)
        t_val = time.monotonic() - t0  # one draw of the validation bands, its runs jobs at a time
        for t, causes in at_start.causes.items():
            if causes:
                print(f"posterior: the start set's run of held-out test {t} fails ({', '.join(causes)})",
                      file=sys.stderr)
        # the budget covers the whole command: keep time for the bands' runs (draws sets, their tests
        # jobs at a time; the validation bands' draws), the staged set's two runs and the figures (the
        # 13 x 13 corner plot: ~10 s)
        reserve = 1.5 * draws * (t_set * max(1.0, len(cs.problem.tests) / jobs) + t_val) + 60.0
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
            run_cpu_limit=inp.spec.run_cpu_limit,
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
    return post, chain, head, path, inp, base, draws, jobs, plan

"""The posterior file of the Bayesian calibration: the chain's summaries (burn-in, quantiles,
autocorrelation), the npz and its JSON header (written, read back, resumed), and the
calibration report's section on it.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np

from pipeline.calibrate.cli import CODE_ROOT
from pipeline.errors import UserError
from pipeline.posterior_sampler import Chain, Posterior

BURN_FRACTION = 0.5  # the first half of the steps is burn-in (the walkers leave the start ball)
QUANTILES = (0.05, 0.5, 0.95)
#: the modules of the Bayesian calibration whose code the inputs digest does not cover (`code_sha`)
CODE = ("posterior", "posterior_sampler", "posterior_file", "curveset")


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
    """sha256 of the modules CODE (the code the inputs digest does not cover)."""
    h = hashlib.sha256()
    for m in CODE:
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
    return read_npz(path, "posterior file")


def read_npz(path, what: str) -> tuple[dict, dict]:
    """(arrays, header) of an npz file whose array `header` is its JSON header; UserError
    naming `what` if there is no such file."""
    path = Path(path)
    if not path.exists():
        raise UserError(f"{path}: no such {what}")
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

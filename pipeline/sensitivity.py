"""Global sensitivity of the calibration curves to the 13 (issue 20, item 3): Morris screening.

Which curve of which test moves which parameter, over the whole box of the spec's [bounds]
(not around one set, as the staged fit's standard errors and profiles are).

Method: Morris elementary effects (SALib.sample.morris, Morris 1991): r trajectories of k + 1
points on a grid of `levels` levels per parameter in the unit box, each step moving one
parameter by delta = levels / (2 (levels - 1)) of its range (2/3 at 4 levels); a parameter's
unit axis is linear or logarithmic in it as pipeline.curveset.Box says (E, c_pc, B_p log with
the repository's spec). r (k + 1) parameter sets, each run on both calibration tests through the
staged fit's machinery (pipeline.curveset: calibrate.Problem's grids and scales, calibrate.Pool
with the spec's refine and run_cpu_limit). Morris rather than Sobol: Sobol indices need N (k + 2)
runs with N in the hundreds to thousands (k = 13: 15 000 runs or more, hours at ~1 s a run on
two shared cores); Morris ranks the parameters (mu*) and flags non-linearity or interaction
(sigma) with r (k + 1) = 140 sets at r = 10.

The output of a curve, per parameter set: its normalised RMSE against the reference (model minus
reference at the curve's grid, over the reference curve's range; compare.nrmse's measure and the
staged fit's residual), because the question is which parameter moves the fit of which curve.
A second output, the curve's own mean level (in units of the reference's range), is kept beside
it: it says which parameter moves the curve whatever the data (nRMSE also depends on how far from
the data the rest of the set is). A third, the failure indicator (1 if the curve's run failed),
is finite everywhere: its mu* says which parameters make the model fail in the box. mu* = mean |EE|,
mu = mean EE, sigma = std EE (ddof 1), per
unit of the parameter's (log-)range; mu*'s confidence half-width by bootstrap of the EEs
(SALib's method, 95%). A run that fails (the model does not converge, or exceeds run_cpu_limit)
gives NaN: every elementary effect with a NaN end is left out of that parameter's statistics,
and the counts (runs failed, EEs used of r) are in the table. Nothing is imputed.
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from pipeline import calibrate as cal
from pipeline.curveset import Box, CurveSet, base_params, calibration_curves, calibration_params
from pipeline.errors import UserError

METRICS = ("nrmse", "level", "failed")
METRIC_TEXT = {
    "nrmse": "normalised RMSE against the reference",
    "level": "mean level of the model curve",
    "failed": "1 if the curve's run failed, else 0",
}
CONF_LEVEL = 0.95
N_RESAMPLES = 1000


@dataclass(frozen=True)
class MorrisResult:
    """Inputs U (unit box) and X (SI) of shape (r (k + 1), k), outputs Y[metric] of shape
    (r (k + 1), curves), and the statistics per metric, each (k, curves): mu_star, mu_star_conf,
    mu, sigma, n_ee (elementary effects used, of r)."""

    names: tuple
    scales: tuple
    curves: tuple
    U: np.ndarray
    X: np.ndarray
    Y: dict
    stats: dict
    r: int
    levels: int
    seed: int
    runs: int
    failed_runs: int
    failed_sets: int
    seconds: float
    jobs: int
    sampler: str
    box: Box
    failure_causes: dict
    failed_examples: list
    r_planned: int
    stopped_by: str

    def normalised(self, metric: str = "nrmse") -> np.ndarray:
        """mu* over its largest value per curve (columns), NaN for a curve with no effect."""
        m = self.stats[metric]["mu_star"]
        top = np.nanmax(np.where(np.isfinite(m), m, -np.inf), axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(top > 0, m / np.where(top > 0, top, 1.0), np.nan)

    def ranking(self, curve: int, metric: str = "nrmse") -> list[tuple[str, float]]:
        """(name, mu*) of the parameters by decreasing mu* for one curve (NaN last)."""
        m = self.stats[metric]["mu_star"][:, curve]
        order = sorted(range(len(self.names)), key=lambda i: -m[i] if np.isfinite(m[i]) else math.inf)
        return [(self.names[i], float(m[i])) for i in order]


def elementary_effects(U: np.ndarray, y: np.ndarray, k: int) -> np.ndarray:
    """EE of each parameter per trajectory, shape (k, r): (y(after) - y(before)) / du along the
    step that moved the parameter (du = +-delta in the unit box); NaN where either end is NaN.
    The same as SALib.analyze.morris's (unscaled) on NaN-free outputs (tests check it)."""
    n = U.shape[0]
    if n % (k + 1):
        raise ValueError(f"{n} points are not whole trajectories of {k + 1}")
    r = n // (k + 1)
    T, Y = U.reshape(r, k + 1, k), np.asarray(y, dtype=float).reshape(r, k + 1)
    ee = np.full((k, r), np.nan)
    for t in range(r):
        dU = np.diff(T[t], axis=0)
        for j in range(k):
            i = int(np.argmax(np.abs(dU[j])))
            if np.count_nonzero(dU[j]) != 1 or ee[i, t] == ee[i, t]:
                raise ValueError(f"trajectory {t} step {j} does not move exactly one new parameter")
            ee[i, t] = (Y[t, j + 1] - Y[t, j]) / dU[j, i]
    return ee


def statistics(ee: np.ndarray, rng: np.random.Generator) -> dict:
    """mu*, its bootstrap confidence half-width (CONF_LEVEL), mu, sigma and the count of finite
    EEs per row of ee (k, r); NaN where fewer than 1 (mu, mu*) or 2 (sigma) are finite."""
    from scipy.stats import norm

    k = ee.shape[0]
    out = {key: np.full(k, np.nan) for key in ("mu_star", "mu_star_conf", "mu", "sigma")}
    out["n_ee"] = np.zeros(k, dtype=int)
    z = norm.ppf(0.5 + CONF_LEVEL / 2)
    for i in range(k):
        v = ee[i][np.isfinite(ee[i])]
        out["n_ee"][i] = v.size
        if v.size == 0:
            continue
        out["mu_star"][i] = np.mean(np.abs(v))
        out["mu"][i] = np.mean(v)
        if v.size > 1:
            out["sigma"][i] = np.std(v, ddof=1)
            boot = np.abs(v[rng.integers(0, v.size, size=(N_RESAMPLES, v.size))]).mean(axis=1)
            out["mu_star_conf"][i] = z * np.std(boot, ddof=1)
    return out


def morris(
    curveset: CurveSet,
    box: Box,
    r: int,
    levels: int = 4,
    seed: int = 0,
    progress: bool = True,
    seconds: float | None = None,
    checkpoint=None,
) -> MorrisResult:
    """Morris screening of box's parameters on every curve of curveset; r trajectories (the
    design of r is drawn whole, so a stopped run is a prefix of the full one). With a wall-time
    budget `seconds`, no trajectory is started that would end past it: the analysis is of the
    trajectories done (r of the result; r_planned the design's). checkpoint(result) is called after
    every trajectory with the analysis of those done so far (a killed run leaves them)."""

    from SALib.sample import morris as morris_sample

    if levels < 2 or levels % 2:
        raise UserError(f"levels = {levels}: Morris needs an even number of levels >= 2")
    k = len(box.names)
    problem = {"num_vars": k, "names": list(box.names), "bounds": [[0.0, 1.0]] * k, "groups": None}
    rng = np.random.default_rng(seed)
    U = morris_sample.sample(problem, N=r, num_levels=levels, seed=rng)
    X = box.from_unit(U)
    t0 = time.perf_counter()
    runs0, failed0 = curveset.runs, curveset.failed_runs
    Y = {m: np.full((len(U), len(curveset.curves)), np.nan) for m in METRICS}
    bar = tqdm(total=len(U), desc="Morris", unit="set", file=sys.stderr, disable=not progress)
    done, stopped = 0, "trajectories"
    for t in range(r):  # one trajectory at a time: k + 1 sets, their runs in parallel
        elapsed = time.perf_counter() - t0
        if seconds is not None and t and elapsed + elapsed / t > seconds:
            stopped = "wall-time budget"
            break
        rows = slice(t * (k + 1), (t + 1) * (k + 1))
        for j, values in enumerate(curveset.evaluate(list(X[rows])), rows.start):
            Y["nrmse"][j] = curveset.nrmse(values)
            Y["level"][j] = curveset.level(values)
            Y["failed"][j] = [float(v is None) for v in values]
        bar.update(k + 1)
        bar.set_postfix_str(f"{curveset.failed_runs - failed0} failed runs")
        done = t + 1
        if checkpoint is not None and done < r:
            checkpoint(_analyse(curveset, box, U, X, Y, done, r, levels, seed, t0, runs0, failed0, "checkpoint"))
    bar.close()
    return _analyse(curveset, box, U, X, Y, done, r, levels, seed, t0, runs0, failed0, stopped)


def _analyse(curveset, box, U, X, Y, done, r_planned, levels, seed, t0, runs0, failed0, stopped) -> MorrisResult:
    """The MorrisResult of the first `done` trajectories."""
    import importlib.metadata
    k = len(box.names)
    n = done * (k + 1)
    r, U, X, Y = done, U[:n], X[:n], {m: y[:n] for m, y in Y.items()}
    stats = {}
    boot = np.random.default_rng([seed, 1])  # the bootstrap's own stream, seeded from the same seed
    for m in METRICS:
        per = [statistics(elementary_effects(U, Y[m][:, c], k), boot) for c in range(len(curveset.curves))]
        stats[m] = {key: np.column_stack([p[key] for p in per]) for key in per[0]}
    failed_sets = int(np.sum(np.any(~np.isfinite(Y["nrmse"]), axis=1)))
    return MorrisResult(
        box.names,
        tuple(box.scale_label(n) for n in box.names),
        curveset.short_labels(),
        U,
        X,
        Y,
        stats,
        r,
        levels,
        seed,
        curveset.runs - runs0,
        curveset.failed_runs - failed0,
        failed_sets,
        time.perf_counter() - t0,
        curveset.problem.pool.jobs,
        f"SALib.sample.morris (SALib {importlib.metadata.version('SALib')})",
        box,
        dict(curveset.failure_causes),
        list(curveset.failed_examples),
        r_planned,
        stopped,
    )


# ---------------------------------------------------------------------------------------------
# Outputs: table (CSV), raw data (npz with a JSON header), Markdown section


def table_rows(res: MorrisResult) -> list[dict]:
    """One row per metric, parameter and curve."""
    rows = []
    for m in METRICS:
        s = res.stats[m]
        norm = res.normalised(m)
        for i, n in enumerate(res.names):
            for c, label in enumerate(res.curves):
                rows.append(
                    {
                        "metric": m,
                        "parameter": n,
                        "scale": res.scales[i],
                        "curve": label,
                        "mu_star": s["mu_star"][i, c],
                        "mu_star_conf": s["mu_star_conf"][i, c],
                        "mu": s["mu"][i, c],
                        "sigma": s["sigma"][i, c],
                        "n_ee": int(s["n_ee"][i, c]),
                        "r": res.r,
                        "mu_star_normalised": norm[i, c],
                    }
                )
    return rows


def csv_text(res: MorrisResult) -> str:
    rows = table_rows(res)
    keys = list(rows[0])
    fmt = lambda v: f"{v:.6g}" if isinstance(v, float) else str(v)  # noqa: E731
    return ",".join(keys) + "\n" + "".join(",".join(fmt(r[k]) for k in keys) + "\n" for r in rows)


def header(res: MorrisResult, extra: dict) -> dict:
    """Provenance of a Morris run: sampler, seed, design, counts, wall time, inputs."""
    return dict(
        {
            "method": "Morris elementary effects",
            "sampler": res.sampler,
            "seed": res.seed,
            "rng": "numpy.random.default_rng(seed) (the design); default_rng([seed, 1]) (the bootstrap)",
            "trajectories": res.r,
            "trajectories_planned": res.r_planned,
            "stopped_by": res.stopped_by,
            "levels": res.levels,
            "delta": res.levels / (2 * (res.levels - 1)),
            "parameters": list(res.names),
            "scales": list(res.scales),
            "curves": list(res.curves),
            "metrics": {m: METRIC_TEXT[m] for m in METRICS},
            "runs": res.runs,
            "failed_runs": res.failed_runs,
            "failed_sets": res.failed_sets,
            "sets": len(res.U),
            "wall_time_s": round(res.seconds, 1),
            "jobs": res.jobs,
            "box": {n: [float(a), float(b)] for n, a, b in zip(res.names, res.box.lo, res.box.hi)},
            "failure_causes": res.failure_causes,
            "failed_examples": res.failed_examples,
        },
        **extra,
    )


def save(res: MorrisResult, base, meta: dict) -> dict:
    """Write base + .csv (the table), .npz (design, outputs, JSON header) and .json (the header),
    each atomically (base: <out>/<stem>_sensitivity, or _sensitivity-box<f> for a sub-box);
    returns the paths."""
    from pathlib import Path

    from constitutive.params import atomic_output, atomic_write

    base = Path(base)
    # suffixes appended, not replaced: "-box0.2" ends in what Path takes for a suffix
    paths = {x: Path(f"{base}.{x}") for x in ("csv", "npz", "json")}
    head = json.dumps(meta, indent=2, sort_keys=True, default=str)
    atomic_write(paths["json"], head + "\n")
    arrays = {
        "U": res.U,
        "X": res.X,
        "names": np.array(res.names),
        "curves": np.array(res.curves),
        "header": np.array(head),
    }
    arrays.update({f"Y_{m}": res.Y[m] for m in METRICS})
    for m in METRICS:
        arrays.update({f"{key}_{m}": v for key, v in res.stats[m].items()})
    atomic_output(paths["npz"], lambda fh: np.savez_compressed(fh, **arrays))
    atomic_write(paths["csv"], csv_text(res))
    return paths


def _cell(v: float) -> str:
    return "-" if not math.isfinite(v) else f"{v:.2f}"


def markdown(res: MorrisResult, meta: dict, figure: str | None) -> str:
    """The calibration report's section on the global sensitivity."""
    k = len(res.names)
    L = [
        "## Global sensitivity (Morris)",
        "",
        f"Produced by `{meta['command']}` (pipeline/sensitivity.py), code version {meta['code_version']}, "
        f"{meta['created_utc']}; inputs sha256 {meta['inputs_digest']} (calibrate.inputs_digest: DEM tables, spec, "
        f"campaign, code); reference {meta['reference']}. {res.sampler}, seed {res.seed}: r = {res.r} trajectories "
        f"x (k + 1) = {k + 1} sets = {len(res.U)} sets"
        + (f" (of {res.r_planned} planned: stopped by the wall-time budget)" if res.r < res.r_planned else "")
        + f", {res.levels} levels (step {res.levels / (2 * (res.levels - 1)):.3g} of "
        f"each range), {res.runs} model runs on {res.jobs} process(es) in {res.seconds:.0f} s "
        f"(driver step factor refine {meta['refine']:g}, CPU-time limit {meta['run_cpu_limit']:g} s per run).",
        "",
        (
            "The box: the spec's [bounds]"
            if meta.get("box_fraction", 1.0) == 1.0
            else f"The box: {100 * meta['box_fraction']:g}% of each (log-)range of the spec's [bounds], centred on "
            "the base set "
            f"({meta['base_set']}), shifted inside the bounds: "
            + ", ".join(f"{n} [{a:.3g}, {b:.3g}]" for n, a, b in zip(res.names, res.box.lo, res.box.hi))
        )
        + "; on a log axis: "
        + (", ".join(n for n, s in zip(res.names, res.scales) if s == "log") or "none")
        + " (scale parameters with a positive lower bound: pipeline.curveset.LOG_SCALE); the others linear. "
        "Fixed: Table 1, e_m, and e_cc, e_ce from the "
        "reference's steady states (as the staged calibration). Output per curve: its normalised RMSE against the "
        "reference (the staged fit's measure). mu* = mean |elementary effect| per unit of the parameter's "
        "(log-)range in the box, sigma their standard deviation (sigma comparable to mu*: non-linear or interacting).",
        "",
        f"Failed runs: **{res.failed_runs} of {res.runs}** ({res.failed_sets} of {len(res.U)} sets lost at least one "
        "curve); an elementary effect with a failed end is left out, not imputed: n_ee below says how many of "
        f"r = {res.r} each cell rests on.",
        "",
    ]
    if figure:
        L += [f"![Morris mu* per curve, normalised per curve]({figure})", ""]
    norm = res.normalised("nrmse")
    s = res.stats["nrmse"]
    L += [
        "mu* of the curve's nRMSE, normalised by the largest mu* of that curve (1.00: the parameter that moves it "
        "most); below it, mu* and sigma themselves.",
        "",
        "| parameter | scale | " + " | ".join(res.curves) + " |",
        "|---|---|" + "---|" * len(res.curves),
    ]
    for i, n in enumerate(res.names):
        L.append(f"| {n} | {res.scales[i]} | " + " | ".join(_cell(norm[i, c]) for c in range(len(res.curves))) + " |")
    L += [
        "",
        "| parameter | " + " | ".join(f"{c}: mu*, sigma (n_ee)" for c in res.curves) + " |",
        "|---|" + "---|" * len(res.curves),
    ]
    for i, n in enumerate(res.names):
        L.append(
            f"| {n} | "
            + " | ".join(
                f"{s['mu_star'][i, c]:.3g} +- {s['mu_star_conf'][i, c]:.2g}, {s['sigma'][i, c]:.3g} ({s['n_ee'][i, c]})"
                for c in range(len(res.curves))
            )
            + " |"
        )
    L += ["", "What moves each curve (parameters with mu* at least a quarter of the largest):", ""]
    for c, label in enumerate(res.curves):
        top = [(n, v) for n, v in res.ranking(c) if math.isfinite(v) and v >= 0.25 * res.ranking(c)[0][1]]
        flat = [n for n, v in res.ranking(c) if math.isfinite(v) and v < 0.05 * res.ranking(c)[0][1]]
        L.append(
            f"- {label}: "
            + ", ".join(f"{n} ({v:.3g})" for n, v in top)
            + (f"; below 5% of the largest: {', '.join(flat)}" if flat else "")
        )
    never = [n for i, n in enumerate(res.names) if np.all(~np.isfinite(norm[i]) | (norm[i] < 0.05))]
    L += ["", "Parameters below 5% of the largest effect on every curve: " + (", ".join(never) or "none") + ".", ""]
    fail = res.stats["failed"]["mu_star"]
    if res.failed_runs:
        L += [
            "What makes the runs fail (Morris on the failure indicator, 1 for a failed run; mu* is the change of the "
            "failure probability per unit of range):",
            "",
        ]
        for t in dict.fromkeys(c.split()[0] for c in res.curves):
            c = [i for i, lab in enumerate(res.curves) if lab.startswith(t + " ")][0]
            order = sorted(range(len(res.names)), key=lambda i: -fail[i, c])
            L.append(
                f"- {t} ({int(np.sum(res.Y['failed'][:, c]))} of {len(res.U)} sets failed): "
                + ", ".join(f"{res.names[i]} ({fail[i, c]:.2f})" for i in order[:4] if fail[i, c] > 0)
            )
        L.append("")
    if res.failure_causes:
        L += [
            "Failed runs by cause: "
            + "; ".join(f"{k}: {v}" for k, v in sorted(res.failure_causes.items(), key=lambda kv: -kv[1]))
            + ".",
            "",
        ]
    return "\n".join(L) + "\n"


# ---------------------------------------------------------------------------------------------
# The command (its figure and main are figures/calibration_uq.py: the pipeline draws nothing)


def run(args, progress: bool = True):
    """Validate, run Morris and write the table, raw data and Markdown section (no figure).
    Returns (result, written paths, meta). Bad input raises UserError before anything is written."""
    from pipeline.curveset import load_inputs, positive, rel
    from pipeline.tables import provenance

    r = positive("--trajectories", getattr(args, "trajectories", 10))
    levels = positive("--levels", getattr(args, "levels", 4))
    seed = getattr(args, "seed", 0)
    if seed is None or seed < 0:
        raise UserError(f"--seed = {seed!r}: must be a non-negative integer")
    jobs = positive("--jobs", 2 if getattr(args, "jobs", None) is None else args.jobs)
    minutes = positive("--minutes", getattr(args, "minutes", None), float)
    if levels % 2:
        raise UserError(f"--levels = {levels}: Morris needs an even number of levels")
    fraction = float(getattr(args, "box", None) or 1.0)
    if not 0.0 < fraction <= 1.0:
        raise UserError(f"--box = {fraction!r}: a fraction of each range in (0, 1]")
    inp = load_inputs(args)
    names = calibration_params(inp.spec)
    box = Box.from_spec(inp.spec, names).around([inp.start[n] for n in names], fraction)
    base = base_params(inp.reference, inp.spec, inp.campaign, inp.start)
    kind = "sensitivity" + ("" if fraction == 1.0 else f"-box{fraction:g}")
    out_base = inp.out / f"{inp.stem}_{kind}"
    extra = dict(command=f"phasebench sensitivity --preset {args.preset} --data {rel(inp.data)} "
                         f"--trajectories {r} --levels {levels} --seed {seed}"
                         + (f" --box {fraction:g}" if fraction < 1 else "")
                         + (f" --minutes {minutes:g}" if minutes is not None else ""),
                 box_fraction=fraction,
                 inputs_digest=inp.digest, spec=rel(inp.spec_path), reference=rel(inp.data),
                 base_set=inp.start_source, refine=inp.spec.refine, run_cpu_limit=inp.spec.run_cpu_limit,
                 e_cc=base.collisional.e_cc, e_ce=base.collisional.e_ce)
    with cal.Pool(jobs, inp.spec.run_cpu_limit) as pool:
        cs = CurveSet(
            calibration_curves(inp.spec), names, base, inp.reference, inp.spec, pool, campaign_path=inp.campaign.path
        )
        res = morris(
            cs,
            box,
            r,
            levels,
            seed,
            progress,
            None if minutes is None else 60.0 * minutes,
            checkpoint=lambda partial: save(partial, out_base, header(partial, dict(provenance(), **extra))),
        )
    meta = header(res, dict(provenance(), **extra))
    paths = save(res, out_base, meta)
    return res, paths, meta, out_base, inp.out / f"{inp.stem}_report.md", kind

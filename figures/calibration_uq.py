"""`phasebench sensitivity` and `phasebench posterior` (issue 20, items 3 and 4): their figures
and the commands around pipeline.sensitivity and pipeline.posterior (which draw nothing).

- sensitivity_heatmap: parameters x curves, Morris mu* of each curve's nRMSE normalised per curve.
- corner_plot: the posterior samples (the `corner` package), log10 for the log-scaled parameters,
  the start (staged) set marked.
- bands_figure: J_s and e against J_e of the calibration tests, the DEM, the staged set and the
  5-95% posterior band of the model curve (pipeline.posterior.predictive_bands). The held-out
  tests' bands (pipeline.validation_bands) are drawn on the validation figures by `phasebench
  figures` (figures.panels.band).

Outputs go to the output folder (default data/calibration) as <stem>_sensitivity.{csv,npz,json,md,png}
(<stem>_sensitivity-box<f>.* for a sub-box, --box f)
and <stem>_posterior.{npz,json,md}, <stem>_posterior_corner.png, <stem>_posterior_bands.png (the
calibration tests) and <stem>_posterior_bands.{npz,json} (the held-out tests); the Markdown sections
are also put into <stem>_report.md (the calibration report), when it exists, between markers
(pipeline/uq_report.py).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from figures import style
from figures.style import plt

BAND_ALPHA = 0.3


def save_png(fig, path: Path) -> None:
    from constitutive.params import atomic_output

    atomic_output(path, lambda fh: fig.savefig(fh, format="png", dpi=style.DPI, metadata={"Software": None}))
    plt.close(fig)


def sensitivity_heatmap(res, path: Path, metric: str = "nrmse") -> None:
    """Heat map of mu* (normalised per curve) of `metric`, parameters down, curves across."""
    norm = res.normalised(metric)
    k, m = norm.shape
    fig, ax = plt.subplots(figsize=(style.WIDTH, 0.42 * k + 2.6))
    im = ax.imshow(np.ma.masked_invalid(norm), cmap="viridis", vmin=0.0, vmax=1.0, aspect="auto")
    ax.grid(False)
    ax.set_xticks(range(m), [c.replace(" [", "\n[") for c in res.curves], rotation=0, fontsize=7)
    ax.set_yticks(range(k), [f"{n} ({s})" for n, s in zip(res.names, res.scales)], fontsize=8)
    ee = res.stats[metric]["n_ee"]
    for i in range(k):
        for j in range(m):
            v = norm[i, j]
            txt = "-" if not np.isfinite(v) else f"{v:.2f}"
            if ee[i, j] < res.r:
                txt += f"\n({ee[i, j]}/{res.r})"
            ax.text(
                j, i, txt, ha="center", va="center", fontsize=6.5, color="w" if (np.isfinite(v) and v < 0.6) else "k"
            )
    fig.colorbar(im, ax=ax, label="mu* / largest mu* of the curve")
    ax.set_title(
        f"Morris screening (r = {res.r}, {res.levels} levels, seed {res.seed}): mu* of each curve's "
        f"{'nRMSE against the reference' if metric == 'nrmse' else 'mean level'}; "
        f"{res.failed_runs} of {res.runs} runs failed",
        fontsize=9,
    )
    fig.tight_layout()
    save_png(fig, path)


def corner_plot(post, samples: np.ndarray, start: np.ndarray, path: Path) -> None:
    """Corner plot of the samples (log10 for log-scaled parameters); lines: the start set."""
    import corner

    box = post.box
    v = np.where(box.log, np.log10(np.where(box.log, samples, 1.0)), samples)
    t = np.where(box.log, np.log10(np.where(box.log, start, 1.0)), start)
    labels = [f"log10 {n}" if lg else n for n, lg in zip(box.names, box.log)]
    # a parameter that did not move (all samples equal) would break the histograms: a tiny jitter-free range
    ranges = [
        (lo - 1e-9 * max(abs(lo), 1), hi + 1e-9 * max(abs(hi), 1)) if hi - lo <= 0 else (lo, hi)
        for lo, hi in zip(v.min(axis=0), v.max(axis=0))
    ]
    k = len(box.names)
    fig = plt.figure(figsize=(max(6.0, 1.2 * k), max(6.0, 1.2 * k)))
    corner.corner(
        v,
        labels=labels,
        truths=t,
        truth_color="C3",
        range=ranges,
        quantiles=(0.05, 0.5, 0.95),
        show_titles=False,
        fig=fig,
        label_kwargs={"fontsize": 8},
        plot_datapoints=len(v) < 5000,
    )
    fig.suptitle(f"posterior samples ({len(v)}); red: the staged set", fontsize=10)
    save_png(fig, path)


def bands_figure(bands, reference, start_tables: dict, path: Path, tests, columns=("J_s", "e")) -> None:
    """Rows: tests; columns: J_s [kPa] and e against J_e: DEM, the staged set, the posterior band."""
    from figures.panels import JE_LABEL

    fig, axes = plt.subplots(
        len(tests), len(columns), figsize=(style.WIDTH, style.PANEL_HEIGHT * len(tests)), squeeze=False
    )
    for i, t in enumerate(tests):
        colour = style.TEST_COLOURS.get(t, "k")
        dem = reference.tables[t]
        for j, c in enumerate(columns):
            ax = axes[i, j]
            f = 1e-3 if c == "J_s" else 1.0
            g = bands.grid[(t, c)]
            q = bands.q[(t, c)]
            ax.plot(dem["J_e"], np.asarray(dem[c]) * f, color=colour, **style.SOURCES["dem"])
            if t in start_tables:
                tb = start_tables[t]
                ax.plot(tb["J_e"], np.asarray(tb[c]) * f, color="k", ls="--", lw=1.2, label="model, staged set")
            ax.fill_between(
                g,
                q[0] * f,
                q[2] * f,
                color=colour,
                alpha=BAND_ALPHA,
                label=f"model, posterior 5-95% ({bands.draws - bands.failed} draws)",
            )
            ax.plot(g, q[1] * f, color=colour, lw=1.0, ls=":", label="model, posterior median")
            ax.set_xlabel(JE_LABEL)
            ax.set_ylabel("J_s [kPa]" if c == "J_s" else c)
            ax.set_title(t, fontsize=9)
            ax.set_xlim(0.0, float(g[-1]))
            if i == 0 and j == 0:
                ax.legend(fontsize=7)
    fig.tight_layout()
    save_png(fig, path)


# ---------------------------------------------------------------------------------------------
# The commands


def _sensitivity(args) -> int:
    from pipeline import sensitivity, uq_report

    res, paths, meta, base, report, kind = sensitivity.run(args)
    png = Path(f"{base}.png")
    sensitivity_heatmap(res, png)
    md = Path(f"{base}.md")
    from constitutive.params import atomic_write

    atomic_write(md, sensitivity.markdown(res, meta, png.name))
    attached = uq_report.attach(report, kind, md.read_text())
    print(
        f"sensitivity: {len(res.U)} sets, {res.runs} runs ({res.failed_runs} failed) in {res.seconds:.0f} s\n"
        + "\n".join(f"  {p}" for p in list(paths.values()) + [png, md])
        + (f"\n  section in {attached}" if attached else ""),
        file=sys.stderr,
    )
    return 0


def _posterior(args) -> int:
    from constitutive.params import atomic_write
    from pipeline import calibrate as cal
    from pipeline import posterior, posterior_file, uq_report
    from pipeline.calibrate.spec import calibration_tests as spec_tests
    from pipeline.campaign import started_at

    post, chain, head, path, inp, base, draws, jobs, plan = posterior.run(args)
    arrays, head = posterior_file.read(path)
    samples = arrays["samples"]
    stem = path.with_name(path.stem)  # <stem>_posterior
    figures = {}
    sections = []
    if len(samples) >= 2:
        x0 = np.array([head["start"][n] for n in head["parameters"]])
        corner_png = Path(f"{stem}_corner.png")
        corner_plot(post, samples, x0, corner_png)
        figures["corner plot of the posterior"] = corner_png.name
        tests = spec_tests()
        bands = posterior.predictive_bands(
            samples,
            head["parameters"],
            base,
            inp.reference,
            inp.spec,
            tests,
            n_draws=draws,
            seed=head["seed"],
            jobs=jobs,
            campaign_path=inp.campaign.path,
        )
        staged = {}
        for t in tests:
            try:
                staged[t] = cal.model_table(
                    post.curveset.params(x0), started_at(inp.campaign.test(t), inp.reference.e0[t]), inp.spec.refine
                )
            except (ArithmeticError, ValueError, RuntimeError) as exc:
                print(f"posterior: the staged set's run of {t} failed ({exc}); not drawn", file=sys.stderr)
        bands_png = Path(f"{stem}_bands.png")
        bands_figure(bands, inp.reference, staged, bands_png, tests)
        figures[f"posterior-predictive bands (5-95%, {bands.draws} draws, {bands.failed} failed)"] = bands_png.name
        sections.append(_validation_bands(plan, samples, head, path, inp, base, draws, jobs))
    md = Path(f"{stem}.md")
    atomic_write(md, "\n".join([posterior_file.markdown(head, figures)] + sections))
    attached = uq_report.attach(inp.out / f"{inp.stem}_report.md", "posterior", md.read_text())
    print(
        f"posterior: {head['n_steps']} steps x {head['n_walkers']} walkers ({head['stopped_by']}), acceptance "
        f"{head['acceptance_mean']:.3f}, {head['wall_time_s'] / 60:.1f} min\n  {path}\n  {md}"
        + "".join(f"\n  {stem.parent / f}" for f in figures.values())
        + (f"\n  section in {attached}" if attached else ""),
        file=sys.stderr,
    )
    return 0


def _validation_bands(plan, samples, head, path, inp, base, draws, jobs) -> str:
    """The bands of the held-out tests (pipeline.validation_bands) over the calibration bands'
    draws, written to <stem>_posterior_bands.npz; returns the posterior report's section on them."""
    from pipeline import posterior, validation_bands, validation_bands_file
    from pipeline.tables import provenance, rel

    t0 = time.monotonic()
    rows = posterior.draw_rows(len(samples), draws, head["seed"])
    bands = validation_bands.compute(plan, samples, head["parameters"], base, rows, jobs, progress=True)
    out = validation_bands_file.bands_path(inp.out, inp.stem)
    meta = dict(provenance(), command=head["command"], seed=head["seed"], posterior=path.name,
                spec=rel(inp.spec_path), calibration=inp.start_source, file=out.name,
                wall_time_s=round(time.monotonic() - t0, 1),
                digest_parts=validation_bands_file.digest_parts(inp.digest, inp.start_path, path, plan.tests))
    vhead = validation_bands_file.write(out, bands, plan, meta)
    print(f"validation bands: {len(rows)} draws in {meta['wall_time_s']:.0f} s -> {out}\n"
          + "\n".join(f"  {t}: {bands.ok[t]} ok, {bands.failed[t]} failed"
                      + (f" ({'; '.join(f'{c}: {k}' for c, k in bands.causes[t].items())})" if bands.failed[t] else "")
                      + f", {bands.cpu_seconds[t]:.2f} s CPU per draw" for t in plan.tests), file=sys.stderr)
    return validation_bands_file.markdown(vhead)


def main(args) -> int:
    return _sensitivity(args) if args.command == "sensitivity" else _posterior(args)

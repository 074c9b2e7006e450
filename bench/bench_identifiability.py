"""Identifiability of the staged calibration on synthetic data (issue 5, the full variant).

Model tables with the paper's Table 3 parameters stand in for the DEM; every stage of
data/calibration/stages.toml and the joint refinement run from start values perturbed by
20-50% (seeded, random signs). Writes data/calibration/synthetic_report.md: the calibration
report plus a table of recovered against true values, and exits non-zero if a parameter the
procedure calls identifiable is not recovered within identify_tol (5%).

    .venv/bin/python bench/bench_identifiability.py [--jobs 2] [--seed 3] [--refine R]
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time
import tomllib

from constitutive.params import Params
from pipeline import calibrate as cal
from pipeline.campaign import load_campaign
from pipeline.tables import ROOT, atomic_write, provenance


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--refine", type=float, default=None,
                    help="driver step factor of the synthetic tables (default: the spec's)")
    ap.add_argument("--campaign", default=None, help="campaign file (default: the repository's)")
    ap.add_argument("--out", default=str(ROOT / "data" / "calibration" / "synthetic_report.md"))
    args = ap.parse_args(argv)
    with open(cal.DEFAULT_SPEC, "rb") as fh:
        data = cal.perturbed_start(tomllib.load(fh), args.seed)
    spec = cal.spec_from_dict(data)
    campaign = load_campaign(args.campaign)
    truth = Params(micro=campaign.micro)
    t0 = time.perf_counter()
    ref = cal.synthetic_reference(truth, spec.reference_tests, campaign.path, refine=args.refine or spec.refine)
    res = cal.calibrate(ref, spec, campaign.micro, campaign.path, jobs=args.jobs,
                        final_refine=args.refine or spec.refine)
    wall = time.perf_counter() - t0
    header = dict(provenance(), title="synthetic data (the model with Table 3 as the DEM)",
                  command=f"bench/bench_identifiability.py --jobs {args.jobs} --seed {args.seed}",
                  spec=f"{cal.DEFAULT_SPEC.relative_to(ROOT)} with start values 20-50% off Table 3 (seed {args.seed})",
                  final_refine=f"{args.refine or spec.refine:g} (as the synthetic tables)")
    ident = res.identifiability()
    true, got = dataclasses.asdict(truth.quasi_static), dataclasses.asdict(res.params.quasi_static)
    lines = ["", "## Recovered against true (identifiability)", "",
             f"Wall time {wall:.0f} s with {args.jobs} process(es), synthetic tables included.", "",
             "| parameter | true (Table 3) | start | recovered | error | identifiable | within 5% |",
             "|---|---|---|---|---|---|---|"]
    failed = []
    for n in cal.QS_NAMES:
        err = got[n] / true[n] - 1
        ok = ident.get(n, (False,))[0]
        within = abs(err) <= spec.identify_tol
        if ok and not within:
            failed.append(n)
        how = "set by the steady states" if n in spec.critical.fixed else ("yes" if ok else "no")
        lines.append(f"| {n} | {true[n]:.4g} | {spec.start[n]:.4g} | {got[n]:.4g} | {100 * err:+.2f}% | "
                     f"{how} | {'yes' if within else 'NO'} |")
    for key, true_ec in (("e_cc", truth.collisional.e_cc), ("e_ce", truth.collisional.e_ce)):
        got_ec = getattr(res.critical, key)
        lines.append(f"| {key} (from the steady state) | {true_ec:.4g} | - | {got_ec:.4g} | "
                     f"{got_ec - true_ec:+.1e} (abs.) | - | - |")
    lines.append("")
    lines.append("Identifiable and not recovered within 5%: " + (", ".join(failed) if failed else "none") + ".")
    atomic_write(ROOT / args.out if not args.out.startswith("/") else args.out,
                  cal.report(res, header) + "\n".join(lines) + "\n")
    print("\n".join(lines), file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

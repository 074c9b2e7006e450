"""`phasebench figures --preset P [--out DIR]`: every figure of Sections 2, 4 and 5 and REPORT.md.

Inputs: data/dem/P (DEM tables, steady.csv, phase_diagram.csv) and data/calibration/P.toml.
No DEM table at all, or no calibration: one line and exit status 2, nothing written (a report
without either compares nothing). Some DEM tables missing: the report is drawn without them
and says so at its top (PARTIAL), so a campaign in progress can be looked at.
Everything is drawn in memory first; PNGs and REPORT.md are then written each atomically.
Same data and code -> same bytes (no timestamps; Agg PNGs without a software stamp).
"""
from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import matplotlib.pyplot as plt

from constitutive.params import atomic_output
from figures import components, contact_law, cooling, heating, steady, text
from figures.metrics import all_metrics
from figures.sources import CAL_ROOT, DEM_ROOT, load_inputs
from pipeline.campaign import load_campaign
from pipeline.tables import ROOT, code_version

MODULES = (steady, heating, components, cooling)
#: the source files whose content decides the numbers (the "code digest" of the report)
CODE_GLOBS = ("constitutive/*.py", "pipeline/*.py", "figures/*.py")


def default_out(preset: str) -> Path:
    """figures/ for the paper preset (the committed report), figures/<preset>/ otherwise."""
    return ROOT / "figures" if preset == "paper" else ROOT / "figures" / preset


def code_digest(campaign_path: Path) -> str:
    """Short SHA-256 over the code that computes the report and the campaign file."""
    h = hashlib.sha256()
    files = sorted(p for g in CODE_GLOBS for p in ROOT.glob(g)) + [Path(campaign_path)]
    for p in files:
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:12]


def model_plan(inp) -> tuple[list, list]:
    """Every model run of the report: each campaign test with both parameter sets (must run),
    then what the figures add (Fig. 1 curve, Fig. 17 third arrest, Fig. 19 sweep; a failed
    one is left out of its figure and named in the report)."""
    plan = [(t, w) for t in inp.campaign.tests.values() for w in ("cal", "paper")]
    return plan, steady.model_plan(inp) + cooling.model_plan(inp)


def save_png(fig, path: Path) -> None:
    atomic_output(path, lambda fh: fig.savefig(fh, format="png", metadata={"Software": None}))
    plt.close(fig)


def build(inp, out: Path, campaign_path: Path) -> tuple[list, str]:
    """Draw every figure and compose REPORT.md (nothing written yet)."""
    inp.run_all(*model_plan(inp))
    drawn = [contact_law.draw(inp.dem_dir)] + [f(inp) for m in MODULES for f in m.FIGURES]
    metrics = {w: all_metrics(inp, w) for w in ("cal", "paper")}
    md = text.report(inp, drawn, metrics, code=code_digest(campaign_path), git=code_version(),
                     n_runs=inp.n_runs)
    return drawn, md


def status(campaign, preset: str, out: Path, calibration: Path, dem_dir: Path) -> int:
    """--if-calibrated without a calibration: the contact-law figure and a status REPORT.md."""
    present = [t for t in campaign.tests if (dem_dir / f"{t}.csv").exists()]
    drawn = [contact_law.draw(dem_dir)]
    md = text.status_report(preset, dem_dir, calibration, present, list(campaign.tests), drawn, git=code_version())
    out.mkdir(parents=True, exist_ok=True)
    for d in drawn:
        save_png(d.fig, out / f"{d.stem}.png")
    atomic_output(out / "REPORT.md", lambda fh: fh.write(md.encode()))
    print(f"phasebench figures: no calibration for preset {preset!r} ({calibration}): REPORT.md says what it waits "
          f"for ({len(present)} of {len(campaign.tests)} DEM tables), with the contact-law figure, in {out}",
          file=sys.stderr)
    return 0


def main(args) -> int:
    campaign = load_campaign(args.campaign)
    campaign.preset(args.preset)
    calibration = Path(args.calibration) if getattr(args, "calibration", None) else CAL_ROOT / f"{args.preset}.toml"
    if getattr(args, "if_calibrated", False) and not calibration.exists():
        dem_dir = Path(args.data) if getattr(args, "data", None) else DEM_ROOT / args.preset
        return status(campaign, args.preset, Path(args.out) if args.out else default_out(args.preset), calibration,
                      dem_dir)
    inp = load_inputs(campaign, args.preset, dem_dir=getattr(args, "data", None),
                      calibration=getattr(args, "calibration", None), quick=getattr(args, "quick", False))
    out = Path(args.out) if args.out else default_out(args.preset)
    drawn, md = build(inp, out, campaign.path)
    out.mkdir(parents=True, exist_ok=True)
    for d in drawn:
        save_png(d.fig, out / f"{d.stem}.png")
    atomic_output(out / "REPORT.md", lambda fh: fh.write(md.encode()))
    if inp.missing:
        print(f"phasebench figures: PARTIAL report, no DEM table for: {', '.join(inp.missing)}", file=sys.stderr)
    print(f"{len(drawn)} figures and REPORT.md in {out}")
    return 0

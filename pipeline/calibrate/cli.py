"""`phasebench calibrate --preset P [--out F] [--spec S] [--jobs N] [--if-stale]`: the staged
calibration of Section 4 on the preset's DEM tables, its report, and the digest of its inputs."""
from __future__ import annotations

import hashlib
import os
import sys
from dataclasses import dataclass
from pathlib import Path

from constitutive.params import save_params
from pipeline import admissible, uq_report
from pipeline.calibrate.check import check_campaign
from pipeline.calibrate.reference import dem_starts, load_reference
from pipeline.calibrate.report import report
from pipeline.calibrate.run import calibrate
from pipeline.calibrate.spec import DEFAULT_SPEC, check_tests, load_spec
from pipeline.campaign import load_campaign
from pipeline.errors import UserError
from pipeline.tables import ROOT, atomic_write, provenance, rel

#: the header line of a calibrated set that records `inputs_digest`
INPUTS_LINE = "# inputs sha256 "
#: the pipeline modules a calibration runs (the package and what it imports; a test keeps the list whole)
PIPELINE_CODE = ("admissible", "calibrate", "campaign", "compare", "critical_state_dem", "dem_engine", "errors",
                 "model_run", "postprocess", "tables", "uq_report", "workers")
#: the checkout holding this code (ROOT, the data's, may be another in tests)
CODE_ROOT = Path(__file__).resolve().parents[2]


def inputs_digest(campaign_path, spec_path, dem_dir) -> str:
    """Short SHA-256 of what a calibration is computed from: the preset's DEM tables and their
    metadata (dem_dir/*.csv, *.json), the stages file, the campaign file and the code (the
    model, constitutive/*.py, and PIPELINE_CODE), each file by a label (dem/NAME, spec, ...,
    the same in every checkout) and its bytes. File contents, not times: a fresh clone has every
    file at its checkout time."""
    dem = sorted(Path(dem_dir).glob("*.csv")) + sorted(Path(dem_dir).glob("*.json"))
    pipeline = CODE_ROOT / "pipeline"
    code = sorted((CODE_ROOT / "constitutive").glob("*.py")) + [
        p for m in PIPELINE_CODE for p in ([pipeline / f"{m}.py"] if (pipeline / f"{m}.py").exists()
                                           else sorted((pipeline / m).glob("*.py")))]
    labelled = [(f"dem/{p.name}", p) for p in dem] + [("spec", Path(spec_path)), ("campaign", Path(campaign_path))] + [
        (p.relative_to(CODE_ROOT).as_posix(), p) for p in code]  # labels, not paths: the same in every checkout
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


@dataclass(frozen=True)
class Outcome:
    """A finished `calibrate_preset`: the result, whether the set was written to `out` (it is only
    when it is admissible and runs every campaign test; else `why` says what failed), the report
    written and the inputs digest."""

    result: object
    out: Path
    written: bool
    why: str | None
    admissible: bool
    report_path: Path
    digest: str


def spec_label(spec_path: Path) -> str:
    """The spec as the provenance names it: repo-relative path and short content hash."""
    return f"{rel(spec_path)} (sha256 {hashlib.sha256(Path(spec_path).read_bytes()).hexdigest()[:12]})"


def calibrate_preset(campaign, spec_path, dem_dir, out, jobs: int, command: str, title: str,
                     prior=None) -> Outcome:
    """Calibrate with the spec at `spec_path` on the DEM tables in `dem_dir`; write the report (F's
    stem + _report.md, or + _failed_report.md) and, if the set is admissible and runs every campaign
    test, the set to `out` (F), with `command` and the inputs digest in its header. prior: a
    calibration whose stages this one shares (run.calibrate)."""
    spec_path, dem_dir, out = Path(spec_path), Path(dem_dir), Path(out)
    spec = load_spec(spec_path)
    check_tests(spec, campaign, rel(spec_path))
    digest = inputs_digest(campaign.path, spec_path, dem_dir)
    reference = load_reference(dem_dir, spec.reference_tests)
    starts = dem_starts(campaign, dem_dir)
    result = calibrate(reference, spec, campaign.micro, campaign.path, jobs=jobs,
                       check=lambda p: check_campaign(p, campaign.path, jobs, spec.run_cpu_limit, e0=starts),
                       prior=prior)
    checks = result.checks
    failed = [n for n, (err, _) in checks.items() if err]
    e0 = {t: starts.get(campaign.test(t).specimen.name, campaign.test(t).specimen.e0) for t in spec.calibration_tests}
    ends = admissible.check(result.params, campaign, spec.calibration_tests, e0)
    inadmissible = admissible.verdict(result.params, ends)
    prov = provenance()
    header = dict(prov, title=title, command=command, spec=spec_label(spec_path),
                  final_refine="1 (the driver's default steps)")
    report_path = out.with_name(out.stem + ("_failed_report.md" if failed or inadmissible else "_report.md"))
    atomic_write(report_path, report(result, header) + admissible.section(result.params, ends)
                 + uq_report.sections(out.with_suffix(""), digest))
    why = None
    if inadmissible:   # issue 20: never written as the preset's calibration
        why = f"the calibrated set is not admissible: {inadmissible}"
    elif failed:
        why = f"the calibrated set fails on {', '.join(f'{n} ({checks[n][0][:60]})' for n in failed)}"
    else:
        save_params(result.params, out, header=(
            f"Calibrated on {rel(dem_dir)} by `{command}`\n"
            f"code version {prov['code_version']}, {prov['created_utc']}; spec {spec_label(spec_path)}; "
            f"report: {report_path.name}\n{INPUTS_LINE[2:]}{digest}"))
    return Outcome(result, out, why is None, why, inadmissible is None, report_path, digest)


def main(args) -> int:
    """`phasebench calibrate --preset P [--out F] [--if-stale]`: writes F (default
    data/calibration/P.toml) and F's stem + _report.md beside it; nothing is written if the
    input is bad. The calibrated set must then run every campaign test (check_campaign): if
    one fails, or the set is not admissible (pipeline.admissible: the calibration tests continued
    to J_e 5 must reach an attracting critical state), the report goes to F's stem +
    _failed_report.md, F is not written and the exit is a one-line error. With --if-stale
    nothing is done when F records the digest of the present inputs (`inputs_digest`), or when
    the DEM tables of the calibration tests are not there yet (a campaign in progress: one
    line, exit 0)."""
    campaign = load_campaign(args.campaign)
    campaign.preset(args.preset)
    spec_path = Path(getattr(args, "spec", None) or DEFAULT_SPEC)
    spec = load_spec(spec_path)
    out = Path(args.out) if args.out else ROOT / "data" / "calibration" / f"{args.preset}.toml"
    dem_dir = ROOT / "data" / "dem" / args.preset
    digest = inputs_digest(campaign.path, spec_path, dem_dir)
    if getattr(args, "if_stale", False) and recorded_digest(out) == digest:
        print(f"calibration up to date: {out} (inputs sha256 {digest})", file=sys.stderr)
        return 0
    waits = [t for t in spec.reference_tests if not (dem_dir / f"{t}.csv").exists()]
    if getattr(args, "if_stale", False) and waits:
        print(f"calibration of preset {args.preset} waits for its DEM tables: {', '.join(waits)} not in "
              f"data/dem/{args.preset} yet (the campaign: make dem); nothing written", file=sys.stderr)
        return 0
    jobs = getattr(args, "jobs", None) or min(2, os.cpu_count() or 1)
    done = calibrate_preset(campaign, spec_path, dem_dir, out, jobs, f"phasebench calibrate --preset {args.preset}",
                            f"preset {args.preset}")
    if not done.written:
        raise UserError(f"{done.why}; parameters not written; report: {done.report_path}")
    print(f"calibrated parameters: {out}\nreport: {done.report_path}", file=sys.stderr)
    return 0

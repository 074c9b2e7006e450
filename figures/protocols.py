"""`phasebench protocols --preset P [--data DIR] [--out DIR] [--spec A] [--extended-spec B] [--jobs N]`
(issue 20, item 5): calibrate the paper's protocol (a) and the extended protocol (b) on the DEM
tables in DIR, write each set beside the other (<stem>.toml, <stem>_extended.toml, stem = DIR's
name; a set that is not admissible or fails a campaign test is not written, as by `phasebench
calibrate`), validate each on the tests it holds out, and write <stem>_protocols.json and
<stem>_protocols.md, the latter also as the "protocols" section of each protocol's calibration
report and of <stem>_report.md (the report of the set in force, if an earlier calibration wrote
it). The logic is pipeline.protocols; this module runs the model and the report's metrics
(figures.metrics), so it lives here, as calibration_uq does for the sensitivity and posterior.
"""
from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

from constitutive.params import Params
from figures.metrics import NRMSE_OK, test_metrics
from figures.sources import CAL_ROOT, DEM_ROOT, OPTIONAL_CPU_LIMIT, DriverRunner, scaled
from pipeline import protocols, uq_report
from pipeline.calibrate.cli import calibrate_preset, spec_label
from pipeline.calibrate.spec import DEFAULT_SPEC, check_tests, load_spec
from pipeline.campaign import Campaign, load_campaign, measured_start
from pipeline.errors import UserError
from pipeline.model_run import cpu_limit
from pipeline.tables import provenance, read_table, rel


def validate(campaign: Campaign, preset: str, dem_dir: Path, params: Params, names, runner=None) -> tuple[dict, dict]:
    """({test: {curve: nRMSE}}, {test: error}) of the tests `names` run with `params` as the
    figures run them (the preset's Je_end scale, from the DEM specimens' initial void ratios),
    each within OPTIONAL_CPU_LIMIT s of CPU time; a test without DEM table or whose run fails gets
    an error and no number."""
    campaign = scaled(campaign, campaign.preset(preset).Je_end_scale)
    tables = {n: read_table(dem_dir / f"{n}.csv")[0] for n in campaign.tests if (dem_dir / f"{n}.csv").exists()}
    started, _ = measured_start(campaign, tables)
    runner = runner or DriverRunner()
    metrics, errors = {}, {}
    for n in names:
        if n not in tables:
            errors[n] = f"no DEM table in {rel(dem_dir)}"
            continue
        test = started.test(n)
        try:
            with cpu_limit(OPTIONAL_CPU_LIMIT):
                model = runner(test, params)
        except (ArithmeticError, ValueError, RuntimeError) as exc:
            errors[n] = f"the model run failed ({type(exc).__name__}: {exc})"
            continue
        metrics[n] = test_metrics(test, tables[n], model).nrmse
    return metrics, errors


def inputs(args) -> tuple:
    """(campaign, DEM folder, output folder, {key: spec path}), every input checked before any
    work: the preset, the data folder and the DEM tables both protocols fit, both specs (unknown
    keys, tests the campaign does not have); UserError, one line, otherwise."""
    campaign = load_campaign(args.campaign)
    campaign.preset(args.preset)
    dem_dir = Path(args.data) if args.data else DEM_ROOT / args.preset
    if not dem_dir.is_dir():
        raise UserError(f"{dem_dir}: no such DEM data folder (give --data DIR with the preset's DEM tables)")
    specs = {"a": Path(args.spec or DEFAULT_SPEC), "b": Path(args.extended_spec or protocols.EXTENDED_SPEC)}
    for key, path in specs.items():
        spec = load_spec(path)
        check_tests(spec, campaign, rel(path))
        missing = [t for t in protocols.fitted(spec) if not (dem_dir / f"{t}.csv").exists()]
        if missing:
            raise UserError(f"{rel(dem_dir)}: no DEM table for {', '.join(missing)}, fitted by protocol ({key}) "
                            f"({rel(path)}); nothing written")
    return campaign, dem_dir, Path(args.out) if args.out else CAL_ROOT, specs


def command_line(args, dem_dir: Path, specs: dict) -> str:
    parts = [f"phasebench protocols --preset {args.preset} --data {rel(dem_dir)}"]
    if args.spec:
        parts.append(f"--spec {rel(specs['a'])}")
    if args.extended_spec:
        parts.append(f"--extended-spec {rel(specs['b'])}")
    return " ".join(parts)


def main(args) -> int:
    campaign, dem_dir, cal_dir, specs = inputs(args)
    stem, jobs = dem_dir.name, args.jobs or min(2, os.cpu_count() or 1)
    command = command_line(args, dem_dir, specs)
    cal_dir.mkdir(parents=True, exist_ok=True)
    entries, prior = {}, None
    for key, (what, _) in protocols.PROTOCOLS.items():
        print(f"protocols: ({key}) {what}: calibrating with {rel(specs[key])} ...", file=sys.stderr)
        out = protocols.set_path(cal_dir, stem, key)
        done = calibrate_preset(campaign, specs[key], dem_dir, out, jobs, command,
                                f"{stem}, protocol ({key}), {what}", prior=prior)
        prior = done.result
        print(f"protocols: ({key}) " + (f"set written: {rel(out)}" if done.written else f"no set written: {done.why}"),
              file=sys.stderr)
        spec = load_spec(specs[key])
        metrics, errors = validate(campaign, args.preset, dem_dir, done.result.params,
                                   protocols.held_out(campaign, spec))
        outcome = dict(set=rel(out), written=done.written, admissible=done.admissible, why=done.why,
                       report=rel(done.report_path), inputs_digest=done.digest,
                       set_sha256=hashlib.sha256(out.read_bytes()).hexdigest()[:12] if done.written else None)
        entries[key] = (protocols.protocol_entry(spec, spec_label(specs[key]), campaign, outcome, metrics, errors),
                        done.report_path)
    prov = provenance()
    doc = protocols.document(campaign, {k: e for k, (e, _) in entries.items()}, NRMSE_OK,
                             dict(command=command, code_version=prov["code_version"], created_utc=prov["created_utc"],
                                  data=rel(dem_dir), campaign=rel(campaign.path),
                                  inputs_digest=entries["a"][0]["inputs_digest"]))
    md = cal_dir / f"{stem}_protocols.md"
    protocols.write(doc, protocols.doc_path(cal_dir, stem), md, command)
    preset_report = protocols.set_path(cal_dir, stem, "a").with_name(f"{stem}_report.md")  # the set's report
    for report in dict.fromkeys([r for _, r in entries.values()] + [preset_report]):
        uq_report.attach(report, "protocols", md.read_text())   # no such report: nothing written
    print(f"protocols: {rel(protocols.doc_path(cal_dir, stem))}, {rel(md)} (also in each calibration report)",
          file=sys.stderr)
    return 0

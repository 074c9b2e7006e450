"""pipeline.uq_report: the sensitivity and posterior sections of the calibration report, put in
between markers and put back by `phasebench calibrate` when it rewrites the report."""

import json
import shutil

from test_calibrate import CAMPAIGN

from constitutive.params import Params
from pipeline import calibrate as cal
from pipeline import uq_report
from pipeline.calibrate import cli as cal_cli
from pipeline.calibrate.spec import calibration_tests
from pipeline.cli import main as cli_main
from pipeline.tables import ROOT

COMPRESSION, EXTENSION = calibration_tests()


def test_attach_replaces_its_own_block_and_keeps_the_rest(tmp_path):
    report = tmp_path / "p_report.md"
    assert uq_report.attach(report, "sensitivity", "## S\none\n") is None and not report.exists()
    report.write_text("# report\n\nbody\n")
    uq_report.attach(report, "sensitivity", "## S\none\n")
    uq_report.attach(report, "posterior", "## P\n")
    uq_report.attach(report, "sensitivity", "## S\ntwo\n")
    text = report.read_text()
    assert text.startswith("# report\n\nbody\n") and text.count("## S") == 1 and "two" in text and "one" not in text
    assert text.index("## S") < text.index("## P")


def test_calibrate_puts_the_sections_back_and_marks_stale_ones(tmp_path, monkeypatch):
    """calibrate.main (its report step only: the fit itself is stubbed) writes the report with the
    sections found beside the set; one computed on other inputs says so."""
    dem = tmp_path / "data" / "dem" / "paper"
    dem.mkdir(parents=True)
    for t in (COMPRESSION, EXTENSION):
        for ext in ("csv", "json"):
            shutil.copy(ROOT / "data" / "dem" / "paper-viscel" / f"{t}.{ext}", dem)
    monkeypatch.setattr(cal_cli, "ROOT", tmp_path)

    class Done:
        checks, params = {}, Params(micro=CAMPAIGN.micro)

    monkeypatch.setattr(cal_cli, "calibrate", lambda *a, **k: Done)
    monkeypatch.setattr(cal_cli, "report", lambda result, header: "# the calibration report\n")
    monkeypatch.setattr(cal_cli, "dem_starts", lambda *a: {})
    out = tmp_path / "cal" / "paper.toml"
    out.parent.mkdir()
    digest = cal.inputs_digest(CAMPAIGN.path, cal.DEFAULT_SPEC, dem)
    (out.parent / "paper_sensitivity.md").write_text("## Global sensitivity (Morris)\ncurrent\n")
    (out.parent / "paper_sensitivity.json").write_text(json.dumps({"inputs_digest": digest}))
    (out.parent / "paper_posterior.md").write_text("## Bayesian calibration (emcee)\nold\n")
    (out.parent / "paper_posterior.json").write_text(json.dumps({"inputs_digest": "0000"}))
    assert cli_main(["calibrate", "--preset", "paper", "--out", str(out)]) == 0
    text = (out.parent / "paper_report.md").read_text()
    assert text.startswith("# the calibration report\n")
    sens = text[
        text.index("<!-- phasebench sensitivity: begin -->") : text.index("<!-- phasebench sensitivity: end -->")
    ]
    post = text[text.index("<!-- phasebench posterior: begin -->") : text.index("<!-- phasebench posterior: end -->")]
    assert "current" in sens and "other inputs" not in sens
    assert "old" in post and f"Computed on other inputs (inputs sha256 0000; this calibration: {digest})" in post

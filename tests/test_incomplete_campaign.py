"""`make all` while a preset's DEM campaign is incomplete (issue 19: its tables
land one by one): the calibration waits for its DEM tables and the
report says what it waits for, instead of failing; without --if-stale / --if-calibrated the same
commands still stop with one line."""
import shutil

from pipeline.cli import main as cli_main
from pipeline.tables import ROOT


def test_calibrate_if_stale_waits_for_missing_calibration_tables(tmp_path, capsys):
    out = tmp_path / "tiny.toml"
    assert cli_main(["calibrate", "--preset", "tiny", "--out", str(out), "--if-stale"]) == 0
    assert "waits for its DEM tables: H_0-10_1, H_0-10_5" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []
    assert cli_main(["calibrate", "--preset", "tiny", "--out", str(out)]) == 2      # plain: one-line error
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no DEM table for calibration test" in err[0]


def test_figures_if_calibrated_without_calibration_write_a_status_report(tmp_path, capsys):
    data = tmp_path / "data"
    data.mkdir()
    for ext in ("csv", "json"):                              # one table of the ViscElMat campaign will do
        shutil.copy(ROOT / "data" / "dem" / "paper-viscel" / f"H_0-10_3.{ext}", data)
    (data / "specimens").mkdir()                            # and a committed specimen (its record)
    shutil.copy(ROOT / "data" / "dem" / "paper" / "specimens" / "dense.json", data / "specimens")
    (data / "specimens" / "dense.inputs.json").write_text("{}")
    out = tmp_path / "fig"
    args = ["figures", "--preset", "tiny", "--data", str(data), "--out", str(out),
            "--calibration", str(tmp_path / "none.toml")]
    assert cli_main(args) == 2                             # without the flag: no calibration is an error
    assert not out.exists()
    assert cli_main(args + ["--if-calibrated"]) == 0
    report = (out / "REPORT.md").read_text()
    assert "NO CALIBRATION YET" in report and "calibration tests H_0-10_1, H_0-10_5 are not in" in report
    assert "DEM tables present: 1 of 17 (H_0-10_3)" in report
    assert "Specimens committed: dense (e0 0.6599, target 0.657; eta0 0.0003)." in report
    # fig00 names the steady q/p of both 10/s, 150 kPa tests (paper-viscel's steady table)
    assert "loose (H_0-10_1) and dense (H_0-10_3): q/p 0.419, 0.435 (ViscElMat) against n/a, n/a" in report
    assert (out / "fig00_contact_law.png").stat().st_size > 0
    assert sorted(p.name for p in out.iterdir()) == ["REPORT.md", "fig00_contact_law.png"]

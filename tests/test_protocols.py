"""Two calibration protocols side by side (issue 20, item 5): the extended spec, held-out tests,
the parametric/structural verdicts, the report sections and bad input. The calibrations are
stubbed (constructed outcomes and numbers), the toy model of test_calibrate stands in for the
driver where a fit runs."""
import dataclasses
import hashlib
import json
import math
import shutil
import tomllib

import numpy as np
import pytest

from constitutive.params import Params
from figures import protocols as cmd
from figures import text
from pipeline import protocols as pr
from pipeline.calibrate import (
    Curve,
    Pool,
    Problem,
    calibrate,
    check_tests,
    load_spec,
    spec_from_dict,
    steady_window,
)
from pipeline.calibrate.cli import Outcome
from pipeline.calibrate.run import same_stages
from pipeline.campaign import load_campaign
from pipeline.cli import main as cli_main
from pipeline.errors import UserError
from pipeline.tables import ROOT
from tests.test_calibrate import toy_model, toy_reference, toy_spec

CAMPAIGN = load_campaign()
SPEC_A = load_spec()
SPEC_B = load_spec(pr.EXTENDED_SPEC)
HELD = ("H_0-10_3", "H_0-10_4", "H_0-10_10", "H_0-10_1_CV", "H_0-100_2_CV",
        "C_100-0_7", "C_100-0_8", "C_10-0_6", "C_10-0_9")
VISCEL = ROOT / "data" / "dem" / "paper-viscel"


def test_the_extended_spec_adds_the_sweep_and_the_100_per_s_test_to_the_papers():
    sweep = {t.name for t in CAMPAIGN.in_group("sweep")} - {"H_0-10_10"}  # 15 kPa stays held out
    assert set(pr.fitted(SPEC_A)) == {"H_0-10_1", "H_0-10_5"}
    assert set(pr.fitted(SPEC_B)) == set(pr.fitted(SPEC_A)) | sweep | {"H_0-100_2"}
    assert SPEC_B.calibration_tests == SPEC_A.calibration_tests
    assert SPEC_B.stages == SPEC_A.stages and SPEC_B.start == SPEC_A.start and SPEC_B.bounds == SPEC_A.bounds
    steady = {c.test for c in SPEC_B.joint.curves if c.steady}
    assert steady == {n for n in sweep if n.startswith("S_")}
    assert all(c.label().endswith("[steady window]") for c in SPEC_B.joint.curves if c.steady)


@pytest.mark.parametrize("spec", [SPEC_A, SPEC_B], ids=["a", "b"])
def test_the_held_out_tests_are_the_complement_of_the_fitted_ones(spec):
    held = pr.held_out(CAMPAIGN, spec)
    assert set(held).isdisjoint(pr.fitted(spec))
    assert set(held) | set(pr.fitted(spec)) == set(CAMPAIGN.tests)
    assert set(HELD) <= set(held)   # dense, 30 deg, 15 kPa, constant volume, cooling: held out by both
    assert held == [n for n in CAMPAIGN.tests if n in held]


def test_a_steady_curve_is_compared_on_the_references_steady_window():
    ref = toy_reference()
    curve = Curve("H_0-10_1", "J_s", 0.0, 0.0, steady=True)
    spec = SPEC_A
    with Pool(1) as pool:
        problem = Problem([curve], ("gamma",), Params(), ref, spec, pool, toy_model, None)
    lo, hi = steady_window(ref.tables["H_0-10_1"])
    assert lo > 0.5 and problem.grids[0][0] >= lo - 1e-12 and problem.grids[0][-1] <= hi + 1e-12


V = 0.10


@pytest.mark.parametrize("a, b, a_ok, b_ok, verdict", [
    (0.05, 0.30, True, True, pr.MET),            # (a) meets: no miss
    (0.20, 0.08, True, True, pr.PARAMETRIC),     # (b) fixes it
    (0.20, 0.15, True, True, pr.STRUCTURAL),     # neither admissible set meets it
    (None, 0.15, True, True, pr.STRUCTURAL),     # a failed run is a miss
    (0.20, None, True, True, pr.STRUCTURAL),
    (0.05, 0.30, False, True, pr.STRUCTURAL),    # (a)'s number counts only for an admissible set
    (0.05, 0.08, False, True, pr.PARAMETRIC),
    (0.20, 0.08, True, False, pr.STRUCTURAL),    # an inadmissible (b) fixes nothing
    (0.05, 0.05, False, False, pr.UNDECIDED),    # no admissible set at all
    (0.10, 0.50, True, True, pr.MET),            # the threshold itself meets it
    (math.nan, 0.05, True, True, pr.PARAMETRIC),
])
def test_classify_on_constructed_numbers(a, b, a_ok, b_ok, verdict):
    assert pr.classify(a, b, a_ok, b_ok, V) == verdict


def outcome(key, written=True, admissible=True, why=None):
    return dict(set=f"data/calibration/x{pr.PROTOCOLS[key][1]}.toml", written=written, admissible=admissible,
                why=why, report=f"data/calibration/x{pr.PROTOCOLS[key][1]}_report.md", inputs_digest="d" + key,
                set_sha256="s" + key if written else None)


def constructed_doc(with_b=True, b_admissible=True):
    """(a) misses H_0-10_3 J_s (0.2), (b) fixes it (0.05); both miss H_0-10_4 e (0.4, 0.3)."""
    def numbers(spec, fixed):
        return {t: {"J_s": 0.05, "e": 0.05, "chi_xx": 0.05} | fixed.get(t, {}) for t in pr.held_out(CAMPAIGN, spec)}

    entries = {"a": pr.protocol_entry(SPEC_A, "data/calibration/stages.toml", CAMPAIGN, outcome("a"),
                                      numbers(SPEC_A, {"H_0-10_3": {"J_s": 0.2}, "H_0-10_4": {"e": 0.4}}),
                                      {"C_10-0_9": "the model run failed (RuntimeError: x)"})}
    entries["a"]["nrmse"]["C_10-0_9"] = {c: None for c in ("J_s", "e", "chi_xx")}
    if with_b:
        entries["b"] = pr.protocol_entry(SPEC_B, "data/calibration/stages_extended.toml", CAMPAIGN,
                                         outcome("b", written=b_admissible, admissible=b_admissible,
                                                 why=None if b_admissible else "not admissible: S < 0"),
                                         numbers(SPEC_B, {"H_0-10_4": {"e": 0.3}}), {})
    return pr.document(CAMPAIGN, entries, V, dict(command="phasebench protocols --preset paper --data d",
                                                  code_version="v", created_utc="t", data="d", campaign="c",
                                                  inputs_digest="da"))


def test_the_comparison_and_its_markdown_give_each_verdict_with_its_numbers():
    doc = constructed_doc()
    rows = {(t, c): v for t, c, _, _, v in pr.comparison(doc)}
    assert {t for t, _ in rows} == set(HELD)
    assert rows[("H_0-10_3", "J_s")] == pr.PARAMETRIC and rows[("H_0-10_4", "e")] == pr.STRUCTURAL
    assert rows[("C_10-0_9", "J_s")] == pr.PARAMETRIC   # (a)'s run failed, (b) meets it
    md = pr.markdown(doc, "HOW")
    assert "### Protocol (a)" in md and "### Protocol (b)" in md
    assert "| H_0-100_2 (fitted by the other protocol) |" in md   # held out by (a) only, flagged
    assert "| H_0-10_3 | J_s-J_e | **20.0%** | 5.0% | parametric |" in md
    assert "| H_0-10_4 | e-J_e | **40.0%** | **30.0%** | structural |" in md
    assert "Parametric (the extended protocol brings them under the threshold): H_0-10_3 J_s-J_e 20.0% -> 5.0%" in md
    assert "Limits of 'structural'" in md and "C_10-0_9: the model run failed" in md


def test_an_inadmissible_extended_set_decides_nothing_in_its_favour():
    rows = {(t, c): v for t, c, _, _, v in pr.comparison(constructed_doc(b_admissible=False))}
    assert rows[("H_0-10_3", "J_s")] == pr.STRUCTURAL and rows[("H_0-10_3", "e")] == pr.MET
    md = pr.markdown(constructed_doc(b_admissible=False), "HOW")
    assert "**no set written** (not admissible: S < 0)" in md and "count for no verdict" in md
    # the numbers with the admissibility condition waived, beside the verdict, marked as such
    assert "| H_0-10_3 | J_s-J_e | **20.0%** | 5.0% | structural | parametric |" in md
    assert "Parametric, admissibility waived (the extended protocol brings them under the threshold): H_0-10_3" in md


def test_with_both_sets_admissible_no_waived_column_is_given():
    md = pr.markdown(constructed_doc(), "HOW")
    assert "admissibility waived" not in md and "| test | curve | (a) | (b) | verdict |\n" in md


def test_without_protocol_b_the_section_says_so_and_how_to_make_it():
    md = pr.markdown(constructed_doc(with_b=False), "HOW")
    assert pr.comparison(constructed_doc(with_b=False)) == []
    assert "Not computed: no set of protocol (b). Make it with `HOW`" in md
    assert "Protocol (b) is missing, so no miss can be called parametric or structural yet: run `HOW`" in md


def test_the_figures_report_section_with_and_without_the_protocols_file(tmp_path):
    cal = tmp_path / "x.toml"
    cal.write_text("# a set\n")
    sec = text.protocols_section(cal, "paper", VISCEL)
    assert sec.startswith("## Protocols") and "no `x_protocols.json`" in sec
    assert "phasebench protocols --preset paper --data data/dem/paper-viscel" in sec
    doc = constructed_doc()
    doc["protocols"]["a"]["set_sha256"] = hashlib.sha256(cal.read_bytes()).hexdigest()[:12]
    pr.doc_path(tmp_path, "x").write_text(json.dumps(doc))
    sec = text.protocols_section(cal, "paper", VISCEL)
    assert "The extended set" in sec and "is missing" in sec     # x_extended.toml absent
    assert "| H_0-10_3 | J_s-J_e | **20.0%** | 5.0% | parametric |" in sec and "not those of" not in sec
    pr.set_path(tmp_path, "x", "b").write_text("# b\n")
    cal.write_text("# another set\n")
    sec = text.protocols_section(cal, "paper", VISCEL)
    assert "is missing" not in sec and "These numbers are not those of" in sec


def test_stages_of_a_prior_calibration_are_reused_when_they_are_the_same_fits():
    spec = spec_from_dict(toy_spec(max_nfev=2, n_points=8))
    spec = dataclasses.replace(spec, stages=spec.stages[:1], joint=None)
    ref = toy_reference()
    first = calibrate(ref, spec, Params().micro, simulate=toy_model, progress=False)
    assert same_stages(first, spec, ref)
    other = dataclasses.replace(spec, start=dict(spec.start, E=4.0e8))
    assert not same_stages(first, other, ref)
    changed = dataclasses.replace(ref, tables={t: dict(tb, J_s=np.asarray(tb["J_s"]) * 1.01)
                                               for t, tb in ref.tables.items()})
    assert not same_stages(first, spec, changed)
    again = calibrate(ref, spec, Params().micro, simulate=toy_model, progress=False, prior=first)
    assert again.stages == first.stages and again.params == first.params and again.runs == 2  # the final fit only


# --- the command ----------------------------------------------------------------------------------

def data_folder(tmp_path, tests):
    dem = tmp_path / "viscel"
    dem.mkdir()
    for t in tests:
        for ext in ("csv", "json"):
            shutil.copy(VISCEL / f"{t}.{ext}", dem)
    return dem


@pytest.mark.parametrize("a_ok", [True, False])
def test_the_command_writes_both_sets_the_protocols_file_and_the_report_sections(tmp_path, monkeypatch, a_ok):
    """calibrate_preset and the validation stubbed: (a) written or not, (b) not admissible; the
    protocols file names both, its section lands in every report (the earlier set's too), the
    verdicts follow the numbers."""
    dem = data_folder(tmp_path, pr.fitted(SPEC_B))
    out = tmp_path / "cal"
    calls = []

    def fake_calibrate(campaign, spec_path, dem_dir, path, jobs, command, title, prior=None):
        calls.append((spec_path.name, path.name, prior))
        ok = a_ok and path.name == "viscel.toml"
        report = path.with_name(path.stem + ("_report.md" if ok else "_failed_report.md"))
        report.write_text("# report\n")
        if ok:
            path.write_text("# set\n")
        return Outcome(result=type("R", (), {"params": Params()})(), out=path, written=ok, admissible=ok,
                       why=None if ok else "the calibrated set is not admissible: S < 0", report_path=report,
                       digest="d")

    monkeypatch.setattr(cmd, "calibrate_preset", fake_calibrate)
    monkeypatch.setattr(cmd, "validate", lambda c, p, d, params, names: ({n: {"J_s": 0.2, "e": 0.05, "chi_xx": 0.05}
                                                                          for n in names}, {}))
    out.mkdir()
    (out / "viscel_report.md").write_text("# the report of an earlier set\n")
    assert cli_main(["protocols", "--preset", "paper", "--data", str(dem), "--out", str(out), "--jobs", "1"]) == 0
    assert [c[:2] for c in calls] == [("stages.toml", "viscel.toml"), ("stages_extended.toml", "viscel_extended.toml")]
    assert calls[0][2] is None and calls[1][2] is not None     # (b) gets (a)'s calibration as its prior
    doc = json.loads((out / "viscel_protocols.json").read_text())
    assert doc["protocols"]["a"]["written"] == a_ok and not doc["protocols"]["b"]["written"]
    assert doc["protocols"]["b"]["held_out"] == pr.held_out(CAMPAIGN, SPEC_B)
    assert doc["command"].startswith("phasebench protocols --preset paper --data ") and doc["code_version"]
    verdict = pr.STRUCTURAL if a_ok else pr.UNDECIDED
    assert all(v == verdict for t, c, a, b, v in pr.comparison(doc) if c == "J_s")
    earlier = (out / "viscel_report.md").read_text()
    assert earlier.startswith("# report\n" if a_ok else "# the report of an earlier set\n")
    reports = ["viscel_report.md", "viscel_extended_failed_report.md"] + ([] if a_ok else ["viscel_failed_report.md"])
    for report in reports:
        body = (out / report).read_text()
        assert "<!-- phasebench protocols: begin -->" in body and "## Protocols" in body
    assert not (out / "viscel_extended.toml").exists() and (out / "viscel.toml").exists() == a_ok


def write_spec(path, data):
    import tomli_w
    path.write_text(tomli_w.dumps(data))
    return path


@pytest.mark.parametrize("case, message", [
    ("unknown key", "unknown key(s) colour"),
    ("unknown test", "names test 'H_0-99_9', not a campaign test"),
    ("missing data", "no such DEM data folder"),
    ("missing table", "no DEM table for S_3_150kPa, fitted by protocol (b)"),
])
def test_bad_input_is_one_line_exit_2_and_nothing_written(tmp_path, capsys, case, message):
    dem = data_folder(tmp_path, [t for t in pr.fitted(SPEC_B) if t != "S_3_150kPa" or case != "missing table"])
    with open(pr.EXTENDED_SPEC, "rb") as fh:
        data = tomllib.load(fh)
    if case == "unknown key":
        data["settings"]["colour"] = 1
    if case == "unknown test":
        data["joint"]["curves"][0]["test"] = "H_0-99_9"
    spec = write_spec(tmp_path / "ext.toml", data)
    out = tmp_path / "cal"
    args = ["protocols", "--preset", "paper", "--data", str(tmp_path / "nowhere" if case == "missing data" else dem),
            "--out", str(out), "--extended-spec", str(spec)]
    assert cli_main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not out.exists()


def test_check_tests_names_the_stage_and_the_test():
    spec = dataclasses.replace(SPEC_A, compression="H_9")
    with pytest.raises(UserError, match="tests.compression = 'H_9' is not a campaign test"):
        check_tests(spec, CAMPAIGN)

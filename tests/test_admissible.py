"""Issue 20, admissible sets: the calibration tests' programs continued to J_e = 5 end at Psi ~ 0
and eta_qs = M_cs(alpha) within 1% for a set whose critical state attracts, and not for one whose
critical state repels (the calibration of the ViscElMat campaign: eta_qs/M_cs = 2.0 at J_e 5)."""
import dataclasses
import shutil

import pytest

from constitutive.params import Params, load_params
from pipeline import admissible as adm
from pipeline.campaign import load_campaign
from pipeline.tables import ROOT

CAMPAIGN = load_campaign()
TESTS = ("H_0-10_1", "H_0-10_5")


def test_table_3_reaches_an_attracting_critical_state():
    p = Params()
    ends = adm.check(p, CAMPAIGN, TESTS)
    assert [e.test for e in ends] == list(TESTS) and all(e.Je == pytest.approx(adm.JE_END) for e in ends)
    assert all(e.ok for e in ends), [e.describe() for e in ends]
    assert adm.verdict(p, ends) is None
    assert adm.stability_margin(p) > 0.0


def test_the_viscelmat_calibration_is_rejected():
    p = load_params(ROOT / "data" / "calibration" / "paper-viscel.toml")
    ends = adm.check(p, CAMPAIGN, TESTS)
    assert not any(e.ok for e in ends)
    assert all(e.eta_ratio > 1.5 for e in ends)            # eta_qs stays near twice M_cs(alpha)
    why = adm.verdict(p, ends)
    assert why.startswith("the critical state does not attract (S = ") and "<= 0" in why
    assert all(t in why for t in TESTS)
    assert adm.stability_margin(p) < 0.0


def test_a_repelling_xi_psi_fails_the_run_check_too():
    """Table 3 with xi_psi = -3.4 (S = -2.52): the run check, not only the sign, rejects it."""
    q = dataclasses.replace(Params().quasi_static, xi_psi=-3.4)
    p = dataclasses.replace(Params(), quasi_static=q)
    assert adm.stability_margin(p) < 0.0
    end = adm.check(p, CAMPAIGN, TESTS[:1])[0]
    assert not end.ok and abs(end.eta_ratio - 1.0) > adm.ETA_TOL


def test_an_attracting_set_that_is_too_slow_is_said_to_be_not_reached():
    """Table 3 with xi_psi = 0.05 and theta_psi = 0 (S = 0.05 > 0): the critical state attracts, too
    slowly to be reached by J_e 5 (eta_qs/M_cs 1.09 there); the verdict says so, not "does not attract"."""
    q = dataclasses.replace(Params().quasi_static, xi_psi=0.05, theta_psi=0.0)
    p = dataclasses.replace(Params(), quasi_static=q)
    assert adm.stability_margin(p) == pytest.approx(0.05)
    ends = adm.check(p, CAMPAIGN, TESTS[:1])
    assert not ends[0].ok and ends[0].eta_ratio > 1.05
    why = adm.verdict(p, ends)
    assert why.startswith("the critical state is not reached by J_e 5 (S = ") and "> 0" in why and "H_0-10_1" in why


@pytest.mark.parametrize("xi_psi, written", [(3.4, True), (-3.4, False)])
def test_calibrate_never_writes_an_inadmissible_set(tmp_path, monkeypatch, capsys, xi_psi, written):
    """calibrate (its fit stubbed to return Table 3, or Table 3 with a repelling xi_psi) writes the
    set only if admissible; otherwise the report is the _failed_report.md, with the reason."""
    from pipeline.calibrate import cli as cal_cli
    from pipeline.calibrate.spec import calibration_tests
    from pipeline.cli import main as cli_main

    dem = tmp_path / "data" / "dem" / "paper"
    dem.mkdir(parents=True)
    for t in calibration_tests():
        for ext in ("csv", "json"):
            shutil.copy(ROOT / "data" / "dem" / "paper-viscel" / f"{t}.{ext}", dem)
    monkeypatch.setattr(cal_cli, "ROOT", tmp_path)
    q = dataclasses.replace(Params().quasi_static, xi_psi=xi_psi)

    class Done:
        checks, params = {}, dataclasses.replace(Params(micro=CAMPAIGN.micro), quasi_static=q)

    monkeypatch.setattr(cal_cli, "calibrate", lambda *a, **k: Done)
    monkeypatch.setattr(cal_cli, "report", lambda result, header: "# the calibration report\n")
    out = tmp_path / "cal" / "paper.toml"
    out.parent.mkdir()
    rc = cli_main(["calibrate", "--preset", "paper", "--out", str(out)])
    assert (rc == 0) == written and out.exists() == written
    report = out.with_name("paper_report.md" if written else "paper_failed_report.md").read_text()
    assert "## Admissibility (critical state)" in report
    assert ("**admissible**" in report) == written
    if not written:
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "not admissible" in err[0] and "parameters not written" in err[0]

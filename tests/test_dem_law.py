"""The DEM contact law (issue 19, Appendix A, ERRATA A4/A5), on two spheres in YADE for real
(-j1): periodic invariance in a deforming cell and the restitution of a binary collision, for
the project's own material and engines (dem/yade_scripts/common.py), with YADE's ViscElMat law as
the control the invariance check must reject (dem/README "Contact law")."""
import json
import math
import shutil
from pathlib import Path

import pytest

from pipeline.campaign import load_campaign
from pipeline.dem_run import LAWCHECK_DIR, lawcheck

ROOT = Path(__file__).resolve().parent.parent
CAMPAIGN = load_campaign(ROOT / "campaign.toml")
pytestmark = [pytest.mark.dem,
              pytest.mark.skipif(shutil.which("yade") is None, reason="YADE not installed (make setup)")]


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    return lawcheck(CAMPAIGN, "project", tmp_path_factory.mktemp("law") / "project.json")


@pytest.fixture(scope="module")
def viscel(tmp_path_factory):
    return lawcheck(CAMPAIGN, "ViscElMat", tmp_path_factory.mktemp("law") / "ViscElMat.json")


def test_the_project_law_is_periodic_invariant(project):
    """(a) A contact across the boundary gets the forces of the same contact inside the cell
    while the cell deforms (velGrad = diag(-20, 10, 10) 1/s): equal to 1e-9 relative."""
    inv = project["invariance"]
    assert inv["mismatch"] < 1e-9
    assert math.hypot(*inv["inside"][1]) > 0.0          # the affine field does shear the contact


def test_the_check_rejects_ViscElMat(viscel):
    """(a) The same check on YADE's ViscElMat law (that of the paper-viscel tables): the contact across the
    boundary gets a shear force about 15 times that inside, of the opposite sign."""
    inv = viscel["invariance"]
    assert inv["mismatch"] > 1.0
    assert inv["inside"][1][0] * inv["across"][1][0] < 0.0


def test_a_binary_collision_restitutes_eps_n(project):
    """(b) A head-on collision at 0.2 m/s: restitution 0.900 +- 0.005 (Table 1's eps_n), inside
    the cell and across the boundary (the dashpot's betan from common.damping_ratio)."""
    for where in ("inside", "across"):
        assert project["collision"][where] == pytest.approx(CAMPAIGN.micro.eps_n, abs=5e-3)


def test_the_contact_record_is_read_from_the_physics(project):
    """(c) kn, ks, cn and mu are read from a contact's physics after a step and agree with
    Table A1: kn = E_p R (ERRATA A5), ks = 0.3 kn (A4), cn = betan 2 sqrt(m* kn), mu = mu_p."""
    c, m = project["contact"], CAMPAIGN.micro
    assert c["law"] == ("FrictViscoMat/Ip2_FrictViscoMat_FrictViscoMat_FrictViscoPhys/"
                        "Law2_ScGeom_FrictViscoPhys_CundallStrackVisco")
    assert c["kn"] == pytest.approx(m.E_p * 0.5 * m.d, rel=1e-12)
    assert c["ks"] == pytest.approx(CAMPAIGN.dem.kt_kn * c["kn"], rel=1e-12)
    mass = m.rho_p * math.pi * m.d ** 3 / 6.0
    beta = -math.log(m.eps_n) / math.sqrt(math.pi ** 2 + math.log(m.eps_n) ** 2)
    assert c["cn"] == pytest.approx(beta * 2.0 * math.sqrt(0.5 * mass * c["kn"]), rel=1e-9)
    assert c["mu"] == pytest.approx(m.mu_p, rel=1e-12)


def test_the_committed_law_check_is_current(project, viscel):
    """data/dem/lawcheck/*.json (`phasebench dem lawcheck`, read by figures/contact_law.py) is what
    the present scripts give, number for number (-j1)."""
    for law, fresh in (("project", project), ("ViscElMat", viscel)):
        assert json.loads((LAWCHECK_DIR / f"{law}.json").read_text()) == fresh

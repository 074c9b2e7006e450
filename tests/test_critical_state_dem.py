"""Issue 20, item 2: gamma, e_cc and e_ce from the DEM's steady states (Section 4), and the
calibration's [critical] spec that takes them from there."""
import math
import tomllib

import pandas as pd
import pytest

from constitutive import critical_state as cs
from constitutive.params import Params
from pipeline import calibrate as cal
from pipeline import critical_state_dem as csd
from pipeline import protocols as pr
from pipeline.calibrate import critical
from pipeline.campaign import load_campaign
from pipeline.curveset import base_params, calibration_params
from pipeline.errors import UserError
from pipeline.tables import ROOT, read_records

MICRO = load_campaign().micro


def test_gamma_inverts_Eq_36():
    assert csd.gamma_from_M(cs.M_cs(0.0, 3.185)) == pytest.approx(3.185, rel=1e-10)   # M_cs(0) = 0.557
    with pytest.raises(ValueError, match="outside Eq. 36's range"):
        csd.gamma_from_M(3.5)


def test_the_viscelmat_steady_states():
    """The ViscElMat campaign: six steady drained compression points at I <= 0.01 (H_0-10_1 is not
    steady by the criterion there, so it is not used), no steady extension point (H_0-10_5)."""
    rec = read_records(ROOT / "data" / "dem" / "paper-viscel" / "steady.csv")[0]
    c = csd.from_steady(rec, MICRO)
    assert sorted(c.used["compression"]) == ["H_0-10_10", "H_0-10_3", "S_10_500kPa", "S_10_50kPa", "S_30_150kPa",
                                             "S_3_150kPa"]
    assert c.e_ce is None and "alpha = 60 deg" in c.missing["extension"]
    assert cs.M_cs(0.0, c.gamma) == pytest.approx(c.M_cs0, rel=1e-9)
    assert 0.40 < c.M_cs0 < 0.46 and 0.65 < c.e_cc < 0.67   # the points span eta 0.43-0.46, e 0.661-0.670


def test_one_point_per_mode_gives_its_own_values():
    """With one steady point each, e_c = e + 2 I1/(3 a E_p) (Eq. 22 at Psi = 0) and M_cs(0) = eta."""
    rec = pd.DataFrame({"test": ["C", "E", "F"], "control": ["drained"] * 3, "lode_deg": [0.0, 60.0, 0.0],
                        "steady": [1.0, 1.0, 1.0],
           "I": [0.002, 0.002, 0.05], "e": [0.70, 0.72, 0.80], "eta": [0.60, 0.50, 0.9], "I1": [150e3, 150e3, 150e3]})
    c = csd.from_steady(rec, MICRO)
    shift = 2.0 * 150e3 / (3.0 * cs.a(MICRO.mu_p) * MICRO.E_p)
    assert (c.e_cc, c.e_ce, c.M_cs0) == (pytest.approx(0.70 + shift), pytest.approx(0.72 + shift), 0.60)
    assert c.used == {"compression": ["C"], "extension": ["E"]}          # F is past I_QS
    assert math.isfinite(c.gamma) and c.gamma > 3.0


# ---------------------------------------------------------------------------------------------
# Wired into the calibration: the spec's [critical] (pipeline.calibrate.critical)

def _spec_data() -> dict:
    with open(cal.DEFAULT_SPEC, "rb") as fh:
        return tomllib.load(fh)


def test_the_repo_specs_take_gamma_from_the_steady_states_and_fit_it_nowhere():
    for path in (cal.DEFAULT_SPEC, pr.EXTENDED_SPEC):
        spec = cal.load_spec(path)
        assert spec.critical.source == "steady" and spec.critical.fixed == ("gamma",)
        assert set(spec.calibration_tests) <= set(spec.critical.tests) <= set(spec.reference_tests)
        assert all("gamma" not in st.params for st in spec.stages + (spec.joint,))
    assert "gamma" not in calibration_params(cal.load_spec())   # nor do the sensitivity and posterior sample it


def test_critical_spec_errors_are_one_line():
    data = _spec_data()
    data["stages"][2]["params"].append("gamma")
    with pytest.raises(UserError, match="gamma is set by the critical states"):
        cal.spec_from_dict(data)
    for table, match in (({"source": "dem"}, "allowed: steady, ends"),
                         ({"source": "ends", "tests": ["H_0-10_1"]}, "only with source"),
                         ({"source": "steady"}, "a list of distinct test names"),
                         ({"source": "steady", "tests": ["H_0-10_1", "H_0-10_1"]}, "distinct"),
                         ({"source": "steady", "tests": ["H_0-10_1"], "I_max": 0.1}, "unknown key")):
        data = _spec_data()
        data["critical"] = table
        with pytest.raises(UserError, match=match):
            cal.spec_from_dict(data)
    data = _spec_data()
    del data["critical"]
    with pytest.raises(UserError, match="missing key"):
        cal.spec_from_dict(data)
    for name, match in (("H_0-10_1_CV", "not a drained heating test"), ("H_9", "not a campaign test")):
        data = _spec_data()
        data["critical"]["tests"].append(name)
        with pytest.raises(UserError, match=match):
            cal.check_tests(cal.spec_from_dict(data), load_campaign())


def test_a_calibration_test_that_is_not_steady_gives_no_critical_state():
    """The ViscElMat H_0-10_1 is not steady at J_e 1 (e drifts by 0.0088 over the last 0.2): source
    "steady" refuses it (one line naming the tests and their states), where source "ends" reads
    the end windows anyway."""
    spec = cal.load_spec()
    ref = cal.load_reference(ROOT / "data" / "dem" / "paper-viscel", spec.reference_tests)
    with pytest.raises(UserError, match=r"\(compression\).*H_0-10_1: not steady.*H_0-10_5: steady"):
        critical.derive(ref, spec, load_campaign(), MICRO)
    data = _spec_data()
    data["critical"] = {"source": "ends"}
    ends = critical.derive(ref, cal.spec_from_dict(data), load_campaign(), MICRO)
    assert ends.gamma is None and list(ends.points["steady"]) == [0.0, 0.0]
    assert ends.e_cc == pytest.approx(cal.critical_void_ratio(*ref.steady["H_0-10_1"][:2], MICRO))


def test_a_critical_state_is_steady_in_stress_and_volume_whatever_T_does():
    """csd.CRITICAL_QUANTITIES: the ViscElMat H_0-10_5 has J_s and e steady over its last window
    but T not (the full criterion of the phase diagram refuses it). As a critical state (the limit
    for T -> 0, Section 3.2) it counts, and gives e_ce; under the full criterion it would not."""
    from pipeline.postprocess import detect_steady

    ref = cal.load_reference(ROOT / "data" / "dem" / "paper-viscel", ("H_0-10_5",))
    cols = ref.tables["H_0-10_5"]
    full, crit = detect_steady(cols), detect_steady(cols, quantities=csd.CRITICAL_QUANTITIES)
    assert not full.steady and crit.steady
    assert full.trend["T"] > 0.15 or full.scatter["T"] > 0.5       # what fails is T alone
    rec = csd.steady_records({"H_0-10_5": cols}, load_campaign(), MICRO)
    assert list(rec["steady"]) == [1.0]
    assert csd.from_steady(rec, MICRO).e_ce == pytest.approx(
        cs.Psi(crit.means["e"], 0.0, crit.means["I1"], cs.a(MICRO.mu_p), MICRO.E_p), rel=1e-12)
    with pytest.raises(ValueError, match="must be some of"):
        detect_steady(cols, quantities=("J_s", "Z"))


@pytest.fixture(scope="module")
def synthetic():
    """Table 3's model as the DEM: H_0-10_1 and H_0-10_5 to J_e 1 (the model reaches critical state)."""
    return cal.synthetic_reference(Params(micro=MICRO), ("H_0-10_1", "H_0-10_5"), refine=1.0)


def test_the_steady_states_of_the_model_give_back_its_gamma_and_critical_void_ratios(synthetic):
    """Run on the model's own tables, the derivation returns Table 3's gamma (M_cs(0) = 0.557,
    Eq. 36) and e_cc, e_ce within what the collisional stress and the steady window leave (here
    gamma 3.18516, e_cc 0.69012, e_ce 0.70510). Under "ends" gamma would be left to a stage."""
    spec = cal.load_spec()
    c = critical.derive(synthetic, spec, load_campaign(), MICRO)
    assert list(c.points["steady"]) == [1.0, 1.0] and list(c.points["used"]) == [True, True]
    assert c.M_cs0 == pytest.approx(cs.M_cs(0.0, 3.185), rel=1e-3)
    assert c.gamma == pytest.approx(3.185, rel=1e-3)
    true = Params().collisional
    assert (c.e_cc, c.e_ce) == (pytest.approx(true.e_cc, abs=3e-4), pytest.approx(true.e_ce, abs=3e-4))
    base = base_params(synthetic, spec, load_campaign(), dict(spec.start, gamma=5.0))
    assert base.quasi_static.gamma == c.gamma and base.collisional.e_cc == c.e_cc   # the start's gamma is replaced


def test_points_at_the_same_inertial_number_give_their_mean_not_a_line():
    """The loose and the dense test at 10/s have the same I to 1e-5: a line through them would
    extrapolate noise to I = 0, so the value is their mean (a line only across a factor I_SPAN in I)."""
    rec = pd.DataFrame({"test": ["L", "D", "X"], "control": ["drained"] * 3, "lode_deg": [0.0, 0.0, 60.0],
                        "steady": [1.0, 1.0, 1.0], "I": [0.0022803, 0.0022804, 0.002],
                        "e": [0.6797, 0.6806, 0.69], "eta": [0.710, 0.722, 0.58], "I1": [150e3] * 3})
    c = csd.from_steady(rec, MICRO)
    assert c.M_cs0 == pytest.approx(0.716) and c.used["compression"] == ["L", "D"]
    shift = 2.0 * 150e3 / (3.0 * cs.a(MICRO.mu_p) * MICRO.E_p)
    assert c.e_cc == pytest.approx(0.68015 + shift)

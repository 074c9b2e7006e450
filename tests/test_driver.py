"""The element-test driver: J_e-dot programs (Eqs. 37, 38), control accuracy in every phase
(I1 within 0.1 %, alpha within 0.1 deg, |tr eps| < 1e-6, J_e-dot within 0.1 %), a
component-controlled test, and the table schema."""

import math
from pathlib import Path

import numpy as np
import pytest

from constitutive import driver as dr
from constitutive import model as mdl
from constitutive.params import Params
from pipeline.model_run import control_accuracy
from pipeline.tables import COLUMNS, MODEL_COLUMNS

P = Params()


def test_rate_programs_follow_Eqs_37_38():
    h = dr.RateProgram.heating(10.0, 1e6)
    assert h.rate(0.0) == 0.0 and h.rate(5e-6) == pytest.approx(5.0) and h.rate(1.0) == 10.0
    assert h.increment(0.0, 2e-5) == pytest.approx(0.5 * 10.0 * 1e-5 + 10.0 * 1e-5)
    c = dr.RateProgram.cooling(100.0, 1e4)
    assert c.rate(0.005) == pytest.approx(50.0) and c.rate(0.02) == 0.0
    assert c.increment(0.0, 1.0) == pytest.approx(0.5 * 100.0 * 0.01)
    with pytest.raises(ValueError):
        dr.RateProgram(((0.0, 1.0), (0.0, 2.0)))


def _check_control(res, drained=True):
    """Issue 2, item 2: I1 within 0.1% and alpha within 0.1 deg (drained), |tr eps| < 1e-6
    (constant volume), J_e-dot within 0.1% of Eq. 37/38 (pipeline.model_run.control_accuracy)."""
    acc = control_accuracy(res)
    assert acc["Je_dot_rel_max"] < 1e-3
    assert acc["alpha_deg_max"] < 0.1
    if drained:
        assert acc["I1_rel_max"] < 1e-3
    else:
        assert acc["tr_eps_max"] < 1e-6


def test_cooling_follows_eq38_to_rest():
    """The step that ends on Eq. 38's knot carries a round-off remainder of the ramp (~1e-29 /s
    programmed) and is rightly solved as rest: the J_e-dot check must not count it as a 100%
    error, and every other step follows the ramp within 0.1%."""
    from pipeline.campaign import load_campaign
    from pipeline.model_run import run_test

    res = run_test(load_campaign().test("C_10-0_6"), P)
    _check_control(res)
    s = res.steps
    assert np.any((s.Je_dot_program > 0) & (s.Je_dot_program < 1e-20)), "no round-off step: the case is not exercised"


@pytest.mark.parametrize("lode_deg", [0.0, 30.0, 60.0])
def test_drained_heating_holds_I1_and_the_Lode_angle(lode_deg):
    res = dr.run_heating(P, 0.727, 150e3, lode_deg, "drained", 10.0, 1e6, 0.02)
    _check_control(res)
    tb = res.table
    assert tb["J_e"][-1] >= 0.02 * (1 - 1e-9)
    assert np.all(np.abs(tb["I1"] / 150e3 - 1.0) < 1e-3)
    assert np.all(np.abs(tb["alpha_sigma"][5:] - lode_deg) < 0.1)
    assert res.stats["fallbacks"] == 0


def test_constant_volume_heating_keeps_the_volume():
    res = dr.run_heating(P, 0.727, 150e3, 0.0, "constant_volume", 100.0, 1e6, 0.01)
    _check_control(res, drained=False)
    assert np.all(np.abs(res.table["e"] - 0.727) < 1e-6 * 1.727)


def test_cooling_starts_from_the_heating_end_and_ends_at_rest():
    heat = dr.run_heating(P, 0.727, 150e3, 0.0, "drained", 100.0, 1e6, 0.02)
    cool = dr.run_cooling(P, heat, 1e6, 0.002)
    _check_control(cool)
    tb = cool.table
    assert tb["t"][0] == 0.0 and tb["t"][-1] == pytest.approx(1e-4 + 0.002)
    np.testing.assert_allclose(tb["eps_x"][0], heat.table["eps_x"][-1])
    assert tb["Je_dot"][-1] == 0.0
    assert tb["T"][-1] < 1e-6 * heat.table["T"][-1]  # agitation decayed
    assert np.nanmax(cool.steps.I1_err) < 1e-3


def test_component_control_triaxial():
    """Strain-controlled x, stress-controlled y and z (the classical triaxial test)."""
    st = mdl.initial_state(P, 0.727, 150e3)
    rate = 1.0
    ctl = dr.Control((dr.StrainRate(0, rate), dr.StressComponent(1, 50e3, 50e3), dr.StressComponent(2, 50e3, 50e3)),
                     (dr.StrainRate(0, 0.0), dr.StressComponent(1, 50e3, 50e3), dr.StressComponent(2, 50e3, 50e3)))
    prog = dr.RateProgram(((0.0, rate),))  # only used to size the steps here
    res = dr.run(P, st, prog, ctl, t_end=0.005)
    tb = res.table
    np.testing.assert_allclose(tb["sig_y"], 50e3, rtol=1e-6)
    np.testing.assert_allclose(tb["sig_z"], 50e3, rtol=1e-6)
    np.testing.assert_allclose(tb["eps_x"], rate * tb["t"], rtol=1e-9, atol=1e-15)
    assert tb["sig_x"][-1] > 60e3


def test_table_has_the_design_schema():
    res = dr.run_heating(P, 0.727, 150e3, 0.0, "drained", 10.0, 1e6, 0.002)
    tb = res.table
    expected = set(COLUMNS + MODEL_COLUMNS) - set()
    assert expected <= set(tb)
    n = len(tb["t"])
    assert all(len(v) == n for v in tb.values())
    np.testing.assert_allclose(tb["E_el"], tb["E_qs_el"] + tb["E_f_el"])
    np.testing.assert_allclose(tb["E_kf"], tb["E_f_k"])
    np.testing.assert_allclose(tb["sig_x"], tb["sigqs_x"] + tb["sigcol_x"])
    assert tb["eta"][-1] == pytest.approx(3 * math.sqrt(1.5) * tb["J_s"][-1] / tb["I1"][-1])


def test_bad_loading_is_rejected():
    with pytest.raises(ValueError):
        dr.Heating(0.727, 150e3, 0.0, "undrained", 10.0, 1e6, 1.0)
    with pytest.raises(ValueError):
        dr.Heating(0.727, -1.0, 0.0, "drained", 10.0, 1e6, 1.0)
    with pytest.raises(ValueError):
        dr.Heating(0.727, 150e3, 75.0, "drained", 10.0, 1e6, 1.0)


def test_a_heating_test_is_deterministic_across_fresh_processes(tmp_path):
    """The same run in two fresh processes writes the same table, bit for bit (an
    uninitialised substep buffer in plasticity._update once made runs differ)."""
    import subprocess
    import sys

    outs = []
    for i in range(2):
        out = tmp_path / f"run{i}.csv"
        subprocess.run([sys.executable, "-m", "pipeline.cli", "model", "run", "H_0-10_1", "--out", str(out)],
                       check=True, capture_output=True, cwd=Path(__file__).resolve().parent.parent)
        outs.append(out.read_bytes())
    assert outs[0] == outs[1]


_PAIRS = {0.0: ("y", "z"), 60.0: ("x", "y")}  # the principal components equal by symmetry


@pytest.mark.parametrize("lode_deg", [0.0, 60.0])
def test_axisymmetric_steps_keep_the_symmetry_and_agree_with_the_general_solve(lode_deg, monkeypatch):
    """At Lode 0 (y = z) and 60 deg (x = y) the driver solves along the fixed axisymmetric
    strain direction (`driver._axisymmetric`): the pair of principal components stays equal to
    round-off in the total, quasi-static and collisional stress and in chi, and the run agrees
    with the general two-unknown solve (v, b; forced here) within the solver's tolerance
    (1e-9 on the residuals). Up to J_e = 0.05: further on, the general solve drifts off the
    symmetric path (its asymmetric mode is unstable: 3e-5 in J_s by J_e = 0.2, with fallbacks)."""
    i, j = _PAIRS[lode_deg]
    axi = dr.run_heating(P, 0.727, 150e3, lode_deg, "drained", 10.0, 1e6, 0.05)
    tb = axi.table
    for col in ("sig_", "sigqs_", "sigcol_"):
        assert np.max(np.abs(tb[col + i] - tb[col + j]) / tb["I1"]) < 1e-13, col
    assert np.max(np.abs(tb[f"chi_{i}{i}"] - tb[f"chi_{j}{j}"])) < 1e-13
    monkeypatch.setattr(dr, "_axisymmetric", lambda cons, st: None)
    gen = dr.run_heating(P, 0.727, 150e3, lode_deg, "drained", 10.0, 1e6, 0.05)
    assert gen.stats["fallbacks"] == 0
    assert np.max(np.abs(gen.table["sig_" + i] - gen.table["sig_" + j]) / gen.table["I1"]) > 1e-13  # really general
    assert gen.table["J_s"][-1] == pytest.approx(tb["J_s"][-1], rel=1e-8)
    assert gen.table["e"][-1] == pytest.approx(tb["e"][-1], abs=1e-10)

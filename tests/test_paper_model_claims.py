"""The paper's statements about its model (Section 5), with the default parameters, on the
campaign's tests run through the driver. Each run is made once per session (cached)."""

import functools

import numpy as np
import pytest

from constitutive import driver as dr
from constitutive.params import Params
from pipeline.campaign import load_campaign

P = Params()
CAMPAIGN = load_campaign()


@functools.lru_cache(maxsize=None)
def run(name: str, refine: float = 1.0):
    test = CAMPAIGN.test(name)
    if test.kind == "cooling":
        return dr.run_cooling(P, run(test.source.name, refine), test.decel, test.rest_time, refine=refine)
    return dr.run_heating(P, test.specimen.e0, test.I1, test.lode_deg, test.control, test.Je_dot_f, test.accel,
                          test.Je_end, refine=refine)


def at(tb, J, col):
    return float(np.interp(J, tb["J_e"], tb[col]))


def qs_share(tb):
    return (tb["sigqs_x"] + tb["sigqs_y"] + tb["sigqs_z"]) / tb["I1"]


def test_fast_test_liquefies_r_c_nullifies():
    """H_0-100_2 (Fig. 11B-D): the quasi-static share of I1 falls below 10 %, r_c below 1 %
    of its peak."""
    tb = run("H_0-100_2").table
    assert qs_share(tb)[-1] < 0.10
    assert tb["r_c"][-1] < 0.01 * tb["r_c"].max()


def test_slow_test_stays_quasi_static():
    """H_0-10_1 (Fig. 11A, D): the quasi-static part stays dominant, r_c's reduction is marginal."""
    tb = run("H_0-10_1").table
    assert qs_share(tb).min() > 0.5
    assert tb["r_c"][-1] > 0.9 * tb["r_c"].max()


def test_low_pressure_behaves_like_the_fast_test():
    """H_0-10_10 at 15 kPa (Fig. 13) resembles H_0-100_2."""
    tb = run("H_0-10_10").table
    assert qs_share(tb)[-1] < 0.10
    assert tb["r_c"][-1] < 0.01 * tb["r_c"].max()


def test_loose_compacts_dense_dilates_same_final_void_ratio_ERRATA_B8():
    """Fig. 8B: the loose specimen compacts from the start, the dense one dilates (after an
    initial compaction the DEM cannot show), and their final void ratios agree."""
    loose, dense = run("H_0-10_1").table, run("H_0-10_3").table
    i = np.searchsorted(loose["J_e"], 1e-3)
    assert np.all(np.diff(loose["e"][: i + 1]) <= 0.0) and loose["e"][i] < 0.727
    assert dense["e"][-1] > 0.657 + 0.01
    assert abs(loose["e"][-1] - dense["e"][-1]) < 0.003


def test_final_J_s_decreases_with_the_Lode_angle():
    """Fig. 7A: larger J_s for smaller alpha_sigma."""
    js = [run(n).table["J_s"][-1] for n in ("H_0-10_1", "H_0-10_4", "H_0-10_5")]
    assert js[0] > js[1] > js[2]


def test_faster_test_ends_with_larger_J_s_and_e():
    """Fig. 9: larger J_e-dot, larger steady J_s and e."""
    slow, fast = run("H_0-10_1").table, run("H_0-100_2").table
    assert fast["J_s"][-1] > slow["J_s"][-1]
    assert fast["e"][-1] > slow["e"][-1]


def test_kinetic_energy_overtakes_elastic_early_and_elastic_never_vanishes():
    """Fig. 12 (H_0-100_2): E_kf exceeds E_el early (the paper says at J_e = 0.007) and the
    elastic energy does not vanish (collisions store it)."""
    tb = run("H_0-100_2").table
    over = tb["J_e"][np.argmax(tb["E_kf"] > tb["E_el"])]
    assert np.any(tb["E_kf"] > tb["E_el"]) and over < 0.02
    E_st = tb["E_el"] + tb["E_kf"]
    assert np.min(tb["E_el"][1:] / E_st[1:]) > 0.05


def test_constant_volume_peak_before_collapse_and_rate_independence_before_it():
    """Fig. 14: the J_s peak comes while r_c still grows, then r_c collapses; the 10/s and
    100/s curves coincide before the transition and differ after it."""
    slow, fast = run("H_0-10_1_CV").table, run("H_0-100_2_CV").table
    for tb in (slow, fast):
        ip = int(np.argmax(tb["J_s"]))
        assert tb["r_c"][ip] < tb["r_c"].max() and tb["r_c"][min(ip + 1, len(tb["r_c"]) - 1)] > tb["r_c"][ip - 1]
        assert tb["r_c"][-1] < 0.01 * tb["r_c"].max()
    J_peak = slow["J_e"][int(np.argmax(slow["J_s"]))]
    for J in np.linspace(0.1, 1.0, 5) * J_peak:
        assert at(fast, J, "J_s") == pytest.approx(at(slow, J, "J_s"), rel=0.02)
    assert abs(fast["J_s"][-1] / slow["J_s"][-1] - 1.0) > 0.2


def test_cooling_ends_at_rest_and_faster_arrest_smaller_stress_ratio():
    """Figs. 15-19: each cooling test ends at rest; from H_0-100_2 the faster arrest
    (C_100-0_7, 1e6 s^-2) ends with a smaller stress ratio than the slower (C_100-0_8)."""
    res = {n: run(n) for n in ("C_100-0_7", "C_100-0_8", "C_10-0_6")}
    for n, r in res.items():
        tb = r.table
        assert tb["Je_dot"][-1] <= 1e-12 * tb["Je_dot"][0]  # Eq. 38's 0, to round-off of the strain solve
        assert tb["E_kf"][-1] < 1e-6 * max(tb["E_kf"].max(), 1e-300), n
    assert res["C_100-0_7"].table["eta"][-1] < res["C_100-0_8"].table["eta"][-1]


@pytest.mark.parametrize("name", ["H_0-10_1", "H_0-100_2"])
def test_convergence_halving_the_steps(name):
    """Issue 2, item 4: halving the steps changes J_s by < 0.5 % and e by < 0.001 at J_e = 0.5."""
    a, b = run(name).table, run(name, 0.5).table
    assert at(b, 0.5, "J_s") == pytest.approx(at(a, 0.5, "J_s"), rel=5e-3)
    assert abs(at(b, 0.5, "e") - at(a, 0.5, "e")) < 1e-3

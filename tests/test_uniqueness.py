"""Issue 20 item 6: the model runs the report draws complete, or stop with a physical cause
(NUMERICS.md, "Collapsed caps" and "Loss of uniqueness"), with the DEM calibration of the
ViscElMat campaign (data/calibration/paper-viscel.toml) and with Table 3's parameters."""

import numpy as np
import pytest

from constitutive import driver as dr
from constitutive import uniqueness
from constitutive.params import Params, load_params
from pipeline.tables import ROOT

CAL = load_params(ROOT / "data" / "calibration" / "paper-viscel.toml")
E0_LOOSE = 0.7102  # the ViscElMat DEM's loose specimen (the model's measured start)


@pytest.mark.parametrize("which", ["cal", "paper"])
def test_the_1000_per_s_steady_point_completes_and_converges(which):
    """Fig. 1's 1000/s point (F_S_1000_150kPa): the skeleton liquefies at the apex, where r_c
    followed Eq. 31 to 1e-307 Pa (Table 3: below the floats' range) or sigma_qs grew with a
    cap growing to 1e11 Pa (calibrated xi_psi < 0) until the apex and the followed path
    disagreed; both collapsed their steps. Now both reach J_e = 1, and halving the steps moves
    the end state by less than 1e-3 in e and eta."""
    params = CAL if which == "cal" else Params()
    ends = [dr.run_heating(params, E0_LOOSE, 150e3, 0.0, "drained", 1000.0, 1e6, 1.0, refine=r).table
            for r in (1.0, 0.5)]
    for tb in ends:
        assert tb["J_e"][-1] == pytest.approx(1.0, rel=1e-6)
        assert abs(tb["I1"][-1] / 150e3 - 1.0) < 1e-3
        assert np.max(np.abs(tb["sigqs_x"])) < 0.5 * 150e3  # liquefied: the collisional part carries it
    for c in ("e", "eta"):
        assert ends[0][c][-1] == pytest.approx(ends[1][c][-1], abs=1e-3)


def _criterion(params, tb, i):
    sqs = np.diag([tb[f"sigqs_{a}"][i] for a in "xyz"])
    chi = np.diag([tb[f"chi_{a}{a}"][i] for a in "xyz"])
    sig = sqs + np.diag([tb[f"sigcol_{a}"][i] for a in "xyz"])
    r = float(np.sum(sqs * chi))
    at = r * chi if r >= uniqueness.TIP_NEAR * tb["r_c"][i] else sqs
    return uniqueness.criterion(params, at, chi, tb["r_c"][i], tb["e"][i], sig)


def test_an_arrest_that_reaches_the_cap_tip_stops_by_loss_of_uniqueness():
    """Fig. 19's arrest over 0.1 s from 100/s at 60 deg (F_C_F_H_100_60deg_1e-01s): dense
    (e 0.658 < e_ce, Psi = -0.011), the stress slides to the tip of the cap, where the flow of
    Eq. 21 dilates (tr n = -0.154) and m : D_el : n + H = -1.6e3 < 0. The run stops there with
    that reason instead of a step collapse; the criterion is positive 0.5 ms before."""
    h = dr.run_heating(CAL, E0_LOOSE, 150e3, 60.0, "drained", 100.0, 1e6, 1.0)
    c = dr.run_cooling(CAL, h, 100.0 / 0.1, 0.02)
    assert c.stop_reason.startswith("loss of uniqueness: m : D_el : n + H = -")
    tb = c.table
    assert 0.08 < tb["t"][-1] < 0.1
    assert _criterion(CAL, tb, -1) < 0.0
    before = int(np.searchsorted(tb["t"], tb["t"][-1] - 5e-4))
    assert _criterion(CAL, tb, before) > 0.0


#: a staged-then-jointly-refined calibration on the FrictViscoMat DEM (session 15's preview: the
#: joint refinement of data/calibration/stages.toml, 4 digits), whose joint set was rejected
#: because S_300_150kPa's steps collapsed
FRICTVISCO_JOINT = dict(E=7.5e8, nu=0.4445, beta=0.3302, gamma=3.2991, delta_1=9.93e-05, delta_2=1.739,
                        theta_cc=0.1488, theta_ce=0.1424, theta_psi=2.029, c_pc=500.0, c_ppsi=9.619e-08,
                        B_p=0.0001004, xi_psi=5.75)


def test_a_liquefied_run_whose_cap_collapses_past_1e_70_Pa_completes():
    """Fig. 1's 300/s point with that set: liquefied, Eq. 31 shrinks r_c by ~50x per 0.002 of J_e,
    with sigma_qs on the surface inside it (r/r_c 0.09, not at the apex). Near r_c = 1e-80 Pa the
    substeps' products of stresses underflowed and the steps collapsed (J_e 0.133). Below
    LNRC_COLLAPSED (1e-70 Pa) the path is now taken as at the apex: the run reaches J_e = 1,
    sigma_qs stays below 1e-70 Pa, and halving the steps moves the end state by less than 1e-3."""
    import dataclasses

    from constitutive.integrator import LNRC_COLLAPSED
    from constitutive.params import Collisional, QuasiStatic
    p = dataclasses.replace(Params(), quasi_static=QuasiStatic(**FRICTVISCO_JOINT),
                            collisional=Collisional(e_cc=0.6798, e_ce=0.6899))
    ends = [dr.run_heating(p, 0.727, 150e3, 0.0, "drained", 300.0, 1e6, 1.0, refine=r).table for r in (1.0, 0.5)]
    for tb in ends:
        assert tb["J_e"][-1] == pytest.approx(1.0, rel=1e-6)
        assert abs(tb["I1"][-1] / 150e3 - 1.0) < 1e-3
        assert tb["r_c"].min() < np.exp(LNRC_COLLAPSED)                 # it went through the collapse
        assert np.max(np.abs([tb[f"sigqs_{a}"][-1] for a in "xyz"])) < 1e-70
    for c in ("e", "eta"):
        assert ends[0][c][-1] == pytest.approx(ends[1][c][-1], abs=1e-3)


def test_the_arrest_of_that_set_from_100_per_s_completes():
    """C_100-0_7 with the same set: H_0-100_2's cap ends at 3e-57 Pa (above LNRC_COLLAPSED) and
    regrows in the arrest on the ordinary path. With the threshold at 1e-50 Pa the heating ended
    at the apex, the regrown cap left it at 1e-50 Pa under a compacting increment, and the steps
    collapsed there (t = 9.6e-5 s)."""
    import dataclasses

    from constitutive.params import Collisional, QuasiStatic
    p = dataclasses.replace(Params(), quasi_static=QuasiStatic(**FRICTVISCO_JOINT),
                            collisional=Collisional(e_cc=0.6798, e_ce=0.6899))
    h = dr.run_heating(p, 0.727, 150e3, 0.0, "drained", 100.0, 1e6, 1.0)
    c = dr.run_cooling(p, h, 1e6, 0.02)
    assert c.stop_reason == "" and c.table["t"][-1] - c.table["t"][0] > 0.02
    assert c.table["r_c"][-1] > 1e3 * c.table["r_c"].min()          # the skeleton re-forms


def _outside(params, tb) -> float:
    """The largest f (Eq. 15) of the table's quasi-static states, over the rows where it is defined."""
    from constitutive import plastic_law as law
    worst = -np.inf
    for i in range(len(tb["t"])):
        sqs = np.diag([tb[f"sigqs_{a}"][i] for a in "xyz"])
        chi = np.diag([tb[f"chi_{a}{a}"][i] for a in "xyz"])
        if np.sum(sqs * chi) > 0.0:
            worst = max(worst, law.yield_function(sqs, chi, tb["r_c"][i], params))
    return worst


def _joint():
    import dataclasses

    from constitutive.params import Collisional, QuasiStatic
    return dataclasses.replace(Params(), quasi_static=QuasiStatic(**FRICTVISCO_JOINT),
                               collisional=Collisional(e_cc=0.6798, e_ce=0.6899))


def _arrest(lode, rate, t1, refine=1.0):
    from constitutive.integrator import LNRC_COLLAPSED
    p = _joint()
    h = dr.run_heating(p, 0.7365, 150e3, lode, "drained", rate, 1e6, 1.0, refine=refine)
    assert h.final.r_c < np.exp(LNRC_COLLAPSED)                         # collapsed in the heating
    return dr.run_cooling(p, h, rate / t1, 0.02, refine=refine)


@pytest.mark.parametrize("lode, rate, t1", [(0.0, 300.0, 1e-5), (0.0, 300.0, 1e-3), (60.0, 300.0, 1e-4),
                                            (60.0, 100.0, 1e-3)])
def test_an_arrest_regrows_a_collapsed_cap(lode, rate, t1):
    """Fig. 19's arrests with that set from the DEM's loose start (e0 0.7365): the heating at 300/s
    ends with the cap at the floor, 1e-200 Pa (at 100/s and 60 deg at 3e-109 Pa), and the arrest
    compacts it back. The crossing of f = 0 from the elastic trial is resolved to 1e-15 of the
    increment, far more than so small a cap: sigma_qs landed outside it (r/r_c = 1e54 at r_c
    1e-70 Pa), and the steps collapsed once the cap regrew past LNRC_COLLAPSED (17 of the report's
    runs, at r_c 1.0-1.6e-70 Pa). Now such a cap counts as collapsed until it reaches the substeps'
    stress resolution (`integrator.collapsed`): each arrest comes to rest with the skeleton
    re-formed and no row outside the cap."""
    c = _arrest(lode, rate, t1)
    tb = c.table
    assert c.stop_reason == "" and tb["t"][-1] == pytest.approx(t1 + 0.02, rel=1e-9)
    assert c.final.r_c > 1e4                                           # the skeleton re-forms
    assert _outside(_joint(), tb) < 1e-6


@pytest.mark.parametrize("lode, rate", [(0.0, 300.0), (60.0, 100.0)])
def test_a_regrown_cap_converges_with_the_steps(lode, rate):
    """Halving the steps (refine 0.5 to 0.25) moves the state at rest after a 1e-3 s arrest by less
    than 1e-4 in e and 3e-3 in eta (measured: 3e-5 and 1.7e-3; the default steps are within 2e-3
    of refine 0.25 here, 5e-3 after the 1e-5 s arrest from 300/s)."""
    ends = [_arrest(lode, rate, 1e-3, r).table for r in (0.5, 0.25)]
    assert ends[0]["e"][-1] == pytest.approx(ends[1]["e"][-1], abs=1e-4)
    assert ends[0]["eta"][-1] == pytest.approx(ends[1]["eta"][-1], abs=3e-3)


def test_the_end_of_a_fast_arrest_at_half_steps():
    """With the steps halved, the 1e-4 s arrest from 300/s at 60 deg collapsed its steps 2.5e-8 s
    after the end of the ramp (before the change for regrown caps too). There the total stress is
    isotropic (the collisional part, the cap collapsed) and so is the rest step's increment: the
    Lode angle that picks e_c (Eq. 12) was that of the increment's rounding, and its sign flipped
    e_c between e_cc and e_ce, so I1 jumped by half between neighbouring increments and the rest
    step's solve could not find I1. Now it is the back stress's (`model.lode_at_rest`): the arrest
    completes at every step size, within 2e-3 in eta at rest."""
    ends = [_arrest(60.0, 300.0, 1e-4, r).table for r in (1.0, 0.5, 0.25)]
    for tb in ends:
        assert tb["t"][-1] == pytest.approx(1e-4 + 0.02, rel=1e-9)
    for tb in ends[:2]:
        assert tb["eta"][-1] == pytest.approx(ends[2]["eta"][-1], abs=2e-3)


def test_an_isotropic_step_from_an_isotropic_state_is_smooth_in_its_increment():
    """At that state (t1 + 2.4e-8 s, half steps), I1 after an isotropic increment v rises with v at
    dt = 1e-9 and 1e-8 s (before: 125 kPa at v = 1e-8 between 82 and 86 kPa at dt = 1e-9 s)."""
    from constitutive import model as mdl
    p = _joint()
    h = dr.run_heating(p, 0.7365, 150e3, 60.0, "drained", 300.0, 1e6, 1.0, refine=0.5)
    st = dr.run_cooling(p, h, 300.0 / 1e-4, 2.4e-8, refine=0.5).final
    assert np.ptp(np.diag(st.sig)) < 1e-6 * np.trace(st.sig)           # an isotropic total stress
    for dt in (1e-9, 1e-8):
        i1 = [np.trace(mdl.step(p, st, np.eye(3) * v / 3.0, dt).sig) for v in np.geomspace(1e-9, 1e-7, 9)]
        assert np.all(np.diff(i1) > 0.0), (dt, i1)

"""The back stress frozen in the collisional regime: our reading (paper Sections 1, 5.2; not an
ERRATA item).

Section 1: "when solid to fluid phase transition occurs ... the second invariant of the
back-stress is assumed not to evolve"; Section 5.2 (Fig. 16): kinetic theories have no
anisotropy, so "in the collisional regime the model back stress tensor is 'freezed'". We weight
Eq. 25's rate by w = r_c/(r_c + CHI_FREEZE I1/sqrt(3)) at the start of the step
(`model.chi_weight`): ~1 while the skeleton holds, -> 0 once the cap has collapsed.
Three readings, told apart by two tests: Eqs. 25-26 everywhere (w = 1) fails Fig. 19's order
(tests/test_paper_model_claims.py::test_cooling_ends_at_rest_and_faster_arrest_smaller_stress_ratio);
w = the quasi-static share of the mean stress freezes chi before it has aligned and fails
`test_fast_test_aligns_chi_before_it_freezes` (chi_xx 0.657 in H_0-100_2)."""

import math

import numpy as np
import pytest

from constitutive import integrator as itg
from constitutive import model as mdl
from constitutive import plastic_law as law
from constitutive.params import Params
from constitutive.tensors import principal_from_invariants

P = Params()
CHI0 = np.eye(3) / math.sqrt(3.0)
DEPS = np.diag([2e-4, -1e-4, -1e-4])  # isochoric compression [-], plastic from the states below


def _sheared(I1=150e3, eta=0.3):
    """sigma_qs at stress ratio eta (compression, alpha = 0) on the surface of chi = I/sqrt(3)."""
    sig = np.diag(principal_from_invariants(I1, eta * I1 / (3.0 * math.sqrt(1.5)), 0.0))
    return sig, law.r_c_through(sig, CHI0, P)


def test_h_chi_is_w_times_Eq25_and_the_rest_of_the_flow_is_unchanged():
    """h_chi(w) = w h_chi(1) (Eq. 25 weighted); n and h_rc do not depend on w; H (Eq. 14) only
    through its kinematic term df/dchi : h_chi."""
    sig, rc = _sheared()
    one = law.flow(sig, CHI0, rc, 0.70, P)
    assert np.linalg.norm(one["h_chi"]) > 0.1  # Eq. 25 turns chi here
    dchi = law.yield_gradients(sig, CHI0, rc, P)[2]
    for w in (0.0, 0.3):
        fl = law.flow(sig, CHI0, rc, 0.70, P, w=w)
        np.testing.assert_allclose(fl["h_chi"], w * one["h_chi"], rtol=0, atol=1e-15)
        np.testing.assert_array_equal(fl["n"], one["n"])
        assert fl["h_rc"] == one["h_rc"]
        assert fl["H"] == pytest.approx(one["H"] + (1.0 - w) * float(np.vdot(dchi, one["h_chi"])), rel=1e-12)
    with pytest.raises(ValueError):
        law.flow(sig, CHI0, rc, 0.70, P, w=1.5)


def test_update_with_w_0_keeps_chi_over_a_plastic_increment_w_1_turns_it():
    """Over the same plastic increment chi stays put with w = 0 (while sigma_qs and r_c still
    harden, f = 0 at the end) and turns with w = 1 (Eqs. 25-26 as printed)."""
    sig, rc = _sheared()
    frozen = itg.update(sig, CHI0, rc, np.zeros((3, 3)), 0.70, DEPS, P, w=0.0)
    free = itg.update(sig, CHI0, rc, np.zeros((3, 3)), 0.70, DEPS, P, w=1.0)
    assert frozen.plastic and frozen.ok and free.plastic and free.ok
    assert np.linalg.norm(frozen.chi - CHI0) < 1e-14
    assert np.linalg.norm(free.chi - CHI0) > 1e-5
    assert frozen.r_c != rc and abs(law.yield_function(frozen.sig, frozen.chi, frozen.r_c, P)) < 1e-9


def test_chi_weight_follows_the_cap_size_relative_to_the_total_stress():
    sig = np.diag([3.0, 2.0, 1.0]) * 1e4
    r_iso = np.trace(sig) / math.sqrt(3.0)  # r_c of the isotropic solid state at this I1
    assert mdl.chi_weight(r_iso, sig) == pytest.approx(1.0 / (1.0 + mdl.CHI_FREEZE), rel=1e-14)
    assert mdl.chi_weight(mdl.CHI_FREEZE * r_iso, sig) == pytest.approx(0.5, rel=1e-14)
    assert mdl.chi_weight(1e-9 * r_iso, sig) < 1e-6
    assert mdl.chi_weight(1.0, -sig) == 1.0


def test_model_step_in_a_liquefied_state_barely_moves_chi():
    """A model step from a liquefied state (sigma_qs and r_c 1e-4 of the sheared solid's, the
    mean stress collisional) turns chi by w ~ 0.026 of what Eqs. 25-26 alone (w = 1) turn it
    over the same quasi-static increment."""
    sig, rc = _sheared()
    sig, rc = 1e-4 * sig, 1e-4 * rc
    p_col = 50e3
    st = mdl.State(t=0.0, eps=np.zeros((3, 3)), sig_qs=sig, sig_col=p_col * np.eye(3), chi=CHI0, r_c=rc,
                   eps_pl=np.zeros((3, 3)), e=0.70, T=1e-3, f_r=0.5)
    w = mdl.chi_weight(rc, st.sig)
    assert 0.02 < w < 0.03
    new = mdl.step(P, st, DEPS, 1e-5)
    free = itg.update(sig, CHI0, rc, np.zeros((3, 3)), 0.70, DEPS, P, w=1.0)
    turn, turn_free = np.linalg.norm(new.chi - CHI0), np.linalg.norm(free.chi - CHI0)
    assert turn == pytest.approx(w * turn_free, rel=0.05)


def test_fast_test_aligns_chi_before_it_freezes():
    """H_0-100_2 liquefies (r_c ~ 0.1 Pa at the end), but chi has reached its critical-state
    orientation before the cap collapsed: its final chi_xx is the one of the quasi-static
    H_0-10_1 within 0.002 (the quasi-static share as the weight freezes it at 0.657)."""
    from test_paper_model_claims import run

    fast, slow = run("H_0-100_2").table, run("H_0-10_1").table
    assert fast["r_c"][-1] < 1e-5 * fast["r_c"].max()
    assert abs(fast["chi_xx"][-1] - slow["chi_xx"][-1]) < 0.002

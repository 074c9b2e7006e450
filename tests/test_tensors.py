"""Invariants, Lode angle and round trips of constitutive.tensors on known tensors."""

import math

import numpy as np
import pytest

from constitutive import tensors as t

DEG = math.pi / 180.0


def _rotation(seed: int) -> np.ndarray:
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q * np.sign(np.diag(r))


def test_invariants_of_known_tensor():
    sig = np.diag([300.0, 100.0, 50.0])
    assert t.I1(sig) == pytest.approx(450.0)
    s = t.dev(sig)
    np.testing.assert_allclose(np.diag(s), [150.0, -50.0, -100.0])
    # ERRATA B10: J_s = sqrt(s:s), not the Section-4 sqrt(1/2 sum (s_i-s_j)^2) (that is q)
    assert t.J_norm(sig) == pytest.approx(math.sqrt(150**2 + 50**2 + 100**2))
    q_direct = math.sqrt(0.5 * ((300 - 100) ** 2 + (100 - 50) ** 2 + (300 - 50) ** 2))
    assert t.q_from(sig) == pytest.approx(q_direct)
    assert t.eta(sig) == pytest.approx(q_direct / 150.0)


def test_ddot_and_projectors():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(3, 3))
    A = A + A.T
    np.testing.assert_allclose(t.ddot(t.I4_SYM, A), A)
    np.testing.assert_allclose(t.ddot(t.IXI, A), np.trace(A) * np.eye(3))
    np.testing.assert_allclose(t.ddot(t.I4_DEV, A), t.dev(A), atol=1e-14)
    assert t.ddot2(A, np.eye(3)) == pytest.approx(np.trace(A))


@pytest.mark.parametrize(
    "principal, alpha_deg",
    [((3.0, 1.0, 1.0), 0.0), ((3.0, 3.0, 1.0), 60.0), ((3.0, 2.0, 1.0), 30.0)],
)
def test_lode_angle_known(principal, alpha_deg):
    sig = np.diag(principal)
    assert t.lode_angle(sig) == pytest.approx(alpha_deg * DEG, abs=1e-7)
    assert t.lode_angle_invariant(sig) == pytest.approx(alpha_deg * DEG, abs=1e-7)


def test_lode_angle_general_form_is_rotation_invariant_and_matches_principal():
    for seed, a_deg in enumerate([0.0, 7.0, 22.5, 30.0, 44.0, 60.0]):
        sx, sy, sz = t.principal_from_invariants(200e3, 40e3, a_deg * DEG)
        R = _rotation(seed)
        sig = R @ np.diag([sx, sy, sz]) @ R.T
        assert t.lode_angle(sig) == pytest.approx(a_deg * DEG, abs=2e-6)
        assert t.lode_angle(np.diag([sx, sy, sz])) == pytest.approx(a_deg * DEG, abs=1e-12)


def test_b_alpha_round_trip_and_landmarks():
    for b, a in [(0.0, 0.0), (0.5, 30.0), (1.0, 60.0)]:
        assert t.b_from_alpha(a * DEG) == pytest.approx(b, abs=1e-12)
        assert t.alpha_from_b(b) == pytest.approx(a * DEG, abs=1e-12)
    for a in np.linspace(0.0, 60.0, 13):
        assert t.alpha_from_b(t.b_from_alpha(a * DEG)) == pytest.approx(a * DEG, abs=1e-12)
        sx, sy, sz = t.principal_from_invariants(1.0, 0.3, a * DEG)
        assert (sy - sz) / (sx - sz) == pytest.approx(t.b_from_alpha(a * DEG), abs=1e-12)


def test_principal_from_invariants_round_trip():
    for a in np.linspace(0.0, 60.0, 7):
        sx, sy, sz = t.principal_from_invariants(150e3, 35e3, a * DEG)
        assert sx >= sy - 1e-9 >= sz - 2e-9
        sig = np.diag([sx, sy, sz])
        assert t.I1(sig) == pytest.approx(150e3)
        assert t.J_norm(sig) == pytest.approx(35e3)
        assert t.lode_angle(sig) == pytest.approx(a * DEG, abs=1e-12)


def test_inertial_number():
    # I = Je_dot d sqrt(rho_p / p), p = I1 / 3
    assert t.inertial_number(10.0, 1e-3, 2600.0, 150e3) == pytest.approx(
        10.0 * 1e-3 * math.sqrt(2600.0 / 50e3)
    )


def test_the_q_over_p_factor_has_one_value():
    """plastic_law (Phi of Eq. 24 in its kernels) uses tensors' ETA_FACTOR: one home for the q/p factor."""
    from constitutive import plastic_law
    assert t.ETA_FACTOR == plastic_law.ETA_FACTOR == 3.0 * math.sqrt(1.5)
    sig = np.diag([200e3, 150e3, 100e3])
    assert t.eta(sig) == t.ETA_FACTOR * t.J_norm(sig) / t.I1(sig)

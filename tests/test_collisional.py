"""Collisional part (constitutive.collisional): Eqs. 4-11, ERRATA B3, and ERRATA C steady states."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from constitutive import collisional as col
from constitutive import critical_state as cs
from constitutive import kinetic as kin
from constitutive import tensors as t
from constitutive.params import Params

P = Params()
KC = kin.kinetic_consts(P.micro, P.collisional)
EC0 = cs.e_c(0.0, P.collisional.e_cc, P.collisional.e_ce)
DEG = math.pi / 180.0
RNG_SEED = 20240611


def _viscosities(e, T):
    F1, Fs, Fb, _ = kin.F_coeffs(e, T, EC0, P.micro, P.collisional)
    r = P.micro.rho_p * P.micro.d * math.sqrt(T)
    return r * Fs, r * Fb, P.micro.rho_p * F1 * T


def _sym(rng):
    A = rng.normal(size=(3, 3))
    return 0.5 * (A + A.T)


@pytest.mark.parametrize("e, T", [(0.75, 1e-3), (0.68, 1e-4), (1.2, 0.1)])
def test_H_col_shear_response_is_2_eta_errata_B3(e, T):
    """Pure shear D: H:D = 2 eta D with eta = rho_p d F_shear T^(1/2), F_shear the J-based
    function (ERRATA B3). With only H_1212 (printed Eq. 9) sigma_12 would be eta D_12; with
    the Q-based function on the shear terms eta would be rho_p d F_bulk T^(1/2)."""
    eta, kappa, _ = _viscosities(e, T)
    H = col.H_col(e, T, 0.0, P)
    assert H[0, 1, 0, 1] == pytest.approx(eta) and H[0, 1, 1, 0] == pytest.approx(eta)
    assert H[0, 0, 0, 0] == pytest.approx(4 / 3 * eta + kappa)
    assert H[0, 0, 1, 1] == pytest.approx(-2 / 3 * eta + kappa)
    assert H[0, 1, 2, 2] == 0.0 and H[0, 1, 0, 2] == 0.0
    gam = 7.0
    D = np.zeros((3, 3))
    D[0, 1] = D[1, 0] = gam / 2
    np.testing.assert_allclose(t.ddot(H, D), 2 * eta * D, rtol=1e-12)
    D_tc = np.diag([1.0, -0.5, -0.5]) * gam  # triaxial isochoric
    np.testing.assert_allclose(t.ddot(H, D_tc), 2 * eta * D_tc, rtol=1e-12)
    np.testing.assert_allclose(t.ddot(H, np.eye(3)), 3 * kappa * np.eye(3), rtol=1e-12)
    assert kappa / eta == pytest.approx(
        kin.F_coeffs(e, T, EC0, P.micro, P.collisional)[2] / kin.F_coeffs(e, T, EC0, P.micro, P.collisional)[1]
    )


def test_collisional_stress_is_H_D_plus_h_and_frame_indifferent():
    rng = np.random.default_rng(RNG_SEED)
    e, T = 0.71, 2e-3
    H = col.H_col(e, T, 0.0, P)
    h = col.h_col(e, T, 0.0, P)
    _, _, p = _viscosities(e, T)
    np.testing.assert_allclose(h, p * np.eye(3))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    for _ in range(5):
        D = _sym(rng) * 10
        s = col.collisional_stress(D, e, T, 0.0, P)
        np.testing.assert_allclose(s, t.ddot(H, D) + h, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(col.collisional_stress(q @ D @ q.T, e, T, 0.0, P), q @ s @ q.T,
                                   rtol=1e-10, atol=1e-8)


def test_stress_power_nonnegative():
    """Viscous power (sigma_col - h_col) : D = 2 eta D':D' + kappa (tr D)^2 >= 0 for any D;
    the pressure term p tr D is the reversible p dV work (negative only when dilating), so
    sigma_col : D >= 0 for isochoric or compressive D."""
    rng = np.random.default_rng(RNG_SEED + 1)
    for e, T in [(0.66, 1e-5), (0.695, 1e-3), (0.9, 1e-2), (2.0, 1.0)]:
        eta, kappa, p = _viscosities(e, T)
        h = col.h_col(e, T, 0.0, P)
        for _ in range(20):
            D = _sym(rng) * 10
            s = col.collisional_stress(D, e, T, 0.0, P)
            visc = t.ddot2(s - h, D)
            Dd = t.dev(D)
            assert visc >= 0.0
            assert visc == pytest.approx(2 * eta * t.ddot2(Dd, Dd) + kappa * np.trace(D) ** 2, rel=1e-10)
            assert t.ddot2(s, Dd) >= 0.0
            Dc = Dd + abs(np.trace(D)) * np.eye(3)  # compressive
            assert t.ddot2(col.collisional_stress(Dc, e, T, 0.0, P), Dc) >= 0.0
        assert eta > 0 and kappa > 0 and p > 0


def test_energies_and_inversion():
    for e in [0.62, EC0, EC0 + 1e-6, 0.70, 0.8, 1.5, 3.0]:
        for T in [1e-9, 1e-6, 1e-3, 1.0]:
            Ek = col.E_f_k(e, T, P)
            Eel = col.E_f_el(e, T, 0.0, P)
            Ef = col.E_f(e, T, 0.0, P)
            assert Ek == pytest.approx(1.5 * P.micro.rho_p * T / (1 + e))
            assert Ef == pytest.approx(Ek + Eel, rel=1e-14)
            assert 0.0 <= Eel <= Ek
            assert col.T_from_Ef(Ef, e, 0.0, P) == pytest.approx(T, rel=1e-12)
    assert col.T_from_Ef(0.0, 0.75, 0.0, P) == 0.0
    # dense branch: f_r = 1, the energy is equally kinetic and elastic
    assert col.E_f_el(0.66, 1e-3, 0.0, P) == pytest.approx(col.E_f_k(0.66, 1e-3, P))


@pytest.mark.parametrize("e", [0.65, 0.6901, 0.70, 0.9, 1.6])
@pytest.mark.parametrize("T", [1e-7, 1e-3, 0.3])
def test_energy_derivatives_match_finite_differences(e, T):
    hT = 1e-5 * T
    fd_T = (col.E_f(e, T + hT, 0.0, P) - col.E_f(e, T - hT, 0.0, P)) / (2 * hT)
    assert col.dEf_dT(e, T, 0.0, P) == pytest.approx(fd_T, rel=1e-6)
    he = 1e-7 * abs(e - EC0) if e != EC0 else 1e-9
    fd_e = (col.E_f(e + he, T, 0.0, P) - col.E_f(e - he, T, 0.0, P)) / (2 * he)
    assert col.dEf_de(e, T, 0.0, P) == pytest.approx(fd_e, rel=1e-5)
    assert col.dEf_dT(e, T, 0.0, P) > 0.0  # E_f monotone in T: T_from_Ef is well posed


def test_point_kernel_matches_parts():
    g2 = kin.g2(0.0, P)
    for e, T, J in [(0.68, 1e-4, 10.0), (0.70, 1e-2, 100.0), (1.0, 1e-6, 1.0)]:
        p, eta, kappa, gam, fr = col.point_kc(e, T, J, EC0, g2, KC)
        ref = col.coeffs_kc(e, T, EC0, KC)
        np.testing.assert_allclose([p, eta, kappa, fr], ref, rtol=1e-13)
        assert gam == pytest.approx(col.dissipation(e, T, J, 0.0, P), rel=1e-13)
        L = kin.correlation_length(e, T, J, 0.0, P)
        F4 = kin.F_all(e, T, EC0, KC)[3]
        assert gam == pytest.approx(P.micro.rho_p * F4 * T**1.5 / L, rel=1e-13)  # Eq. 5
        eta_F = P.micro.rho_p * P.micro.d * kin.F_all(e, T, EC0, KC)[1] * math.sqrt(T)
        assert eta == pytest.approx(eta_F, rel=1e-13)


def test_zero_temperature_is_finite():
    """T = 0: no collisional pressure or dissipation; the dense-branch viscosity stays finite
    (F_i ~ T^(-1/2) there), the rigid one vanishes; f_r = 1 (dense) or 0."""
    g2 = kin.g2(0.0, P)
    p, eta, kappa, gam, fr = col.point_kc(0.66, 0.0, 10.0, EC0, g2, KC)
    assert p == 0.0 and gam == 0.0 and fr == 1.0 and eta > 0.0 and kappa > 0.0
    assert eta == pytest.approx(col.coeffs_kc(0.66, 1e-12, EC0, KC)[1], rel=1e-12)
    p, eta, kappa, gam, fr = col.point_kc(0.75, 0.0, 10.0, EC0, g2, KC)
    assert p == eta == kappa == gam == fr == 0.0
    assert col.dissipation_kc(0.66, 0.0, 10.0, EC0, g2, KC) == 0.0
    assert col.dEf_dT_kc(0.66, 0.0, EC0, KC) == pytest.approx(3 * P.micro.rho_p / 1.66)


def _isochoric_D(Je_dot, alpha):
    return np.diag(t.principal_from_invariants(0.0, Je_dot, alpha))


@pytest.mark.parametrize("alpha_deg", [0.0, 30.0, 60.0])
def test_steady_temperature_balances_energy(alpha_deg):
    """sigma_col : D = Gamma_col (Eq. 4 at steady state) at the returned T, checked with the
    public stress and dissipation functions (not the closed form)."""
    a = alpha_deg * DEG
    for e in [0.66, 0.6905, 0.70, 0.75, 1.0]:
        for J in [1.0, 10.0, 100.0]:
            T = col.steady_temperature(e, J, a, P)
            D = _isochoric_D(J, a)
            power = t.ddot2(col.collisional_stress(D, e, T, a, P), D)
            assert power == pytest.approx(col.dissipation(e, T, J, a, P), rel=1e-10)


@pytest.mark.parametrize("alpha_deg", [0.0, 30.0, 60.0])
def test_steady_stress_ratio_at_jamming_is_M_cs(alpha_deg):
    """g2 is built so that the steady collisional flow at e = e_c(alpha) has the critical
    obliquity M_cs(alpha): this ties Eq. 36, g2, the J-based shear viscosity (ERRATA B3)
    and J_s, J_e-dot as deviator norms (ERRATA B10) together."""
    a = alpha_deg * DEG
    ec = cs.e_c(a, P.collisional.e_cc, P.collisional.e_ce)
    for J in [1.0, 100.0]:
        _, I1, Js = col.steady_state(ec, J, a, P)
        assert 3 * math.sqrt(1.5) * Js / I1 == pytest.approx(cs.M_cs(a, P.quasi_static.gamma), rel=1e-10)


def test_steady_states_of_errata_C():
    """ERRATA C's independent estimate at I1 = 150 kPa in compression, purely collisional.
    The 100/s value e ~ 0.694 needs ERRATA B2's branch order: with the printed order the
    soft-particle F_i would hold 310-415 kPa at every e in (e_c, 1.5] at 100/s."""
    I1 = 150e3
    I1_col = lambda e, J: col.steady_state(e, J, 0.0, P)[1]  # noqa: E731
    # 100/s: fully collisional, e ~ 0.694
    e100 = brentq(lambda e: I1_col(e, 100.0) - I1, EC0 + 1e-9, 1.0, xtol=1e-12)
    assert e100 == pytest.approx(0.694, abs=5e-4)
    # 10/s: at jamming the collisional part carries only about a quarter of I1 (mixed state)
    share10 = I1_col(EC0, 10.0) / I1
    assert 0.2 < share10 < 0.33
    # fluidisation onset: the J_e-dot where the jammed collisional pressure reaches I1
    J_fl = brentq(lambda J: I1_col(EC0, J) - I1, 1.0, 1000.0)
    assert t.inertial_number(J_fl, P.micro.d, P.micro.rho_p, I1) == pytest.approx(0.008, abs=5e-4)
    # at 15 kPa and 10/s the collisional part alone holds the pressure: liquefied
    assert I1_col(EC0, 10.0) > 15e3
    assert brentq(lambda e: I1_col(e, 10.0) - 15e3, EC0 + 1e-9, 1.0) > EC0

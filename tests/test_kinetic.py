"""Appendix B kinetic theory (constitutive.kinetic): ERRATA B1-B6 and table C."""

import math

import numpy as np
import pytest

from constitutive import critical_state as cs
from constitutive import kinetic as kin
from constitutive.params import Collisional, Micro, Params

MICRO = Micro()
E_C = 0.69  # ERRATA C: e_c = e_cc = 0.69
COL = Collisional(e_cc=E_C)
KC = kin.kinetic_consts(MICRO, COL)


def _q_printed_numerator(e, e_c, e_m, denominator_sign):
    """Appendix B's q(e) for e < e_m; denominator_sign=+1 is the printed form,
    -1 the ERRATA B1 correction."""
    num = (1 + e_m) * ((1 + e_m) * (1 + e_c) ** 2 - 2 * (1 + e) * (1 + e_c) ** 2 + (1 + e) ** 2 * (1 + 2 * e_c - e_m))
    den = (1 + e) ** 2 * (2 * (1 + e_c) * (1 + e_m) - (1 + e_c) ** 2 + denominator_sign * (1 + e_m) ** 2)
    return num / den


def test_q_endpoints_errata_B1():
    e_m = COL.e_m
    assert kin.q(e_m, E_C, e_m) == 1.0
    assert kin.q(E_C, E_C, e_m) == pytest.approx(0.0, abs=1e-14)
    assert kin.q(e_m - 1e-9, E_C, e_m) == pytest.approx(1.0, abs=1e-8)  # continuous at e_m
    # the module's closed form equals the printed numerator over the corrected denominator
    for e in np.linspace(E_C + 0.01, e_m - 0.01, 7):
        assert kin.q(e, E_C, e_m) == pytest.approx(_q_printed_numerator(e, E_C, e_m, -1.0), rel=1e-12)
        assert 0.0 < kin.q(e, E_C, e_m) < 1.0
    # the printed sign would give q(e_m) != 1 and q < 0 (why ERRATA B1 exists)
    assert abs(_q_printed_numerator(e_m - 1e-12, E_C, e_m, +1.0) - 1.0) > 0.1
    assert _q_printed_numerator(0.9, E_C, e_m, +1.0) < 0.0


def test_restitution_coefficients_errata_B4_B5():
    # B5: eps_r = eps_n - (3/2) mu_p exp(-3 mu_p) = 0.7163 for eps_n = 0.9, mu_p = 0.35
    assert kin.eps_r(0.9, 0.35) == pytest.approx(0.7163, abs=5e-5)
    # B4: c* with (1 - 2 eps^2): negative for eps = 0.9 (the printed (1 - eps^2) is positive)
    assert kin.c_star(0.9) == pytest.approx(32 * 0.1 * (1 - 2 * 0.81) / (81 - 15.3 + 30 * 0.81 * 0.1), rel=1e-12)
    assert kin.c_star(0.9) < 0.0
    assert kin.c_star(1.0) == 0.0


# ERRATA C: e -> (g0, f1, f_shear (J-based), f_bulk (Q-based), f4), as printed
TABLE_C = {
    1.50: ("3.704", "2.652", "0.755", "0.848", "1.954"),
    0.90: ("17.20", "18.63", "5.139", "6.816", "15.71"),
    0.75: ("80.64", "100.6", "27.74", "37.67", "86.81"),
    0.70: ("554.3", "729.4", "201.1", "274.4", "632.3"),
}


@pytest.mark.parametrize("e", sorted(TABLE_C))
def test_table_C(e):
    """Table C to the printed digits (B1 at e < e_m, B3 columns, B4 Gamma*, B5 eps_r)."""
    got = (kin.g0(e, E_C, COL.e_m),) + kin.f_all(e, E_C, KC)
    for value, printed in zip(got, TABLE_C[e]):
        decimals = len(printed.split(".")[1])
        assert abs(value - float(printed)) <= 0.5 * 10.0**-decimals + 1e-12, (e, value, printed)


def _f_literal(e):
    """Appendix B written out literally (with B1, B4, B5), independent of the module's
    phi(nu, 1/G) refactoring: returns (f1, f2 (Q-based), f3 (J-based), f4)."""
    eps, e_m = MICRO.eps_n, COL.e_m
    w = _q_printed_numerator(e, E_C, e_m, -1.0) if e < e_m else 1.0
    g0 = w * (2 * e + 1) * (1 + e) ** 2 / (2 * e**3) + (1 - w) * 2 * (1 + E_C) * (1 + e) / (e - E_C)
    G = g0 / (1 + e)
    F = (1 + eps) / 2 + 1 / (4 * G)
    cst = 32 * (1 - eps) * (1 - 2 * eps**2) / (81 - 17 * eps + 30 * eps**2 * (1 - eps))
    Gam = 128 / (5 * math.pi) * (1 + eps) * (1 - cst / 32) * g0 / (1 + e) ** 2
    eta_k = (1 - 0.4 * (1 + eps) * (1 - 3 * eps) * g0 / (1 + e)) / (
        (1 - 0.25 * (1 - eps) ** 2) * (1 - cst / 64) * g0 - 5 / 24 * (1 - eps**2) * (1 + 3 * cst / 32) * g0
    )
    eta = (1 + 0.8 * (1 + eps) * G) * eta_k + 0.6 * Gam
    J = 25 * math.pi / 768 * (1 + e) * eta / G
    Q = 5 * math.pi / 128 * (1 + e) * Gam / G
    er = eps - 1.5 * MICRO.mu_p * math.exp(-3 * MICRO.mu_p)
    sp = math.sqrt(math.pi)
    return (4 * G * F / (1 + e), 4 / (3 * sp) * Q * G / (1 + e), 8 / (5 * sp) * J * G / (1 + e),
            12 * G * (1 - er**2) / (sp * (1 + e)))


@pytest.mark.parametrize("e", [0.6901, 0.71, 0.8, 1.0, 1.3, 1.5, 2.5])
def test_f_matches_literal_appendix_B_with_B3_columns(e):
    f1, f2, f3, f4 = _f_literal(e)
    m1, m_shear, m_bulk, m4 = kin.f_all(e, E_C, KC)
    np.testing.assert_allclose([m1, m_shear, m_bulk, m4], [f1, f3, f2, f4], rtol=1e-11)  # ERRATA B3
    Gv = kin.G(e, E_C, COL.e_m)
    assert kin.eta_star(e, E_C, KC) * kin.C_VISC == pytest.approx(m_shear, rel=1e-11)
    assert kin.Gamma_star(e, E_C, KC) * kin.C_VISC == pytest.approx(m_bulk, rel=1e-11)
    assert kin.F_fn(e, E_C, MICRO.eps_n, COL.e_m) == pytest.approx(m1 * (1 + e) / (4 * Gv), rel=1e-12)
    assert kin.Q_fn(KC) == pytest.approx(m_bulk * 3 * math.sqrt(math.pi) * (1 + e) / (4 * Gv), rel=1e-11)
    assert kin.J_fn(e, E_C, KC) == pytest.approx(m_shear * 5 * math.sqrt(math.pi) * (1 + e) / (8 * Gv), rel=1e-11)
    ft = kin.f_tilde_all(e, E_C, KC)
    np.testing.assert_allclose(ft, np.array([m1, m_shear, m_bulk, m4]) * 5 / 24 * math.sqrt(math.pi) / Gv
                               * math.sqrt(MICRO.E_p), rtol=1e-12)


def test_dg0_de_against_finite_differences():
    for e in [0.6905, 0.72, 0.9, 1.2, 1.49, 1.51, 2.0]:
        h = 1e-6 * (e - E_C)
        fd = (kin.g0(e + h, E_C, COL.e_m) - kin.g0(e - h, E_C, COL.e_m)) / (2 * h)
        assert kin.dg0_de(e, E_C, COL.e_m) == pytest.approx(fd, rel=1e-6)


@pytest.mark.parametrize("T", [1e-7, 1e-4, 1e-2, 1.0])
def test_F_continuous_at_e_c_errata_B2(T):
    """For e <= e_c the f~_i take their 1/G -> 0 limit (ERRATA B2): no jump at e_c. Under the
    printed branch order F would jump from the soft to the harmonic value there."""
    at = np.array(kin.F_all(E_C, T, E_C, KC))

    def jump(de):
        above = np.array(kin.F_all(E_C + de, T, E_C, KC))
        below = np.array(kin.F_all(E_C - de, T, E_C, KC))
        return max(np.max(np.abs(above / at - 1.0)), np.max(np.abs(below / at - 1.0)))

    # the gap closes linearly in |e - e_c| (slope ~ sqrt(E_p/(rho_p T)), steep at small T)
    assert jump(1e-11) < 1e-3
    assert jump(1e-13) / jump(1e-11) == pytest.approx(0.01, rel=0.05)
    assert at[4] == 1.0  # f_r = 1 in the dense branch


@pytest.mark.parametrize("e", [0.70, 0.75, 0.9, 1.5])
def test_F_tends_to_f_for_rigid_particles(e):
    """E_p -> inf: F_i -> f_i (rigid kinetic theory), the error falling as E_p^(-1/2)."""
    T = 1e-2
    f = np.array(kin.f_all(e, E_C, KC))
    errs = []
    for E_p in (1e11, 1e13):
        kc = kin.kinetic_consts(Micro(E_p=E_p), COL)
        F = np.array(kin.F_all(e, T, E_C, kc)[:4])
        errs.append(np.max(np.abs(F / f - 1.0)))
    assert errs[1] < 2e-3
    assert errs[0] / errs[1] == pytest.approx(10.0, rel=0.05)
    # and F_i (soft) < f_i always: F = f X/(1+X)
    assert np.all(np.array(kin.F_all(e, T, E_C, KC)[:4]) < f)


def test_F_is_the_harmonic_combination_above_e_c():
    """Eq. 11 with ERRATA B2 for e > e_c: F_i = (f~_i/sqrt(rho T)) / (f~_i/(f_i sqrt(rho T)) + 1)."""
    e, T = 0.8, 3e-3
    f = np.array(kin.f_all(e, E_C, KC))
    ft = np.array(kin.f_tilde_all(e, E_C, KC))
    soft = ft / math.sqrt(MICRO.rho_p * T)
    np.testing.assert_allclose(kin.F_all(e, T, E_C, KC)[:4], soft / (soft / f + 1.0), rtol=1e-12)
    np.testing.assert_allclose(kin.F_coeffs(e, T, E_C, MICRO, COL), soft / (soft / f + 1.0), rtol=1e-12)


def test_f_r_errata_B6():
    """f_r = 1/(1+X): 1 when flight time is negligible (e <= e_c), decreasing to 0 in a dilute
    gas; the printed 1 + X would exceed 1 and grow without bound."""
    T = 1e-3
    assert kin.f_r(0.68, T, E_C, MICRO, COL) == 1.0
    es = np.linspace(E_C + 1e-8, 3.0, 60)
    fr = np.array([kin.f_r(e, T, E_C, MICRO, COL) for e in es])
    assert fr[0] == pytest.approx(1.0, abs=1e-3)
    assert np.all(np.diff(fr) < 0.0) and np.all((fr > 0.0) & (fr <= 1.0))
    assert fr[-1] < 1e-3
    # X is the common ratio f~_i / (f_i sqrt(rho_p T)) of Eq. 11
    e = 0.75
    X = kin.f_tilde_all(e, E_C, KC)[0] / (kin.f_all(e, E_C, KC)[0] * math.sqrt(MICRO.rho_p * T))
    assert kin.f_r(e, T, E_C, MICRO, COL) == pytest.approx(1.0 / (1.0 + X), rel=1e-12)
    # f_r -> 1 as T grows (collisions long compared with flights), -> 0 as T -> 0
    assert kin.f_r(e, 1e6, E_C, MICRO, COL) > 0.99
    assert kin.f_r(e, 1e-12, E_C, MICRO, COL) < 1e-3


def test_correlation_length():
    P = Params()
    d = P.micro.d
    # large T: L = d; small T at finite rate: L = d^2 g1 g2 Je_dot / sqrt(T) > d
    assert kin.correlation_length(0.75, 10.0, 10.0, 0.0, P) == d
    T = 1e-8
    ec = cs.e_c(0.0, P.collisional.e_cc, P.collisional.e_ce)
    kc = kin.kinetic_consts(P.micro, P.collisional)
    g2 = kin.g2(0.0, P)
    L = kin.correlation_length(0.75, T, 10.0, 0.0, P)
    assert L == pytest.approx(d * d * kin.g1_kc(0.75, ec, kc) * g2 * 10.0 / math.sqrt(T), rel=1e-12)
    assert L > d
    assert kin.inv_correlation_length_kc(0.75, T, 10.0, ec, g2, kc) == pytest.approx(1.0 / L, rel=1e-12)
    assert kin.inv_correlation_length_kc(0.75, 0.0, 10.0, ec, g2, kc) == 0.0
    assert kin.inv_correlation_length_kc(0.75, 1e-4, 0.0, ec, g2, kc) == 1.0 / d
    # g~0 at the freezing point and the g1 bracket equal to 1 there
    assert kc.g0t_f == pytest.approx(kin.g0_tilde(P.collisional.e_f, P.collisional.e_rcp, P.collisional.e_m))
    with pytest.raises(ValueError):
        kin.g0_tilde(0.55, 0.57, 1.5)


def test_kernels_compile_with_numba_and_agree():
    """The kernels are numba-compatible and compiled callers call compiled callees
    (kinetic.compile_kernels); checked on the F_all chain (cache off: about 3 s)."""
    numba = pytest.importorskip("numba")
    K = kin.compile_kernels(numba.njit, ("q", "g0", "inv_G", "eta_star_over_G", "F_all"), vars(kin))
    for e, T in [(0.66, 1e-4), (0.70, 1e-3), (1.6, 0.2)]:
        assert K["F_all"](e, T, E_C, KC) == pytest.approx(kin.F_all(e, T, E_C, KC), rel=1e-14)
    assert isinstance(K["g0"], numba.core.registry.CPUDispatcher)

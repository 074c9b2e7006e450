"""Critical state (constitutive.critical_state): Eqs. 12, 22-24, 30, 33, 36."""

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from constitutive import critical_state as cs
from constitutive import tensors as t
from constitutive.params import Params

DEG = math.pi / 180.0
P = Params()


def test_e_c_lode_dependence():
    col = P.collisional
    assert cs.e_c(0.0, col.e_cc, col.e_ce) == pytest.approx(col.e_cc)
    assert cs.e_c(60 * DEG, col.e_cc, col.e_ce) == pytest.approx(col.e_ce)
    assert cs.e_c(30 * DEG, col.e_cc, col.e_ce) == pytest.approx(0.5 * (col.e_cc + col.e_ce))


def test_M_cs_landmarks_errata_B11():
    g = P.quasi_static.gamma
    assert g == 3.185
    assert round(cs.M_cs(0.0, g), 3) == 0.557
    assert round(cs.M_cs(30 * DEG, g), 3) == 0.504
    assert round(cs.M_cs(60 * DEG, g), 3) == 0.470


def _mn_ratio(sig):
    """Matsuoka-Nakai I1 I2 / I3 of principal stresses."""
    s1, s2, s3 = sig
    return (s1 + s2 + s3) * (s1 * s2 + s2 * s3 + s3 * s1) / (s1 * s2 * s3)


@pytest.mark.parametrize("gamma", [3.185, 3.5, 4.5])
def test_M_cs_is_matsuoka_nakai(gamma):
    """Eq. 36 equals the Matsuoka-Nakai criterion I1 I2/I3 = 3 gamma evaluated directly on
    stress states at the critical obliquity, for alpha in 0..60 deg; and solving that
    criterion directly along each Lode ray gives back M_cs."""
    p = 150e3
    for a in np.linspace(0.0, 60.0, 13):
        M = cs.M_cs(a * DEG, gamma)
        sig = t.principal_from_invariants(3 * p, M * p / math.sqrt(1.5), a * DEG)
        assert _mn_ratio(sig) == pytest.approx(3.0 * gamma, rel=1e-10)
        eta_max = -1.5 / math.cos((a + 120.0) * DEG)  # minor principal stress reaches 0
        eta_root = brentq(
            lambda eta: _mn_ratio(t.principal_from_invariants(3 * p, eta * p / math.sqrt(1.5), a * DEG)) - 3 * gamma,
            1e-3,
            0.999 * eta_max,
            xtol=1e-14,
        )
        assert eta_root == pytest.approx(M, rel=1e-9)
        assert t.eta(np.diag(sig)) == pytest.approx(M, rel=1e-12)


def test_a_Psi_Phi():
    m, col = P.micro, P.collisional
    a = cs.a(m.mu_p)
    assert a == pytest.approx(0.75 * 0.35 + 1.23)
    I1 = 150e3
    e_crit = col.e_cc - 2 * I1 / (3 * a * m.E_p)
    assert cs.Psi(e_crit, col.e_cc, I1, a, m.E_p) == pytest.approx(0.0, abs=1e-15)
    assert cs.Psi(0.727, col.e_cc, I1, a, m.E_p) > 0.0  # loose
    assert cs.Psi(0.657, col.e_cc, I1, a, m.E_p) < 0.0  # dense
    g = P.quasi_static.gamma
    assert cs.Phi(cs.M_cs(20 * DEG, g), 20 * DEG, g) == 0.0
    assert cs.Phi(0.3, 0.0, g) < 0.0


def test_theta_hat_and_xi_hat():
    qs = P.quasi_static
    assert cs.theta_hat(0.0, 0.0, qs.theta_cc, qs.theta_ce, qs.theta_psi) == pytest.approx(qs.theta_cc)
    assert cs.theta_hat(0.0, 60 * DEG, qs.theta_cc, qs.theta_ce, qs.theta_psi) == pytest.approx(qs.theta_ce)
    assert cs.theta_hat(0.1, 0.0, qs.theta_cc, qs.theta_ce, qs.theta_psi) == pytest.approx(
        qs.theta_cc - 0.1 * qs.theta_psi)
    # Eq. 33 is "obtained by imposing r_c-dot = 0 at critical state": with chi at angle
    # theta_hat from I/sqrt(3) towards the unit deviator m and a deviatoric plastic rate
    # along m, the bracket of Eq. 31 (ERRATA B7's sqrt(3) on the first term) vanishes.
    for a_deg, th in [(0.0, qs.theta_cc), (60.0, qs.theta_ce)]:
        sx, sy, sz = t.principal_from_invariants(0.0, 1.0, a_deg * DEG)
        m = np.diag([sx, sy, sz])
        chi = math.cos(th) * np.eye(3) / math.sqrt(3) + math.sin(th) * m
        ep = m
        vol = t.ddot2(ep, chi)
        dv = ep - vol * chi
        xi = cs.xi_hat(a_deg * DEG, qs.theta_cc, qs.theta_ce)
        assert math.sqrt(3) * vol + xi * math.sqrt(t.ddot2(dv, dv)) == pytest.approx(0.0, abs=1e-12)

"""Critical state: e_c(alpha) (Eq. 12 = Eq. 34), a(mu_p) (Eq. 23), Psi (Eq. 22),
Phi (Eq. 24), M_cs(alpha) (Eq. 36), and the Lode-angle interpolations theta_hat (Eq. 30)
and xi_hat (Eq. 33).

Plain floats (Lode angle alpha in radians, stresses in Pa); sqrt(3) is constitutive.tensors'.
"""

from __future__ import annotations

import math

from constitutive.tensors import SQRT3


def _lode_interp(x_c: float, x_e: float, alpha: float) -> float:
    """(1/2)[(x_c + x_e) + (x_c - x_e) cos 3 alpha]: x_c at 0 (compression), x_e at pi/3."""
    return 0.5 * ((x_c + x_e) + (x_c - x_e) * math.cos(3.0 * alpha))


def e_c(alpha: float, e_cc: float, e_ce: float) -> float:
    """Jamming void ratio e_c(alpha) (Eq. 12, written out in Eq. 34):
    (1/2)[(e_cc + e_ce) + (e_cc - e_ce) cos 3 alpha]; e_cc at alpha = 0, e_ce at pi/3."""
    return _lode_interp(e_cc, e_ce, alpha)


def a(mu_p: float) -> float:
    """Dimensionless slope coefficient a = 0.75 mu_p + 1.23 (Eq. 23)."""
    return 0.75 * mu_p + 1.23


def Psi(e: float, e_c_val: float, I1_qs: float, a_val: float, E_p: float) -> float:
    """State parameter Psi = e - e_c(alpha) + 2 I1_qs / (3 a E_p) (Eq. 22); I1_qs, E_p in Pa."""
    return e - e_c_val + 2.0 * I1_qs / (3.0 * a_val * E_p)


def M_cs(alpha: float, gamma: float) -> float:
    """Critical stress ratio M_cs(alpha) = q/p at critical state (Eq. 36, Lagioia and
    Panteghini's explicit Matsuoka-Nakai with I1 I2 / I3 = 3 gamma; ERRATA B11):
    3 / {2 sqrt((g-1)/(g-3)) cos[(1/3) arccos(g (g-3)^(1/2)/(g-1)^(3/2) sin 3(alpha - pi/6))]}.
    gamma > 3. M_cs(0) = 0.557, M_cs(pi/6) = 0.504, M_cs(pi/3) = 0.470 for gamma = 3.185."""
    gm1, gm3 = gamma - 1.0, gamma - 3.0
    arg = gamma * math.sqrt(gm3) / gm1**1.5 * math.sin(3.0 * (alpha - math.pi / 6.0))
    return 3.0 / (2.0 * math.sqrt(gm1 / gm3) * math.cos(math.acos(arg) / 3.0))


def Phi(eta_qs: float, alpha: float, gamma: float) -> float:
    """Distance from the critical obliquity, Phi = 3 sqrt(3/2) J_s^qs / I1^qs - M_cs(alpha)
    (Eq. 24); eta_qs = 3 sqrt(3/2) J_s^qs / I1^qs (tensors.eta of sigma_qs)."""
    return eta_qs - M_cs(alpha, gamma)


def theta_hat(Psi_val: float, alpha: float, theta_cc: float, theta_ce: float, theta_psi: float) -> float:
    """Limit rotation angle of the back-stress (Eq. 30, theta_ec = theta_ce, ERRATA B12):
    (1/2) theta_cc [(1 + theta_ce/theta_cc) + (1 - theta_ce/theta_cc) cos 3 alpha] - theta_psi Psi."""
    return _lode_interp(theta_cc, theta_ce, alpha) - theta_psi * Psi_val


def xi_hat(alpha: float, theta_cc: float, theta_ce: float) -> float:
    """xi_hat(alpha) = -(sqrt(3)/2) tan(theta_cc) [(1 + tan theta_ce/tan theta_cc)
    + (1 - tan theta_ce/tan theta_cc) cos 3 alpha] (Eq. 33): -sqrt(3) tan theta_cc at 0,
    -sqrt(3) tan theta_ce at pi/3 (r_c-dot = 0 at critical state with ERRATA B7's sqrt(3))."""
    return -SQRT3 * _lode_interp(math.tan(theta_cc), math.tan(theta_ce), alpha)

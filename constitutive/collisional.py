"""Collisional part of the model (Section 3.1, Eqs. 4-11): sigma_col = H_col : D + h_col,
the dissipation Gamma_col, the fluctuating energies and their inversion for T, and the
steady (sigma_col : D = Gamma_col) temperature.

With eta = rho_p d F_shear T^(1/2), kappa = rho_p d F_bulk T^(1/2), p_col = rho_p F1 T:

    H_col = 2 eta I4_sym + (kappa - 2 eta/3) I (x) I                  (Eq. 9, ERRATA B3)
    h_col = p_col I                                                    (Eq. 10)
    sigma_col = 2 eta D' + kappa tr(D) I + p_col I

(compression positive; D the strain rate in 1/s). The `*_kc` kernels take plain floats (and
D as a 3x3 array) and a `kinetic.KineticConsts` (build it once with `kinetic.kinetic_consts`);
`jit_kernels(numba.njit(cache=True))` compiles them (numba is not imported here). The
wrappers taking (alpha, params) compute e_c(alpha) (Eq. 12) and are for one-off use.
"""

from __future__ import annotations

import math
import types

import numpy as np

from constitutive import critical_state as cs
from constitutive import kinetic as kin
from constitutive.kinetic import (
    C_VISC,
    KineticConsts,
    dg0_de,
    eta_star_over_G,
    f_r_kc,
    g0,
    g1_from,
    g1_kc,
    inv_correlation_length_kc,
    inv_G,
    phi_all,
)
from constitutive.params import Params
from constitutive.tensors import I4_SYM, IXI


def _ec_kc(alpha: float, params: Params) -> tuple[float, KineticConsts]:
    col = params.collisional
    return cs.e_c(alpha, col.e_cc, col.e_ce), kin.kinetic_consts(params.micro, col)


# --- stress ------------------------------------------------------------------------------


def coeffs_kc(e: float, T: float, e_c: float, kc: KineticConsts):
    """(p_col [Pa], eta [Pa s], kappa [Pa s], f_r [-]) at (e, T) (Eqs. 9-11):
    p_col = rho_p F1 T, eta = rho_p d F_shear T^(1/2) (shear viscosity, ERRATA B3),
    kappa = rho_p d F_bulk T^(1/2) (bulk viscosity). Written with F_i T^(1/2) = phi_i soft f_r
    so that T = 0 is finite in both branches."""
    invG = inv_G(e, e_c, kc.e_m)
    sT = math.sqrt(T)
    fr = 1.0 if invG == 0.0 else sT / (sT + kc.soft * invG)  # ERRATA B2, B6
    p1, ps, pb, _ = phi_all(1.0 / (1.0 + e), invG, kc)
    w = kc.rho_p * kc.soft * fr  # rho_p F_i T^(1/2) / phi_i
    return w * p1 * sT, w * kc.d * ps, w * kc.d * pb, fr


def point_kc(e: float, T: float, Je_dot: float, e_c: float, g2: float, kc: KineticConsts):
    """Everything the collisional part needs at one point, in one pass (shared G, g0):
    (p_col [Pa], eta [Pa s], kappa [Pa s], Gamma_col [W/m^3], f_r [-]) (Eqs. 5, 8-11, as
    `coeffs_kc` and `dissipation_kc`); finite at T = 0."""
    invG = inv_G(e, e_c, kc.e_m)
    nu = 1.0 / (1.0 + e)
    sT = math.sqrt(T)
    fr = 1.0 if invG == 0.0 else sT / (sT + kc.soft * invG)  # ERRATA B2, B6
    w = kc.rho_p * kc.soft * fr  # Eq. 11: rho_p F_i T^(1/2) = w phi_i
    es = eta_star_over_G(nu, invG, kc)
    ell = kc.d * kc.d * g1_from(e, es, kc) * g2 * Je_dot  # L = max(d, ell/sqrt(T))
    inv_L = 1.0 / kc.d if ell <= kc.d * sT else sT / ell
    return (
        w * nu * (kc.c1 + invG) * sT,  # Eq. 10: rho_p F1 T
        w * kc.d * C_VISC * es,  # Eq. 9, shear (ERRATA B3)
        w * kc.d * C_VISC * kc.A_g * nu,  # Eq. 9, bulk (ERRATA B3)
        w * kc.c4 * nu * T * inv_L,  # Eq. 5: rho_p F4 T^(3/2) / L
        fr,
    )


def H_col(e: float, T: float, alpha: float, params: Params) -> np.ndarray:
    """Viscous collisional tensor (Eq. 9), 3x3x3x3 [Pa s], ERRATA B3: the J-based F_shear
    (printed f3) on the shear terms, both H_1212 and H_1221, so that H : D' = 2 eta D':
    H_iiii = rho_p d (4/3 F_s + F_b) T^(1/2), H_iijj = rho_p d (-2/3 F_s + F_b) T^(1/2),
    H_ijij = H_ijji = rho_p d F_s T^(1/2) (i != j)."""
    ec, kc = _ec_kc(alpha, params)
    _, eta, kappa, _ = coeffs_kc(e, T, ec, kc)
    return 2.0 * eta * I4_SYM + (kappa - 2.0 * eta / 3.0) * IXI  # ERRATA B3


def h_col(e: float, T: float, alpha: float, params: Params) -> np.ndarray:
    """h_col = rho_p F1 T I (Eq. 10) [Pa]."""
    ec, kc = _ec_kc(alpha, params)
    return coeffs_kc(e, T, ec, kc)[0] * np.eye(3)


def stress_kc(D: np.ndarray, e: float, T: float, e_c: float, kc: KineticConsts) -> np.ndarray:
    """sigma_col = H_col : D + h_col (Eqs. 2, 9, 10) [Pa]; D strain rate (3x3, 1/s)."""
    p, eta, kappa, _ = coeffs_kc(e, T, e_c, kc)
    trD = D[0, 0] + D[1, 1] + D[2, 2]
    s = (2.0 * eta) * D
    iso = (kappa - 2.0 * eta / 3.0) * trD + p
    s[0, 0] += iso
    s[1, 1] += iso
    s[2, 2] += iso
    return s


def collisional_stress(D: np.ndarray, e: float, T: float, alpha: float, params: Params) -> np.ndarray:
    """sigma_col = H_col : D + h_col (Eq. 2's collisional part) [Pa] at Lode angle alpha (rad)."""
    ec, kc = _ec_kc(alpha, params)
    return stress_kc(np.asarray(D, dtype=float), e, T, ec, kc)


# --- dissipation (Eq. 5) -----------------------------------------------------------------


def dissipation_kc(e: float, T: float, Je_dot: float, e_c: float, g2: float, kc: KineticConsts) -> float:
    """Gamma_col = (rho_p / L) F4 T^(3/2) [W/m^3] (Eq. 5), L from `kinetic.correlation_length_kc`
    (g2 = kinetic.g2_kc(e_c, M_cs(alpha), kc)). T >= 0 [m^2/s^2]."""
    invG = inv_G(e, e_c, kc.e_m)
    sT = math.sqrt(T)
    fr = 1.0 if invG == 0.0 else sT / (sT + kc.soft * invG)
    # rho_p F4 T^(3/2) = rho_p phi_4 soft f_r T (finite at T = 0)
    w = kc.rho_p * kc.c4 / (1.0 + e) * kc.soft * fr * T
    return w * inv_correlation_length_kc(e, T, Je_dot, e_c, g2, kc)


def dissipation(e: float, T: float, Je_dot: float, alpha: float, params: Params) -> float:
    """Gamma_col (Eq. 5) [W/m^3] at Lode angle alpha (rad), J_e-dot [1/s]."""
    ec, kc = _ec_kc(alpha, params)
    return dissipation_kc(e, T, Je_dot, ec, kin.g2(alpha, params), kc)


# --- fluctuating energies (Eqs. 6-8) -----------------------------------------------------


def E_f_k(e: float, T: float, params: Params) -> float:
    """Kinetic fluctuating energy density E_f,k = (3/2) rho_p T / (1+e) [J/m^3] (Eq. 7)."""
    return 1.5 * params.micro.rho_p * T / (1.0 + e)


def E_f_el(e: float, T: float, alpha: float, params: Params) -> float:
    """Elastic energy stored in collisions E_f,el = E_f,k f_r(T, e) [J/m^3] (Eq. 8, ERRATA B6)."""
    ec, kc = _ec_kc(alpha, params)
    return E_f_k(e, T, params) * f_r_kc(e, T, ec, kc)


def E_f_kc(e: float, T: float, e_c: float, kc: KineticConsts) -> float:
    """E_f = E_f,k + E_f,el = (3/2) rho_p T (1 + f_r) / (1+e) [J/m^3] (Eqs. 6-8)."""
    return 1.5 * kc.rho_p * T / (1.0 + e) * (1.0 + f_r_kc(e, T, e_c, kc))


def E_f(e: float, T: float, alpha: float, params: Params) -> float:
    """Fluctuating energy density E_f (Eq. 6) [J/m^3]."""
    ec, kc = _ec_kc(alpha, params)
    return E_f_kc(e, T, ec, kc)


def dEf_dT_kc(e: float, T: float, e_c: float, kc: KineticConsts) -> float:
    """dE_f/dT at constant e [kg/m^3]. With s = T^(1/2), a = soft/G (f_r = s/(s+a)):
    d(T f_r)/dT = s (2 s + 3 a) / (2 (s + a)^2), so dE_f/dT = (3/2) rho_p nu [1 + that]."""
    s = math.sqrt(T)
    a_ = kc.soft * inv_G(e, e_c, kc.e_m)
    if a_ == 0.0:
        return 3.0 * kc.rho_p / (1.0 + e)  # f_r = 1 (ERRATA B2)
    return 1.5 * kc.rho_p / (1.0 + e) * (1.0 + s * (2.0 * s + 3.0 * a_) / (2.0 * (s + a_) ** 2))


def dEf_dT(e: float, T: float, alpha: float, params: Params) -> float:
    """dE_f/dT at constant e (Eqs. 6-8) [kg/m^3]."""
    ec, kc = _ec_kc(alpha, params)
    return dEf_dT_kc(e, T, ec, kc)


def dEf_de_kc(e: float, T: float, e_c: float, kc: KineticConsts) -> float:
    """dE_f/de at constant T [J/m^3] (analytic; one-sided at e = e_c where the 1/G -> 0
    branch meets the kinetic one: E_f is continuous there, its e-derivative jumps)."""
    nu = 1.0 / (1.0 + e)
    s = math.sqrt(T)
    if e <= e_c:
        return -3.0 * kc.rho_p * T * nu * nu  # f_r = 1 (ERRATA B2)
    g = g0(e, e_c, kc.e_m)
    a_ = kc.soft * (1.0 + e) / g
    da = kc.soft * (1.0 / g - (1.0 + e) * dg0_de(e, e_c, kc.e_m) / (g * g))
    fr = s / (s + a_)
    return 1.5 * kc.rho_p * T * (-nu * nu * (1.0 + fr) - nu * s * da / (s + a_) ** 2)


def dEf_de(e: float, T: float, alpha: float, params: Params) -> float:
    """dE_f/de at constant T (Eqs. 6-8) [J/m^3]."""
    ec, kc = _ec_kc(alpha, params)
    return dEf_de_kc(e, T, ec, kc)


def T_from_Ef_kc(E_f_val: float, e: float, e_c: float, kc: KineticConsts) -> float:
    """Invert E_f(T) at constant e [m^2/s^2].

    E_f = (3/2) rho_p nu s^2 (2s + a)/(s + a) with s = T^(1/2), a = soft/G >= 0, is strictly
    increasing in s (d/ds of s^3/(s+a) = s^2 (2s + 3a)/(s+a)^2 > 0), from 0 to infinity, so the
    root is unique: it is the positive root of the convex cubic 2s^3 + a s^2 - K s - K a = 0,
    K = E_f / ((3/2) rho_p nu), bracketed by sqrt(K/2) <= s <= sqrt(K). Newton from the upper
    bound decreases monotonically onto it (convex, increasing there); a = 0 (e <= e_c) gives
    T = K/2 exactly.
    """
    if E_f_val <= 0.0:
        return 0.0
    K = E_f_val * (1.0 + e) / (1.5 * kc.rho_p)
    a_ = kc.soft * inv_G(e, e_c, kc.e_m)
    if a_ == 0.0:
        return 0.5 * K
    s = math.sqrt(K)
    for _ in range(60):
        p = ((2.0 * s + a_) * s - K) * s - K * a_
        ds = p / ((6.0 * s + 2.0 * a_) * s - K)
        s -= ds
        if ds <= 1e-15 * s:
            break
    return s * s


def T_from_Ef(E_f_val: float, e: float, alpha: float, params: Params) -> float:
    """Granular temperature from the fluctuating energy E_f [J/m^3] at void ratio e (Eqs. 6-8)."""
    ec, kc = _ec_kc(alpha, params)
    return T_from_Ef_kc(E_f_val, e, ec, kc)


# --- steady state ------------------------------------------------------------------------


def steady_temperature_kc(e: float, Je_dot: float, e_c: float, g2: float, kc: KineticConsts) -> float:
    """T solving sigma_col : D = Gamma_col (Eqs. 4, 5) for an isochoric D of norm J_e-dot.

    sigma_col : D = 2 eta Je_dot^2 = 2 rho_p d F_s T^(1/2) Je_dot^2 and F_s/F4 = phi_s/phi_4
    does not depend on T (Eq. 11: both carry the same factor Y/(1 + Y/G)), so the balance is
    T / L(T) = K with K = 2 d Je_dot^2 phi_s/phi_4. With L = max(d, c/T^(1/2)),
    c = d^2 g1 g2 Je_dot, T/L = min(T/d, T^(3/2)/c) is increasing: T = max(K d, (K c)^(2/3)).
    """
    invG = inv_G(e, e_c, kc.e_m)
    _, ps, _, p4 = phi_all(1.0 / (1.0 + e), invG, kc)
    K = 2.0 * kc.d * Je_dot * Je_dot * ps / p4
    c = kc.d * kc.d * g1_kc(e, e_c, kc) * g2 * Je_dot
    return max(K * kc.d, (K * c) ** (2.0 / 3.0))


def steady_temperature(e: float, Je_dot: float, alpha: float, params: Params) -> float:
    """Steady granular temperature [m^2/s^2] of the purely collisional material at void
    ratio e, J_e-dot [1/s] and Lode angle alpha [rad] (see `steady_temperature_kc`)."""
    ec, kc = _ec_kc(alpha, params)
    return steady_temperature_kc(e, Je_dot, ec, kin.g2(alpha, params), kc)


def steady_state(e: float, Je_dot: float, alpha: float, params: Params) -> tuple[float, float, float]:
    """(T [m^2/s^2], I1_col [Pa], J_s,col [Pa]) of the steady, isochoric, purely collisional
    flow at (e, J_e-dot, alpha): I1_col = 3 rho_p F1 T, J_s,col = 2 eta J_e-dot."""
    ec, kc = _ec_kc(alpha, params)
    T = steady_temperature_kc(e, Je_dot, ec, kin.g2(alpha, params), kc)
    p, eta, _, _ = coeffs_kc(e, T, ec, kc)
    return T, 3.0 * p, 2.0 * eta * Je_dot


#: Kernels of this module, callees before callers (see `jit_kernels`).
KERNELS = (
    "coeffs_kc", "point_kc", "stress_kc", "dissipation_kc", "E_f_kc", "dEf_dT_kc", "dEf_de_kc",
    "T_from_Ef_kc", "steady_temperature_kc",
)


def jit_kernels(jit) -> types.SimpleNamespace:
    """Compiled copies of this module's and kinetic's kernels, e.g.
    `K = jit_kernels(numba.njit(cache=True)); K.point_kc(e, T, Je_dot, e_c, g2, kc)`."""
    kin_compiled = kin.compile_kernels(jit, kin.KERNELS, vars(kin))
    own = kin.compile_kernels(jit, KERNELS, globals(), kin_compiled)
    return types.SimpleNamespace(**kin_compiled, **own)

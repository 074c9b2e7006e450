"""Kinetic theory of Appendix B: g0, f_i, f~_i, F_i (Eq. 11), f_r, correlation length L.

Notation: nu = 1/(1+e) (solid fraction), G = nu g0. Every f_i of Appendix B is G times a
function phi_i(nu, 1/G) that stays finite as 1/G -> 0 (e -> e_c+):

    f1      = 4 G F / (1+e)                                 = G nu [2(1+eps_n) + 1/G]
    f_shear = (8/(5 sqrt(pi))) J G/(1+e) = (5 sqrt(pi)/96) eta*     (printed f3, ERRATA B3)
    f_bulk  = (4/(3 sqrt(pi))) Q G/(1+e) = (5 sqrt(pi)/96) Gamma*   (printed f2, ERRATA B3)
    f4      = 12 G (1 - eps_r^2) / (sqrt(pi)(1+e))

and f~_i = f_i (5/24) sqrt(pi) E_p^(1/2) / G. Hence X = f~_i/(f_i sqrt(rho_p T)) =
(5 sqrt(pi)/24) sqrt(E_p/(rho_p T)) / G is the same for every i: the ratio of flight time to
collision duration. With Y = (5 sqrt(pi)/24) sqrt(E_p/(rho_p T)):

    F_i = phi_i Y / (1 + Y/G),    f_r = 1/(1 + Y/G)                 (Eq. 11, ERRATA B2, B6)

with 1/G = 0 for e <= e_c (ERRATA B2: the 1/G -> 0 limit), so F_i and f_r are continuous at
e_c, F_i -> f_i for rigid particles (E_p -> inf) and f_r -> 1 when flight time is negligible.

Per-point functions take plain floats. Hot paths take a `KineticConsts` tuple built once by
`kinetic_consts(micro, col)`; the wrappers taking dataclasses are for tests and one-off use.
The kernels (names in `KERNELS`) are numba-compatible: `jit_kernels(numba.njit(cache=True))`
returns compiled copies that call each other compiled (this module does not import numba).
SI units: T [m^2/s^2], E_p [Pa], rho_p [kg/m^3], d [m]; void ratios and the f_i, F_i are dimensionless.
"""

from __future__ import annotations

import functools
import math
import types
from typing import NamedTuple

from constitutive import critical_state as cs
from constitutive.params import Collisional, Micro, Params

SQRT_PI = math.sqrt(math.pi)
#: f_shear = C_VISC eta*, f_bulk = C_VISC Gamma*: (8/(5 sqrt pi))(25 pi/768) = (4/(3 sqrt pi))(5 pi/128).
C_VISC = 5.0 * SQRT_PI / 96.0
#: f~_i = f_i C_SOFT E_p^(1/2) / G (Appendix B).
C_SOFT = 5.0 * SQRT_PI / 24.0
#: J(e) = J_OVER_ETA (1+e) eta*/G (Appendix B).
J_OVER_ETA = 25.0 * math.pi / 768.0


# --- restitution-only coefficients --------------------------------------------------------


def eps_r(eps_n: float, mu_p: float) -> float:
    """Effective restitution coefficient (Appendix B), ERRATA B5:
    eps_r = eps_n - (3/2) mu_p exp(-3 mu_p)."""
    return eps_n - 1.5 * mu_p * math.exp(-3.0 * mu_p)  # ERRATA B5


def c_star(eps_n: float) -> float:
    """Sonine coefficient c* (Appendix B, Garzo and Dufty), ERRATA B4 (1 - 2 eps^2):
    c* = 32 (1-eps)(1-2 eps^2) / [81 - 17 eps + 30 eps^2 (1-eps)]."""
    return 32.0 * (1.0 - eps_n) * (1.0 - 2.0 * eps_n**2) / (  # ERRATA B4
        81.0 - 17.0 * eps_n + 30.0 * eps_n**2 * (1.0 - eps_n)
    )


def A_gamma(eps_n: float) -> float:
    """Gamma* / (nu^2 g0) = (128/(5 pi))(1+eps)(1 - c*/32) (Appendix B, ERRATA B4)."""
    return 128.0 / (5.0 * math.pi) * (1.0 + eps_n) * (1.0 - c_star(eps_n) / 32.0)  # ERRATA B4


def eta_k_coeffs(eps_n: float) -> tuple[float, float]:
    """(c_k, k) with eta_k* = (1 - c_k G) / (k g0) (Appendix B):
    c_k = (2/5)(1+eps)(1-3 eps), k = (1 - (1-eps)^2/4)(1 - c*/64) - (5/24)(1-eps^2)(1 + 3c*/32)."""
    cs_ = c_star(eps_n)
    c_k = 0.4 * (1.0 + eps_n) * (1.0 - 3.0 * eps_n)
    k = (1.0 - 0.25 * (1.0 - eps_n) ** 2) * (1.0 - cs_ / 64.0) - 5.0 / 24.0 * (1.0 - eps_n**2) * (
        1.0 + 3.0 * cs_ / 32.0
    )
    return c_k, k


# --- radial distribution ----------------------------------------------------------------


def q(e: float, e_c: float, e_m: float) -> float:
    """Blending weight q(e) of g0 (Appendix B), ERRATA B1: for e < e_m,
    q = 1 - (nu - nu_m)^2 / (nu_c - nu_m)^2 (the printed numerator over the corrected
    denominator (1+e)^2 [2(1+e_c)(1+e_m) - (1+e_c)^2 - (1+e_m)^2]); q = 1 for e >= e_m.
    So q(e_m) = 1 and q(e_c) = 0."""
    if e >= e_m:
        return 1.0
    nu, nu_c, nu_m = 1.0 / (1.0 + e), 1.0 / (1.0 + e_c), 1.0 / (1.0 + e_m)
    r = (nu - nu_m) / (nu_c - nu_m)
    return 1.0 - r * r  # ERRATA B1


def g0(e: float, e_c: float, e_m: float) -> float:
    """Radial distribution at contact (Appendix B), for e > e_c:
    g0 = q (2e+1)(1+e)^2/(2e^3) + (1-q) 2(1+e_c)(1+e)/(e-e_c)
    (Carnahan-Starling (2-nu)/(2(1-nu)^3) blended with the dense 2/(nu_c - nu))."""
    w = q(e, e_c, e_m)
    g_cs = (2.0 * e + 1.0) * (1.0 + e) * (1.0 + e) / (2.0 * e * e * e)
    if w == 1.0:
        return g_cs
    return w * g_cs + (1.0 - w) * 2.0 * (1.0 + e_c) * (1.0 + e) / (e - e_c)


def dg0_de(e: float, e_c: float, e_m: float) -> float:
    """d g0 / d e (analytic, from the form of `g0`), for e > e_c; continuous at e_m."""
    nu = 1.0 / (1.0 + e)
    g_cs = (2.0 * e + 1.0) * (1.0 + e) ** 2 / (2.0 * e**3)
    dg_cs = g_cs * (2.0 / (2.0 * e + 1.0) + 2.0 / (1.0 + e) - 3.0 / e)
    if e >= e_m:
        return dg_cs
    nu_c, nu_m = 1.0 / (1.0 + e_c), 1.0 / (1.0 + e_m)
    w = 1.0 - ((nu - nu_m) / (nu_c - nu_m)) ** 2
    dw = 2.0 * (nu - nu_m) * nu * nu / (nu_c - nu_m) ** 2  # dq/dnu dnu/de, dnu/de = -nu^2
    g_d = 2.0 * (1.0 + e_c) * (1.0 + e) / (e - e_c)
    dg_d = g_d * (1.0 / (1.0 + e) - 1.0 / (e - e_c))
    return dw * (g_cs - g_d) + w * dg_cs + (1.0 - w) * dg_d


def G(e: float, e_c: float, e_m: float) -> float:
    """G(e) = g0(e) / (1+e) = nu g0 (Appendix B), for e > e_c."""
    return g0(e, e_c, e_m) / (1.0 + e)


def inv_G(e: float, e_c: float, e_m: float) -> float:
    """1/G, set to 0 for e <= e_c (ERRATA B2: the dense limit 1/G -> 0)."""
    if e <= e_c:
        return 0.0  # ERRATA B2
    return (1.0 + e) / g0(e, e_c, e_m)


def q_tilde(e: float, e_rcp: float, e_m: float) -> float:
    """q~(e): q(e) with e_rcp in place of e_c (ERRATA B1; "(1+e_ccp)" means (1+e_rcp))."""
    return q(e, e_rcp, e_m)


def g0_tilde(e: float, e_rcp: float, e_m: float) -> float:
    """g~0(e): g0 with e_rcp in place of e_c (Appendix B); valid for e > e_rcp."""
    if e <= e_rcp:
        raise ValueError("g0_tilde: void ratio at or below e_rcp")
    return g0(e, e_rcp, e_m)


# --- constants of a parameter set ---------------------------------------------------------


class KineticConsts(NamedTuple):
    """Floats derived once from Micro and Collisional for the per-point kernels."""

    rho_p: float  # kg/m^3
    d: float  # m
    E_p: float  # Pa
    eps_n: float  # -
    one_m_er2: float  # 1 - eps_r^2 (ERRATA B5)
    e_m: float
    e_rcp: float
    c1: float  # 2 (1 + eps_n): f1/G = nu (c1 + 1/G)
    b_eta: float  # (4/5)(1 + eps_n), in eta*
    c_k: float  # eta_k* = nu (1/G - c_k) / k
    k: float
    A_g: float  # Gamma*/(nu^2 g0) (ERRATA B4)
    c4: float  # 12 (1 - eps_r^2)/sqrt(pi): f4/G = c4 nu
    soft: float  # C_SOFT sqrt(E_p/rho_p) [m/s]: Y = soft/sqrt(T)
    g0t_f: float  # g~0(e_f)


@functools.lru_cache(maxsize=64)
def kinetic_consts(micro: Micro, col: Collisional) -> KineticConsts:
    """Build (and cache) the KineticConsts of a parameter set."""
    c_k, k = eta_k_coeffs(micro.eps_n)
    er = eps_r(micro.eps_n, micro.mu_p)
    return KineticConsts(
        rho_p=micro.rho_p,
        d=micro.d,
        E_p=micro.E_p,
        eps_n=micro.eps_n,
        one_m_er2=1.0 - er * er,
        e_m=col.e_m,
        e_rcp=col.e_rcp,
        c1=2.0 * (1.0 + micro.eps_n),
        b_eta=0.8 * (1.0 + micro.eps_n),
        c_k=c_k,
        k=k,
        A_g=A_gamma(micro.eps_n),
        c4=12.0 * (1.0 - er * er) / SQRT_PI,
        soft=C_SOFT * math.sqrt(micro.E_p / micro.rho_p),
        g0t_f=g0_tilde(col.e_f, col.e_rcp, col.e_m),
    )


# --- the f_i / G as functions of (nu, 1/G) ------------------------------------------------


def eta_star_over_G(nu: float, invG: float, kc: KineticConsts) -> float:
    """eta*/G (Appendix B): eta* = (1 + (4/5)(1+eps) G) eta_k* + (3/5) Gamma*, with
    eta_k* = nu (1/G - c_k)/k and Gamma*/G = A_g nu; finite as 1/G -> 0."""
    return nu * ((invG + kc.b_eta) * (invG - kc.c_k) / kc.k + 0.6 * kc.A_g)


def phi_all(nu: float, invG: float, kc: KineticConsts):
    """(f1, f_shear, f_bulk, f4) / G as functions of nu and 1/G (Appendix B, ERRATA B3-B5)."""
    return (
        nu * (kc.c1 + invG),  # f1/G = 4 F/(1+e), F = (1+eps)/2 + 1/(4G)
        C_VISC * eta_star_over_G(nu, invG, kc),  # J-based: shear (ERRATA B3)
        C_VISC * kc.A_g * nu,  # Q-based: bulk (ERRATA B3)
        kc.c4 * nu,
    )


# --- Appendix B functions of e ------------------------------------------------------------


def f_all(e: float, e_c: float, kc: KineticConsts):
    """Rigid-particle (f1, f_shear, f_bulk, f4) at e > e_c (Appendix B, ERRATA B1, B3-B5)."""
    Gv = G(e, e_c, kc.e_m)
    p1, ps, pb, p4 = phi_all(1.0 / (1.0 + e), 1.0 / Gv, kc)
    return Gv * p1, Gv * ps, Gv * pb, Gv * p4


def f_tilde_all(e: float, e_c: float, kc: KineticConsts):
    """(f~1, f~_shear, f~_bulk, f~4) = f_i (5/24) sqrt(pi) E_p^(1/2) / G [Pa^(1/2)]
    (Appendix B); for e <= e_c the limit 1/G -> 0 (ERRATA B2)."""
    s = C_SOFT * math.sqrt(kc.E_p)
    p1, ps, pb, p4 = phi_all(1.0 / (1.0 + e), inv_G(e, e_c, kc.e_m), kc)
    return p1 * s, ps * s, pb * s, p4 * s


def F_fn(e: float, e_c: float, eps_n: float, e_m: float) -> float:
    """F(e) = (1+eps_n)/2 + 1/(4 G) (Appendix B); 1/G -> 0 for e <= e_c."""
    return 0.5 * (1.0 + eps_n) + 0.25 * inv_G(e, e_c, e_m)


def J_fn(e: float, e_c: float, kc: KineticConsts) -> float:
    """J(e) = (25 pi/768)(1+e) eta*/G (Appendix B); 1/G -> 0 for e <= e_c."""
    nu = 1.0 / (1.0 + e)
    return J_OVER_ETA * eta_star_over_G(nu, inv_G(e, e_c, kc.e_m), kc) / nu


def Q_fn(kc: KineticConsts) -> float:
    """Q(e) = (5 pi/128)(1+e) Gamma*/G (Appendix B); with ERRATA B4 it does not depend on e."""
    return 5.0 * math.pi / 128.0 * kc.A_g


def Gamma_star(e: float, e_c: float, kc: KineticConsts) -> float:
    """Gamma*(e) = (128/(5 pi))(1+eps)(1 - c*/32) nu^2 g0 (Appendix B, ERRATA B4)."""
    nu = 1.0 / (1.0 + e)
    return kc.A_g * nu * nu * g0(e, e_c, kc.e_m)


def eta_k_star(e: float, e_c: float, kc: KineticConsts) -> float:
    """eta_k*(e) = [1 - (2/5)(1+eps)(1-3eps) G] / [((1-(1-eps)^2/4)(1-c*/64)
    - (5/24)(1-eps^2)(1+3c*/32)) g0] (Appendix B)."""
    g = g0(e, e_c, kc.e_m)
    return (1.0 - kc.c_k * g / (1.0 + e)) / (kc.k * g)


def eta_star(e: float, e_c: float, kc: KineticConsts) -> float:
    """eta*(e) = (1 + (4/5)(1+eps) G) eta_k* + (3/5) Gamma* (Appendix B)."""
    Gv = G(e, e_c, kc.e_m)
    return (1.0 + kc.b_eta * Gv) * eta_k_star(e, e_c, kc) + 0.6 * Gamma_star(e, e_c, kc)


# --- Eq. 11 and f_r ----------------------------------------------------------------------


def F_all(e: float, T: float, e_c: float, kc: KineticConsts):
    """(F1, F_shear, F_bulk, F4, f_r) at (e, T) in one pass (Eq. 11, ERRATA B2, B3, B6).

    F_i = phi_i Y / (1 + Y/G), Y = (5 sqrt(pi)/24) sqrt(E_p/(rho_p T)); f_r = 1/(1 + Y/G)
    (ERRATA B6); 1/G = 0 for e <= e_c (ERRATA B2). T > 0 [m^2/s^2] (T = 0 is allowed for
    e > e_c: rigid values, f_r = 0).
    """
    invG = inv_G(e, e_c, kc.e_m)
    sT = math.sqrt(T)
    den = sT + kc.soft * invG  # sqrt(T) (1 + Y/G)
    fac = kc.soft / den  # Y / (1 + Y/G)
    nu = 1.0 / (1.0 + e)
    return (
        nu * (kc.c1 + invG) * fac,
        C_VISC * eta_star_over_G(nu, invG, kc) * fac,  # ERRATA B3
        C_VISC * kc.A_g * nu * fac,  # ERRATA B3
        kc.c4 * nu * fac,
        sT / den,  # ERRATA B6
    )


def f_r_kc(e: float, T: float, e_c: float, kc: KineticConsts) -> float:
    """Collision time over collision-plus-flight time, f_r = 1/(1 + X),
    X = (5/24)(sqrt(pi)/G) sqrt(E_p/(rho_p T)) (Appendix B; ERRATA B6, printed 1 + X);
    f_r = 1 for e <= e_c (1/G -> 0, ERRATA B2). Decreases to 0 in a dilute gas."""
    invG = inv_G(e, e_c, kc.e_m)
    if invG == 0.0:
        return 1.0  # ERRATA B2
    sT = math.sqrt(T)
    return sT / (sT + kc.soft * invG)  # ERRATA B6


def F_coeffs(e: float, T: float, e_c: float, micro: Micro, col: Collisional):
    """(F1, F_shear, F_bulk, F4) of Eq. 11 (convenience wrapper of `F_all`)."""
    return F_all(e, T, e_c, kinetic_consts(micro, col))[:4]


def f_r(e: float, T: float, e_c: float, micro: Micro, col: Collisional) -> float:
    """f_r(T, e) (Appendix B, ERRATA B6); convenience wrapper of `f_r_kc`."""
    return f_r_kc(e, T, e_c, kinetic_consts(micro, col))


# --- correlation length (Appendix B) -----------------------------------------------------


def g1_from(e: float, eta_over_G: float, kc: KineticConsts) -> float:
    """g1(e) given eta*/G at e (`eta_star_over_G`), so J(e) = (25 pi/768)(1+e) eta*/G is not
    recomputed; see `g1_kc`."""
    J = J_OVER_ETA * (1.0 + e) * eta_over_G
    b = 2.0 * (1.0 - kc.eps_n) / 15.0 * (g0_tilde(e, kc.e_rcp, kc.e_m) - kc.g0t_f) + 1.0
    return math.sqrt(4.0 * J / (15.0 * kc.one_m_er2)) * b * math.sqrt(b)


def g1_kc(e: float, e_c: float, kc: KineticConsts) -> float:
    """g1(e) = [4 J/(15 (1-eps_r^2))]^(1/2) [2(1-eps_n)/15 (g~0 - g~0f) + 1]^(3/2) (App. B),
    for e > e_rcp; J(e) in the limit 1/G -> 0 for e <= e_c."""
    return g1_from(e, eta_star_over_G(1.0 / (1.0 + e), inv_G(e, e_c, kc.e_m), kc), kc)


def g2_kc(e_c: float, M: float, kc: KineticConsts) -> float:
    """g2(alpha) = (36/25) sqrt(6)/sqrt(pi^3) J^2(e_c) (1-eps_r^2) / (F^3(e_c) g1(e_c) M_cs^3)
    (Appendix B), e_c = e_c(alpha), M = M_cs(alpha); J, F at e_c in the limit 1/G -> 0.
    With it the rigid steady state at e -> e_c+ has the stress ratio M_cs (tests)."""
    J = J_fn(e_c, e_c, kc)
    F = 0.5 * (1.0 + kc.eps_n)
    return 36.0 / 25.0 * math.sqrt(6.0) / math.pi**1.5 * J * J * kc.one_m_er2 / (F**3 * g1_kc(e_c, e_c, kc) * M**3)


def g2(alpha: float, params: Params) -> float:
    """g2(alpha_sigma) (Appendix B) at Lode angle alpha [rad]: e_c(alpha) from Eq. 12,
    M_cs(alpha) from Eq. 36 with the quasi-static gamma."""
    col = params.collisional
    ec = cs.e_c(alpha, col.e_cc, col.e_ce)
    return g2_kc(ec, cs.M_cs(alpha, params.quasi_static.gamma), kinetic_consts(params.micro, col))


def correlation_length_kc(e: float, T: float, Je_dot: float, e_c: float, g2: float, kc: KineticConsts) -> float:
    """L = max{d, d^2 g1(e) g2 J_e-dot / T^(1/2)} [m] (Appendix B); J_e-dot [1/s] is the norm
    of the deviatoric strain rate (ERRATA B10). Use `inv_correlation_length_kc` near T = 0."""
    sT = math.sqrt(T)
    ell = kc.d * kc.d * g1_kc(e, e_c, kc) * g2 * Je_dot
    return kc.d if ell <= kc.d * sT else ell / sT


def inv_correlation_length_kc(e: float, T: float, Je_dot: float, e_c: float, g2: float, kc: KineticConsts) -> float:
    """1/L [1/m] = min{1/d, T^(1/2) / (d^2 g1 g2 J_e-dot)} (Appendix B); finite at T = 0
    and at J_e-dot = 0."""
    ell = kc.d * kc.d * g1_kc(e, e_c, kc) * g2 * Je_dot
    sT = math.sqrt(T)
    return 1.0 / kc.d if ell <= kc.d * sT else sT / ell


def correlation_length(e: float, T: float, Je_dot: float, alpha: float, params: Params) -> float:
    """L [m] (Appendix B) at Lode angle alpha [rad]; wrapper of `correlation_length_kc`."""
    col = params.collisional
    ec = cs.e_c(alpha, col.e_cc, col.e_ce)
    return correlation_length_kc(e, T, Je_dot, ec, g2(alpha, params), kinetic_consts(params.micro, col))


# --- optional compilation --------------------------------------------------------------

#: Plain-float kernels, callees before callers.
KERNELS = (
    "q", "g0", "dg0_de", "inv_G", "g0_tilde", "eta_star_over_G", "phi_all", "f_all", "F_all",
    "f_r_kc", "J_fn", "g1_from", "g1_kc", "g2_kc", "correlation_length_kc", "inv_correlation_length_kc",
)


def compile_kernels(jit, names, module_globals: dict, bound: dict | None = None) -> dict:
    """Compile `names` (functions of `module_globals`, callees first) with `jit`, each bound
    to a copy of the module's globals in which its callees (and `bound`) are the compiled
    versions, so compiled kernels call compiled kernels. Returns {name: compiled}."""
    g = dict(module_globals)
    g.update(bound or {})
    out = {}
    for n in names:
        f = module_globals[n]
        out[n] = g[n] = jit(types.FunctionType(f.__code__, g, n, f.__defaults__, f.__closure__))
    return out


def jit_kernels(jit) -> types.SimpleNamespace:
    """Compiled copies of `KERNELS` (e.g. jit = numba.njit(cache=True)); attribute access:
    `K = jit_kernels(njit(cache=True)); K.F_all(e, T, e_c, kc)`. Beware numba's on-disk
    cache: a caller's cache is not invalidated when only a callee's file changes."""
    return types.SimpleNamespace(**compile_kernels(jit, KERNELS, globals()))

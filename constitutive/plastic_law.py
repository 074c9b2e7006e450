"""The quasi-static plastic law (Section 3.2, Eqs. 13-33): linear elasticity, the yield
function and its gradients, the flow rule, the mixed isotropic-kinematic hardening and the
elastoplastic tangent. How it is integrated along a strain path: `constitutive.integrator`.

Variables: sigma = sigma_qs [Pa] (3x3, compression positive), chi the back-stress (unit 3x3
tensor, chi = I/sqrt(3) for an isotropic material), r_c [Pa] the cap size, e the void ratio.
Rates per unit plastic multiplier Lambda (eps_pl-dot = Lambda-dot n).

The kernels (`*_qs`, compiled) take a `QSConsts` tuple built once from the parameters
(`qs_consts`); the functions taking `Params` are the documented API. Critical-state functions
are those of `constitutive.critical_state`: M_cs and Psi compiled as they are; e_c (Eq. 12),
theta_hat (Eq. 30) and xi_hat (Eq. 33) are linear in cos 3 alpha, so the kernels interpolate
in cos 3 alpha between their values at alpha = 0 and pi/3 (computed by critical_state; tests
check the equality at any alpha).
"""
from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np

from constitutive import critical_state as cs
from constitutive.jit import njit
from constitutive.kernels import cof, cos3, ddot, det, dev, iso, lin, lode_lin, norm, trace
from constitutive.params import Params
from constitutive.tensors import ETA_FACTOR, SQRT3

SQRT3_2 = math.sqrt(1.5)

#: ERRATA B8: sign of delta_2 Phi in F_d (Eq. 21). As printed (+1) loading below the critical
#: stress ratio dilates; -1 is standard stress-dilatancy, F_d = delta_1 Psi + delta_2 (M - eta),
#: and is the reading that reproduces the paper's figures (loose compacts from the start,
#: dense dilates, Fig. 8B); see tests/test_paper_model_claims.py.
B8_SIGN = -1.0

#: angle [rad] between the yield-surface normal and the isotropic axis within which the unit
#: deviatoric flow direction of Eq. 20 is regularised (READINGS R2, `flow_qs`)
VERTEX_ANGLE = 0.2
#: |d| (Eq. 29, dimensionless) below which the direction d/|d| of Eq. 28 is regularised
#: (READINGS R3, `flow_qs`)
TIP_WIDTH = 0.01

M_cs_compiled = njit(cache=True)(cs.M_cs)  # Eq. 36, critical_state's code compiled
Psi_compiled = njit(cache=True)(cs.Psi)  # Eq. 22, critical_state's code compiled


class QSConsts(NamedTuple):
    """Floats derived once from Params for the kernels (SI units)."""

    lam: float  # Lame lambda [Pa] of E, nu (3.2.1)
    mu: float  # shear modulus [Pa]
    A: float  # 3 beta (gamma - 3), Eq. 15
    B: float  # (9/4)(gamma - 1), Eq. 15
    gamma: float
    delta_1: float
    delta_2: float
    theta_psi: float
    c_pc: float
    c_ppsi: float
    B_p: float
    xi_psi: float
    ec_0: float  # e_c at alpha = 0 and pi/3 (Eq. 12)
    ec_60: float
    th_0: float  # theta_hat at Psi = 0, alpha = 0 and pi/3 (Eq. 30)
    th_60: float
    xi_0: float  # xi_hat at alpha = 0 and pi/3 (Eq. 33)
    xi_60: float
    a: float  # Eq. 23
    E_p: float  # [Pa]
    ftol: float  # |f| accepted on the yield surface [-]
    stol: float  # local relative error per substep [-]
    b8_sign: float  # sign of delta_2 Phi in Eq. 21 (ERRATA B8)
    vertex: float  # regularisation angle of Eq. 20's deviatoric direction [rad] (VERTEX_ANGLE)
    tip: float  # regularisation of Eq. 28's direction d/|d| (TIP_WIDTH)


@functools.lru_cache(maxsize=64)
def qs_consts(params: Params, ftol: float = 1e-10, stol: float = 1e-5, b8_sign: float = B8_SIGN,
              vertex: float = VERTEX_ANGLE, tip: float = TIP_WIDTH) -> QSConsts:
    """Kernel constants of `params` (cached). ftol: yield-surface tolerance on f (f is
    dimensionless, O(1)); stol: relative local error per substep of the stress update;
    b8_sign: the reading of ERRATA B8 (the other one only to show it fails)."""
    qs, col, mic = params.quasi_static, params.collisional, params.micro
    lam = qs.E * qs.nu / ((1.0 + qs.nu) * (1.0 - 2.0 * qs.nu))
    mu = qs.E / (2.0 * (1.0 + qs.nu))
    a60 = math.pi / 3.0
    return QSConsts(
        lam=lam, mu=mu,
        A=3.0 * qs.beta * (qs.gamma - 3.0), B=2.25 * (qs.gamma - 1.0), gamma=qs.gamma,
        delta_1=qs.delta_1, delta_2=qs.delta_2, theta_psi=qs.theta_psi,
        c_pc=qs.c_pc, c_ppsi=qs.c_ppsi, B_p=qs.B_p, xi_psi=qs.xi_psi,
        ec_0=cs.e_c(0.0, col.e_cc, col.e_ce), ec_60=cs.e_c(a60, col.e_cc, col.e_ce),
        th_0=cs.theta_hat(0.0, 0.0, qs.theta_cc, qs.theta_ce, qs.theta_psi),
        th_60=cs.theta_hat(0.0, a60, qs.theta_cc, qs.theta_ce, qs.theta_psi),
        xi_0=cs.xi_hat(0.0, qs.theta_cc, qs.theta_ce), xi_60=cs.xi_hat(a60, qs.theta_cc, qs.theta_ce),
        a=cs.a(mic.mu_p), E_p=mic.E_p, ftol=ftol, stol=stol, b8_sign=b8_sign, vertex=vertex, tip=tip,
    )


@njit(cache=True)
def elastic_qs(k, a):
    """D_el : a = lambda tr(a) I + 2 mu a (linear isotropic elasticity, 3.2.1)."""
    o = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            o[i, j] = 2.0 * k.mu * a[i, j]
    return iso(o, k.lam * trace(a))


# --- yield function (Eqs. 15-19) --------------------------------------------------------------


@njit(cache=True)
def yield_qs(k, sig, chi, rc):
    """f (Eq. 15) with r = sigma:chi (16), J2* (17), J3* (18), s* = sigma - r chi (19).

    +inf outside the closed surface: where r <= 0, and beyond the apex, where the deviatoric
    part g(t) = 3 B t:t - 9 sqrt(3) gamma det t of Eq. 15 (t = s*/r) decreases outward along
    t (t : dg/dt < 0; in compression eta > 2B/gamma = 3.09): there f <= 0 again only on a
    spurious, unbounded branch in the tension region."""
    r = ddot(sig, chi)
    if not (r > 0.0 and rc > 0.0 and math.isfinite(r / rc)):
        return np.inf
    t = lin(1.0 / r, sig, -1.0, chi)  # s*/r
    tt, dt = ddot(t, t), det(t)
    if 6.0 * k.B * tt - 27.0 * SQRT3 * k.gamma * dt < 0.0:  # t : dg/dt < 0 (t : cof t = 3 det t)
        return np.inf
    return k.A * math.log(r / rc) + k.B * 3.0 * tt - k.gamma * 9.0 * SQRT3 * dt


@njit(cache=True)
def gradients_qs(k, sig, chi, rc):
    """(f, df/dsigma, df/dchi, df/d ln r_c) of Eq. 15. With t = s*/r and
    G = df/dt = 6 B t - 9 sqrt(3) gamma cof(t):
    df/dsigma = [A chi + G - (G:sigma) chi / r] / r,  df/dchi = A sigma/r - (G:sigma) sigma/r^2 - G,
    df/d ln r_c = -A."""
    r = ddot(sig, chi)
    t = lin(1.0 / r, sig, -1.0, chi)
    f = k.A * math.log(r / rc) + k.B * 3.0 * ddot(t, t) - k.gamma * 9.0 * SQRT3 * det(t)
    G = lin(6.0 * k.B, t, -9.0 * SQRT3 * k.gamma, cof(t))
    Gs = ddot(G, sig)
    m = lin(1.0 / r, G, (k.A - Gs / r) / r, chi)
    dchi = lin((k.A - Gs / r) / r, sig, -1.0, G)
    return f, m, dchi, -k.A


# --- flow rule and hardening (Eqs. 20-33) ----------------------------------------------------


@njit(cache=True)
def unit_scale(x, w):
    """c with c a ~ a/|a| for a vector a of norm x: exactly 1/x for x >= w, (2 - x/w)/w below
    (c x = smoothstep, C1 at w, linear at 0): the unit direction regularised over |a| < w."""
    if x >= w:
        return 1.0 / x
    return (2.0 - x / w) / w


@njit(cache=True)
def state_fns_qs(k, sig, e):
    """(cos 3 alpha, Psi, Phi) of sigma_qs and e: Psi Eq. 22 with e_c(alpha) Eq. 12,
    Phi = eta - M_cs(alpha) Eq. 24, M_cs Eq. 36; alpha the Lode angle of sigma_qs."""
    s = dev(sig)
    I1 = trace(sig)
    c3 = cos3(s)
    psi = Psi_compiled(e, lode_lin(k.ec_0, k.ec_60, c3), I1, k.a, k.E_p)
    phi = ETA_FACTOR * norm(s) / I1 - M_cs_compiled(math.acos(c3) / 3.0, k.gamma)
    return c3, psi, phi


@njit(cache=True)
def lnrc_rate_qs(k, v, chi, c3, psi):
    """d ln r_c along a plastic strain (rate) v, Eqs. 31-33 (ERRATA B7: sqrt(3) on the
    pseudo-volumetric term; B9: ':' contractions), xi (Eq. 32 with Eq. 33) at cos 3 alpha = c3
    and Psi = psi."""
    vc = ddot(v, chi)
    xi = lode_lin(k.xi_0, k.xi_60, c3) - k.xi_psi * psi
    return (SQRT3 * vc + xi * norm(lin(1.0, v, -vc, chi))) / k.B_p


@njit(cache=True)
def flow_qs(k, sig, chi, rc, e, w):
    """Everything the rate equations need at one state.

    w in [0, 1]: the weight of the kinematic hardening, h_chi = w x Eq. 25's rate (1 in the
    quasi-static regime, 0 in the collisional one: the back stress is frozen where kinetic
    theory, which has no anisotropy, carries the stress; READINGS R1, `model.chi_weight`).
    Returns (f, m = df/dsigma, n (Eq. 20), h_chi = d chi/d Lambda (Eqs. 25-30),
    h_lnrc = d ln r_c/d Lambda (Eqs. 31-33), H (Eq. 14)).
    """
    f, m, dchi, dlnrc = gradients_qs(k, sig, chi, rc)
    c3, psi, phi = state_fns_qs(k, sig, e)
    # Eq. 20: associated in the deviatoric plane; Eq. 21 (ERRATA B8 sign of delta_2 Phi)
    Fd = k.delta_1 * psi + k.b8_sign * k.delta_2 * phi
    md = dev(m)
    nm = norm(md)
    # READINGS R2: Eq. 20's unit deviatoric direction is undefined where dev m = 0 (the point of the
    # surface whose normal is isotropic, which isotropic compaction drives the stress to: a vertex of
    # the flow rule); regularised for normals within k.vertex of the isotropic axis (exact beyond),
    # the limit being the purely volumetric n = (F_d/3) I (the flow at the isotropic initial state)
    sc = SQRT3_2 * unit_scale(nm, k.vertex * norm(m))
    n = iso(lin(sc, md, 0.0, md), Fd / 3.0)
    n_norm = norm(n)  # Eq. 26 per unit Lambda: sqrt(eps_p-dot : eps_p-dot) (ERRATA B9)
    # Eqs. 27-30: kinematic hardening towards chi_hat
    cp = k.c_pc - k.c_ppsi * psi
    r = ddot(sig, chi)
    d = dev(lin(SQRT3 / r, sig, -SQRT3, chi))  # Eq. 29: sqrt(3) dev(s*)/r
    nd = norm(d)
    th = lode_lin(k.th_0, k.th_60, c3) - k.theta_psi * psi  # Eq. 30
    # Eq. 28; READINGS R3: d/|d| is undefined at the tip of the cap (s* = 0, sigma along chi, where
    # isotropic compaction drives the stress), and flips across it: regularised over |d| < k.tip
    # (exact beyond, so that r_c-dot = 0 at critical state still), the limit being the average of
    # the two sides, chi_hat = cos(theta_hat) I/sqrt(3)
    chi_hat = iso(lin(math.sin(th) * unit_scale(nd, k.tip), d, 0.0, d), math.cos(th) / SQRT3)
    wc = w * cp * n_norm  # Eqs. 25-26, weighted by w (READINGS R1)
    h_chi = lin(wc, chi_hat, -wc * ddot(chi, chi_hat), chi)
    # Eqs. 31-33 (ERRATA B7: sqrt(3) on the pseudo-volumetric term; B9: ':' contractions)
    h_lnrc = lnrc_rate_qs(k, n, chi, c3, psi)
    H = -(dlnrc * h_lnrc + ddot(dchi, h_chi))  # Eq. 14
    return f, m, n, h_chi, h_lnrc, H


@njit(cache=True)
def tangent_qs(k, sig, chi, rc, e, w):
    """D_qs (Eq. 13) at a state on the yield surface as a 3x3x3x3 array (w: see `flow_qs`)."""
    f, m, n, h_chi, h_lnrc, H = flow_qs(k, sig, chi, rc, e, w)
    Dn = elastic_qs(k, n)
    Dm = elastic_qs(k, m)
    den = ddot(m, Dn) + H
    D = np.zeros((3, 3, 3, 3))
    for i in range(3):
        for j in range(3):
            D[i, j, i, j] += k.mu
            D[i, j, j, i] += k.mu
            for p in range(3):
                if i == j:
                    D[i, i, p, p] += k.lam
                for q in range(3):
                    D[i, j, p, q] -= Dn[i, j] * Dm[p, q] / den
    return D


# --- public API (Params in, numpy out) -----------------------------------------------------


def as_floats(a) -> np.ndarray:
    """a as a C-contiguous float64 array (the kernels' argument type)."""
    return np.ascontiguousarray(a, dtype=float)


def chi_weight_arg(w) -> float:
    """w, the weight of chi's rate, as a float in [0, 1] (ValueError otherwise)."""
    w = float(w)
    if not 0.0 <= w <= 1.0:
        raise ValueError(f"w = {w!r} must be in [0, 1]")
    return w


def yield_function(sig, chi, r_c: float, params: Params) -> float:
    """f(sigma_qs, chi, r_c) of Eq. 15 (dimensionless; +inf where sigma:chi <= 0)."""
    return float(yield_qs(qs_consts(params), as_floats(sig), as_floats(chi), float(r_c)))


def yield_gradients(sig, chi, r_c: float, params: Params):
    """(f, df/dsigma [1/Pa], df/dchi, df/dr_c [1/Pa]) of Eq. 15."""
    f, m, dchi, dlnrc = gradients_qs(qs_consts(params), as_floats(sig), as_floats(chi), float(r_c))
    return float(f), m, dchi, float(dlnrc) / float(r_c)


def r_c_through(sig, chi, params: Params) -> float:
    """The cap size r_c [Pa] that puts sigma on the yield surface (f = 0 in Eq. 15):
    r_c = r exp[(B J2* - gamma J3*)/A]; r_c = I1/sqrt(3) for isotropic sigma, chi = I/sqrt(3)."""
    k = qs_consts(params)
    sig, chi = as_floats(sig), as_floats(chi)
    r = float(np.vdot(sig, chi))
    return r * math.exp((yield_qs(k, sig, chi, r)) / k.A)


def state_functions(sig, e: float, params: Params):
    """(alpha [rad], Psi Eq. 22, Phi Eq. 24) of sigma_qs and e."""
    c3, psi, phi = state_fns_qs(qs_consts(params), as_floats(sig), float(e))
    return math.acos(c3) / 3.0, float(psi), float(phi)


def dilatancy(sig, e: float, params: Params) -> float:
    """F_d = delta_1 Psi + B8_SIGN delta_2 Phi (Eq. 21, ERRATA B8); > 0 compacts."""
    k = qs_consts(params)
    _, psi, phi = state_functions(sig, e, params)
    return k.delta_1 * psi + k.b8_sign * k.delta_2 * phi


def flow(sig, chi, r_c: float, e: float, params: Params, w: float = 1.0) -> dict:
    """At a state: f, m = df/dsigma, n (Eq. 20), h_chi = dchi/dLambda (Eq. 25, times the
    weight w in [0, 1] of `flow_qs`; 1: the quasi-static regime), h_rc = dr_c/dLambda [Pa]
    (Eq. 31) and H (Eq. 14), per unit plastic multiplier."""
    f, m, n, h_chi, h_lnrc, H = flow_qs(qs_consts(params), as_floats(sig), as_floats(chi), float(r_c), float(e),
                                        chi_weight_arg(w))
    return {"f": float(f), "m": m, "n": n, "h_chi": h_chi, "h_rc": float(h_lnrc) * float(r_c), "H": float(H)}


def elastic_energy(sig, params: Params):
    """E_qs,el = (1/2) D_el : eps_el : eps_el = (1/2) sigma_qs : D_el^-1 : sigma_qs [J/m^3]
    (Section 5.1.4; linear elasticity, so eps_el = D_el^-1 : sigma_qs); a float for one
    3x3 sigma_qs, an array for a stack (..., 3, 3)."""
    qs = params.quasi_static
    sig = as_floats(sig)
    tr = np.trace(sig, axis1=-2, axis2=-1)
    E = 0.5 * ((1.0 + qs.nu) * np.einsum("...ij,...ij->...", sig, sig) - qs.nu * tr * tr) / qs.E
    return float(E) if E.ndim == 0 else E


def D_el(params: Params) -> np.ndarray:
    """Linear isotropic elastic stiffness (3.2.1), 3x3x3x3 [Pa]."""
    k = qs_consts(params)
    from constitutive.tensors import I4_SYM, IXI
    return k.lam * IXI + 2.0 * k.mu * I4_SYM


def D_qs(sig, chi, r_c: float, e: float, params: Params, w: float = 1.0) -> np.ndarray:
    """Elastoplastic tangent D_qs (Eq. 13) at a state on the yield surface, 3x3x3x3 [Pa]
    (w: the weight of chi's rate, as in `flow`)."""
    return tangent_qs(qs_consts(params), as_floats(sig), as_floats(chi), float(r_c), float(e), chi_weight_arg(w))

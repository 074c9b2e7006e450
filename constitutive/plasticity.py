"""Quasi-static elastoplasticity (Section 3.2, Eqs. 13-33): yield function, flow rule,
mixed isotropic-kinematic hardening, elastoplastic tangent, and the stress update.

Variables: sigma = sigma_qs [Pa] (3x3, compression positive), chi the back-stress (unit 3x3
tensor, chi = I/sqrt(3) for an isotropic material), r_c [Pa] the cap size, e the void ratio.
Rates per unit plastic multiplier Lambda (eps_pl-dot = Lambda-dot n).

The hot functions are numba kernels (`@njit`) taking a `QSConsts` tuple built once from the
parameters (`qs_consts`); the functions without a leading underscore take `Params` and are
the documented API. Critical-state functions are those of `constitutive.critical_state`:
M_cs and Psi compiled as they are; e_c (Eq. 12), theta_hat (Eq. 30) and xi_hat (Eq. 33) are
linear in cos 3 alpha, so the kernels interpolate in cos 3 alpha between their values at
alpha = 0 and pi/3 (computed by critical_state; tests check the equality at any alpha).

Stress update (`update`): elastic trial, intersection with f = 0 (Illinois method), then
explicit modified-Euler substepping of the rate equations (Eqs. 13, 25, 31) with local
error control, and after every substep a consistent return to f = 0 (Sloan et al. 2001);
stiff, stalled or collapsed-cap paths go on by backward Euler under step-doubling error control.
ln r_c is integrated (Eq. 31 is linear in r_c), chi is renormalised to unit norm.
Eq. 25's rate is weighted by w in [0, 1] (`_flow`): the back stress is frozen in the collisional
regime (our reading of Sections 1 and 5.2, not an ERRATA item; the weight: `model._chi_weight`).
"""
from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numpy as np

from constitutive import critical_state as cs
from constitutive.jit import KERNEL_SOURCES, njit  # noqa: F401 (KERNEL_SOURCES: re-exported)
from constitutive.params import Params

SQRT3 = math.sqrt(3.0)
SQRT3_2 = math.sqrt(1.5)
ETA_FACTOR = 3.0 * SQRT3_2  # eta = 3 sqrt(3/2) J_s / I1 (Eq. 24, ERRATA B10)

#: ERRATA B8: sign of delta_2 Phi in F_d (Eq. 21). As printed (+1) loading below the critical
#: stress ratio dilates; -1 is standard stress-dilatancy, F_d = delta_1 Psi + delta_2 (M - eta),
#: and is the reading that reproduces the paper's figures (loose compacts from the start,
#: dense dilates, Fig. 8B); see tests/test_paper_model_claims.py.
B8_SIGN = -1.0

#: angle [rad] between the yield-surface normal and the isotropic axis within which the unit
#: deviatoric flow direction of Eq. 20 is regularised (see `_flow`)
VERTEX_ANGLE = 0.2
#: |d| (Eq. 29, dimensionless) below which the direction d/|d| of Eq. 28 is regularised (see `_flow`)
TIP_WIDTH = 0.01

_M_cs = njit(cache=True)(cs.M_cs)  # Eq. 36, critical_state's code compiled
_Psi = njit(cache=True)(cs.Psi)  # Eq. 22, critical_state's code compiled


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


# --- small tensor kernels (explicit loops: numba compiles them much faster than array
# expressions) ---------------------------------------------------------------------------


@njit(cache=True)
def _lin(a, x, b, y):
    """a x + b y of 3x3 tensors x, y (new array)."""
    o = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            o[i, j] = a * x[i, j] + b * y[i, j]
    return o


@njit(cache=True)
def _iso(x, c):
    """x + c I (new array)."""
    o = x.copy()
    for i in range(3):
        o[i, i] += c
    return o


@njit(cache=True)
def _ddot(a, b):
    """a:b of 3x3 tensors."""
    s = 0.0
    for i in range(3):
        for j in range(3):
            s += a[i, j] * b[i, j]
    return s


@njit(cache=True)
def _norm(a):
    return math.sqrt(_ddot(a, a))


@njit(cache=True)
def _tr(a):
    return a[0, 0] + a[1, 1] + a[2, 2]


@njit(cache=True)
def _dev(a):
    """Deviator of a 3x3 tensor (new array)."""
    return _iso(a, -_tr(a) / 3.0)


@njit(cache=True)
def _det(a):
    return (a[0, 0] * (a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1])
            - a[0, 1] * (a[1, 0] * a[2, 2] - a[1, 2] * a[2, 0])
            + a[0, 2] * (a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]))


@njit(cache=True)
def _cof(a):
    """d det(a) / d a for symmetric a: a.a - tr(a) a + (1/2)(tr^2 a - tr a.a) I (Cayley-Hamilton)."""
    aa = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            aa[i, j] = a[i, 0] * a[0, j] + a[i, 1] * a[1, j] + a[i, 2] * a[2, j]
    tr = _tr(a)
    return _iso(_lin(1.0, aa, -tr, a), 0.5 * (tr * tr - _tr(aa)))


@njit(cache=True)
def _el(k, a):
    """D_el : a = lambda tr(a) I + 2 mu a (linear isotropic elasticity, 3.2.1)."""
    o = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            o[i, j] = 2.0 * k.mu * a[i, j]
    return _iso(o, k.lam * _tr(a))


@njit(cache=True)
def _cos3(s):
    """cos 3 alpha of a deviator s: (3 sqrt 3 / 2) det s / J2^(3/2), J2 = s:s/2; 1 if s = 0.
    Evaluated on s/|s| (J2 = 1/2): det s would underflow for |s| < 1e-100 (a liquefied
    quasi-static stress under constant volume falls that far)."""
    n = _norm(s)
    if not n > 0.0:
        return 1.0
    c = 3.0 * math.sqrt(6.0) * _det(_lin(1.0 / n, s, 0.0, s))  # (3 sqrt 3 / 2) det(u) / (1/2)^(3/2)
    return min(1.0, max(-1.0, c))


@njit(cache=True)
def _lode_lin(x0, x60, c3):
    """Value at cos 3 alpha = c3 of a quantity linear in cos 3 alpha (Eqs. 12, 30, 33)."""
    return 0.5 * ((x0 + x60) + (x0 - x60) * c3)


# --- yield function (Eqs. 15-19) --------------------------------------------------------------


@njit(cache=True)
def _yield(k, sig, chi, rc):
    """f (Eq. 15) with r = sigma:chi (16), J2* (17), J3* (18), s* = sigma - r chi (19).

    +inf outside the closed surface: where r <= 0, and beyond the apex, where the deviatoric
    part g(t) = 3 B t:t - 9 sqrt(3) gamma det t of Eq. 15 (t = s*/r) decreases outward along
    t (t : dg/dt < 0; in compression eta > 2B/gamma = 3.09): there f <= 0 again only on a
    spurious, unbounded branch in the tension region."""
    r = _ddot(sig, chi)
    if not (r > 0.0 and rc > 0.0 and math.isfinite(r / rc)):
        return np.inf
    t = _lin(1.0 / r, sig, -1.0, chi)  # s*/r
    tt, dt = _ddot(t, t), _det(t)
    if 6.0 * k.B * tt - 27.0 * SQRT3 * k.gamma * dt < 0.0:  # t : dg/dt < 0 (t : cof t = 3 det t)
        return np.inf
    return k.A * math.log(r / rc) + k.B * 3.0 * tt - k.gamma * 9.0 * SQRT3 * dt


@njit(cache=True)
def _gradients(k, sig, chi, rc):
    """(f, df/dsigma, df/dchi, df/d ln r_c) of Eq. 15. With t = s*/r and
    G = df/dt = 6 B t - 9 sqrt(3) gamma cof(t):
    df/dsigma = [A chi + G - (G:sigma) chi / r] / r,  df/dchi = A sigma/r - (G:sigma) sigma/r^2 - G,
    df/d ln r_c = -A."""
    r = _ddot(sig, chi)
    t = _lin(1.0 / r, sig, -1.0, chi)
    f = k.A * math.log(r / rc) + k.B * 3.0 * _ddot(t, t) - k.gamma * 9.0 * SQRT3 * _det(t)
    G = _lin(6.0 * k.B, t, -9.0 * SQRT3 * k.gamma, _cof(t))
    Gs = _ddot(G, sig)
    m = _lin(1.0 / r, G, (k.A - Gs / r) / r, chi)
    dchi = _lin((k.A - Gs / r) / r, sig, -1.0, G)
    return f, m, dchi, -k.A


# --- state functions of the flow and hardening rules ---------------------------------------


@njit(cache=True)
def _unit_scale(x, w):
    """c with c a ~ a/|a| for a vector a of norm x: exactly 1/x for x >= w, (2 - x/w)/w below
    (c x = smoothstep, C1 at w, linear at 0): the unit direction regularised over |a| < w."""
    if x >= w:
        return 1.0 / x
    return (2.0 - x / w) / w


@njit(cache=True)
def _state_fns(k, sig, e):
    """(cos 3 alpha, Psi, Phi) of sigma_qs and e: Psi Eq. 22 with e_c(alpha) Eq. 12,
    Phi = eta - M_cs(alpha) Eq. 24, M_cs Eq. 36; alpha the Lode angle of sigma_qs."""
    s = _dev(sig)
    I1 = _tr(sig)
    c3 = _cos3(s)
    psi = _Psi(e, _lode_lin(k.ec_0, k.ec_60, c3), I1, k.a, k.E_p)
    phi = ETA_FACTOR * _norm(s) / I1 - _M_cs(math.acos(c3) / 3.0, k.gamma)
    return c3, psi, phi


@njit(cache=True)
def _lnrc_rate(k, v, chi, c3, psi):
    """d ln r_c along a plastic strain (rate) v, Eqs. 31-33 (ERRATA B7: sqrt(3) on the
    pseudo-volumetric term; B9: ':' contractions), xi (Eq. 32 with Eq. 33) at cos 3 alpha = c3
    and Psi = psi."""
    vc = _ddot(v, chi)
    xi = _lode_lin(k.xi_0, k.xi_60, c3) - k.xi_psi * psi
    return (SQRT3 * vc + xi * _norm(_lin(1.0, v, -vc, chi))) / k.B_p


@njit(cache=True)
def _flow(k, sig, chi, rc, e, w):
    """Everything the rate equations need at one state.

    w in [0, 1]: the weight of the kinematic hardening, h_chi = w x Eq. 25's rate (1 in the
    quasi-static regime, 0 in the collisional one: the back stress is frozen where kinetic
    theory, which has no anisotropy, carries the stress; our reading of Sections 1 and 5.2,
    not an ERRATA item; see `model._chi_weight`).
    Returns (f, m = df/dsigma, n (Eq. 20), h_chi = d chi/d Lambda (Eqs. 25-30),
    h_lnrc = d ln r_c/d Lambda (Eqs. 31-33), H (Eq. 14)).
    """
    f, m, dchi, dlnrc = _gradients(k, sig, chi, rc)
    c3, psi, phi = _state_fns(k, sig, e)
    # Eq. 20: associated in the deviatoric plane; Eq. 21 (ERRATA B8 sign of delta_2 Phi)
    Fd = k.delta_1 * psi + k.b8_sign * k.delta_2 * phi
    md = _dev(m)
    nm = _norm(md)
    # Eq. 20's unit deviatoric direction is undefined where dev m = 0 (the point of the surface whose
    # normal is isotropic, which isotropic compaction drives the stress to: a vertex of the flow
    # rule); regularised for normals within k.vertex of the isotropic axis (exact beyond), the
    # limit being the purely volumetric n = (F_d/3) I (the flow at the isotropic initial state)
    sc = SQRT3_2 * _unit_scale(nm, k.vertex * _norm(m))
    n = _iso(_lin(sc, md, 0.0, md), Fd / 3.0)
    n_norm = _norm(n)  # Eq. 26 per unit Lambda: sqrt(eps_p-dot : eps_p-dot) (ERRATA B9)
    # Eqs. 27-30: kinematic hardening towards chi_hat
    cp = k.c_pc - k.c_ppsi * psi
    r = _ddot(sig, chi)
    d = _dev(_lin(SQRT3 / r, sig, -SQRT3, chi))  # Eq. 29: sqrt(3) dev(s*)/r
    nd = _norm(d)
    th = _lode_lin(k.th_0, k.th_60, c3) - k.theta_psi * psi  # Eq. 30
    # Eq. 28; d/|d| is undefined at the tip of the cap (s* = 0, sigma along chi, where isotropic
    # compaction drives the stress), and flips across it: regularised over |d| < k.tip (exact
    # beyond, so that r_c-dot = 0 at critical state still), the limit being the average of the
    # two sides, chi_hat = cos(theta_hat) I/sqrt(3)
    chi_hat = _iso(_lin(math.sin(th) * _unit_scale(nd, k.tip), d, 0.0, d), math.cos(th) / SQRT3)
    wc = w * cp * n_norm  # Eqs. 25-26, weighted by w (chi frozen in the collisional regime)
    h_chi = _lin(wc, chi_hat, -wc * _ddot(chi, chi_hat), chi)
    # Eqs. 31-33 (ERRATA B7: sqrt(3) on the pseudo-volumetric term; B9: ':' contractions)
    h_lnrc = _lnrc_rate(k, n, chi, c3, psi)
    H = -(dlnrc * h_lnrc + _ddot(dchi, h_chi))  # Eq. 14
    return f, m, n, h_chi, h_lnrc, H


@njit(cache=True)
def _plastic_rates(k, sig, chi, lnrc, e, deps, w):
    """Forward-Euler increments over a strain increment deps on the yield surface:
    dLambda = m:D:deps / (m:D:n + H) (consistency, Eqs. 13-14), >= 0 (w: see `_flow`); returns
    (dsig, dchi, dlnrc, deps_pl, dLambda)."""
    f, m, n, h_chi, h_lnrc, H = _flow(k, sig, chi, math.exp(lnrc), e, w)
    Dm = _el(k, m)
    num = _ddot(Dm, deps)
    den = _ddot(Dm, n) + H
    dl = num / den if num > 0.0 and den > 0.0 else 0.0
    return _el(k, _lin(1.0, deps, -dl, n)), _lin(dl, h_chi, 0.0, h_chi), dl * h_lnrc, _lin(dl, n, 0.0, n), dl


@njit(cache=True)
def _normalise(chi):
    return _lin(1.0 / _norm(chi), chi, 0.0, chi)


@njit(cache=True)
def _return_to_surface(k, sig, chi, lnrc, epl, e, w):
    """Consistent correction of the drift off f = 0 (Sloan et al. 2001): move along D:n
    and the hardening rates by dLambda = f/(m:D:n + H); normal correction if that fails."""
    for _ in range(20):
        if abs(_yield(k, sig, chi, math.exp(lnrc))) <= k.ftol:  # on f = 0 and on the closed surface
            return sig, chi, lnrc, epl, True
        f, m, n, h_chi, h_lnrc, H = _flow(k, sig, chi, math.exp(lnrc), e, w)
        if not math.isfinite(f):
            break
        Dn = _el(k, n)
        dl = f / (_ddot(m, Dn) + H)
        s1 = _lin(1.0, sig, -dl, Dn)
        c1 = _normalise(_lin(1.0, chi, dl, h_chi))
        l1 = lnrc + dl * h_lnrc
        if abs(_yield(k, s1, c1, math.exp(l1))) < abs(f):
            sig, chi, lnrc, epl = s1, c1, l1, _lin(1.0, epl, dl, n)
        else:
            sig = _lin(1.0, sig, -f / _ddot(m, m), m)
    return sig, chi, lnrc, epl, abs(_yield(k, sig, chi, math.exp(lnrc))) <= 10.0 * k.ftol


@njit(cache=True)
def _crossing(k, sig, chi, rc, dsig_el, a0, a1):
    """alpha in [a0, a1] with f(sig + alpha dsig_el) = 0, given f(a0) < 0 < f(a1)
    (Illinois method; bisection where f is infinite)."""
    f0 = _yield(k, _lin(1.0, sig, a0, dsig_el), chi, rc)
    f1 = _yield(k, _lin(1.0, sig, a1, dsig_el), chi, rc)
    side = 0
    for _ in range(200):
        am = 0.5 * (a0 + a1) if math.isinf(f1) or f1 == f0 else a1 - f1 * (a1 - a0) / (f1 - f0)
        fm = _yield(k, _lin(1.0, sig, am, dsig_el), chi, rc)
        if abs(fm) <= 0.1 * k.ftol or (a1 - a0) < 1e-15:
            return am
        if fm > 0.0:
            a1, f1 = am, fm
            if side == 1 and not math.isinf(f0):
                f0 *= 0.5
            side = 1
        else:
            a0, f0 = am, fm
            if side == -1 and not math.isinf(f1):
                f1 *= 0.5
            side = -1
    return a1


@njit(cache=True)
def _elastic_fraction(k, sig, chi, rc, deps):
    """Fraction alpha of the straight path deps that is elastic: 1 if the elastic path stays
    inside f <= 0 (checked at 32 points, so that a large increment cannot cross the closed
    surface and land inside again), else the first crossing of f = 0 (Illinois method);
    0 when loading starts on the surface."""
    dsig = _el(k, deps)
    f0 = _yield(k, sig, chi, rc)
    if f0 >= -k.ftol:
        m = _gradients(k, sig, chi, rc)[1]
        if _ddot(m, dsig) >= -1e-6 * _norm(m) * _norm(dsig):
            return 0.0  # on the surface and loading
    n = 32
    a_in = 0.0
    for j in range(1, n + 1):
        fj = _yield(k, _lin(1.0, sig, j / n, dsig), chi, rc)
        if fj > k.ftol:
            if a_in == 0.0 and f0 >= -k.ftol:
                return 0.0  # left the surface inwards too little to resolve: plastic
            return _crossing(k, sig, chi, rc, dsig, a_in, j / n)
        if fj < -k.ftol:
            a_in = j / n
    return 1.0


@njit(cache=True)
def _pack(a, v, off):
    v[off], v[off + 1], v[off + 2] = a[0, 0], a[1, 1], a[2, 2]
    v[off + 3], v[off + 4], v[off + 5] = a[0, 1], a[1, 2], a[0, 2]


@njit(cache=True)
def _unpack(v, off):
    a = np.empty((3, 3))
    a[0, 0], a[1, 1], a[2, 2] = v[off], v[off + 1], v[off + 2]
    a[0, 1] = a[1, 0] = v[off + 3]
    a[1, 2] = a[2, 1] = v[off + 4]
    a[0, 2] = a[2, 0] = v[off + 5]
    return a


@njit(cache=True)
def _be_residual(k, y, sig_tr, chi_n, lnrc_n, e1, scale, dscale, w):
    """Backward-Euler residual over one plastic increment, unknowns y = (sigma/r_c (6),
    chi (6), ln r_c, dLambda/dscale): sigma = sigma_tr - dLambda D:n, chi and ln r_c
    advanced by dLambda times their rates, all at the end state, and f = 0 there."""
    R = np.empty(14)
    lnrc = y[12]
    if not (abs(lnrc) < 700.0 and y[13] >= 0.0):  # dLambda >= 0 (Kuhn-Tucker): near the apex of a
        # collapsed cap the normal reverses, and a root with dLambda < 0 (a plastic flow against
        # deps that hardens r_c) also satisfies the other 13 equations
        R[:] = np.inf
        return R
    rc = math.exp(lnrc)
    sig = _lin(rc, _unpack(y, 0), 0.0, sig_tr)
    chi = _unpack(y, 6)
    if not math.isfinite(_yield(k, sig, chi, rc)):
        R[:] = np.inf
        return R
    f, m, n, h_chi, h_lnrc, H = _flow(k, sig, chi, rc, e1, w)
    dl = y[13] * dscale
    _pack(_lin(1.0 / scale, _lin(1.0, sig, -1.0, sig_tr), dl / scale, _el(k, n)), R, 0)
    _pack(_lin(1.0, chi, -1.0, _normalise(_lin(1.0, chi_n, dl, h_chi))), R, 6)
    R[12] = lnrc - lnrc_n - dl * h_lnrc
    R[13] = f
    return R


@njit(cache=True)
def _lin_solve(A, b):
    """x with A x = b (Gaussian elimination with partial pivoting, as LAPACK's gesv, hand-written
    so that no kernel needs LAPACK: see `jit._set_up_numba`); (False, x) when A is singular."""
    n = b.size
    M = A.copy()
    x = b.copy()
    for p in range(n):
        q = p + np.argmax(np.abs(M[p:, p]))
        if M[q, p] == 0.0:
            return False, x
        if q != p:
            for j in range(n):
                M[p, j], M[q, j] = M[q, j], M[p, j]
            x[p], x[q] = x[q], x[p]
        for i in range(p + 1, n):
            f = M[i, p] / M[p, p]
            for j in range(p, n):
                M[i, j] -= f * M[p, j]
            x[i] -= f * x[p]
    for i in range(n - 1, -1, -1):
        for j in range(i + 1, n):
            x[i] -= M[i, j] * x[j]
        x[i] /= M[i, i]
    return True, x


@njit(cache=True)
def _be_jacobian(k, y, R, sig_tr, chi_n, lnrc_n, e1, scale, dscale, w):
    """Forward-difference Jacobian of `_be_residual` at y (R its value there); a column whose
    forward point is outside the domain is taken backwards."""
    Jm = np.empty((14, 14))
    for j in range(14):
        yp = y.copy()
        h = 1e-7 * max(1.0, abs(y[j]))
        yp[j] += h
        Rp = _be_residual(k, yp, sig_tr, chi_n, lnrc_n, e1, scale, dscale, w)
        if not math.isfinite(Rp[0]):
            yp[j] -= 2.0 * h
            Rp = _be_residual(k, yp, sig_tr, chi_n, lnrc_n, e1, scale, dscale, w)
            h = -h
        Jm[:, j] = (Rp - R) / h
    return Jm


#: residual reduction per Newton iteration of `_implicit_step` below which its Jacobian is reused
CHORD_RATIO = 0.1


@njit(cache=True)
def _implicit_step(k, sig, chi, lnrc, epl, e1, deps, guess, J0, w):
    """Plastic increment deps from a state on the surface by backward Euler (Newton on
    `_be_residual` with a forward-difference Jacobian, reused while it contracts by
    CHORD_RATIO, and backtracking). For increments that are large against the elastic range
    (E |deps| >> |sigma|: the collapsed cap of a liquefied material), where explicit substeps
    would have to be ~|sigma|/E, and for stiff rate equations (STIFF_RHO). guess: starting
    unknowns y of `_be_residual` (empty: the start state, dLambda rigid-plastic); J0: a
    Jacobian to start the chord steps with (empty: none).
    Returns (sig, chi, lnrc, epl, converged, y, the last Jacobian)."""
    sig_tr = _lin(1.0, sig, 1.0, _el(k, deps))
    scale = _norm(sig) + _norm(_el(k, deps))
    dscale = _norm(deps)
    R = np.empty(14)
    if guess.size:
        y = guess.copy()
        R = _be_residual(k, y, sig_tr, chi, lnrc, e1, scale, dscale, w)
    if not (guess.size and math.isfinite(R[0])):
        y = np.empty(14)
        _pack(_lin(1.0 / math.exp(lnrc), sig, 0.0, sig), y, 0)
        _pack(chi, y, 6)
        y[12] = lnrc
        y[13] = 1.0 / SQRT3_2  # rigid-plastic guess: dLambda |n_dev| ~ |deps|
        R = _be_residual(k, y, sig_tr, chi, lnrc, e1, scale, dscale, w)
    if not math.isfinite(R[0]):
        return sig, chi, lnrc, epl, False, y, J0
    Jm = J0 if J0.size else np.empty((14, 14))
    have_J, fresh, nr_prev = J0.size > 0, False, 0.0
    for it in range(60):
        nr = math.sqrt(np.sum(R * R))
        if nr <= 1e-11:
            break
        # a fresh Jacobian unless the one at hand still contracted by CHORD_RATIO (chord steps)
        if not have_J or (it > 0 and nr > CHORD_RATIO * nr_prev):
            Jm, have_J, fresh = _be_jacobian(k, y, R, sig_tr, chi, lnrc, e1, scale, dscale, w), True, True
        nr_prev = nr
        solved, dy = _lin_solve(Jm, -R)
        if not solved and fresh:
            return sig, chi, lnrc, epl, False, y, Jm
        lam, accepted = 1.0, False
        for _ in range(30 if fresh else int(solved)):  # an old Jacobian: refreshed rather than backtracked
            yn = y + lam * dy
            Rn = _be_residual(k, yn, sig_tr, chi, lnrc, e1, scale, dscale, w)
            accepted = math.isfinite(Rn[0]) and math.sqrt(np.sum(Rn * Rn)) < (1.0 - 1e-4 * lam) * nr
            if accepted:
                break
            lam *= 0.5
        if not (accepted or fresh):
            have_J = False
            continue
        y, R, fresh = yn, Rn, False
        if not math.isfinite(R[0]):
            return sig, chi, lnrc, epl, False, y, Jm
    ok = math.sqrt(np.sum(R * R)) <= 1e-9
    lnrc1 = y[12]
    sig1 = _lin(math.exp(lnrc1), _unpack(y, 0), 0.0, sig)
    chi1 = _normalise(_unpack(y, 6))
    f, m, n, h_chi, h_lnrc, H = _flow(k, sig1, chi1, math.exp(lnrc1), e1, w)
    return sig1, chi1, lnrc1, _lin(1.0, epl, y[13] * dscale, n), ok, y, Jm


#: accepted explicit substeps beyond which `_update` finishes the path by backward Euler when the
#: increment is stiff (|D_el : deps| > STIFF_RATIO |sigma|) or the substeps stall (the proposed
#: substep below STALL_RATIO times the largest accepted one: shrinking onto a singular point),
#: or in any case after 64 times as many
MAX_EXPLICIT_SUBSTEPS = 64
STIFF_RATIO = 10.0
STALL_RATIO = 1e-3
#: |D_el : deps| > COLLAPSED_RATIO |sigma|: a collapsed cap (the path spans more than this many
#: elastic ranges), backward Euler for the whole plastic part (explicit substeps would need
#: ~COLLAPSED_RATIO of them and, reused with a perturbed deps, are not a smooth function of it)
COLLAPSED_RATIO = 1e3
#: pieces (accepted or not) after which `_implicit_rest` gives up and the update fails (the
#: driver then takes a smaller step), so that one compiled update is bounded (~1 s; the
#: driver's stol 1e-4 takes ~600 on a collapsing cap, stol 1e-6 ~2500). A path it cannot
#: resolve (the tip of the cap with a flow that dilates there, m : D_el : n + H < 0)
#: otherwise shrank its pieces towards MIN_PIECE for minutes within one compiled call, which
#: no alarm interrupts, and a driver's Newton replays that path in every evaluation (a Fig. 19
#: arrest, session 7)
MAX_IMPLICIT_TRIES = 5000
#: |ds2 - ds1| > STIFF_RHO |ds1| on an accepted substep (modified Euler's corrector against its
#: predictor, ~ h |lambda| along the fastest mode of the rate equations): the substeps are held
#: at the explicit scheme's stability limit by a stiff mode, not by the accuracy of the path
#: (e.g. the Lode-angle mode of sigma_qs near critical state away from 0 and 60 deg, relaxing
#: within ~1e-5 strain); the rest of the path is then backward Euler (L-stable), and explicit
#: substeps go on if that fails
STIFF_RHO = 1.0
#: smallest piece of the path (fraction of its plastic part) the substeps are refined to
MIN_PIECE = 1e-12
#: the apex of the yield surface: a dilating path slides the stress down the surface to its
#: vertex at the origin (Eq. 15: r = r_c exp(-g(t)/A) -> 0 as the obliquity term g(t) grows),
#: where substeps crawl on the surface's curvature. A path heading for the vertex
#: (chi : D_el : deps < 0) whose stress has come within r = sigma : chi < APEX_RATIO r_c of it,
#: on the scale of the surface, and has shed its load, |sigma| < APEX_SHED max(|sigma_0|,
#: |D_el : deps|), ends there (`_apex_rest`; the tests' paths run at r/r_c ~ 0.1-1: on the cap
#: or near the critical state line; a surface elongated enough to hold r/r_c < APEX_RATIO at
#: full load is followed, not cut)
APEX_RATIO = 1e-5
#: ... or, for a skeleton whose stress is below the substeps' resolution s_floor (a share of
#: the total stress: liquefied, the load collisional), within APEX_NEAR r_c of the vertex:
#: below the band r/r_c ~ 0.1-1 where loaded paths run. Without it such a path (H_0-100_2
#: with a DEM calibration, r/r_c 0.02 and |sigma_qs| ~ 1% of |sigma| at J_e 0.088) crawls on
#: the curvature for minutes inside one kernel call
APEX_NEAR = 0.05
APEX_SHED = 0.05
#: |tr deps| / |deps| below which an increment counts as isochoric in `_at_apex` (a constant-
#: volume path holds tr deps = 0 to the driver's Newton tolerance, ~1e-9 of the increment)
APEX_ISOCHORIC = 1e-6
#: points along the return from an elastic trial at which `_returns_to_vertex` looks for the surface
APEX_SAMPLES = 32


@njit(cache=True)
def _e_at(one_e, tr, a_el, tau):
    """e at the fraction tau of a path's plastic part (Eq. 3: 1 + e = (1 + e_n) exp(-tr deps),
    the elastic fraction a_el first)."""
    return one_e * math.exp(-(a_el + tau * (1.0 - a_el)) * tr) - 1.0


@njit(cache=True)
def _implicit_piece(k, sig, chi, lnrc, epl, one_e, tr, a_el, deps, t0, t1, chain, w):
    """Backward-Euler step over the plastic path's fractions [t0, t1] (e at t1, Eq. 3).
    chain (y0, y1, l, J): the unknowns of `_be_residual` at the start and end of the piece
    just before, of length l (0: none, or not backward Euler), and its last Jacobian; Newton
    starts from their linear extrapolation with that Jacobian, a rule that a replay of the
    substeps repeats exactly.
    Returns (sig, chi, lnrc, epl, converged, chain of this piece)."""
    l = t1 - t0
    y0 = np.empty(14)
    _pack(_lin(1.0 / math.exp(lnrc), sig, 0.0, sig), y0, 0)
    _pack(chi, y0, 6)
    y0[12], y0[13] = lnrc, 0.0
    guess, J0 = np.empty(0), np.empty((0, 14))
    if chain[2] > 0.0:
        guess = chain[1] + (l / chain[2]) * (chain[1] - chain[0])
        guess[13] = chain[1][13]
        J0 = chain[3].copy()
    e1 = _e_at(one_e, tr, a_el, t1)
    s1, c1, l1, p1, good, y1, J1 = _implicit_step(k, sig, chi, lnrc, epl, e1, _lin(l * (1.0 - a_el), deps, 0.0, deps),
                                                  guess, J0, w)
    return s1, c1, l1, p1, good, (y0, y1, l, J1)


@njit(cache=True)
def _at_apex(k, sig, chi, lnrc, e, deps, s_ref, s_floor, w):
    """Whether sigma is at the apex of the yield surface and deps keeps it there: sigma is
    within APEX_RATIO r_c of the vertex and has shed its load (APEX_SHED; s_ref =
    max(|sigma_0|, |D_el : deps|) [Pa] of the path), or within APEX_NEAR r_c of it with
    |sigma| below s_floor [Pa] (the resolution the substeps keep, a fraction of the total
    stress: a skeleton carrying less than that share of the load, the rest collisional); and
    deps heads for the apex: chi : D_el : deps < 0 (a dilating increment), or its elastic
    trial sigma + D_el : deps lies outside the surface and the return from it runs to the
    vertex (`_returns_to_vertex`; always so for an increment that does not compact,
    tr deps <= APEX_ISOCHORIC |deps|: an isochoric shear of a skeleton liquefied at constant
    volume cannot leave the vertex). A compacting increment whose return meets the surface
    off the vertex is followed: it loads the skeleton again (a flow arrested at constant
    pressure, the collisional share handing the load back). e, w: as in `_flow`."""
    r, rc, s = _ddot(sig, chi), math.exp(lnrc), _norm(sig)
    if not (r < APEX_RATIO * rc and s < APEX_SHED * s_ref or r < APEX_NEAR * rc and s < s_floor):
        return False
    d = _el(k, deps)
    if _ddot(chi, d) < 0.0:
        return True
    trial = _lin(1.0, sig, 1.0, d)
    if not _yield(k, trial, chi, rc) > 0.0:
        return False
    return _tr(deps) <= APEX_ISOCHORIC * _norm(deps) or _returns_to_vertex(k, sig, chi, rc, e, trial, w)


@njit(cache=True)
def _returns_to_vertex(k, sig, chi, rc, e, trial, w):
    """Whether the return from an elastic trial outside the surface, along the plastic flow
    at sigma (sigma_tr - L D_el : n, Eq. 20's n at a point near the vertex, where the
    surface is a cone and n depends on sigma's direction only), passes the vertex (r =
    sigma : chi = 0) before it enters the surface (f <= 0 at one of APEX_SAMPLES points):
    the trial lies in the vertex's return region. A flow that does not lower r
    (chi : D_el : n <= 0) never reaches the vertex."""
    n = _flow(k, sig, chi, rc, e, w)[2]
    dn = _el(k, n)
    drop = _ddot(chi, dn)
    if not drop > 0.0:
        return False
    L0 = _ddot(chi, trial) / drop  # r = 0 there
    for i in range(1, APEX_SAMPLES):
        if _yield(k, _lin(1.0, trial, -L0 * i / APEX_SAMPLES, dn), chi, rc) <= 0.0:
            return False
    return True


@njit(cache=True)
def _apex_rest(k, sig, chi, lnrc, epl, one_e, tr, a_el, deps, tau):
    """The plastic path from tau to its end at the apex: the skeleton carries (almost) no
    load, the rest of deps is plastic strain, r_c follows Eq. 31 (ERRATA B7) along it with
    xi (Eq. 32) at the apex state, sigma scales with r_c (f is homogeneous of degree 0 in
    (sigma, r_c): it stays on f = 0), and chi stays (at the vertex the direction of s* is
    not set by the path). Returns (sig, chi, lnrc, epl)."""
    dp = _lin((1.0 - tau) * (1.0 - a_el), deps, 0.0, deps)
    c3, psi, phi = _state_fns(k, sig, _e_at(one_e, tr, a_el, tau))
    dln = _lnrc_rate(k, dp, chi, c3, psi)
    return _lin(math.exp(dln), sig, 0.0, sig), chi, lnrc + dln, _lin(1.0, epl, 1.0, dp)


@njit(cache=True)
def _record(used, nacc, v):
    """used with v at index nacc (grown when full)."""
    if nacc >= used.size:
        used = np.concatenate((used, np.empty(used.size)))
    used[nacc] = v
    return used


@njit(cache=True)
def _implicit_rest(k, sig, chi, lnrc, epl, one_e, tr, a_el, deps, tau, s_floor, used, nacc, fall_back, chain, w,
                   s_ref):
    """Backward Euler from tau to the end of the plastic path with local error control: a
    piece h is one step against two half steps, accepted (the two half steps) when their
    difference is within k.stol (stress relative to max(|sigma|, s_floor), ln r_c, chi), else
    shrunk (halved when that suffices: the first half step is then the next whole one); the
    next piece grows with sqrt(stol/err) (BE's local error ~ h^2). Half-step ends t are
    recorded in used as 3 - t (in [2, 3); the path's end is 2). A failed solve shrinks the
    piece, or returns at once when fall_back (the caller goes on with explicit substeps); so
    do pieces that stall (below STALL_RATIO times the largest accepted one), a path at the
    apex (`_at_apex`). After MAX_IMPLICIT_TRIES pieces it gives up (gave_up: the update fails).
    chain: as in `_implicit_piece`; s_ref [Pa]: as in `_at_apex`.
    Returns (sig, chi, lnrc, epl, used, nacc, tau, finished, chain, gave_up)."""
    h, grow, tA, h_max, tries = 1.0 - tau, 2.0, -1.0, 0.0, 0
    while tau < 1.0 - 1e-14:
        tries += 1
        if tries > MAX_IMPLICIT_TRIES:
            return sig, chi, lnrc, epl, used, nacc, tau, False, chain, True
        # pieces shrinking onto a singular point, or at the apex
        if h < STALL_RATIO * h_max or _at_apex(k, sig, chi, lnrc, _e_at(one_e, tr, a_el, tau), deps, s_ref, s_floor, w):
            return sig, chi, lnrc, epl, used, nacc, tau, False, chain, False
        v1 = 2.0 if h >= 1.0 - tau else 3.0 - (tau + h)
        t1 = 3.0 - v1
        vm = 3.0 - (tau + 0.5 * (t1 - tau))
        tm = 3.0 - vm
        if t1 != tA:  # else: A is the last attempt's first half step
            sA, cA, lA, pA, gA, _ = _implicit_piece(k, sig, chi, lnrc, epl, one_e, tr, a_el, deps, tau, t1, chain, w)
        good = gA
        if good:
            sB, cB, lB, pB, good, chB = _implicit_piece(k, sig, chi, lnrc, epl, one_e, tr, a_el, deps, tau, tm, chain,
                                                        w)
        if good:
            sC, cC, lC, pC, good, chC = _implicit_piece(k, sB, cB, lB, pB, one_e, tr, a_el, deps, tm, t1, chB, w)
        err = 0.0
        if good:
            err = max(_norm(_lin(1.0, sA, -1.0, sC)) / max(_norm(sC), s_floor), abs(lA - lC),
                      _norm(_lin(1.0, cA, -1.0, cC)))
        if not good and (fall_back or t1 - tau <= MIN_PIECE):
            return sig, chi, lnrc, epl, used, nacc, tau, False, chain, False
        if not good or (err > k.stol and t1 - tau > MIN_PIECE):
            f = 0.25 if not good else max(0.9 * math.sqrt(k.stol / err), 0.1)
            tA = -1.0
            if good and f >= 0.5:
                f, tA = 0.5, tm
                sA, cA, lA, pA = sB, cB, lB, pB
            h = (t1 - tau) * f
            grow = 1.0
            continue
        sig, chi, lnrc, epl, chain = sC, cC, lC, pC, chC
        used = _record(used, nacc, vm)
        used = _record(used, nacc + 1, v1)
        nacc += 2
        h_max = max(h_max, t1 - tau)
        h = (t1 - tau) * min(0.9 * math.sqrt(k.stol / max(err, 1e-300)), grow)
        grow, tA = 2.0, -1.0
        tau = t1
    return sig, chi, lnrc, epl, used, nacc, 1.0, True, chain, False


@njit(cache=True)
def _update(k, sig, chi, rc, epl, e, deps, taus, s_floor, w):
    """Quasi-static update for a straight strain path deps from (sig, chi, rc, epl, e).

    w in [0, 1]: the weight of chi's rate (`_flow`), constant over the path.
    s_floor [Pa]: the local stress error is measured relative to max(|sigma|, s_floor)
    (a driver passes a fraction of the total stress: the quasi-static part need not be
    resolved more finely than its share of the total).
    taus: substep ends as fractions of the plastic part of the path; empty for adaptive
    substeps (error control with k.stol), else reused as given, so that the update is a
    smooth function of deps (a driver's Newton iterations reuse the first evaluation's).
    When the adaptive substeps would exceed MAX_EXPLICIT_SUBSTEPS on a stiff increment or
    stall, or are stiffness-bound (STIFF_RHO), or the cap has collapsed (COLLAPSED_RATIO),
    the rest of the path is error-controlled backward Euler (`_implicit_rest`), its substep
    ends t marked in taus as 3 - t (the final one 2). A path that reaches the apex of the
    surface (`_at_apex`) at t ends there (`_apex_rest`), marked as 4 - t.
    Returns (sig, chi, rc, epl, e, taus_used, plastic, ok). e follows Eq. 3 exactly:
    1 + e = (1 + e_n) exp(-tr deps_partial) along the path.
    """
    one_e = 1.0 + e
    tr = _tr(deps)
    a_el = _elastic_fraction(k, sig, chi, rc, deps)
    dsig_el = _el(k, deps)
    sig = _lin(1.0, sig, a_el, dsig_el)
    if a_el >= 1.0:
        return sig, chi, rc, epl, one_e * math.exp(-tr) - 1.0, taus[:0], False, True
    adaptive = taus.size == 0
    used = np.empty(64 * MAX_EXPLICIT_SUBSTEPS + 1) if adaptive else taus.copy()
    stiff = _norm(dsig_el) > STIFF_RATIO * _norm(sig)
    s_ref = max(_norm(sig), _norm(dsig_el))
    lnrc = math.log(rc)
    tau, dtau, dtau_max, nsub, nacc, ok, rejected = 0.0, 1.0, 0.0, 0, 0, True, False
    force_implicit = adaptive and _norm(dsig_el) > COLLAPSED_RATIO * _norm(sig)
    stiff_bound, stiff_switch, many = False, adaptive, False  # STIFF_RHO; stiff_switch: not yet failed
    chain = (np.zeros(14), np.zeros(14), 0.0, np.zeros((14, 14)))  # the last backward-Euler piece (`_implicit_piece`)
    while tau < 1.0 - 1e-14:
        if _at_apex(k, sig, chi, lnrc, _e_at(one_e, tr, a_el, tau), deps, s_ref, s_floor, w) if adaptive else nacc < used.size and used[nacc] > 3.0:
            sig, chi, lnrc, epl = _apex_rest(k, sig, chi, lnrc, epl, one_e, tr, a_el, deps, tau)
            used = _record(used, nacc, 4.0 - tau) if adaptive else used
            nacc += 1
            tau = 1.0
            break
        if adaptive:
            # after MAX_EXPLICIT_SUBSTEPS, backward Euler for the rest when it is stiff (large
            # against the elastic range) or the substeps stall, in any case after 64 times as
            # many; `used` holds only what this call wrote (never read ahead of nacc)
            many = nacc >= MAX_EXPLICIT_SUBSTEPS or nsub >= 4 * MAX_EXPLICIT_SUBSTEPS
            stalled = dtau < STALL_RATIO * dtau_max
            implicit = force_implicit or stiff_bound or (many and (stiff or stalled or nacc >= 64 * MAX_EXPLICIT_SUBSTEPS))
        elif nacc >= used.size:
            break
        else:
            implicit = force_implicit or used[nacc] > 1.5
        if implicit and adaptive:
            fall_back = stiff_bound and not force_implicit and not many
            sig, chi, lnrc, epl, used, nacc, tau, done, chain, gave_up = _implicit_rest(
                k, sig, chi, lnrc, epl, one_e, tr, a_el, deps, tau, s_floor, used, nacc, fall_back, chain, w, s_ref)
            if done or gave_up:
                ok = ok and done
                break
            if fall_back:
                stiff_bound, stiff_switch = False, False  # explicit substeps after all
                continue
            if _at_apex(k, sig, chi, lnrc, _e_at(one_e, tr, a_el, tau), deps, s_ref, s_floor, w):
                continue
        if implicit:  # replayed backward-Euler substep, or the failed error-controlled one's rest
            t1 = 3.0 - used[nacc] if not adaptive and used[nacc] > 1.5 else 1.0
            sig, chi, lnrc, epl, good, chain = _implicit_piece(k, sig, chi, lnrc, epl, one_e, tr, a_el, deps, tau, t1,
                                                               chain, w)
            used = _record(used, nacc, 3.0 - t1)
            nacc += 1
            ok = ok and good
            tau = t1
            continue
        dtau = min(dtau, 1.0 - tau) if adaptive else used[nacc] - tau
        T0 = a_el + tau * (1.0 - a_el)
        dT = dtau * (1.0 - a_el)
        de = _lin(dT, deps, 0.0, deps)
        e0 = one_e * math.exp(-T0 * tr) - 1.0
        e1 = one_e * math.exp(-(T0 + dT) * tr) - 1.0
        ds1, dc1, dl1, dp1, _ = _plastic_rates(k, sig, chi, lnrc, e0, de, w)
        s_pred, c_pred = _lin(1.0, sig, 1.0, ds1), _normalise(_lin(1.0, chi, 1.0, dc1))
        nsub += 1
        if not math.isfinite(_yield(k, s_pred, c_pred, math.exp(lnrc + dl1))):
            # the Euler predictor left the closed surface's domain (no rates there)
            if adaptive and dtau > 1e-6:
                dtau *= 0.1
                rejected = True
            else:
                force_implicit = True
            continue
        ds2, dc2, dl2, dp2, _ = _plastic_rates(k, s_pred, c_pred, lnrc + dl1, e1, de, w)
        s_new = _lin(1.0, sig, 0.5, _lin(1.0, ds1, 1.0, ds2))
        err = max(0.5 * _norm(_lin(1.0, ds2, -1.0, ds1)) / max(_norm(s_new), s_floor), 0.5 * abs(dl2 - dl1),
                  0.5 * _norm(_lin(1.0, dc2, -1.0, dc1)))
        if adaptive and err > k.stol and dtau > MIN_PIECE:
            dtau *= max(0.9 * math.sqrt(k.stol / err), 0.1)
            rejected = True
            continue
        if stiff_switch and _norm(_lin(1.0, ds2, -1.0, ds1)) > STIFF_RHO * _norm(ds1):
            stiff_bound = True  # backward Euler from here, this substep included
            continue
        sig = s_new
        chi = _normalise(_lin(1.0, chi, 0.5, _lin(1.0, dc1, 1.0, dc2)))
        lnrc += 0.5 * (dl1 + dl2)
        epl = _lin(1.0, epl, 0.5, _lin(1.0, dp1, 1.0, dp2))
        tau += dtau
        if adaptive:
            used = _record(used, nacc, tau)
        nacc += 1
        dtau_max = max(dtau_max, dtau)
        chain = (chain[0], chain[1], 0.0, chain[3])
        sig, chi, lnrc, epl, good = _return_to_surface(k, sig, chi, lnrc, epl, e1, w)
        ok = ok and good
        dtau *= min(0.9 * math.sqrt(k.stol / max(err, 1e-300)), 1.0 if rejected else 2.0)
        rejected = False
    ok = ok and tau >= 1.0 - 1e-12
    return sig, chi, math.exp(lnrc), epl, one_e * math.exp(-tr) - 1.0, used[:nacc], True, ok


@njit(cache=True)
def _tangent(k, sig, chi, rc, e, w):
    """D_qs (Eq. 13) at a state on the yield surface as a 3x3x3x3 array (w: see `_flow`)."""
    f, m, n, h_chi, h_lnrc, H = _flow(k, sig, chi, rc, e, w)
    Dn = _el(k, n)
    Dm = _el(k, m)
    den = _ddot(m, Dn) + H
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


def _arr(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=float)


def _weight(w) -> float:
    """w as a float in [0, 1] (ValueError otherwise)."""
    w = float(w)
    if not 0.0 <= w <= 1.0:
        raise ValueError(f"w = {w!r} must be in [0, 1]")
    return w


def yield_function(sig, chi, r_c: float, params: Params) -> float:
    """f(sigma_qs, chi, r_c) of Eq. 15 (dimensionless; +inf where sigma:chi <= 0)."""
    return float(_yield(qs_consts(params), _arr(sig), _arr(chi), float(r_c)))


def yield_gradients(sig, chi, r_c: float, params: Params):
    """(f, df/dsigma [1/Pa], df/dchi, df/dr_c [1/Pa]) of Eq. 15."""
    f, m, dchi, dlnrc = _gradients(qs_consts(params), _arr(sig), _arr(chi), float(r_c))
    return float(f), m, dchi, float(dlnrc) / float(r_c)


def r_c_through(sig, chi, params: Params) -> float:
    """The cap size r_c [Pa] that puts sigma on the yield surface (f = 0 in Eq. 15):
    r_c = r exp[(B J2* - gamma J3*)/A]; r_c = I1/sqrt(3) for isotropic sigma, chi = I/sqrt(3)."""
    k = qs_consts(params)
    sig, chi = _arr(sig), _arr(chi)
    r = float(np.vdot(sig, chi))
    return r * math.exp((_yield(k, sig, chi, r)) / k.A)


def state_functions(sig, e: float, params: Params):
    """(alpha [rad], Psi Eq. 22, Phi Eq. 24) of sigma_qs and e."""
    c3, psi, phi = _state_fns(qs_consts(params), _arr(sig), float(e))
    return math.acos(c3) / 3.0, float(psi), float(phi)


def dilatancy(sig, e: float, params: Params) -> float:
    """F_d = delta_1 Psi + B8_SIGN delta_2 Phi (Eq. 21, ERRATA B8); > 0 compacts."""
    k = qs_consts(params)
    _, psi, phi = state_functions(sig, e, params)
    return k.delta_1 * psi + k.b8_sign * k.delta_2 * phi


def flow(sig, chi, r_c: float, e: float, params: Params, w: float = 1.0) -> dict:
    """At a state: f, m = df/dsigma, n (Eq. 20), h_chi = dchi/dLambda (Eq. 25, times the
    weight w in [0, 1] of `_flow`; 1: the quasi-static regime), h_rc = dr_c/dLambda [Pa]
    (Eq. 31) and H (Eq. 14), per unit plastic multiplier."""
    f, m, n, h_chi, h_lnrc, H = _flow(qs_consts(params), _arr(sig), _arr(chi), float(r_c), float(e), _weight(w))
    return {"f": float(f), "m": m, "n": n, "h_chi": h_chi, "h_rc": float(h_lnrc) * float(r_c), "H": float(H)}


def elastic_energy(sig, params: Params):
    """E_qs,el = (1/2) D_el : eps_el : eps_el = (1/2) sigma_qs : D_el^-1 : sigma_qs [J/m^3]
    (Section 5.1.4; linear elasticity, so eps_el = D_el^-1 : sigma_qs); a float for one
    3x3 sigma_qs, an array for a stack (..., 3, 3)."""
    qs = params.quasi_static
    sig = _arr(sig)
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
    return _tangent(qs_consts(params), _arr(sig), _arr(chi), float(r_c), float(e), _weight(w))


class QSUpdate(NamedTuple):
    """Result of `update`: the new quasi-static state and how it was reached."""

    sig: np.ndarray  # sigma_qs [Pa]
    chi: np.ndarray
    r_c: float  # [Pa]
    eps_pl: np.ndarray
    e: float
    taus: np.ndarray  # substep ends, as fractions of the plastic part of the path
    plastic: bool
    ok: bool  # every substep returned to |f| <= ftol

    @property
    def n_substeps(self) -> int:
        return int(self.taus.size)


_NO_TAUS = np.empty(0)


def update(sig, chi, r_c: float, eps_pl, e: float, deps, params: Params, consts: QSConsts | None = None,
           taus=None, s_floor: float = 0.0, w: float = 1.0) -> QSUpdate:
    """Quasi-static state after the strain increment deps (straight path; Eqs. 3, 13-33).
    taus: substep ends to reuse, None for adaptive substeps; s_floor [Pa], w (the weight of
    chi's rate, 1: the quasi-static regime): see `_update`."""
    k = consts if consts is not None else qs_consts(params)
    t = _NO_TAUS if taus is None else _arr(taus)
    out = _update(k, _arr(sig), _arr(chi), float(r_c), _arr(eps_pl), float(e), _arr(deps), t, float(s_floor),
                  _weight(w))
    return QSUpdate(*out)

"""The Jacobian of the backward-Euler residual (`backward_euler.be_residual`) of a principal
increment, analytic: the tangent of the flow rule (Eqs. 15-33 in principal values, as
`plastic_law.flow_to` computes them) along the residual's 7 unknowns sigma/r_c, chi (3 each)
and ln r_c, chained into the residual's rows; dLambda/|deps| enters them linearly.

Principal vectors are 3-tuples (no arrays: a new array costs more than the arithmetic here,
NUMERICS.md "Speed"); the tangent of a norm or a direction where it is undefined (a zero
vector: the isotropic state, the tip of the cap) is taken as 0, and that of the clipped
cos 3 alpha as 0 where it is clipped. Newton only needs a good Jacobian (`backward_euler.be_newton` converges on the
residual), and NUMERICS.md, "Speed" says why this one instead of forward differences.
"""
from __future__ import annotations

import math

import numpy as np

from constitutive.jit import njit
from constitutive.kernels import lode_lin
from constitutive.plastic_law import M_cs_compiled, Psi_compiled, unit_scale
from constitutive.tensors import ETA_FACTOR, SQRT3, SQRT3_2

_C3 = 3.0 * math.sqrt(6.0)  # cos 3 alpha = _C3 det(s/|s|) of a deviator s


@njit(cache=True)
def _lin(a, x, b, y):
    """a x + b y of principal vectors x, y."""
    return (a * x[0] + b * y[0], a * x[1] + b * y[1], a * x[2] + b * y[2])


@njit(cache=True)
def _dot(x, y):
    return x[0] * y[0] + x[1] * y[1] + x[2] * y[2]


@njit(cache=True)
def _dev(x):
    """The deviator of a principal vector."""
    m = (x[0] + x[1] + x[2]) / 3.0
    return (x[0] - m, x[1] - m, x[2] - m)


@njit(cache=True)
def _iso(x, c):
    """x + c (1, 1, 1)."""
    return (x[0] + c, x[1] + c, x[2] + c)


@njit(cache=True)
def _cof(x):
    """The principal values of cof(x) = d det(x)/dx."""
    return (x[1] * x[2], x[0] * x[2], x[0] * x[1])


@njit(cache=True)
def _by(a, x):
    """a . x for a in (0, |x|]: the tangent of |x| along dx (0 where |x| = 0)."""
    return a / x if x > 0.0 else 0.0


@njit(cache=True)
def _unit_scale_t(x, w, xd, wd):
    """The tangent of `plastic_law.unit_scale`(x, w) for tangents xd, wd of x, w."""
    if x >= w:
        return -xd / (x * x)
    return (2.0 * x / w - 2.0) * wd / (w * w) - xd / (w * w)


@njit(cache=True)
def _M_cs_slope(k, c3):
    """dM_cs/d cos 3 alpha of Eq. 36: M_cs = C / cos(acos(-kappa cos 3 alpha)/3), with
    C = 3 / (2 sqrt((gamma - 1)/(gamma - 3))) and kappa = gamma (gamma - 3)^(1/2) / (gamma - 1)^(3/2)."""
    gm1, gm3 = k.gamma - 1.0, k.gamma - 3.0
    kappa = k.gamma * math.sqrt(gm3) / gm1 ** 1.5
    arg = -kappa * c3
    th = math.acos(arg) / 3.0
    c = 3.0 / (2.0 * math.sqrt(gm1 / gm3))
    return c * math.sin(th) * kappa / (3.0 * math.cos(th) ** 2 * math.sqrt(1.0 - arg * arg))


@njit(cache=True)
def jacobian(k, y, sig_tr, chi_n, e1, scale, dscale, w):
    """dR/dy (8, 8) of `backward_euler.be_residual` at the 8 unknowns y of a principal increment
    (sigma/r_c, chi, ln r_c, dLambda/|deps|; chi_n 3x3 diagonal, the other arguments as there):
    the flow (f, n, h_chi, h_lnrc of `plastic_law.flow_to`) and its tangents along sigma/r_c,
    chi and ln r_c, chained into the residual's rows."""
    rc, dl = math.exp(y[6]), y[7] * dscale
    sig, chi = (rc * y[0], rc * y[1], rc * y[2]), (y[3], y[4], y[5])
    s3g = 9.0 * SQRT3 * k.gamma
    r = _dot(sig, chi)  # Eqs. 15-19 (`gradients_to`)
    t = _lin(1.0 / r, sig, -1.0, chi)
    G = _lin(6.0 * k.B, t, -s3g, _cof(t))
    Gs = _dot(G, sig)
    q = (k.A - Gs / r) / r
    m, dchi = _lin(1.0 / r, G, q, chi), _lin(q, sig, -1.0, G)
    I1, s = sig[0] + sig[1] + sig[2], _dev(sig)  # Eqs. 12, 22, 24, 36 (`state_fns_to`)
    ns, det = math.sqrt(_dot(s, s)), s[0] * s[1] * s[2]
    c3 = _C3 * det / ns ** 3 if ns > 0.0 else 1.0
    turns = ns > 0.0 and -1.0 < c3 < 1.0  # else cos 3 alpha is clipped, its tangent 0
    c3 = min(1.0, max(-1.0, c3))
    psi = Psi_compiled(e1, lode_lin(k.ec_0, k.ec_60, c3), I1, k.a, k.E_p)
    phi = ETA_FACTOR * ns / I1 - M_cs_compiled(math.acos(c3) / 3.0, k.gamma)
    M_slope = _M_cs_slope(k, c3)
    Fd = k.delta_1 * psi + k.b8_sign * k.delta_2 * phi
    md = _dev(m)  # Eq. 20, READINGS R2
    nm, mm = math.sqrt(_dot(md, md)), math.sqrt(_dot(m, m))
    sc = SQRT3_2 * unit_scale(nm, k.vertex * mm)
    n = _iso(_lin(sc, md, 0.0, md), Fd / 3.0)
    n_norm = math.sqrt(_dot(n, n))
    cp = k.c_pc - k.c_ppsi * psi  # Eqs. 25-30, READINGS R3
    d = _lin(SQRT3, _dev(t), 0.0, t)
    nd = math.sqrt(_dot(d, d))
    th = lode_lin(k.th_0, k.th_60, c3) - k.theta_psi * psi
    ut, sn, cs = unit_scale(nd, k.tip), math.sin(th), math.cos(th)
    chat = _iso(_lin(sn * ut, d, 0.0, d), cs / SQRT3)
    wc, p = w * cp * n_norm, _dot(chi, chat)
    h_chi = _lin(wc, chat, -wc * p, chi)
    vc = _dot(n, chi)  # Eqs. 31-33
    o = _lin(1.0, n, -vc, chi)
    no = math.sqrt(_dot(o, o))
    xi = lode_lin(k.xi_0, k.xi_60, c3) - k.xi_psi * psi
    h_l = (SQRT3 * vc + xi * no) / k.B_p
    v = _lin(1.0, (chi_n[0, 0], chi_n[1, 1], chi_n[2, 2]), dl, h_chi)  # the residual's normalised chi
    nv = math.sqrt(_dot(v, v))
    N = _lin(1.0 / nv, v, 0.0, v)
    zero = (0.0, 0.0, 0.0)
    Jm = np.zeros((8, 8))
    for j in range(7):  # tangents along y_j: sigma/r_c (j < 3), chi (j < 6), ln r_c (sigma and r_c)
        e_j = (1.0 if j % 3 == 0 else 0.0, 1.0 if j % 3 == 1 else 0.0, 1.0 if j % 3 == 2 else 0.0)
        sd = _lin(rc, e_j, 0.0, e_j) if j < 3 else sig if j == 6 else zero
        cd, ld = e_j if 3 <= j < 6 else zero, 1.0 if j == 6 else 0.0
        rd = _dot(sd, chi) + _dot(sig, cd)
        td = _lin(1.0, _lin(1.0 / r, sd, -rd / (r * r), sig), -1.0, cd)
        cof_d = (td[1] * t[2] + t[1] * td[2], td[0] * t[2] + t[0] * td[2], td[0] * t[1] + t[0] * td[1])
        Gd = _lin(6.0 * k.B, td, -s3g, cof_d)
        Gsd = _dot(Gd, sig) + _dot(G, sd)
        qd = (-Gsd / r + Gs * rd / (r * r)) / r - (k.A - Gs / r) * rd / (r * r)
        mdt = _lin(1.0, _lin(1.0 / r, Gd, -rd / (r * r), G), 1.0, _lin(qd, chi, q, cd))
        I1d, sdt = sd[0] + sd[1] + sd[2], _dev(sd)
        nsd = _by(_dot(s, sdt), ns)
        c3d = _C3 * (_dot(_cof(s), sdt) / ns ** 3 - 3.0 * det * nsd / ns ** 4) if turns else 0.0
        psid = -0.5 * (k.ec_0 - k.ec_60) * c3d + 2.0 * I1d / (3.0 * k.a * k.E_p)
        phid = ETA_FACTOR * (nsd / I1 - ns * I1d / (I1 * I1)) - M_slope * c3d
        Fdd = k.delta_1 * psid + k.b8_sign * k.delta_2 * phid
        mdd = _dev(mdt)
        scd = SQRT3_2 * _unit_scale_t(nm, k.vertex * mm, _by(_dot(md, mdd), nm), k.vertex * _by(_dot(m, mdt), mm))
        ndt = _iso(_lin(scd, md, sc, mdd), Fdd / 3.0)
        ddt = _lin(SQRT3, _dev(td), 0.0, td)
        thd = 0.5 * (k.th_0 - k.th_60) * c3d - k.theta_psi * psid
        utd = _unit_scale_t(nd, k.tip, _by(_dot(d, ddt), nd), 0.0)
        chatd = _iso(_lin(cs * thd * ut + sn * utd, d, sn * ut, ddt), -sn * thd / SQRT3)
        wcd = w * (-k.c_ppsi * psid * n_norm + cp * _by(_dot(n, ndt), n_norm))
        pd = _dot(cd, chat) + _dot(chi, chatd)
        hcd = _lin(1.0, _lin(wcd, chat, wc, chatd), 1.0, _lin(-(wcd * p + wc * pd), chi, -wc * p, cd))
        vcd = _dot(ndt, chi) + _dot(n, cd)
        nod = _by(_dot(o, _lin(1.0, _lin(1.0, ndt, -vcd, chi), -vc, cd)), no)
        xid = 0.5 * (k.xi_0 - k.xi_60) * c3d - k.xi_psi * psid
        hld = (SQRT3 * vcd + xid * no + xi * nod) / k.B_p
        Dnd = _iso(_lin(2.0 * k.mu, ndt, 0.0, ndt), k.lam * (ndt[0] + ndt[1] + ndt[2]))  # D_el : dn
        vd = _lin(dl, hcd, 0.0, hcd)
        col_s = _lin(1.0 / scale, sd, dl / scale, Dnd)
        col_c = _lin(1.0, cd, -1.0, _lin(1.0 / nv, vd, -_dot(N, vd) / nv, N))
        for i in range(3):
            Jm[i, j], Jm[3 + i, j] = col_s[i], col_c[i]
        Jm[6, j] = ld - dl * hld
        Jm[7, j] = _dot(m, sd) + _dot(dchi, cd) - k.A * ld  # df/dsigma, df/dchi, df/dln r_c = -A
    Dn = _iso(_lin(2.0 * k.mu, n, 0.0, n), k.lam * (n[0] + n[1] + n[2]))  # along dLambda/|deps|
    vd = _lin(dscale, h_chi, 0.0, h_chi)
    dN = _lin(1.0 / nv, vd, -_dot(N, vd) / nv, N)
    for i in range(3):
        Jm[i, 7], Jm[3 + i, 7] = dscale * Dn[i] / scale, -dN[i]
    Jm[6, 7] = -dscale * h_l
    return Jm

"""Backward Euler over one plastic increment of the quasi-static law (Eqs. 13-33): Newton's
method on the residual of the implicit update, for the stiff, stalled or collapsed-cap parts
of a strain path (`integrator`; why and when: NUMERICS.md, "Backward Euler").

Unknowns y (14): sigma/r_c (6 components, `kernels.pack`), chi (6), ln r_c, dLambda/|deps|.
"""
from __future__ import annotations

import math

import numpy as np

from constitutive.jit import njit
from constitutive.kernels import lin, lin_solve, norm, normalised, pack, trace, unpack
from constitutive.plastic_law import SQRT3_2, elastic_qs, flow_qs, yield_qs

#: residual reduction per Newton iteration of `be_step` below which its Jacobian is reused
CHORD_RATIO = 0.1


@njit(cache=True)
def be_residual(k, y, sig_tr, chi_n, lnrc_n, e1, scale, dscale, w):
    """Backward-Euler residual over one plastic increment, unknowns y (module docstring):
    sigma = sigma_tr - dLambda D:n, chi and ln r_c advanced by dLambda times their rates, all at
    the end state, and f = 0 there. +inf outside the domain, and for dLambda < 0 (Kuhn-Tucker:
    NUMERICS.md, "Backward Euler"). scale [Pa], dscale: the stress and strain scales of y."""
    R = np.empty(14)
    lnrc = y[12]
    if not (abs(lnrc) < 700.0 and y[13] >= 0.0):
        R[:] = np.inf
        return R
    rc = math.exp(lnrc)
    sig = lin(rc, unpack(y, 0), 0.0, sig_tr)
    chi = unpack(y, 6)
    if not math.isfinite(yield_qs(k, sig, chi, rc)):
        R[:] = np.inf
        return R
    f, m, n, h_chi, h_lnrc, H = flow_qs(k, sig, chi, rc, e1, w)
    dl = y[13] * dscale
    pack(lin(1.0 / scale, lin(1.0, sig, -1.0, sig_tr), dl / scale, elastic_qs(k, n)), R, 0)
    pack(lin(1.0, chi, -1.0, normalised(lin(1.0, chi_n, dl, h_chi))), R, 6)
    R[12] = lnrc - lnrc_n - dl * h_lnrc
    R[13] = f
    return R


@njit(cache=True)
def be_jacobian(k, y, R, sig_tr, chi_n, lnrc_n, e1, scale, dscale, w):
    """Forward-difference Jacobian of `be_residual` at y (R its value there); a column whose
    forward point is outside the domain is taken backwards."""
    Jm = np.empty((14, 14))
    for j in range(14):
        yp = y.copy()
        h = 1e-7 * max(1.0, abs(y[j]))
        yp[j] += h
        Rp = be_residual(k, yp, sig_tr, chi_n, lnrc_n, e1, scale, dscale, w)
        if not math.isfinite(Rp[0]):
            yp[j] -= 2.0 * h
            Rp = be_residual(k, yp, sig_tr, chi_n, lnrc_n, e1, scale, dscale, w)
            h = -h
        Jm[:, j] = (Rp - R) / h
    return Jm


@njit(cache=True)
def be_newton(k, y, R, Jm, have_J, sig_tr, chi_n, lnrc_n, e1, scale, dscale, w):
    """Newton on `be_residual` from y (R its residual there) with a forward-difference Jacobian,
    reused while it contracts by CHORD_RATIO (Jm, when have_J, to start the chord steps with),
    and backtracking. Returns (y, R, the last Jacobian, converged)."""
    fresh, nr_prev = False, 0.0
    for it in range(60):
        nr = math.sqrt(np.sum(R * R))
        if nr <= 1e-11:
            break
        # a fresh Jacobian unless the one at hand still contracted by CHORD_RATIO (chord steps)
        if not have_J or (it > 0 and nr > CHORD_RATIO * nr_prev):
            Jm, have_J, fresh = be_jacobian(k, y, R, sig_tr, chi_n, lnrc_n, e1, scale, dscale, w), True, True
        nr_prev = nr
        solved, dy = lin_solve(Jm, -R)
        if not solved and fresh:
            return y, R, Jm, False
        lam, accepted = 1.0, False
        for _ in range(30 if fresh else int(solved)):  # an old Jacobian: refreshed rather than backtracked
            yn = y + lam * dy
            Rn = be_residual(k, yn, sig_tr, chi_n, lnrc_n, e1, scale, dscale, w)
            accepted = math.isfinite(Rn[0]) and math.sqrt(np.sum(Rn * Rn)) < (1.0 - 1e-4 * lam) * nr
            if accepted:
                break
            lam *= 0.5
        if not (accepted or fresh):
            have_J = False
            continue
        y, R, fresh = yn, Rn, False
        if not math.isfinite(R[0]):
            return y, R, Jm, False
    return y, R, Jm, math.sqrt(np.sum(R * R)) <= 1e-9


@njit(cache=True)
def start_at(k, sig_over_rc, chi, lnrc, sig_tr, e1, scale, dscale, w):
    """The unknowns y of `be_residual` at sigma/r_c = sig_over_rc, chi, ln r_c and the
    rigid-plastic dLambda (dLambda |n_dev| ~ |deps|), and the residual there."""
    y = np.empty(14)
    pack(sig_over_rc, y, 0)
    pack(chi, y, 6)
    y[12] = lnrc
    y[13] = 1.0 / SQRT3_2
    return y, be_residual(k, y, sig_tr, chi, lnrc, e1, scale, dscale, w)


@njit(cache=True)
def be_step(k, sig, chi, lnrc, epl, e1, deps, guess, J0, w):
    """Plastic increment deps from a state on the surface by backward Euler (`be_newton`).
    e1: the void ratio at the end; guess: starting unknowns y (empty: the start state, dLambda
    rigid-plastic); J0: a Jacobian to start the chord steps with (empty: none). When Newton
    fails from there on a compacting increment (tr deps > 0), it starts again from the tip of
    the cap (sigma = r_c chi: r = r_c, s* = 0, on f = 0 for any chi): a cap collapsed to far
    below the elastic trial (NUMERICS.md, "Backward Euler") is reloaded there, and Newton from a
    start near the vertex does not cross the surface's range of r/r_c (~1e-20 with A ~ 0.08).
    Returns (sig, chi, lnrc, epl, converged, y, the last Jacobian)."""
    sig_tr = lin(1.0, sig, 1.0, elastic_qs(k, deps))
    scale = norm(sig) + norm(elastic_qs(k, deps))
    dscale = norm(deps)
    R = np.empty(14)
    if guess.size:
        y = guess.copy()
        R = be_residual(k, y, sig_tr, chi, lnrc, e1, scale, dscale, w)
    if not (guess.size and math.isfinite(R[0])):
        y, R = start_at(k, lin(1.0 / math.exp(lnrc), sig, 0.0, sig), chi, lnrc, sig_tr, e1, scale, dscale, w)
    ok = False
    Jm = J0 if J0.size else np.empty((14, 14))
    if math.isfinite(R[0]):
        y, R, Jm, ok = be_newton(k, y, R, Jm, J0.size > 0, sig_tr, chi, lnrc, e1, scale, dscale, w)
    if not ok and trace(deps) > 0.0:
        y, R = start_at(k, chi, chi, lnrc, sig_tr, e1, scale, dscale, w)
        y, R, Jm, ok = be_newton(k, y, R, Jm, False, sig_tr, chi, lnrc, e1, scale, dscale, w)
    if not ok:
        return sig, chi, lnrc, epl, False, y, Jm
    lnrc1 = y[12]
    sig1 = lin(math.exp(lnrc1), unpack(y, 0), 0.0, sig)
    chi1 = normalised(unpack(y, 6))
    f, m, n, h_chi, h_lnrc, H = flow_qs(k, sig1, chi1, math.exp(lnrc1), e1, w)
    return sig1, chi1, lnrc1, lin(1.0, epl, y[13] * dscale, n), True, y, Jm

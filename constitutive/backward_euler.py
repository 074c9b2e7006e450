"""Backward Euler over one plastic increment of the quasi-static law (Eqs. 13-33): Newton's
method on the residual of the implicit update, for the stiff, stalled or collapsed-cap parts
of a strain path (`integrator`; why and when: NUMERICS.md, "Backward Euler").

Unknowns y (14): sigma/r_c (6 components, `kernels.pack`), chi (6), ln r_c, dLambda/|deps|; on
a principal increment (sigma, chi and deps diagonal, `be_size`) the 8 of their diagonal
components, ln r_c and dLambda/|deps| (the other 6 stay exactly 0; NUMERICS.md, "Speed").
"""
from __future__ import annotations

import math

import numpy as np

from constitutive.be_tangent import jacobian
from constitutive.jit import njit
from constitutive.kernels import (
    lin,
    lin_to,
    lu_factor,
    lu_solve,
    norm,
    normalised,
    normalised_to,
    pack,
    trace,
    unpack_to,
)
from constitutive.plastic_law import FLOW_SLOTS, SQRT3_2, elastic_qs, elastic_to, flow_to, yield_to

#: residual reduction per Newton iteration of `be_step` below which its Jacobian is reused
CHORD_RATIO = 0.1


@njit(cache=True)
def diagonal(a):
    """Whether the off-diagonal components of the 3x3 a are exactly 0."""
    return a[0, 1] == 0.0 and a[1, 0] == 0.0 and a[1, 2] == 0.0 and a[2, 1] == 0.0 and a[0, 2] == 0.0 and a[2, 0] == 0.0


@njit(cache=True)
def be_size(sig, chi, deps):
    """The number of unknowns of an increment: 8 when sigma, chi and deps are diagonal, else 14."""
    return 8 if diagonal(sig) and diagonal(chi) and diagonal(deps) else 14


@njit(cache=True)
def pack_y(a, v, off, nt):
    """The nt (6: `kernels.pack`; 3: the diagonal) components of the symmetric 3x3 a into v[off:]."""
    if nt == 6:
        pack(a, v, off)
    else:
        v[off], v[off + 1], v[off + 2] = a[0, 0], a[1, 1], a[2, 2]


@njit(cache=True)
def unpack_y(a, v, off, nt):
    """a = the symmetric 3x3 tensor of the nt components v[off:off + nt] (inverse of `pack_y`)."""
    if nt == 6:
        return unpack_to(a, v, off)
    for i in range(3):
        for j in range(3):
            a[i, j] = 0.0
    a[0, 0], a[1, 1], a[2, 2] = v[off], v[off + 1], v[off + 2]
    return a


@njit(cache=True)
def unknowns(sig_over_rc, chi, lnrc, dl, n):
    """The n unknowns y (module docstring) of sigma/r_c, chi, ln r_c and dLambda/|deps|."""
    nt = (n - 2) // 2
    y = np.empty(n)
    pack_y(sig_over_rc, y, 0, nt)
    pack_y(chi, y, nt, nt)
    y[n - 2], y[n - 1] = lnrc, dl
    return y


#: 3x3 slots of the scratch of `be_residual`: flow_to's, then its own
BE_SLOTS = FLOW_SLOTS + 6


@njit(cache=True)
def be_residual(k, y, sig_tr, chi_n, lnrc_n, e1, scale, dscale, w, ws):
    """Backward-Euler residual over one plastic increment, unknowns y (module docstring):
    sigma = sigma_tr - dLambda D:n, chi and ln r_c advanced by dLambda times their rates, all at
    the end state, and f = 0 there. +inf outside the domain, and for dLambda < 0 (Kuhn-Tucker:
    NUMERICS.md, "Backward Euler"). scale [Pa], dscale: the stress and strain scales of y; ws a
    scratch (BE_SLOTS, 3, 3), allocated once per `be_step` (a new one per residual, 1.5 kB, is
    beyond malloc's per-thread cache)."""
    ny = y.size
    nt = (ny - 2) // 2
    R = np.empty(ny)
    lnrc = y[ny - 2]
    if not (abs(lnrc) < 700.0 and y[ny - 1] >= 0.0):
        R[:] = np.inf
        return R
    rc = math.exp(lnrc)
    b = FLOW_SLOTS
    sig = lin_to(ws[b + 1], rc, unpack_y(ws[b], y, 0, nt), 0.0, sig_tr)
    chi = unpack_y(ws[b + 2], y, nt, nt)
    if not math.isfinite(yield_to(k, sig, chi, rc, ws[b + 3])):
        R[:] = np.inf
        return R
    f, m, n, h_chi, h_lnrc, H = flow_to(k, sig, chi, rc, e1, w, ws)
    dl = y[ny - 1] * dscale
    pack_y(lin_to(ws[b + 3], 1.0 / scale, lin_to(ws[b + 3], 1.0, sig, -1.0, sig_tr), dl / scale,
                  elastic_to(k, ws[b + 4], n)), R, 0, nt)
    pack_y(lin_to(ws[b + 5], 1.0, chi, -1.0, normalised_to(ws[b + 5], lin_to(ws[b + 5], 1.0, chi_n, dl, h_chi))),
           R, nt, nt)
    R[ny - 2] = lnrc - lnrc_n - dl * h_lnrc
    R[ny - 1] = f
    return R


@njit(cache=True)
def be_jacobian(k, y, R, sig_tr, chi_n, lnrc_n, e1, scale, dscale, w, ws):
    """Jacobian of `be_residual` at y (R its value there): analytic for a principal increment
    (`be_tangent.jacobian`), else by forward differences, a column whose forward point is
    outside the domain taken backwards."""
    ny = y.size
    if ny == 8:
        return jacobian(k, y, sig_tr, chi_n, e1, scale, dscale, w)
    Jm = np.empty((ny, ny))
    yp = y.copy()
    for j in range(ny):
        h = 1e-7 * max(1.0, abs(y[j]))
        yp[j] = y[j] + h
        Rp = be_residual(k, yp, sig_tr, chi_n, lnrc_n, e1, scale, dscale, w, ws)
        if not math.isfinite(Rp[0]):
            yp[j] -= 2.0 * h
            Rp = be_residual(k, yp, sig_tr, chi_n, lnrc_n, e1, scale, dscale, w, ws)
            h = -h
        for i in range(ny):
            Jm[i, j] = (Rp[i] - R[i]) / h
        yp[j] = y[j]
    return Jm


@njit(cache=True)
def be_newton(k, y, R, Jm, have_J, sig_tr, chi_n, lnrc_n, e1, scale, dscale, w, ws):
    """Newton on `be_residual` from y (R its residual there) with its Jacobian (`be_jacobian`),
    reused while it contracts by CHORD_RATIO (Jm, when have_J, to start the chord steps with),
    and backtracking. Returns (y, R, the last Jacobian, converged)."""
    fresh, nr_prev, factored, solved = False, 0.0, False, False
    M, F, piv = np.empty((0, 0)), np.empty((0, 0)), np.empty(0, np.int64)
    for it in range(60):
        nr = math.sqrt(np.sum(R * R))
        if nr <= 1e-11:
            break
        # a fresh Jacobian unless the one at hand still contracted by CHORD_RATIO (chord steps)
        if not have_J or (it > 0 and nr > CHORD_RATIO * nr_prev):
            Jm, have_J, fresh = be_jacobian(k, y, R, sig_tr, chi_n, lnrc_n, e1, scale, dscale, w, ws), True, True
            factored = False
        nr_prev = nr
        if not factored:  # a chord step reuses the elimination of its Jacobian
            solved, M, F, piv = lu_factor(Jm)
            factored = True
        dy = lu_solve(M, F, piv, -R) if solved else -R
        if not solved and fresh:
            return y, R, Jm, False
        lam, accepted = 1.0, False
        for _ in range(30 if fresh else int(solved)):  # an old Jacobian: refreshed rather than backtracked
            yn = np.empty(y.size)
            for i in range(y.size):
                yn[i] = y[i] + lam * dy[i]
            Rn = be_residual(k, yn, sig_tr, chi_n, lnrc_n, e1, scale, dscale, w, ws)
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
def start_at(k, sig_over_rc, chi, lnrc, sig_tr, e1, scale, dscale, w, ny, ws):
    """The ny unknowns y of `be_residual` at sigma/r_c = sig_over_rc, chi, ln r_c and the
    rigid-plastic dLambda (dLambda |n_dev| ~ |deps|), and the residual there."""
    y = unknowns(sig_over_rc, chi, lnrc, 1.0 / SQRT3_2, ny)
    return y, be_residual(k, y, sig_tr, chi, lnrc, e1, scale, dscale, w, ws)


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
    ny = be_size(sig, chi, deps)
    nt = (ny - 2) // 2
    has_guess, has_J = guess.size == ny, J0.shape[0] == ny
    ws = np.empty((BE_SLOTS, 3, 3))
    R = np.empty(ny)
    if has_guess:
        y = guess.copy()
        R = be_residual(k, y, sig_tr, chi, lnrc, e1, scale, dscale, w, ws)
    if not (has_guess and math.isfinite(R[0])):
        y, R = start_at(k, lin(1.0 / math.exp(lnrc), sig, 0.0, sig), chi, lnrc, sig_tr, e1, scale, dscale, w, ny,
                        ws)
    ok = False
    Jm = J0 if has_J else np.empty((ny, ny))
    if math.isfinite(R[0]):
        y, R, Jm, ok = be_newton(k, y, R, Jm, has_J, sig_tr, chi, lnrc, e1, scale, dscale, w, ws)
    if not ok and trace(deps) > 0.0:
        y, R = start_at(k, chi, chi, lnrc, sig_tr, e1, scale, dscale, w, ny, ws)
        y, R, Jm, ok = be_newton(k, y, R, Jm, False, sig_tr, chi, lnrc, e1, scale, dscale, w, ws)
    if not ok:
        return sig, chi, lnrc, epl, False, y, Jm
    lnrc1 = y[ny - 2]
    sig1 = lin(math.exp(lnrc1), unpack_y(np.empty((3, 3)), y, 0, nt), 0.0, sig)
    chi1 = normalised(unpack_y(np.empty((3, 3)), y, nt, nt))
    n = flow_to(k, sig1, chi1, math.exp(lnrc1), e1, w, ws)[2]
    return sig1, chi1, lnrc1, lin(1.0, epl, y[ny - 1] * dscale, n), True, y, Jm

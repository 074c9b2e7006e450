"""The quasi-static stress update: the plastic law (`plastic_law`, Eqs. 13-33) integrated
along a straight strain path (Eq. 3 for the void ratio).

Elastic trial, intersection with f = 0 (Illinois method), then explicit modified-Euler
substeps of the rate equations (Eqs. 13, 25, 31) with local error control, each followed by a
consistent return to f = 0 (Sloan et al. 2001); stiff, stalled or collapsed-cap paths go on
by backward Euler (`backward_euler`) under step-doubling error control; a path that reaches
the apex of the surface ends there (READINGS R4). ln r_c is integrated (Eq. 31 is linear in
r_c), chi is renormalised to unit norm. Why each rule and threshold: NUMERICS.md.

`update` is the entry point (Params in, `QSUpdate` out), `update_qs` its kernel.
"""
from __future__ import annotations

import enum
import math
from typing import NamedTuple

import numpy as np

from constitutive.backward_euler import be_size, be_step, unknowns
from constitutive.jit import njit
from constitutive.kernels import ddot, lin, lin_to, norm, normalised, normalised_to, trace
from constitutive.params import Params
from constitutive.plastic_law import (
    FLOW_SLOTS,
    QSConsts,
    as_floats,
    chi_weight_arg,
    elastic_qs,
    elastic_to,
    flow_qs,
    flow_to,
    gradients_qs,
    lnrc_rate_qs,
    qs_consts,
    state_fns_qs,
    yield_qs,
    yield_to,
)


class SubstepKind(enum.IntEnum):
    """How a substep of the plastic path was integrated (the record of `update_qs`)."""

    MODIFIED_EULER = 0  # explicit, error-controlled
    BACKWARD_EULER = 1
    APEX = 2  # the rest of the path, at the apex (`apex_rest`)


#: when explicit substeps hand over to backward Euler (NUMERICS.md, "Explicit substeps"):
#: accepted substeps after which a stiff or stalled path does (any path after 64 times as many);
MAX_EXPLICIT_SUBSTEPS = 64
#: |D_el : deps| > STIFF_RATIO |sigma|: a stiff increment;
STIFF_RATIO = 10.0
#: a proposed substep below STALL_RATIO times the largest accepted one: stalled substeps;
STALL_RATIO = 1e-3
#: |ds2 - ds1| > STIFF_RHO |ds1| (corrector against predictor): stiff rate equations;
STIFF_RHO = 1.0
#: |D_el : deps| > COLLAPSED_RATIO |sigma|: a collapsed cap, backward Euler for the whole path
COLLAPSED_RATIO = 1e3
#: backward-Euler pieces (accepted or not) after which the update fails (NUMERICS.md, "Backward Euler")
MAX_IMPLICIT_TRIES = 5000
#: smallest piece of the path (fraction of its plastic part) the substeps are refined to
MIN_PIECE = 1e-12
#: the apex (READINGS R4, NUMERICS.md "The apex"): r = sigma : chi below APEX_RATIO r_c with
#: |sigma| below APEX_SHED of the path's stress scale, or below APEX_NEAR r_c with |sigma|
#: below the substeps' resolution s_floor
APEX_RATIO = 1e-5
APEX_NEAR = 0.05
APEX_SHED = 0.05
#: |tr deps| / |deps| below which an increment counts as isochoric in `at_apex`
APEX_ISOCHORIC = 1e-6
#: points along the return from an elastic trial at which `returns_to_vertex` looks for the surface
APEX_SAMPLES = 32
#: ln of the smallest cap size [Pa] the apex lets r_c shrink to (1e-200 Pa: far below any stress
#: the model resolves, far above the floats' range, so that sigma = (r/r_c) r_c stays a normal float)
LNRC_MIN = math.log(1e-200)
#: ln of the cap size [Pa] below which the skeleton counts as collapsed and the rest of a plastic
#: path is taken as at the apex (`apex_rest`): sigma_qs (<= r_c) is then 1e-70 Pa or less, nothing
#: on the scale of any stress. Off the apex, the substeps' products of stresses underflow near
#: r_c = 1e-80 Pa (a division by zero at r_c = 3e-84 Pa), so a liquefied run's steps collapsed there.
#: A cap regrowing from below it stays collapsed until it reaches the substeps' stress resolution
#: (`collapsed`; NUMERICS.md, "Collapsed caps").
LNRC_COLLAPSED = math.log(1e-70)
#: slots of an update's scratch (`update_qs`) after flow_to's and return_to_surface's: the two
#: rates of a modified-Euler substep (`plastic_rates`), the strain piece, the predictor (sigma,
#: chi), the corrector's sigma, a temporary, the accepted state (sigma, chi, eps_pl)
RATES_1, RATES_2 = FLOW_SLOTS + 1, FLOW_SLOTS + 5
DE, PRED, NEW, TMP, STATE = FLOW_SLOTS + 9, FLOW_SLOTS + 10, FLOW_SLOTS + 12, FLOW_SLOTS + 13, FLOW_SLOTS + 14
SUBSTEP_SLOTS = FLOW_SLOTS + 17


# --- the substep record ------------------------------------------------------------------------


@njit(cache=True)
def no_substeps():
    """The empty substep record (kinds, ends): adaptive substeps."""
    return np.empty(0, np.int64), np.empty(0)


@njit(cache=True)
def record(kinds, ends, n, kind, t):
    """The record (kinds, ends) with substep n set to (kind, t) (grown when full)."""
    if n >= kinds.size:
        kinds = np.concatenate((kinds, np.empty(kinds.size, np.int64)))
        ends = np.concatenate((ends, np.empty(ends.size)))
    kinds[n] = kind
    ends[n] = t
    return kinds, ends


@njit(cache=True)
def on_grid(t):
    """t rounded to a multiple of 2^-51, the spacing of floats in [2, 3) (the backward-Euler
    piece ends: NUMERICS.md, "Substep record")."""
    return 3.0 - (3.0 - t)


@njit(cache=True)
def e_at(one_e, tr, a_el, tau):
    """e at the fraction tau of a path's plastic part (Eq. 3: 1 + e = (1 + e_n) exp(-tr deps),
    the elastic fraction a_el first)."""
    return one_e * math.exp(-(a_el + tau * (1.0 - a_el)) * tr) - 1.0


# --- the elastic part and the return to the surface ---------------------------------------------


@njit(cache=True)
def crossing(k, sig, chi, rc, dsig_el, a0, a1):
    """alpha in [a0, a1] with f(sig + alpha dsig_el) = 0, given f(a0) < 0 < f(a1)
    (Illinois method; bisection where f is infinite)."""
    f0 = yield_qs(k, lin(1.0, sig, a0, dsig_el), chi, rc)
    f1 = yield_qs(k, lin(1.0, sig, a1, dsig_el), chi, rc)
    side = 0
    for _ in range(200):
        am = 0.5 * (a0 + a1) if math.isinf(f1) or f1 == f0 else a1 - f1 * (a1 - a0) / (f1 - f0)
        fm = yield_qs(k, lin(1.0, sig, am, dsig_el), chi, rc)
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
def elastic_fraction(k, sig, chi, rc, deps):
    """Fraction alpha of the straight path deps that is elastic: 1 if the elastic path stays
    inside f <= 0 (checked at 32 points, so that a large increment cannot cross the closed
    surface and land inside again), else the first crossing of f = 0 (Illinois method);
    0 when loading starts on the surface."""
    dsig = elastic_qs(k, deps)
    f0 = yield_qs(k, sig, chi, rc)
    if f0 >= -k.ftol:
        m = gradients_qs(k, sig, chi, rc)[1]
        if ddot(m, dsig) >= -1e-6 * norm(m) * norm(dsig):
            return 0.0  # on the surface and loading
    n = 32
    a_in = 0.0
    for j in range(1, n + 1):
        fj = yield_qs(k, lin(1.0, sig, j / n, dsig), chi, rc)
        if fj > k.ftol:
            if a_in == 0.0 and f0 >= -k.ftol:
                return 0.0  # left the surface inwards too little to resolve: plastic
            return crossing(k, sig, chi, rc, dsig, a_in, j / n)
        if fj < -k.ftol:
            a_in = j / n
    return 1.0


@njit(cache=True)
def plastic_rates(k, sig, chi, lnrc, e, deps, w, ws, out):
    """Forward-Euler increments over a strain increment deps on the yield surface:
    dLambda = m:D:deps / (m:D:n + H) (consistency, Eqs. 13-14), >= 0 (w: see `flow_qs`; ws:
    `flow_to`'s scratch); returns (dsig, dchi, dlnrc, deps_pl, dLambda), the tensors in slots
    0-2 of out (4, 3, 3)."""
    f, m, n, h_chi, h_lnrc, H = flow_to(k, sig, chi, math.exp(lnrc), e, w, ws)
    Dm = elastic_to(k, out[3], m)
    num = ddot(Dm, deps)
    den = ddot(Dm, n) + H
    dl = num / den if num > 0.0 and den > 0.0 else 0.0
    return (elastic_to(k, out[0], lin_to(out[0], 1.0, deps, -dl, n)), lin_to(out[1], dl, h_chi, 0.0, h_chi),
            dl * h_lnrc, lin_to(out[2], dl, n, 0.0, n), dl)


@njit(cache=True)
def return_to_surface(k, sig, chi, lnrc, epl, e, w, ws):
    """Consistent correction of the drift off f = 0 (Sloan et al. 2001): move along D:n
    and the hardening rates by dLambda = f/(m:D:n + H); normal correction if that fails
    (ws: `flow_to`'s scratch and one slot more)."""
    for _ in range(20):
        if abs(yield_to(k, sig, chi, math.exp(lnrc), ws[FLOW_SLOTS])) <= k.ftol:  # on f = 0 and the closed surface
            return sig, chi, lnrc, epl, True
        f, m, n, h_chi, h_lnrc, H = flow_to(k, sig, chi, math.exp(lnrc), e, w, ws)
        if not math.isfinite(f):
            break
        Dn = elastic_qs(k, n)
        dl = f / (ddot(m, Dn) + H)
        s1 = lin(1.0, sig, -dl, Dn)
        c1 = normalised(lin(1.0, chi, dl, h_chi))
        l1 = lnrc + dl * h_lnrc
        if abs(yield_qs(k, s1, c1, math.exp(l1))) < abs(f):
            sig, chi, lnrc, epl = s1, c1, l1, lin(1.0, epl, dl, n)
        else:
            sig = lin(1.0, sig, -f / ddot(m, m), m)
    return sig, chi, lnrc, epl, abs(yield_qs(k, sig, chi, math.exp(lnrc))) <= 10.0 * k.ftol


# --- the apex (READINGS R4) --------------------------------------------------------------------


@njit(cache=True)
def collapsed(sig, chi, lnrc, s_floor):
    """Whether the cap has collapsed: ln r_c < LNRC_COLLAPSED, or it is regrowing from there, with
    sigma still at the vertex (r = sigma : chi below APEX_RATIO r_c) and r_c below the substeps'
    stress resolution s_floor [Pa]. Such a cap has no elastic range on the scale of any stress,
    and the whole increment is plastic at the apex (`apex_rest`): the crossing of f = 0 is found
    to 1e-15 of the path (`crossing`), 1e-15 |D_el : deps| >> r_c, which would leave sigma
    outside the cap (NUMERICS.md, "Collapsed caps")."""
    rc = math.exp(lnrc)
    return lnrc < LNRC_COLLAPSED or (rc < s_floor and ddot(sig, chi) < APEX_RATIO * rc)


@njit(cache=True)
def at_apex(k, sig, chi, lnrc, e, deps, s_ref, s_floor, w):
    """Whether sigma is at the apex of the yield surface and deps keeps it there: sigma is
    within APEX_RATIO r_c of the vertex and has shed its load (APEX_SHED; s_ref =
    max(|sigma_0|, |D_el : deps|) [Pa] of the path), or within APEX_NEAR r_c of it with
    |sigma| below s_floor [Pa]; and deps heads for the apex: chi : D_el : deps < 0 (a dilating
    increment), or its elastic trial lies outside the surface and the return from it runs to
    the vertex (`returns_to_vertex`; always so for an increment that does not compact,
    tr deps <= APEX_ISOCHORIC |deps|). A collapsed cap (`collapsed`) counts as the apex whatever
    deps. e, w: as in `flow_qs`."""
    if collapsed(sig, chi, lnrc, s_floor):
        return True
    r, rc, s = ddot(sig, chi), math.exp(lnrc), norm(sig)
    if not (r < APEX_RATIO * rc and s < APEX_SHED * s_ref or r < APEX_NEAR * rc and s < s_floor):
        return False
    d = elastic_qs(k, deps)
    if ddot(chi, d) < 0.0:
        return True
    trial = lin(1.0, sig, 1.0, d)
    if not yield_qs(k, trial, chi, rc) > 0.0:
        return False
    return trace(deps) <= APEX_ISOCHORIC * norm(deps) or returns_to_vertex(k, sig, chi, rc, e, trial, w)


@njit(cache=True)
def returns_to_vertex(k, sig, chi, rc, e, trial, w):
    """Whether the return from an elastic trial outside the surface, along the plastic flow
    at sigma (sigma_tr - L D_el : n, Eq. 20's n at a point near the vertex, where the
    surface is a cone and n depends on sigma's direction only), passes the vertex (r =
    sigma : chi = 0) before it enters the surface (f <= 0 at one of APEX_SAMPLES points).
    A flow that does not lower r (chi : D_el : n <= 0) never reaches the vertex."""
    n = flow_qs(k, sig, chi, rc, e, w)[2]
    dn = elastic_qs(k, n)
    drop = ddot(chi, dn)
    if not drop > 0.0:
        return False
    L0 = ddot(chi, trial) / drop  # r = 0 there
    for i in range(1, APEX_SAMPLES):
        if yield_qs(k, lin(1.0, trial, -L0 * i / APEX_SAMPLES, dn), chi, rc) <= 0.0:
            return False
    return True


@njit(cache=True)
def apex_rest(k, sig, chi, lnrc, epl, one_e, tr, a_el, deps, tau):
    """The plastic path from tau to its end at the apex: the rest of deps is plastic strain,
    r_c follows Eq. 31 (ERRATA B7) along it with xi (Eq. 32) at the apex state, down to
    exp(LNRC_MIN) at least, and chi stays. sigma, the stand-in for the vertex sigma = 0, follows
    a shrinking r_c (f is homogeneous of degree 0 in (sigma, r_c): it stays on f = 0) and stays
    where r_c grows (inside the surface, nearer the vertex on its scale).
    Returns (sig, chi, lnrc, epl)."""
    dp = lin((1.0 - tau) * (1.0 - a_el), deps, 0.0, deps)
    c3, psi, phi = state_fns_qs(k, sig, e_at(one_e, tr, a_el, tau))
    dln = max(lnrc_rate_qs(k, dp, chi, c3, psi), min(LNRC_MIN - lnrc, 0.0))
    return lin(math.exp(min(dln, 0.0)), sig, 0.0, sig), chi, lnrc + dln, lin(1.0, epl, 1.0, dp)


# --- backward Euler along the path --------------------------------------------------------------


@njit(cache=True)
def implicit_piece(k, sig, chi, lnrc, epl, one_e, tr, a_el, deps, t0, t1, chain, w):
    """Backward-Euler step over the plastic path's fractions [t0, t1] (e at t1, Eq. 3).
    chain (y0, y1, length, J): the unknowns of `be_residual` at the start and end of the piece
    just before, of that length (0: none, or not backward Euler), and its last Jacobian; Newton
    starts from their linear extrapolation with that Jacobian (a replay repeats it exactly).
    Returns (sig, chi, lnrc, epl, converged, chain of this piece)."""
    length = t1 - t0
    piece = lin(length * (1.0 - a_el), deps, 0.0, deps)
    ny = be_size(sig, chi, piece)
    y0 = unknowns(lin(1.0 / math.exp(lnrc), sig, 0.0, sig), chi, lnrc, 0.0, ny)
    guess, J0 = np.empty(0), np.empty((0, ny))
    if chain[2] > 0.0 and chain[1].size == ny:
        guess = chain[1] + (length / chain[2]) * (chain[1] - chain[0])
        guess[ny - 1] = chain[1][ny - 1]
        J0 = chain[3].copy()
    e1 = e_at(one_e, tr, a_el, t1)
    s1, c1, l1, p1, good, y1, J1 = be_step(k, sig, chi, lnrc, epl, e1, piece, guess, J0, w)
    return s1, c1, l1, p1, good, (y0, y1, length, J1)


@njit(cache=True)
def implicit_rest(k, sig, chi, lnrc, epl, one_e, tr, a_el, deps, tau, s_floor, kinds, ends, nacc, fall_back, chain,
                  w, s_ref):
    """Backward Euler from tau to the end of the plastic path with step-doubling error control
    (NUMERICS.md, "Backward Euler"): a piece is one step against two half steps, accepted (the
    two half steps, recorded as BACKWARD_EULER) when they agree within k.stol (stress relative
    to max(|sigma|, s_floor), ln r_c, chi). Returns early, unfinished, when a solve fails and
    fall_back (the caller goes on with explicit substeps), when the pieces stall, or at the apex
    (`at_apex`; s_ref [Pa] as there); gives up after MAX_IMPLICIT_TRIES pieces (gave_up: the
    update fails). chain: as in `implicit_piece`.
    Returns (sig, chi, lnrc, epl, kinds, ends, nacc, tau, finished, chain, gave_up)."""
    h, grow, tA, h_max, tries = 1.0 - tau, 2.0, -1.0, 0.0, 0
    while tau < 1.0 - 1e-14:
        tries += 1
        if tries > MAX_IMPLICIT_TRIES:
            return sig, chi, lnrc, epl, kinds, ends, nacc, tau, False, chain, True
        # pieces shrinking onto a singular point, or at the apex
        if h < STALL_RATIO * h_max or at_apex(k, sig, chi, lnrc, e_at(one_e, tr, a_el, tau), deps, s_ref, s_floor, w):
            return sig, chi, lnrc, epl, kinds, ends, nacc, tau, False, chain, False
        t1 = 1.0 if h >= 1.0 - tau else on_grid(tau + h)
        tm = on_grid(tau + 0.5 * (t1 - tau))
        if t1 != tA:  # else: A is the last attempt's first half step
            sA, cA, lA, pA, gA, _ = implicit_piece(k, sig, chi, lnrc, epl, one_e, tr, a_el, deps, tau, t1, chain, w)
        good = gA
        if good:
            sB, cB, lB, pB, good, chB = implicit_piece(k, sig, chi, lnrc, epl, one_e, tr, a_el, deps, tau, tm, chain, w)
        if good:
            sC, cC, lC, pC, good, chC = implicit_piece(k, sB, cB, lB, pB, one_e, tr, a_el, deps, tm, t1, chB, w)
        err = 0.0
        if good:
            err = max(norm(lin(1.0, sA, -1.0, sC)) / max(norm(sC), s_floor), abs(lA - lC), norm(lin(1.0, cA, -1.0, cC)))
        if not good and (fall_back or t1 - tau <= MIN_PIECE):
            return sig, chi, lnrc, epl, kinds, ends, nacc, tau, False, chain, False
        if not good or (err > k.stol and t1 - tau > MIN_PIECE):
            f = 0.25 if not good else max(0.9 * math.sqrt(k.stol / err), 0.1)
            tA = -1.0
            if good and f >= 0.5:  # halved: the first half step is the next whole one
                f, tA = 0.5, tm
                sA, cA, lA = sB, cB, lB
            h = (t1 - tau) * f
            grow = 1.0
            continue
        sig, chi, lnrc, epl, chain = sC, cC, lC, pC, chC
        kinds, ends = record(kinds, ends, nacc, SubstepKind.BACKWARD_EULER, tm)
        kinds, ends = record(kinds, ends, nacc + 1, SubstepKind.BACKWARD_EULER, t1)
        nacc += 2
        h_max = max(h_max, t1 - tau)
        h = (t1 - tau) * min(0.9 * math.sqrt(k.stol / max(err, 1e-300)), grow)  # BE's local error ~ h^2
        grow, tA = 2.0, -1.0
        tau = t1
    return sig, chi, lnrc, epl, kinds, ends, nacc, 1.0, True, chain, False


# --- the update --------------------------------------------------------------------------------


@njit(cache=True)
def update_qs(k, sig, chi, rc, epl, e, deps, substeps, s_floor, w):
    """Quasi-static update for a straight strain path deps from (sig, chi, rc, epl, e).

    w in [0, 1]: the weight of chi's rate (`flow_qs`), constant over the path.
    s_floor [Pa]: the local stress error is measured relative to max(|sigma|, s_floor).
    substeps: a record (kinds, ends) of the plastic part of the path, kinds SubstepKind, ends
    fractions of it; empty (`no_substeps`) for adaptive substeps (error control with k.stol),
    else replayed as given, so that the update is a smooth function of deps (NUMERICS.md,
    "Substep record"). Adaptive substeps are explicit (modified Euler), then backward Euler
    (`implicit_rest`) on a stiff, stalled or collapsed-cap path, and end at the apex
    (`apex_rest`) on a path that reaches it (`at_apex`).
    Returns (sig, chi, rc, epl, e, substeps used, plastic, ok). e follows Eq. 3 exactly:
    1 + e = (1 + e_n) exp(-tr deps_partial) along the path.
    """
    one_e = 1.0 + e
    tr = trace(deps)
    a_el = 0.0 if collapsed(sig, chi, math.log(rc), s_floor) else elastic_fraction(k, sig, chi, rc, deps)
    dsig_el = elastic_qs(k, deps)
    sig = lin(1.0, sig, a_el, dsig_el)
    kinds, ends = substeps
    if a_el >= 1.0:
        return sig, chi, rc, epl, one_e * math.exp(-tr) - 1.0, (kinds[:0], ends[:0]), False, True
    adaptive = ends.size == 0
    if adaptive:
        kinds, ends = np.empty(64 * MAX_EXPLICIT_SUBSTEPS + 1, np.int64), np.empty(64 * MAX_EXPLICIT_SUBSTEPS + 1)
    else:
        kinds, ends = kinds.copy(), ends.copy()
    stiff = norm(dsig_el) > STIFF_RATIO * norm(sig)
    s_ref = max(norm(sig), norm(dsig_el))
    lnrc = math.log(rc)
    tau, dtau, dtau_max, nsub, nacc, ok, rejected = 0.0, 1.0, 0.0, 0, 0, True, False
    force_implicit = adaptive and norm(dsig_el) > COLLAPSED_RATIO * norm(sig)
    stiff_bound, stiff_switch, many = False, adaptive, False  # STIFF_RHO; stiff_switch: not yet failed
    chain = (np.zeros(14), np.zeros(14), 0.0, np.zeros((14, 14)))  # the last backward-Euler piece (`implicit_piece`)
    W = np.empty((SUBSTEP_SLOTS, 3, 3))  # the explicit substeps' scratch, one: a new 3x3 array costs more than its
    ws = W[:FLOW_SLOTS + 1]  # arithmetic, and 1 kB is beyond malloc's per-thread cache
    while tau < 1.0 - 1e-14:
        if (at_apex(k, sig, chi, lnrc, e_at(one_e, tr, a_el, tau), deps, s_ref, s_floor, w) if adaptive else
                nacc < kinds.size and kinds[nacc] == SubstepKind.APEX):
            sig, chi, lnrc, epl = apex_rest(k, sig, chi, lnrc, epl, one_e, tr, a_el, deps, tau)
            if adaptive:
                kinds, ends = record(kinds, ends, nacc, SubstepKind.APEX, tau)
            nacc += 1
            tau = 1.0
            break
        if adaptive:
            # backward Euler for the rest after MAX_EXPLICIT_SUBSTEPS when the increment is stiff or the
            # substeps stall, in any case after 64 times as many; the record holds only what this call wrote
            many = nacc >= MAX_EXPLICIT_SUBSTEPS or nsub >= 4 * MAX_EXPLICIT_SUBSTEPS
            stalled = dtau < STALL_RATIO * dtau_max
            implicit = force_implicit or stiff_bound or (
                many and (stiff or stalled or nacc >= 64 * MAX_EXPLICIT_SUBSTEPS))
        elif nacc >= kinds.size:
            break
        else:
            implicit = force_implicit or kinds[nacc] == SubstepKind.BACKWARD_EULER
        if implicit and adaptive:
            fall_back = stiff_bound and not force_implicit and not many
            sig, chi, lnrc, epl, kinds, ends, nacc, tau, done, chain, gave_up = implicit_rest(
                k, sig, chi, lnrc, epl, one_e, tr, a_el, deps, tau, s_floor, kinds, ends, nacc, fall_back, chain, w,
                s_ref)
            if done or gave_up:
                ok = ok and done
                break
            if fall_back:
                stiff_bound, stiff_switch = False, False  # explicit substeps after all
                continue
            if at_apex(k, sig, chi, lnrc, e_at(one_e, tr, a_el, tau), deps, s_ref, s_floor, w):
                continue
        if implicit:  # replayed backward-Euler substep, or the failed error-controlled one's rest
            t1 = ends[nacc] if not adaptive and kinds[nacc] == SubstepKind.BACKWARD_EULER else 1.0
            sig, chi, lnrc, epl, good, chain = implicit_piece(k, sig, chi, lnrc, epl, one_e, tr, a_el, deps, tau, t1,
                                                              chain, w)
            kinds, ends = record(kinds, ends, nacc, SubstepKind.BACKWARD_EULER, t1)
            nacc += 1
            ok = ok and good
            tau = t1
            continue
        dtau = min(dtau, 1.0 - tau) if adaptive else ends[nacc] - tau
        T0 = a_el + tau * (1.0 - a_el)
        dT = dtau * (1.0 - a_el)
        de = lin_to(W[DE], dT, deps, 0.0, deps)
        e0 = one_e * math.exp(-T0 * tr) - 1.0
        e1 = one_e * math.exp(-(T0 + dT) * tr) - 1.0
        ds1, dc1, dl1, dp1, _ = plastic_rates(k, sig, chi, lnrc, e0, de, w, ws, W[RATES_1:RATES_1 + 4])
        s_pred = lin_to(W[PRED], 1.0, sig, 1.0, ds1)
        c_pred = normalised_to(W[PRED + 1], lin_to(W[PRED + 1], 1.0, chi, 1.0, dc1))
        nsub += 1
        if not math.isfinite(yield_to(k, s_pred, c_pred, math.exp(lnrc + dl1), W[TMP])):
            # the Euler predictor left the closed surface's domain (no rates there)
            if adaptive and dtau > 1e-6:
                dtau *= 0.1
                rejected = True
            else:
                force_implicit = True
            continue
        ds2, dc2, dl2, dp2, _ = plastic_rates(k, s_pred, c_pred, lnrc + dl1, e1, de, w, ws, W[RATES_2:RATES_2 + 4])
        s_new = lin_to(W[NEW], 1.0, sig, 0.5, lin_to(W[TMP], 1.0, ds1, 1.0, ds2))
        err = max(0.5 * norm(lin_to(W[TMP], 1.0, ds2, -1.0, ds1)) / max(norm(s_new), s_floor), 0.5 * abs(dl2 - dl1),
                  0.5 * norm(lin_to(W[TMP], 1.0, dc2, -1.0, dc1)))
        if adaptive and err > k.stol and dtau > MIN_PIECE:
            dtau *= max(0.9 * math.sqrt(k.stol / err), 0.1)
            rejected = True
            continue
        if stiff_switch and norm(lin_to(W[TMP], 1.0, ds2, -1.0, ds1)) > STIFF_RHO * norm(ds1):
            stiff_bound = True  # backward Euler from here, this substep included
            continue
        W[STATE] = s_new  # the accepted state in its own slots (sig, chi, eps_pl may be the caller's before)
        sig = W[STATE]
        chi = normalised_to(W[STATE + 1], lin_to(W[STATE + 1], 1.0, chi, 0.5, lin_to(W[TMP], 1.0, dc1, 1.0, dc2)))
        lnrc += 0.5 * (dl1 + dl2)
        epl = lin_to(W[STATE + 2], 1.0, epl, 0.5, lin_to(W[TMP], 1.0, dp1, 1.0, dp2))
        tau += dtau
        if adaptive:
            kinds, ends = record(kinds, ends, nacc, SubstepKind.MODIFIED_EULER, tau)
        nacc += 1
        dtau_max = max(dtau_max, dtau)
        chain = (chain[0], chain[1], 0.0, chain[3])
        sig, chi, lnrc, epl, good = return_to_surface(k, sig, chi, lnrc, epl, e1, w, ws)
        ok = ok and good
        dtau *= min(0.9 * math.sqrt(k.stol / max(err, 1e-300)), 1.0 if rejected else 2.0)
        rejected = False
    ok = ok and tau >= 1.0 - 1e-12
    return sig, chi, math.exp(lnrc), epl, one_e * math.exp(-tr) - 1.0, (kinds[:nacc], ends[:nacc]), True, ok


# --- the entry point (Params in, numpy out) ---------------------------------------------------


class Substeps(NamedTuple):
    """The substep record of an update: per substep of the plastic part of the path, how it
    was integrated and where it ended."""

    kind: np.ndarray  # SubstepKind values (int64)
    t: np.ndarray  # its end, as a fraction of the plastic part of the path (for APEX: its start)


#: the empty record (adaptive substeps) for kernel calls from Python
NO_SUBSTEPS = no_substeps.py_func()


class QSUpdate(NamedTuple):
    """Result of `update`: the new quasi-static state and how it was reached."""

    sig: np.ndarray  # sigma_qs [Pa]
    chi: np.ndarray
    r_c: float  # [Pa]
    eps_pl: np.ndarray
    e: float
    substeps: Substeps
    plastic: bool
    ok: bool  # every substep returned to |f| <= ftol

    @property
    def n_substeps(self) -> int:
        return int(self.substeps.t.size)


def update(sig, chi, r_c: float, eps_pl, e: float, deps, params: Params, consts: QSConsts | None = None,
           substeps: Substeps | None = None, s_floor: float = 0.0, w: float = 1.0) -> QSUpdate:
    """Quasi-static state after the strain increment deps (straight path; Eqs. 3, 13-33).
    substeps: a record to replay, None for adaptive substeps; s_floor [Pa], w (the weight of
    chi's rate, 1: the quasi-static regime): see `update_qs`."""
    k = consts if consts is not None else qs_consts(params)
    rec = NO_SUBSTEPS if substeps is None else (np.ascontiguousarray(substeps[0], dtype=np.int64),
                                                as_floats(substeps[1]))
    out = update_qs(k, as_floats(sig), as_floats(chi), float(r_c), as_floats(eps_pl), float(e), as_floats(deps),
                    rec, float(s_floor), chi_weight_arg(w))
    return QSUpdate(*out[:5], Substeps(*out[5]), *out[6:])

"""The run loop of an element test (`constitutive.driver`), compiled: adaptive steps, each solved
by `step_solver.newton` under the phase's constraints and limited by the changes it makes, and
the J_e-dot program of Eqs. 37, 38 (`program_rate`, `program_increment`, `next_knot`).

`run_steps` advances from the last row of the run's record to the end of the test, or until a
step needs the driver (a fallback solve, collapsed steps, too many steps), or for CHUNK
evaluations. What it keeps
between calls is in arrays the driver owns: the record (`Store`: per row the state, per step
its control figures), the carry (CARRY_FIELDS) and the step Jacobians. Step control
(`driver.Limits`; NUMERICS.md, "Speed"): a step's changes against the limits times refine
(`changes`); a step over twice its limits is cut, else the next one is scaled by 0.9 / ratio,
between 0.3 and 2.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from constitutive import step_solver as ss
from constitutive.jit import njit
from constitutive.kernels import norm

#: statuses of `run_steps`: the end reached; a step whose Newton solve failed (the driver's
#: fallback solves it, and passes the solution back); steps collapsed below RunConsts.dt_min
#: (the driver names the loss of uniqueness or fails); no step solvable; max_steps steps made;
#: CHUNK evaluations made (the driver calls again)
DONE, FALLBACK, COLLAPSED, UNSOLVABLE, MAX_STEPS, PAUSE = range(6)
#: evaluations of the step kernel after which `run_steps` returns to the driver (PAUSE): a
#: signal is only taken in Python, so a CPU-time limit's (`pipeline.model_run.cpu_limit`) within
#: ~CHUNK evaluations (~5 ms; each return costs ~10 us)
CHUNK = 64
#: what a fallback solve passed back (`run_steps`' given): nothing; a solution; no solution
NO_GIVEN, GIVEN_Z, GIVEN_NONE = range(3)
#: the carry's fields (floats): rows recorded, the next dt [s], the strain scale of the
#: constraints, the last volumetric rate [1/s], moving steps kept (0-2) and their x/dJ and dt
#: (older first), rejected steps, evaluations of the step kernel, Jacobians
CARRY_FIELDS = ("rows", "dt", "strain_scale", "v_rate", "n_moved", "q0x", "q0y", "q0z", "dt0", "q1x", "q1y", "q1z",
                "dt1", "rejected", "evaluations", "jacobians")
ROWS, DT, SCALE, V_RATE, N_MOVED, Q0, DT0, Q1, DT1, REJECTED, N_EVAL, N_JAC = 0, 1, 2, 3, 4, 5, 8, 9, 12, 13, 14, 15


class RunConsts(NamedTuple):
    """Floats of a run (`driver.run`): its end, its step limits (`driver.Limits`, before refine),
    refine, and what the driver derives from the program and the initial state."""

    Je_end: float  # [-] (inf: none)
    t_end: float  # [s] of the test (inf: none)
    t0: float  # [s] the first row's t
    refine: float
    dJ_max: float
    dJ_rel: float
    de: float
    dsig_rel: float
    dlnrc: float
    dT_rel: float
    knot_fraction: float
    qs_share: float
    sig_floor: float  # [Pa]
    T_floor: float  # [m^2/s^2]
    span: float  # [s] shortest time between knots of the program
    dt_min: float  # [s]
    tol: float  # of the step's Newton solve
    max_steps: float
    dir_x: float  # the first step's strain direction (unit deviator)
    dir_y: float
    dir_z: float


class Store(NamedTuple):
    """The record of a run, one row per state (the first the initial one): scal (t [s], r_c [Pa],
    e, T [m^2/s^2], f_r), vecs (principal eps, D [1/s]), tens (sigma_qs, sigma_col [Pa], chi,
    eps_pl) and, per step (row i: the step to state i + 1), recs (dt [s], dJ programmed,
    dJ made, Newton iterations, residual, fallback)."""

    scal: np.ndarray
    vecs: np.ndarray
    tens: np.ndarray
    recs: np.ndarray


def store(rows: int) -> Store:
    """An empty record of `rows` rows."""
    return Store(np.zeros((rows, 5)), np.zeros((rows, 2, 3)), np.zeros((rows, 4, 3, 3)), np.zeros((rows, 6)))


# --- the J_e-dot program (Eqs. 37, 38) -----------------------------------------------------------


@njit(cache=True)
def program_rate(kt, kr, t):
    """J_e-dot at t of the piecewise-linear program through the knots (kt [s], kr [1/s]),
    constant after the last: np.interp's arithmetic (NaN for t NaN)."""
    n = kt.size
    if not t < kt[n - 1]:
        return kr[n - 1] if t == t else math.nan
    if not t > kt[0]:
        return kr[0]
    j = 0
    while not t < kt[j + 1]:
        j += 1
    if kt[j] == t:
        return kr[j]
    slope = (kr[j + 1] - kr[j]) / (kt[j + 1] - kt[j])
    v = slope * (t - kt[j]) + kr[j]
    if v != v:  # inf times 0: from the other end, as np.interp
        v = slope * (t - kt[j + 1]) + kr[j + 1]
        if v != v and kr[j] == kr[j + 1]:
            v = kr[j]
    return v


@njit(cache=True)
def program_increment(kt, kr, t0, t1):
    """Exact integral of J_e-dot over [t0, t1] (the rate is linear between knots)."""
    s, a = 0.0, t0
    for i in range(kt.size):
        if t0 < kt[i] < t1:
            s += 0.5 * (program_rate(kt, kr, a) + program_rate(kt, kr, kt[i])) * (kt[i] - a)
            a = kt[i]
    return s + 0.5 * (program_rate(kt, kr, a) + program_rate(kt, kr, t1)) * (t1 - a)


@njit(cache=True)
def next_knot(kt, t):
    """The first knot after t (inf when none)."""
    for i in range(kt.size):
        if kt[i] > t * (1.0 + 1e-12) + 1e-300:
            return kt[i]
    return math.inf


# --- one step ----------------------------------------------------------------------------------


@njit(cache=True)
def dev_norm(x):
    """Norm of the deviator of principal values x (3,)."""
    m = (x[0] + x[1] + x[2]) / 3.0
    return math.sqrt((x[0] - m) ** 2 + (x[1] - m) ** 2 + (x[2] - m) ** 2)


@njit(cache=True)
def changes(rc, tens, scal, row, sig_qs, r_c, e, T, dJ, J_e):
    """The largest ratio (change made by the step from row `row` to the state sig_qs, r_c, e, T)
    / (allowed change) of RunConsts rc. The quasi-static stress and r_c are weighed by the
    quasi-static share of the stress (at least rc.qs_share): once liquefied, their relative
    changes no longer matter to the response. The stress change is relative to at least
    rc.sig_floor [Pa]: a stress sliding to the vertex of Eq. 15 with no collisional part to
    carry the load (constant volume, a loose state) would otherwise need ever smaller steps to
    shed its last pascals."""
    a_qs, a_col = tens[row, 0], tens[row, 1]
    n_qs, n, ds = norm(a_qs), 0.0, 0.0
    for i in range(3):
        for j in range(3):
            n += (a_qs[i, j] + a_col[i, j]) ** 2
            ds += (sig_qs[i, j] - a_qs[i, j]) ** 2
    n = math.sqrt(n)
    ds = math.sqrt(ds) / max(n_qs, rc.qs_share * n, rc.sig_floor)
    w = min(1.0, n_qs / (rc.qs_share * n))
    r_a, e_a, T_a = scal[row, 1], scal[row, 2], scal[row, 3]
    ratios = (dJ / (rc.dJ_max * rc.refine), dJ / (rc.dJ_rel * rc.refine * max(J_e, 1e-4)),
              abs(e - e_a) / (rc.de * rc.refine), ds / (rc.dsig_rel * rc.refine),
              w * abs(math.log(r_c / r_a)) / (rc.dlnrc * rc.refine),
              abs(T - T_a) / (rc.dT_rel * rc.refine * (max(T_a, T) + rc.T_floor)))
    ratio = ratios[0]
    for r in ratios:
        if r > ratio:
            ratio = r
    return ratio


@njit(cache=True)
def symmetrised(m, axi):
    """A copy of the 3x3 m with the pair of principal components that the axisymmetric phase axi
    keeps equal (0: y = z, 1: x = y; `mixed_step.AXI`) set to its mean (m itself copied when
    axi < 0): the round-off asymmetry of the last step (e.g. of the pivoting in the quasi-static
    backward-Euler solve) removed."""
    m = m.copy()
    if axi >= 0:
        i, j = (1, 2) if axi == 0 else (0, 1)
        m[i, i] = m[j, j] = 0.5 * (m[i, i] + m[j, j])
    return m


@njit(cache=True)
def z_of_x(u, x):
    """The unknowns z whose x is closest to x (inverse of `step_solver.x_of_z` on its range)."""
    mode, fix_v = u[0], u[1]
    if mode == ss.FREE:
        return x.copy()
    nv = 0 if fix_v else 1
    z = np.empty(nv + (1 if mode == ss.DEV else 0))
    if nv:
        z[0] = x[0] + x[1] + x[2]
    if mode == ss.DEV:
        m = (x[0] + x[1] + x[2]) / 3.0
        d0, d1, d2 = x[0] - m, x[1] - m, x[2] - m
        z[nv] = math.atan2(math.sqrt(3.0) * (d1 - d2), 2.0 * d0 - d1 - d2)
    return z


@njit(cache=True)
def first_guess(rc, carry, dJ, dt):
    """The step's first strain increments x (3,): x/dJ extrapolated linearly in t from the last
    two moving steps' midpoints; the first step along RunConsts' direction; at rest the last
    step's volumetric rate."""
    x = np.empty(3)
    nm = carry[N_MOVED]
    for i in range(3):
        if nm > 0.0 and dJ > 0.0:
            q0, dt0 = (carry[Q0 + i], carry[DT0]) if nm == 2.0 else (carry[Q1 + i], carry[DT1])
            q1, dt1 = carry[Q1 + i], carry[DT1]
            x[i] = (q1 + (q1 - q0) * (dt1 + dt) / (dt0 + dt1)) * dJ
        elif dJ > 0.0:
            x[i] = (rc.dir_x, rc.dir_y, rc.dir_z)[i] * dJ
        else:
            x[i] = carry[V_RATE] * dt / 3.0
    return x


@njit(cache=True)
def run_steps(k, rc, prog, phases, rows, st, carry, jac, given):
    """Steps from the last recorded row until the end of the test or another status (module
    docstring). k: `model.model_consts`; rc: RunConsts; prog: the program's knots (kt [s],
    kr [1/s]); phases (2, 7): per phase (0 moving, 1 at rest) its unknowns' mode, fix_v, size,
    axisymmetric index (-1: none) and direction (3) (`mixed_step.phase_table`), rows (2, 3, 4)
    their constraints; st: the Store; carry: CARRY_FIELDS; jac: (Jm (8, 3, 3), Jdt (8,)), the
    last converged Jacobian per unknowns (2 mode + fix_v) and its step's dt (0: none); given:
    (NO_GIVEN | GIVEN_Z | GIVEN_NONE, z, substeps), the fallback's answer for the step of the
    last call's FALLBACK. Returns (status, and for FALLBACK the step's state tuple, its
    unknowns' description, the substeps of its first evaluation, the unknowns to start from)."""
    kt, kr = prog
    scal, vecs, tens, recs = st
    Jm, Jdt = jac
    what, z_given, sub_given = given
    idle = ((tens[0, 0].copy(), tens[0, 2].copy(), 0.0, tens[0, 3].copy(), 0.0, 0.0, tens[0, 0].copy()),
            (ss.FREE, False, 0.0, np.zeros(3)), sub_given, z_given)
    pause_at = carry[N_EVAL] + CHUNK
    while True:
        row = int(carry[ROWS]) - 1
        t = scal[row, 0] - rc.t0
        J_e = dev_norm(vecs[row, 0])
        if J_e >= rc.Je_end * (1.0 - 1e-9) or t >= rc.t_end * (1.0 - 1e-12):
            return (DONE,) + idle
        if row >= rc.max_steps:
            return (MAX_STEPS,) + idle
        if carry[N_EVAL] >= pause_at:
            return (PAUSE,) + idle
        dt = carry[DT]
        if kt.size > 1 and t < kt[kt.size - 1]:
            dt = min(dt, rc.span * rc.knot_fraction * rc.refine)  # resolve the ramp of Eq. 37/38
        dt = min(dt, next_knot(kt, t) - t, rc.t_end - t)
        r_now = program_rate(kt, kr, t)
        if math.isfinite(rc.Je_end) and r_now > 0.0:
            dt = min(dt, max((rc.Je_end - J_e) / r_now * (1.0 + 1e-6), 1e-12))
        carry[DT] = dt
        dJ = program_increment(kt, kr, t, t + dt)
        if dJ > 0.0:
            carry[SCALE] = dJ
        if dt < rc.dt_min and dt < next_knot(kt, t) - t and dt < rc.t_end - t and \
                not (math.isfinite(rc.Je_end) and r_now > 0.0 and dt * r_now >= rc.Je_end - J_e):
            return (COLLAPSED,) + idle
        p = 0 if dJ > 0.0 else 1
        mode, fix_v, n, axi = int(phases[p, 0]), phases[p, 1] != 0.0, int(phases[p, 2]), int(phases[p, 3])
        u = (mode, fix_v, dJ, phases[p, 4:7].copy())
        cons = rows[p, :n].copy()
        sv = (symmetrised(tens[row, 0], axi), symmetrised(tens[row, 2], axi), scal[row, 1],
              symmetrised(tens[row, 3], axi), scal[row, 2], scal[row, 3], symmetrised(tens[row, 0] + tens[row, 1], axi))
        z0 = z_of_x(u, first_guess(rc, carry, dJ, dt))
        slot = 2 * mode + int(fix_v)
        solved, its, fb = what == GIVEN_Z, 0, what != NO_GIVEN
        if fb:  # the fallback's answer for this step
            if solved:
                ok, r, out = ss.evaluate(k, sv, u, cons, dt, carry[SCALE], sub_given, z_given)
                carry[N_EVAL] += 1
                z, res = z_given, np.max(np.abs(r))
            what = NO_GIVEN
        else:
            fresh = not Jdt[slot] > 0.0 or abs(math.log(dt / Jdt[slot])) > math.log(1.5)
            J = Jm[slot, :n, :n].copy() if Jdt[slot] > 0.0 else np.zeros((n, n))
            status, z, out, its, res, J, substeps, n_eval, n_jac = ss.newton(k, sv, u, cons, dt, carry[SCALE], z0, J,
                                                                            fresh, rc.tol)
            carry[N_EVAL] += n_eval
            carry[N_JAC] += n_jac
            solved = status == ss.CONVERGED
            if solved:
                Jm[slot, :n, :n] = J
                Jdt[slot] = dt
            elif status == ss.NOT_CONVERGED:
                Jdt[slot] = 0.0
                return FALLBACK, sv, u, substeps, z if np.all(np.isfinite(z)) else z0
        if not solved:
            carry[REJECTED] += 1
            carry[DT] = dt * 0.25
            if carry[DT] < 1e-15:
                return (UNSOLVABLE,) + idle
            continue
        x = ss.x_of_z(u, z)
        s1, c1, rc1, p1, e1, T1, fr, sc = out[:8]
        dJ_x = dev_norm(x)
        ratio = changes(rc, tens, scal, row, s1, rc1, e1, T1, dJ_x, J_e)
        if ratio > 2.0 and dt > 1e-14:
            carry[REJECTED] += 1
            carry[DT] = dt * max(0.5 / ratio, 0.1)
            continue
        nxt = row + 1
        scal[nxt] = np.array((scal[row, 0] + dt, rc1, e1, T1, fr))
        for i in range(3):
            vecs[nxt, 0, i] = vecs[row, 0, i] + x[i]
            vecs[nxt, 1, i] = x[i] / dt
        tens[nxt, 0], tens[nxt, 1], tens[nxt, 2], tens[nxt, 3] = s1, sc, c1, p1
        recs[row] = np.array((dt, dJ, dJ_x, float(its), res, 1.0 if fb else 0.0))
        carry[ROWS] = nxt + 1
        carry[V_RATE] = (x[0] + x[1] + x[2]) / dt
        if dJ > 0.0:
            for i in range(3):
                carry[Q0 + i], carry[Q1 + i] = carry[Q1 + i], x[i] / dJ
            carry[DT0], carry[DT1] = carry[DT1], dt
            carry[N_MOVED] = min(carry[N_MOVED] + 1.0, 2.0)
        carry[DT] = dt * min(2.0, max(0.3, 0.9 / max(ratio, 1e-12)))

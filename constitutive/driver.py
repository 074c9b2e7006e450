"""Element tests under mixed control (Section 5): heating (Eq. 37), cooling (Eq. 38) and
constant-volume tests, returning the table of the DESIGN schema.

The loadings (J_e-dot programs, constraints, controls, the paper's tests) are in
`constitutive.loading`, the solution of one step under them in `constitutive.mixed_step`, the
table and per-step record a run returns in `constitutive.run_table`; this module is the run
loop. Steps are adaptive: each is limited by the changes it makes (deviatoric strain, void
ratio, quasi-static stress, r_c, T) and by the kinks of the J_e-dot program; `refine` scales
every limit (refine = 0.5 halves the steps, for convergence checks). A step the solver cannot
solve is cut.

Public API: `run_heating`, `run_cooling`, `run` (any `Control` and `RateProgram`),
`Result` (table, final State, loading, statistics and per-step control record).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from constitutive import model as mdl
from constitutive import uniqueness
from constitutive.loading import DEG, Control, Cooling, Heating, RateProgram
from constitutive.mixed_step import Solver
from constitutive.params import Params
from constitutive.run_table import Point, Result, step_record, table


@dataclass(frozen=True)
class Limits:
    """Largest change per step, times refine: deviatoric strain dJ_max and dJ_rel J_e (plus
    floor), void ratio, relative quasi-static stress, ln r_c, relative T (above T_floor)."""

    dJ_max: float = 2e-3
    dJ_rel: float = 0.05
    de: float = 2e-4
    dsig_rel: float = 0.03
    dlnrc: float = 0.03
    dT_rel: float = 0.1
    knot_fraction: float = 0.02  # dt <= this fraction of the time between kinks of J_e-dot
    qs_share: float = 0.1  # see `_changes`
    sig_floor: float = 1e-3  # see `_changes`: of the run's initial stress norm


def _changes(a: mdl.State, b: mdl.State, dJ: float, J_e: float, T_floor: float, lim: Limits, refine: float,
             sig_floor: float):
    """Ratios (change made by the step a -> b) / (allowed change). The quasi-static stress and
    r_c are weighed by the quasi-static share of the stress (at least lim.qs_share): once
    liquefied, their relative changes no longer matter to the response. The stress change is
    relative to at least sig_floor [Pa]: a stress sliding to the vertex of Eq. 15 with no
    collisional part to carry the load (constant volume, a loose state) would otherwise need
    ever smaller steps to shed its last pascals."""
    n_qs, n = _norm(a.sig_qs), _norm(a.sig)
    ds = _norm(b.sig_qs - a.sig_qs) / max(n_qs, lim.qs_share * n, sig_floor)
    w = min(1.0, n_qs / (lim.qs_share * n))
    return (
        dJ / (lim.dJ_max * refine),
        dJ / (lim.dJ_rel * refine * max(J_e, 1e-4)),
        abs(b.e - a.e) / (lim.de * refine),
        ds / (lim.dsig_rel * refine),
        w * abs(math.log(b.r_c / a.r_c)) / (lim.dlnrc * refine),
        abs(b.T - a.T) / (lim.dT_rel * refine * (max(a.T, b.T) + T_floor)),
    )


def _norm(a) -> float:
    return math.sqrt(float(np.vdot(a, a)))


def _J(x) -> float:
    """Norm of the deviator of principal values x (3,)."""
    m = (x[0] + x[1] + x[2]) / 3.0
    return math.sqrt((x[0] - m) ** 2 + (x[1] - m) ** 2 + (x[2] - m) ** 2)


def run(params: Params, state: mdl.State, program: RateProgram, control: Control, *, Je_end: float = math.inf,
        t_end: float = math.inf, refine: float = 1.0, stol: float = 1e-4, lode_deg: float = 0.0, loading=None,
        max_steps: int = 20000, trace=None) -> Result:
    """Integrate from `state` (its t is the program's t = 0) until J_e >= Je_end or
    t >= t_end. refine scales every step limit; stol is the quasi-static substeps' local
    error (scaled by refine too). lode_deg is the target used to start the first step's
    strain direction and to report alpha errors. Stops early, with the Result's stop_reason,
    where the steps collapse at a loss of uniqueness (`uniqueness`); raises RuntimeError when a
    step cannot be solved otherwise. trace: a list to which every step's figures are appended
    (diagnostics)."""
    if not (math.isfinite(Je_end) or math.isfinite(t_end)):
        raise ValueError("give Je_end or t_end")
    wall = time.perf_counter()
    lim = Limits()
    solver = Solver(params, stol * refine)
    alpha_t = lode_deg * DEG
    t0_state = state.t
    # first guess: deviatoric along the target Lode angle (x major)
    direction = np.array([math.cos(alpha_t), math.cos(alpha_t - 2 * math.pi / 3), math.cos(alpha_t + 2 * math.pi / 3)])
    direction *= math.sqrt(2.0 / 3.0)
    moved, v_rate = [], 0.0  # (x/dJ, dt) of the last two moving steps; volumetric rate [1/s]
    rate_max = max(r for _, r in program.knots)
    T_floor = (1e-3 * params.micro.d * max(rate_max, 1e-3)) ** 2
    sig_floor = lim.sig_floor * _norm(state.sig_qs + state.sig_col)
    knots = [k for k, _ in program.knots[1:]]
    span = min([b - a for a, b in zip([0.0] + knots, knots)] or [math.inf])
    dt = min(span * lim.knot_fraction * refine, 1e-4 * refine / max(rate_max, 1e-6))
    dt_min = 1e-4 * dt  # steps collapsing below this: the path is not integrable here, fail fast
    states, recs = [state], []  # recs: (dt, dJ programmed, dJ achieved, iterations, residual, fallback)
    rejected, stop_reason = 0, ""
    scale_strain = 1e-9
    state = Point(state.t, np.diag(state.eps).copy(), state.sig_qs, state.sig_col, state.chi, state.r_c,
                   state.eps_pl, state.e, state.T, state.f_r, np.diag(state.D).copy())
    states[0] = state
    eps = state.eps
    while True:
        t = state.t - t0_state
        J_e = _J(eps)
        if J_e >= Je_end * (1.0 - 1e-9) or t >= t_end * (1.0 - 1e-12):
            break
        if len(recs) >= max_steps:
            raise RuntimeError(f"more than {max_steps} steps at t = {t:g} s")
        if knots and t < knots[-1]:
            dt = min(dt, span * lim.knot_fraction * refine)  # resolve the ramp of Eq. 37/38
        dt = min(dt, program.next_knot(t) - t, t_end - t)
        r_now = program.rate(t)
        if math.isfinite(Je_end) and r_now > 0.0:
            dt = min(dt, max((Je_end - J_e) / r_now * (1.0 + 1e-6), 1e-12))
        dJ = program.increment(t, t + dt)
        cons = control.moving if dJ > 0.0 else control.rest
        if dJ > 0.0:
            scale_strain = dJ
        if moved and dJ > 0.0:  # x/dJ extrapolated linearly in t from the last two steps' midpoints
            (q0, dt0), (q1, dt1) = moved if len(moved) == 2 else (moved[0], moved[0])
            x0 = (q1 + (q1 - q0) * (dt1 + dt) / (dt0 + dt1)) * dJ
        elif dJ > 0.0:
            x0 = direction * dJ
        else:  # at rest: the last step's volumetric rate
            x0 = np.full(3, v_rate * dt / 3.0)
        if dt < dt_min and dt < program.next_knot(t) - t and dt < t_end - t and \
                not (math.isfinite(Je_end) and r_now > 0.0 and dt * r_now >= Je_end - J_e):
            stop_reason = uniqueness.stop_reason(params, state, t)
            if stop_reason:
                break
            raise RuntimeError(f"steps collapsed to dt = {dt:.2g} s at t = {t:g} s (J_e = {J_e:g}, e = {state.e:.5f}, "
                               f"r_c = {state.r_c:.3g} Pa)")
        sol = solver.solve(state, x0, dt, cons, dJ, scale_strain)
        if sol is None:
            rejected += 1
            dt *= 0.25
            if dt < 1e-15:
                raise RuntimeError(f"step not solvable at t = {t:g} s (J_e = {J_e:g})")
            continue
        x, out, its, res, fb = sol
        s1, c1, rc1, p1, e1, T1, fr, sc = out[:8]
        new = Point(state.t + dt, None, s1, sc, c1, rc1, p1, e1, T1, fr, x / dt)
        dJ_x = _J(x)
        ratios = _changes(state, new, dJ_x, J_e, T_floor, lim, refine, sig_floor)
        ratio = max(ratios)
        if ratio > 2.0 and dt > 1e-14:
            if trace is not None:
                trace.append(("rej", dt, ratio, ratios))
            rejected += 1
            dt *= max(0.5 / ratio, 0.1)
            continue
        eps = eps + x
        new = new._replace(eps=eps)
        recs.append((dt, dJ, dJ_x, its, res, fb))
        states.append(new)
        if trace is not None:  # (t, dt, J_e, e, r_c, T, ratio, iterations, limiting change, substeps)
            trace.append((t, dt, J_e, new.e, new.r_c, new.T, ratio, its, int(np.argmax(ratios)), out[8][1].size))
        state = new
        v_rate = float(np.sum(x)) / dt
        if dJ > 0.0:
            moved = (moved + [(x / dJ, dt)])[-2:]
        dt *= min(2.0, max(0.3, 0.9 / max(ratio, 1e-12)))
    tb = table(params, states, t0_state)
    steps = step_record(tb, recs, control, alpha_t)
    stats = {
        "steps": len(recs), "rejected": rejected, "newton_iterations": int(steps.iterations.sum()),
        "max_iterations": int(steps.iterations.max()) if recs else 0,
        "max_residual": float(steps.residual.max()) if recs else 0.0,
        "jacobians": solver.n_jac, "fallbacks": solver.n_fallback, "evaluations": solver.n_eval,
        "wall_time": time.perf_counter() - wall,
    }
    final = mdl.State(**{**state._asdict(), "eps": np.diag(state.eps), "D": np.diag(state.D)})
    return Result(table=tb, final=final, loading=loading, steps=steps, stats=stats, stop_reason=stop_reason)


# --- the paper's tests ------------------------------------------------------------------------


def run_heating(params: Params, e0: float, I1: float, lode_deg: float, control: str, Je_dot_f: float,
                accel: float, Je_end: float, *, refine: float = 1.0, T0: float = 0.0) -> Result:
    """A heating test (Table 4, Eq. 37) from the isotropic state (`model.initial_state`);
    I1 [Pa], lode_deg [deg], control "drained" | "constant_volume", Je_dot_f [1/s],
    accel [1/s^2], up to J_e = Je_end."""
    h = Heating(e0, I1, lode_deg, control, Je_dot_f, accel, Je_end)
    st = mdl.initial_state(params, e0, I1, T0)
    return run(params, st, RateProgram.heating(Je_dot_f, accel), h.control_spec(), Je_end=Je_end,
               refine=refine, lode_deg=lode_deg, loading=h)


def run_cooling(params: Params, start: Result, decel: float, rest_time: float, *, Je_dot_0: float | None = None,
                refine: float = 1.0) -> Result:
    """A cooling test (Table 5, Eq. 38) from the final state of the heating Result `start`:
    J_e-dot from Je_dot_0 (default the heating's Je_dot_f) down to 0 at decel [1/s^2], then
    rest_time [s] at rest. The table's t restarts at 0; strains continue."""
    if not isinstance(start.loading, Heating):
        raise ValueError("a cooling test starts from a heating test's Result")
    c = Cooling(start.loading, decel, rest_time, Je_dot_0)
    h = c.heating
    st = replace(start.final, t=0.0)
    return run(params, st, RateProgram.cooling(c.Je_dot_0, decel), h.control_spec(), t_end=c.t1 + rest_time,
               refine=refine, lode_deg=h.lode_deg, loading=c)

"""Element tests under mixed control (Section 5): heating (Eq. 37), cooling (Eq. 38) and
constant-volume tests, returning the table of the DESIGN schema.

The loadings (J_e-dot programs, constraints, controls, the paper's tests) are in
`constitutive.loading`, the unknowns of one step under them in `constitutive.mixed_step`, the
run loop in `constitutive.step_loop` (compiled), the table and per-step record a run returns in
`constitutive.run_table`; this module sets a run up and answers what the compiled loop hands
back (a step its Newton solve failed, collapsed steps). Steps are adaptive: each is limited by
the changes it makes (deviatoric strain, void ratio, quasi-static stress, r_c, T) and by the
kinks of the J_e-dot program; `refine` scales every limit (refine = 0.5 halves the steps, for
convergence checks). A step the solver cannot solve is cut.

Public API: `run_heating`, `run_cooling`, `run` (any `Control` and `RateProgram`),
`Result` (table, final State, loading, statistics and per-step control record).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from constitutive import mixed_step, uniqueness
from constitutive import model as mdl
from constitutive import step_loop as sl
from constitutive.integrator import NO_SUBSTEPS
from constitutive.jit import direct
from constitutive.loading import DEG, Control, Cooling, Heating, RateProgram
from constitutive.params import Params
from constitutive.run_table import Result, row_point, step_record, table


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
    qs_share: float = 0.1  # see `step_loop.changes`
    sig_floor: float = 1e-3  # see `step_loop.changes`: of the run's initial stress norm


def run(params: Params, state: mdl.State, program: RateProgram, control: Control, *, Je_end: float = math.inf,
        t_end: float = math.inf, refine: float = 1.0, stol: float = 1e-4, lode_deg: float = 0.0, loading=None,
        max_steps: int = 20000) -> Result:
    """Integrate from `state` (its t is the program's t = 0) until J_e >= Je_end or
    t >= t_end. refine scales every step limit; stol is the quasi-static substeps' local
    error (scaled by refine too). lode_deg is the target used to start the first step's
    strain direction and to report alpha errors. Stops early, with the Result's stop_reason,
    where the steps collapse at a loss of uniqueness (`uniqueness`); raises RuntimeError when a
    step cannot be solved otherwise. The steps are `step_loop.run_steps`'; this function
    answers what it cannot (a fallback solve, collapsed steps)."""
    if not (math.isfinite(Je_end) or math.isfinite(t_end)):
        raise ValueError("give Je_end or t_end")
    wall = time.perf_counter()
    lim = Limits()
    k = mdl.model_consts(params, stol=stol * refine)
    alpha_t = lode_deg * DEG
    # first guess: deviatoric along the target Lode angle (x major)
    direction = np.array([math.cos(alpha_t), math.cos(alpha_t - 2 * math.pi / 3), math.cos(alpha_t + 2 * math.pi / 3)])
    direction *= math.sqrt(2.0 / 3.0)
    rate_max = max(r for _, r in program.knots)
    sig0 = state.sig_qs + state.sig_col
    knots = [k for k, _ in program.knots[1:]]
    span = min([b - a for a, b in zip([0.0] + knots, knots)] or [math.inf])
    dt = min(span * lim.knot_fraction * refine, 1e-4 * refine / max(rate_max, 1e-6))
    rc = sl.RunConsts(
        Je_end=Je_end, t_end=t_end, t0=state.t, refine=refine, dJ_max=lim.dJ_max, dJ_rel=lim.dJ_rel, de=lim.de,
        dsig_rel=lim.dsig_rel, dlnrc=lim.dlnrc, dT_rel=lim.dT_rel, knot_fraction=lim.knot_fraction,
        qs_share=lim.qs_share, sig_floor=lim.sig_floor * math.sqrt(float(np.vdot(sig0, sig0))),
        T_floor=(1e-3 * params.micro.d * max(rate_max, 1e-3)) ** 2, span=span,
        dt_min=1e-4 * dt,  # steps collapsing below this: the path is not integrable here, fail fast
        tol=1e-9, max_steps=max_steps, dir_x=direction[0], dir_y=direction[1], dir_z=direction[2])
    rc = sl.RunConsts(*map(float, rc))  # the exported type
    phases, rows = mixed_step.phase_table(control, state)
    st = sl.store(max_steps + 1)
    st.scal[0] = (state.t, state.r_c, state.e, state.T, state.f_r)
    st.vecs[0] = (np.diag(state.eps), np.diag(state.D))
    st.tens[0] = (state.sig_qs, state.sig_col, state.chi, state.eps_pl)
    carry = np.zeros(len(sl.CARRY_FIELDS))
    carry[[sl.ROWS, sl.DT, sl.SCALE]] = 1.0, dt, 1e-9
    jac = (np.zeros((8, 3, 3)), np.zeros(8))
    fallback = mixed_step.Fallback(k, rc.tol)
    nothing = (sl.NO_GIVEN, np.empty(0), NO_SUBSTEPS)
    given, stop_reason, run_steps, n_fallback = nothing, "", direct(sl.run_steps), 0
    while True:
        status, sv, us, substeps, z0 = run_steps(k, rc, program.arrays, phases, rows, tuple(st), carry, jac, given)
        given = nothing
        if status == sl.DONE:
            break
        if status == sl.PAUSE:
            continue
        if status == sl.FALLBACK:
            n_fallback += 1
            z = fallback.solve(sv, us, rows[0 if us[2] > 0.0 else 1, :z0.size], float(carry[sl.DT]),
                               float(carry[sl.SCALE]), substeps, z0)
            given = (sl.GIVEN_Z, z, substeps) if z is not None else (sl.GIVEN_NONE, np.empty(0), NO_SUBSTEPS)
            continue
        last = row_point(st, int(carry[sl.ROWS]) - 1)
        t, J_e = last.t - state.t, float(np.linalg.norm(last.eps - last.eps.mean()))
        if status == sl.COLLAPSED:
            stop_reason = uniqueness.stop_reason(params, last, t)
            if stop_reason:
                break
            raise RuntimeError(f"steps collapsed to dt = {carry[sl.DT]:.2g} s at t = {t:g} s (J_e = {J_e:g}, "
                               f"e = {last.e:.5f}, r_c = {last.r_c:.3g} Pa)")
        if status == sl.UNSOLVABLE:
            raise RuntimeError(f"step not solvable at t = {t:g} s (J_e = {J_e:g})")
        raise RuntimeError(f"more than {max_steps} steps at t = {t:g} s")
    n = int(carry[sl.ROWS])
    tb = table(params, sl.Store(*(a[:n].copy() for a in st)), state.t)
    steps = step_record(tb, st.recs[:n - 1], control, alpha_t)
    stats = {
        "steps": n - 1, "rejected": int(carry[sl.REJECTED]), "newton_iterations": int(steps.iterations.sum()),
        "max_iterations": int(steps.iterations.max()) if n > 1 else 0,
        "max_residual": float(steps.residual.max()) if n > 1 else 0.0,
        "jacobians": int(carry[sl.N_JAC]), "fallbacks": n_fallback,
        "evaluations": int(carry[sl.N_EVAL]) + fallback.evaluations, "wall_time": time.perf_counter() - wall,
    }
    final = row_point(st, n - 1)
    final = mdl.State(**{**final._asdict(), "eps": np.diag(final.eps), "D": np.diag(final.D)})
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

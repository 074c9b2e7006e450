"""`phasebench model run TEST [--params F.toml] [--out F.csv]`: one campaign test with the model.

The campaign test (pipeline.campaign) becomes the driver's loading (constitutive.driver); a
cooling test first runs the heating test it starts from. The table (DESIGN schema, model
columns included) is written with pipeline.tables.write_table, with a JSON beside it: test,
parameters, driver statistics, the control accuracy achieved and provenance. Bad input
(unknown test, bad parameter file) is reported before anything is written.
"""
from __future__ import annotations

import contextlib
import dataclasses
import math
import signal
import sys
import time
from pathlib import Path

import numpy as np

from pipeline.campaign import Cooling, Heating, load_campaign
from pipeline.errors import UserError
from pipeline.tables import ROOT, provenance, write_table

DEFAULT_OUT = ROOT / "work" / "model"


class RunTimeout(RuntimeError):
    """A model run used more CPU time than its limit (`cpu_limit`)."""


#: the model's own failures to converge: the driver's RuntimeError (steps collapsed, a step not
#: solvable, too many steps; RunTimeout is one) and overflow. Anything else is a bug or bad input.
MODEL_FAILURES = (RuntimeError, ArithmeticError)


def with_retry(run, refine: float = 1.0, on_retry=None):
    """run(refine), or run(refine / 2) once if the model did not converge (MODEL_FAILURES), after
    calling on_retry(); a RunTimeout (the run's CPU-time limit, spent) is raised, not retried."""
    try:
        return run(refine)
    except RunTimeout:
        raise
    except MODEL_FAILURES:
        if on_retry is not None:
            on_retry()
        return run(refine / 2)


#: [s of CPU time] how often an expired limit looks again whether numba is still compiling
COMPILE_RECHECK = 0.01


def _numba_compiling() -> bool:
    """Whether numba holds its compiler lock (False when numba was never imported: the AOT path)."""
    lock = sys.modules.get("numba.core.compiler_lock")
    return lock is not None and lock.global_compiler_lock.is_locked()


@contextlib.contextmanager
def cpu_limit(seconds: float):
    """Raise RunTimeout in the main thread once this process has used `seconds` of CPU time
    (user + system) inside the block: the profiling timer (ITIMER_PROF, SIGPROF) counts the
    process's CPU time, not the wall clock, so a run's limit does not depend on the machine's
    load (pipeline/NOTES.md, "Calibration"). The signal is taken between calls of the driver's
    compiled run loop (every `step_loop.CHUNK` evaluations at most) or inside one; from there
    numba surfaces the handler's exception as SystemError, which is raised again as the
    RunTimeout it is. While numba compiles (the JIT path) the signal waits: an exception raised
    inside LLVM leaves numba's half-built library, and every later run of the process fails
    ("no compiled object yet")."""
    fired = []
    message = f"model run exceeded {seconds:g} s of CPU time"

    def expired(_signum, _frame):
        if _numba_compiling():
            signal.setitimer(signal.ITIMER_PROF, COMPILE_RECHECK)
            return
        fired.append(True)
        raise RunTimeout(message)

    previous = signal.signal(signal.SIGPROF, expired)
    signal.setitimer(signal.ITIMER_PROF, seconds)
    try:
        yield
    except SystemError as exc:
        if fired:
            raise RunTimeout(message) from exc
        raise
    finally:
        signal.setitimer(signal.ITIMER_PROF, 0.0)
        signal.signal(signal.SIGPROF, previous)


def control_accuracy(result) -> dict:
    """Worst control errors of a driver Result over its steps: |I1 - target|/target, Lode
    angle [deg], relative J_e-dot against the program's mean over each step, |tr eps|.

    J_e-dot is checked on the steps where the program moves: a step ending on the knot of
    Eq. 38 carries a round-off remainder of the ramp (a programmed mean ~1e-29 /s, which the
    driver rightly takes as rest), so steps below 1e-9 of the program's peak rate count as rest."""
    s = result.steps
    peak = float(np.max(s.Je_dot_program)) if s.Je_dot_program.size else 0.0
    moving = s.Je_dot_program > 1e-9 * peak
    return {
        "I1_rel_max": float(np.nanmax(s.I1_err)) if np.any(np.isfinite(s.I1_err)) else None,
        "alpha_deg_max": float(np.nanmax(s.alpha_err_deg)) if np.any(np.isfinite(s.alpha_err_deg)) else None,
        "Je_dot_rel_max": (float(np.max(np.abs(s.Je_dot[moving] / s.Je_dot_program[moving] - 1.0)))
                           if moving.any() else None),
        "tr_eps_max": float(np.max(np.abs(s.tr_eps))) if s.tr_eps.size else None,
    }


def run_test(test: Heating | Cooling, params, refine: float = 1.0):
    """The driver Result of a campaign test (a cooling test runs its heating source first)."""
    from constitutive.driver import run_cooling, run_heating

    def heating(h: Heating):
        return run_heating(params, h.specimen.e0, h.I1, h.lode_deg, h.control, h.Je_dot_f, h.accel, h.Je_end,
                           refine=refine)

    if isinstance(test, Cooling):
        return run_cooling(params, heating(test.source), test.decel, test.rest_time, refine=refine)
    return heating(test)


def main(args) -> int:
    from constitutive.params import Params, load_params, params_to_dict

    campaign = load_campaign(args.campaign)
    test = campaign.test(args.test)
    params = load_params(args.params) if args.params else Params()
    out = Path(args.out) if args.out else DEFAULT_OUT / f"M_{test.name}.csv"
    if out.suffix != ".csv":
        raise UserError(f"--out {out}: the table must be a .csv file")
    wall = time.perf_counter()
    try:
        result = run_test(test, params)
    except (RuntimeError, ArithmeticError, ValueError) as exc:
        raise UserError(f"{test.name}: the model run failed: {exc}") from None
    meta = {
        "test": test.name, "kind": test.kind, "source": "model",
        "params_file": str(args.params) if args.params else "defaults (the paper's values)",
        "params": params_to_dict(params),
        "loading": dataclasses.asdict(result.loading),
        "driver": result.stats, "stop_reason": result.stop_reason, "control": control_accuracy(result),
        "wall_time": time.perf_counter() - wall, **provenance(),
    }
    write_table(out, result.table, meta)
    c = meta["control"]
    print(f"M_{test.name}: {result.stats['steps']} steps in {meta['wall_time']:.2f} s -> {out}"
          f" (I1 err {_fmt(c['I1_rel_max'])}, alpha err {_fmt(c['alpha_deg_max'])} deg,"
          f" Je_dot err {_fmt(c['Je_dot_rel_max'])})", file=sys.stderr)
    return 0


def _fmt(v) -> str:
    return "n/a" if v is None or not math.isfinite(v) else f"{v:.1e}"

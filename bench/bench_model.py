"""Time of every Table 4 heating test with the model: in-process (driver only) and as a whole
process (`phasebench model run`, imports and compiled-kernel loading included) with the
ahead-of-time kernels (constitutive.aot_build; when current) and with numba's JIT
(PHASEBENCH_JIT=1), as wall time and as CPU time (user + sys: the figure to judge by on a
machine shared with other runs).

Then the driver's speed per test, in runs per second of CPU time (the least of REPEATS runs in
process, Table 3 parameters and, when present, data/calibration/paper-viscel.toml), beside
BEFORE, the same figures measured at commit 2c10c57 (issue 20 item 7: constitutive/NUMERICS.md,
"Speed"). `--driver-only` skips the process columns.
"""
from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

TABLE4 = ("H_0-10_1", "H_0-100_2", "H_0-10_3", "H_0-10_4", "H_0-10_5", "H_0-10_10", "H_0-10_1_CV", "H_0-100_2_CV")
CALIBRATED = ROOT / "data" / "calibration" / "paper-viscel.toml"
REPEATS = 3
#: in-process CPU time [s] per run at commit 2c10c57 (least of 3, this script's method), Table 3
#: parameters and the paper-viscel calibration
BEFORE = {
    "table3": {"H_0-10_1": 0.313, "H_0-100_2": 0.309, "H_0-10_3": 0.333, "H_0-10_4": 0.487,
                "H_0-10_5": 0.239, "H_0-10_10": 0.629, "H_0-10_1_CV": 0.170, "H_0-100_2_CV": 0.137},
    "paper-viscel": {"H_0-10_1": 0.299, "H_0-100_2": 0.167, "H_0-10_3": 0.215, "H_0-10_4": 0.638,
                "H_0-10_5": 0.286, "H_0-10_10": 0.690, "H_0-10_1_CV": 0.137, "H_0-100_2_CV": 0.136},
}


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def processes(camp, params) -> None:
    """The per-test table of in-process and whole-process times."""
    from constitutive import jit
    from pipeline.model_run import run_test

    exe = Path(sys.executable).parent / "phasebench"
    print(f"AOT kernels: {'current' if jit.AOT is not None else 'missing or stale (both process columns JIT)'}")
    print(f"{'test':14s} {'steps':>6s} {'evals':>6s} {'fb':>4s} {'driver wall/cpu [s]':>20s}"
          f" {'AOT process wall/cpu':>21s} {'JIT process wall/cpu':>21s}")
    with tempfile.TemporaryDirectory() as tmp:
        for name in TABLE4:
            t0, c0 = time.perf_counter(), time.process_time()
            try:
                res = run_test(camp.test(name), params)
            except RuntimeError as exc:  # a failed run is a figure too: name it, go on
                print(f"{name:14s} failed after {time.perf_counter() - t0:.2f} s: {exc}", flush=True)
                continue
            t_drv, c_drv = time.perf_counter() - t0, time.process_time() - c0
            proc = []
            for flag in ("0", "1"):
                t0, c0 = time.perf_counter(), _children_cpu()
                subprocess.run([str(exe), "model", "run", name, "--out", f"{tmp}/{name}.csv"], check=True,
                               capture_output=True, env=dict(os.environ, PHASEBENCH_JIT=flag))
                proc.append(f"{time.perf_counter() - t0:10.2f} /{_children_cpu() - c0:9.2f}")
            print(f"{name:14s} {res.stats['steps']:6d} {res.stats['evaluations']:6d} {res.stats['fallbacks']:4d}"
                  f" {t_drv:9.2f} /{c_drv:9.2f} {proc[0]} {proc[1]}", flush=True)


def driver_cpu(camp, params, name: str) -> float | None:
    """The least in-process CPU time [s] of REPEATS runs of test `name` (None if it fails)."""
    from pipeline.model_run import run_test

    best = None
    for _ in range(REPEATS):
        c0 = time.process_time()
        try:
            run_test(camp.test(name), params)
        except RuntimeError:
            return None
        c = time.process_time() - c0
        best = c if best is None else min(best, c)
    return best


def speed_table(camp, sets: dict) -> None:
    """Before/after per test and parameter set: CPU time per run and runs per CPU second."""
    print(f"\n{'set':13s} {'test':14s} {'before [s]':>10s} {'after [s]':>10s} {'runs/s before':>14s}"
          f" {'runs/s after':>13s} {'speed-up':>9s}")
    for label, params in sets.items():
        tot_b = tot_a = 0.0
        for name in TABLE4:
            after, before = driver_cpu(camp, params, name), BEFORE.get(label, {}).get(name)
            if after is None:
                print(f"{label:13s} {name:14s} failed")
                continue
            b = f"{before:10.3f}" if before else f"{'':10s}"
            rb = f"{1.0 / before:14.2f}" if before else f"{'':14s}"
            sp = f"{before / after:8.2f}x" if before else ""
            print(f"{label:13s} {name:14s} {b} {after:10.3f} {rb} {1.0 / after:13.2f} {sp}", flush=True)
            if before:
                tot_b, tot_a = tot_b + before, tot_a + after
        if tot_a:
            print(f"{label:13s} {'all 8':14s} {tot_b:10.3f} {tot_a:10.3f} {8 / tot_b:14.2f} {8 / tot_a:13.2f}"
                  f" {tot_b / tot_a:8.2f}x")


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    from constitutive.params import Params, load_params
    from pipeline.campaign import load_campaign
    from pipeline.model_run import run_test

    camp, params = load_campaign(), Params()
    t0 = time.perf_counter()
    run_test(camp.test("H_0-10_1"), params)  # compile / load the kernels once
    print(f"first run (kernel load or compile included): {time.perf_counter() - t0:.2f} s")
    if "--driver-only" not in argv:
        processes(camp, params)
    sets = {"table3": params}
    if CALIBRATED.exists():
        sets["paper-viscel"] = load_params(CALIBRATED)
    speed_table(camp, sets)
    return 0


if __name__ == "__main__":
    sys.exit(main())

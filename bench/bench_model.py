"""Time of every Table 4 heating test with the model: in-process (driver only) and as a whole
process (`phasebench model run`, imports and compiled-kernel loading included) with the
ahead-of-time kernels (constitutive.aot_build; when current) and with numba's JIT
(PHASEBENCH_JIT=1), as wall time and as CPU time (user + sys: the figure to judge by on a
machine shared with other runs)."""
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


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def main() -> int:
    from constitutive.params import Params
    from pipeline.campaign import load_campaign
    from pipeline.model_run import run_test

    camp, params = load_campaign(), Params()
    t0 = time.perf_counter()
    run_test(camp.test("H_0-10_1"), params)  # compile / load the kernels once
    print(f"first run (kernel load or compile included): {time.perf_counter() - t0:.2f} s")
    from constitutive import jit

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
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Build the ahead-of-time kernels, the extension module constitutive/_aot_kernels (numba.pycc):
`python -m constitutive.aot_build [--force]` (`make setup` calls it; a no-op when current).

The module exports the driver's kernels (`jit.ENTRIES`, internal kernels compiled in) with the
argument types of the JIT path, and `digest()`, the key `jit.aot_digest()` it was built for.
Compiled for the generic CPU of the platform (the results equal the JIT path's: numba never
contracts or reorders floating-point operations); built in a scratch directory and moved into
the package (so a process using an older copy is not disturbed). Not committed (.gitignore).
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

os.environ["PHASEBENCH_JIT"] = "1"  # compile numba's kernels, whatever module exists

HERE = Path(__file__).resolve().parent


def is_current() -> bool:
    """Whether a fresh process would use the AOT module (the import-time check of `jit`)."""
    env = {k: v for k, v in os.environ.items() if k != "PHASEBENCH_JIT"}
    code = "import constitutive.jit as j; print(j.AOT is not None)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=HERE.parent)
    return out.returncode == 0 and out.stdout.strip() == "True"


def _numba_types():
    """The numba types of `jit.ENTRIES`' argument codes."""
    import numba
    from numba import types as nt

    from constitutive import jit
    from constitutive import model as mdl
    from constitutive.params import Params
    from constitutive.step_loop import RunConsts

    mc = mdl.model_consts(Params())
    t = {"f": nt.float64, "i": nt.int64, "b": nt.boolean, "A1": nt.float64[::1], "A2": nt.float64[:, ::1],
         "A3": nt.float64[:, :, ::1], "A4": nt.float64[:, :, :, ::1], "I1": nt.int64[::1],
         "MC": numba.typeof(mc), "QS": numba.typeof(mc.qs), "KC": numba.typeof(mc.kin),
         "RC": numba.typeof(RunConsts(*[0.0] * len(RunConsts._fields)))}
    for name, sub in jit.TUPLES.items():
        t[name] = nt.Tuple(tuple(t[s] for s in sub))
    return t


def build(out_dir: Path = HERE) -> Path:
    """Compile the module into out_dir; returns its path."""
    from numba import types as nt
    from numba.core.errors import NumbaPendingDeprecationWarning

    warnings.simplefilter("ignore", NumbaPendingDeprecationWarning)
    from numba.pycc import CC

    from constitutive import (
        jit,
        model,  # noqa: F401 (defines every kernel, registered in jit.JITTED)
        step_loop,  # noqa: F401
        step_solver,  # noqa: F401
    )

    t = _numba_types()
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        cc = CC(jit.AOT_NAME)
        cc.output_dir = tmp
        cc.verbose = False
        for name, spec in jit.ENTRIES.items():
            cc.export(name.replace(".", "__"), tuple(t[s] for s in spec))(jit.JITTED[name].py_func)
        words = jit.digest_words(jit.aot_digest())
        ns: dict = {}
        exec(f"def digest():\n    return {words!r}\n", ns)  # the key, as constants
        cc.export("digest", nt.UniTuple(nt.int64, 4)())(ns["digest"])
        cc.compile()
        (built,) = Path(tmp).glob(f"{jit.AOT_NAME}*")
        target = out_dir / built.name
        os.replace(built, target)
    return target


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if "--force" not in argv and is_current():
        return 0
    try:
        import numba.pycc  # noqa: F401
    except ImportError as exc:  # numba without pycc (deprecated): the JIT path is used
        print(f"no ahead-of-time kernels ({exc}): the model compiles with numba at first use", file=sys.stderr)
        return 0
    t0 = time.perf_counter()
    print("building the ahead-of-time kernels (numba.pycc, about a minute) ...", file=sys.stderr, flush=True)
    path = build()
    ok = is_current()
    print(f"{path.name}: {time.perf_counter() - t0:.0f} s, {'current' if ok else 'NOT USABLE (JIT is used)'}",
          file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

"""How the kernels are compiled: ahead of time, or by numba when they are first called.

`njit(**options)` decorates every kernel of the package (and is the `jit` of
`collisional.jit_kernels`). Without a current AOT module it is numba's njit (numba set up once
here: stale on-disk caches dropped, no BLAS probe). With one, the ahead-of-time extension module
`constitutive._aot_kernels` (built by `constitutive.aot_build`, `make setup`), numba is not
imported: a kernel is a `Lazy` whose Python calls of the `ENTRIES` (the driver's) go to the
module's compiled copy when the arguments have the exported types, and any other call compiles
every kernel of the package with numba first (`_materialize`; JIT from then on, same results).

The AOT module is current when the digest it embeds equals `aot_digest()`: the kernel sources,
this file, the build script and numba's version. A stale module is ignored (one line on
stderr); PHASEBENCH_JIT=1 ignores any module (to compare both paths).
"""
from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
#: the modules whose functions are compiled (directly or through jit_kernels)
KERNEL_SOURCES = ("critical_state.py", "kinetic.py", "collisional.py", "kernels.py", "plastic_law.py",
                  "be_tangent.py", "backward_euler.py", "integrator.py", "model.py", "step_solver.py", "step_loop.py")
AOT_NAME = "_aot_kernels"

#: the kernels the driver calls from Python (with the loss-of-uniqueness check of a collapsed
#: run, `uniqueness.stop_reason`), compiled into the AOT module ("module.function",
#: exported as module__function), with their argument types: f float64, i int64, b bool, A1-A4
#: C-contiguous writable float64 arrays of 1-4 dimensions, I1 of int64; MC/QS/KC/RC the constants
#: of model.model_consts / plastic_law.qs_consts / kinetic.kinetic_consts / step_loop.RunConsts;
#: tuples as in TUPLES
ENTRIES = {
    "step_loop.run_steps": ("MC", "RC", "PG", "A2", "A3", "RS", "A1", "JC", "GV"),
    "step_loop.program_rate": ("A1", "A1", "f"),
    "step_loop.program_increment": ("A1", "A1", "f", "f"),
    "step_solver.evaluate": ("MC", "ST", "U", "A2", "f", "f", "SS", "A1"),
    "step_solver.x_of_z": ("U", "A1"),
    "step_solver.fd_steps": ("i", "A1", "f"),
    "plastic_law.yield_qs": ("QS", "A2", "A2", "f"),
    "plastic_law.flow_qs": ("QS", "A2", "A2", "f", "f", "f"),
    "model.chi_weight": ("f", "A2"),
    "collisional.point_kc": ("f", "f", "f", "f", "f", "KC"),
    "kinetic.g2_kc": ("f", "f", "KC"),
}
#: composite argument types: the state tuple of step_solver.evaluate, its unknowns' description,
#: a substep record of integrator.update_qs; of step_loop.run_steps the program's knots, the
#: run's record (step_loop.Store), the step Jacobians and the fallback's answer
TUPLES = {"ST": ("A2", "A2", "f", "A2", "f", "f", "A2"), "U": ("i", "b", "f", "A1"), "SS": ("I1", "A1"),
          "PG": ("A1", "A1"), "RS": ("A2", "A3", "A4", "A2"), "JC": ("A3", "A1"), "GV": ("i", "A1", "SS")}
#: constant tuples: class name, fields' types (floats unless named)
CONSTS = {"MC": ("ModelConsts", ("QS", "KC", "f")), "QS": ("QSConsts", None), "KC": ("KineticConsts", None),
          "RC": ("RunConsts", None)}


def _numba_version_file() -> bytes:
    spec = importlib.util.find_spec("numba")
    try:
        return (Path(spec.origin).parent / "_version.py").read_bytes()
    except (AttributeError, TypeError, OSError):
        return b""


def kernel_digest() -> str:
    """sha256 of the kernel sources (KERNEL_SOURCES and this file)."""
    return hashlib.sha256(b"".join((HERE / n).read_bytes() for n in KERNEL_SOURCES + ("jit.py",))).hexdigest()


def aot_digest() -> str:
    """The key of the AOT module: the kernel sources, the build script, numba's version."""
    h = hashlib.sha256(kernel_digest().encode())
    h.update((HERE / "aot_build.py").read_bytes())
    h.update(_numba_version_file())
    return h.hexdigest()


def digest_words(hexdigest: str) -> tuple[int, ...]:
    """A hex digest as the four non-negative int64 the AOT module returns (15 hex digits each)."""
    return tuple(int(hexdigest[15 * i:15 * (i + 1)], 16) for i in range(4))


def _load_aot():
    """The AOT module when present and current, else None."""
    if os.environ.get("PHASEBENCH_JIT") == "1":
        return None
    try:
        mod = importlib.import_module(f"constitutive.{AOT_NAME}")
    except ImportError:
        return None  # not built (make setup builds it)
    try:
        current = tuple(mod.digest()) == digest_words(aot_digest())
    except Exception:  # noqa: BLE001 - any fault of the module: JIT
        current = False
    if not current:
        print("phasebench: the ahead-of-time kernels are stale (run `make setup`); compiling with numba",
              file=sys.stderr)
        return None
    return mod


# --- numba (the JIT path) --------------------------------------------------------------------


def _drop_stale_numba_cache() -> None:
    """numba's on-disk cache of a kernel is keyed to its own file only: a kernel calling a
    kernel of another file keeps the old machine code when only the callee's file changes.
    Drop every cached kernel of this package when any of the sources kernels are compiled from
    changed (KERNEL_SOURCES; the driver, parameters and tensors are plain Python)."""
    digest = kernel_digest()
    cache = HERE / "__pycache__"
    stamp = cache / "numba_sources.sha256"
    try:
        if stamp.read_text() == digest:
            return
    except OSError:
        pass
    try:
        cache.mkdir(exist_ok=True)
        for f in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
            f.unlink(missing_ok=True)
        stamp.write_text(digest)
    except OSError:
        pass  # read-only checkout: numba then compiles in memory


def _set_up_numba() -> None:
    """numba's first use (its target's registries, whether a kernel is compiled or loaded from
    the cache) imports scipy.linalg only to probe for BLAS (numba.np.arraymath._check_blas:
    0.25 s of CPU, a quarter of a model run's process), for its np.dot-family kernels. No
    kernel here uses BLAS or LAPACK (`kernels.lin_solve` is hand-written), so numba is set
    up here with that probe failing, as if scipy were absent (`import` of a None entry of
    sys.modules raises ImportError without importing the parent package); the entry is removed
    at once, so scipy.linalg stays importable (and numba's np.linalg too: it imports BLAS itself)."""
    from numba.core.registry import cpu_target

    probe = "scipy.linalg.cython_blas"
    block = "scipy.linalg" not in sys.modules
    if block:
        sys.modules[probe] = None
    try:
        cpu_target.target_context.refresh()
    finally:
        if block and probe in sys.modules and sys.modules[probe] is None:
            del sys.modules[probe]


def _numba_njit():
    """numba's njit, numba set up first (once)."""
    global _NUMBA_NJIT
    if _NUMBA_NJIT is None:
        _drop_stale_numba_cache()
        _set_up_numba()
        from numba import njit as _NUMBA_NJIT
    return _NUMBA_NJIT


_NUMBA_NJIT = None


# --- the AOT path -----------------------------------------------------------------------------


_LAZY: list["Lazy"] = []
_CHECKED: dict[int, object] = {}  # id -> constants tuple already checked (kept alive here)


def has_type(spec: str, x) -> bool:
    """Whether x has the AOT argument type `spec` (the module docstring of ENTRIES)."""
    if spec == "f":
        return type(x) is float or type(x) is np.float64
    if spec in ("A1", "A2", "A3", "A4", "I1"):
        dtype = np.int64 if spec == "I1" else np.float64
        return (type(x) is np.ndarray and x.dtype == dtype and x.ndim == int(spec[1])
                and x.flags.c_contiguous and x.flags.writeable and x.flags.aligned)
    if spec == "i":
        return type(x) is np.int64 or type(x) is int and -2 ** 63 <= x < 2 ** 63
    if spec == "b":
        return type(x) is bool or type(x) is np.bool_
    if spec in TUPLES:
        sub = TUPLES[spec]
        return type(x) is tuple and len(x) == len(sub) and all(has_type(s, v) for s, v in zip(sub, x))
    name, fields = CONSTS[spec]
    if _CHECKED.get(id(x)) is x:
        return True
    good = (type(x).__name__ == name and isinstance(x, tuple) and
            (all(has_type("f", v) for v in x) if fields is None else
             len(x) == len(fields) and all(has_type(s, v) for s, v in zip(fields, x))))
    if good and len(_CHECKED) < 256:
        _CHECKED[id(x)] = x
    return good


class Lazy:
    """A kernel not compiled yet (the AOT path): a call of an exported entry with the exported
    types runs the AOT copy; any other call compiles the package's kernels with numba."""

    __slots__ = ("py_func", "options", "aot", "spec", "dispatcher")

    def __init__(self, py_func, options: dict):
        self.py_func, self.options, self.dispatcher = py_func, options, None
        name = f"{py_func.__module__.rpartition('.')[2]}.{py_func.__name__}"
        self.spec = ENTRIES.get(name)
        self.aot = getattr(AOT, name.replace(".", "__"), None) if self.spec else None
        _LAZY.append(self)

    def __call__(self, *args):
        if self.dispatcher is None:
            if self.aot is not None and len(args) == len(self.spec) and all(map(has_type, self.spec, args)):
                return self.aot(*args)
            _materialize()
        return self.dispatcher(*args)

    def __getattr__(self, name):
        if self.dispatcher is None:
            _materialize()
        return getattr(self.dispatcher, name)


def direct(kernel):
    """The compiled copy of an exported kernel without `Lazy`'s per-call argument checks, for a
    caller whose every call passes the exported types (`ENTRIES`; the driver's run loop): the
    AOT function while the kernel is a Lazy with one, else the kernel itself (numba's
    dispatcher, or a Lazy that compiles on its first call)."""
    if type(kernel) is Lazy and kernel.dispatcher is None and kernel.aot is not None:
        return kernel.aot
    return kernel


def _materialize() -> None:
    """Compile every Lazy kernel with numba and put the dispatchers where the Lazies were (the
    globals the kernels are compiled against, and the package's modules)."""
    nj = _numba_njit()
    for lz in _LAZY:
        if lz.dispatcher is None:
            lz.dispatcher = nj(**lz.options)(lz.py_func)
    spaces = {id(lz.py_func.__globals__): lz.py_func.__globals__ for lz in _LAZY}
    for name, mod in list(sys.modules.items()):
        if name.startswith("constitutive.") and mod is not None:
            spaces[id(vars(mod))] = vars(mod)
            for v in list(vars(mod).values()):
                if type(v).__name__ == "SimpleNamespace":
                    spaces[id(vars(v))] = vars(v)
    for ns in spaces.values():
        for k, v in list(ns.items()):
            if type(v) is Lazy:
                ns[k] = v.dispatcher


#: the JIT path's dispatchers by "module.function" (what `aot_build` compiles)
JITTED: dict = {}


def njit(**options):
    """The kernels' decorator: numba.njit(**options), or `Lazy` with a current AOT module."""
    if AOT is not None:
        return lambda f: Lazy(f, options)
    jit = _numba_njit()(**options)

    def compiled(f):
        d = JITTED[f"{f.__module__.rpartition('.')[2]}.{f.__name__}"] = jit(f)
        return d
    return compiled


#: the current AOT module, or None (no module, a stale one, or PHASEBENCH_JIT=1): the JIT path
AOT = _load_aot()

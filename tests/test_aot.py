"""The ahead-of-time kernels (constitutive.jit, constitutive.aot_build): the same table as numba's
JIT, no numba in a model process, and a stale or foreign module never used."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent

RUN = (
    "import sys\n"
    "from pipeline.cli import main\n"
    "sys.argv = ['phasebench', 'model', 'run', 'H_0-10_1', '--out', sys.argv[1]]\n"
    "try:\n"
    "    main()\n"
    "except SystemExit as e:\n"
    "    assert not e.code, e.code\n"
    "import constitutive.jit as j\n"
    "print(j.AOT is not None, 'numba' in sys.modules)\n"
)


def _run(code: str, *args, jit: bool):
    env = dict(os.environ, PHASEBENCH_JIT="1" if jit else "0")
    return subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True, env=env,
                          cwd=ROOT)


def test_aot_and_jit_give_the_same_table(tmp_path):
    """H_0-10_1 by `phasebench model run` with the AOT module (built first if missing or stale,
    as `make setup` does; numba never imported) and with numba's JIT: byte-identical CSV."""
    pytest.importorskip("numba.pycc")
    build = subprocess.run([sys.executable, "-m", "constitutive.aot_build"], capture_output=True, text=True, cwd=ROOT)
    assert build.returncode == 0, build.stderr
    out = {}
    for jit in (False, True):
        p = _run(RUN, tmp_path / f"jit{jit}.csv", jit=jit)
        assert p.returncode == 0, p.stderr
        out[jit] = p.stdout.split()
    assert out[False] == ["True", "False"]  # the AOT module used, numba not imported
    assert out[True] == ["False", "True"]
    assert (tmp_path / "jitFalse.csv").read_bytes() == (tmp_path / "jitTrue.csv").read_bytes()


FAKE = (
    "import sys, types, constitutive\n"
    "def digest():\n"
    "    import constitutive.jit as j\n"
    "    return {words}\n"
    "def _fake(*args):\n"
    "    raise RuntimeError('fake AOT module called')\n"
    "m = types.ModuleType('constitutive._aot_kernels')\n"
    "m.digest = digest\n"
    "for n in ('step_solver__newton', 'step_solver__evaluate', 'step_solver__x_of_z', 'step_solver__fd_steps',\n"
    "          'plastic_law__yield_qs', 'collisional__point_kc', 'kinetic__g2_kc'):\n"
    "    setattr(m, n, _fake)\n"
    "sys.modules[m.__name__] = m\n"
)


def _fake(current: bool) -> str:
    """Code installing a fake AOT module (every entry raises) whose digest is current or not."""
    return FAKE.format(words="j.digest_words(j.aot_digest())" if current else "(0, 0, 0, 0)")


SHORT = (
    "from constitutive import driver as dr, jit\n"
    "from constitutive.params import Params\n"
    "r = dr.run_heating(Params(), 0.727, 150e3, 30.0, 'drained', 10.0, 1e6, 0.01)\n"
    "print(jit.AOT is not None, repr(float(r.table['J_s'][-1])), repr(float(r.table['e'][-1])))\n"
)


NUMPY_FLOATS = (
    "import sys, dataclasses\n"
    "import numpy as np\n"
    "from constitutive import driver as dr, jit\n"
    "from constitutive.params import Params\n"
    "p = Params()\n"
    "f64 = {k: np.float64(v) for k, v in dataclasses.asdict(p.quasi_static).items()}\n"
    "qs = dataclasses.replace(p.quasi_static, **f64)\n"
    "r = dr.run_heating(dataclasses.replace(p, quasi_static=qs), 0.727, 150e3, 0.0, 'drained', 10.0, 1e6, 0.02)\n"
    "print(jit.AOT is not None, 'numba' in sys.modules, repr(float(r.table['J_s'][-1])))\n"
)


def test_numpy_floats_in_the_parameters_keep_the_aot_path():
    """The staged calibration hands a stage's optimum (numpy float64 values) to the next stage's
    parameters. Such a set still runs on the AOT module: numba is not imported. Otherwise the first
    run would compile every kernel inside its CPU limit (20 s), and a sound point would count as
    failed. The result is the same as with Python floats."""
    from constitutive import driver as dr
    from constitutive.params import Params

    want = dr.run_heating(Params(), 0.727, 150e3, 0.0, "drained", 10.0, 1e6, 0.02).table["J_s"][-1]
    p = _run(NUMPY_FLOATS, jit=False)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["True", "False", repr(float(want))]


UNIQUENESS_STOP = (
    "import sys\n"
    "from constitutive import driver as dr, jit\n"
    "from constitutive.params import load_params\n"
    "from pipeline.tables import ROOT\n"
    "p = load_params(ROOT / 'data' / 'calibration' / 'paper-viscel.toml')\n"
    "h = dr.run_heating(p, 0.7102, 150e3, 60.0, 'drained', 100.0, 1e6, 1.0)\n"
    "c = dr.run_cooling(p, h, 100.0 / 0.1, 0.02)\n"
    "print(jit.AOT is not None, 'numba' in sys.modules, c.stop_reason.startswith('loss of uniqueness'))\n"
)


def test_a_run_stopped_by_loss_of_uniqueness_keeps_the_aot_path():
    """A run whose steps collapse is checked for loss of uniqueness (`uniqueness.stop_reason`,
    Eqs. 13-14) from Python. Those kernels are in the AOT module too: the check compiled every
    kernel with numba, inside the calibration's CPU limit per run (seen on the FrictViscoMat
    preview). The case is Fig. 19's arrest from 100/s at 60 deg (tests/test_uniqueness.py)."""
    p = _run(UNIQUENESS_STOP, jit=False)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["True", "False", "True"]


def test_a_stale_aot_module_falls_back_to_jit():
    """A module whose digest is not the sources' is ignored (one line on stderr): the run is
    numba's, with the same result as this process (AOT or JIT); with the digest current the
    same module is called (so the digest is what decides)."""
    from constitutive import driver as dr
    from constitutive.params import Params

    r = dr.run_heating(Params(), 0.727, 150e3, 30.0, "drained", 10.0, 1e6, 0.01)
    p = _run(_fake(current=False) + SHORT, jit=False)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["False", repr(float(r.table["J_s"][-1])), repr(float(r.table["e"][-1]))]
    assert "stale" in p.stderr and len(p.stderr.strip().splitlines()) == 1
    p = _run(_fake(current=True) + SHORT, jit=False)
    assert p.returncode != 0 and "fake AOT module called" in p.stderr


def test_arguments_of_other_types_take_the_jit_path():
    """With a current module, an entry called with arguments the module was not compiled for
    (here a read-only array) runs numba's kernel instead, with the JIT value; with the exported
    types the module is called."""
    code = _fake(current=True) + (
        "import numpy as np\n"
        "from constitutive import plastic_law as law, step_solver as ss, jit\n"
        "from constitutive.params import Params\n"
        "assert jit.AOT is not None\n"
        "try:\n"
        "    ss.x_of_z((ss.ISO, False, 0.0, np.zeros(3)), np.ones(1))\n"
        "    print('not-called')\n"
        "except RuntimeError:\n"
        "    print('called')\n"
        "s, chi = np.diag([3.0, 2.0, 2.0]), np.eye(3) / 3 ** 0.5\n"
        "s.flags.writeable = False\n"
        "print(repr(law.yield_qs(law.qs_consts(Params()), s, chi, 4.0)), 'numba' in sys.modules)\n"
    )
    p = _run(code, jit=False)
    assert p.returncode == 0, p.stderr
    from constitutive import plastic_law as law
    from constitutive.params import Params

    want = law.yield_qs(law.qs_consts(Params()), np.diag([3.0, 2.0, 2.0]), np.eye(3) / 3 ** 0.5, 4.0)
    assert p.stdout.split() == ["called", repr(want), "True"]


def test_the_driver_passes_the_exported_types_to_the_entries_it_calls_directly(monkeypatch):
    """The driver calls step_loop.run_steps through `jit.direct` (the AOT copy, without Lazy's
    per-call checks): every call of a drained and a constant-volume run, moving and at rest,
    axisymmetric or not, passes the exported argument types (`jit.ENTRIES`)."""
    from constitutive import driver as dr
    from constitutive import jit, step_loop
    from constitutive import step_solver as ss
    from constitutive.params import Params

    name, seen = "step_loop.run_steps", []

    def checked(kernel):
        def call(*args):
            assert all(map(jit.has_type, jit.ENTRIES[name], args)), (name, [type(a) for a in args])
            seen.append(args[3][:, 0].tolist())  # the phases' unknowns
            return kernel(*args)
        return call

    monkeypatch.setattr(step_loop, "run_steps", checked(step_loop.run_steps))
    p = Params()
    dr.run_heating(p, 0.727, 150e3, 30.0, "drained", 10.0, 1e6, 0.02)
    h = dr.run_heating(p, 0.727, 150e3, 0.0, "constant_volume", 100.0, 1e6, 0.02)
    dr.run_cooling(p, h, 1e6, 1e-3)
    assert len(seen) >= 3 and set(map(tuple, seen)) == {(ss.DEV, ss.ISO), (ss.AXI, ss.ISO)}

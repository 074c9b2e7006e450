"""The model step (Eqs. 1-4): state validation, initial state on the yield surface, Eq. 3
exact, the backward-Euler energy balance (Eq. 4) at steady state, and insensitivity to T0."""

import math

import numpy as np
import pytest

from constitutive import collisional as col
from constitutive import model as mdl
from constitutive import plasticity as pl
from constitutive.params import Params

P = Params()
DEV = np.diag([2.0, -1.0, -1.0]) / math.sqrt(6.0)  # unit deviatoric direction, compression


def test_initial_state_is_isotropic_at_rest_on_the_yield_surface():
    st = mdl.initial_state(P, 0.727, 150e3)
    np.testing.assert_allclose(st.sig, np.eye(3) * 50e3)
    assert st.T == 0.0 and np.all(st.sig_col == 0.0)
    np.testing.assert_allclose(st.chi, np.eye(3) / math.sqrt(3.0))
    assert abs(pl.yield_function(st.sig_qs, st.chi, st.r_c, P)) < 1e-14


def test_state_rejects_bad_values():
    st = mdl.initial_state(P, 0.727, 150e3)
    with pytest.raises(ValueError):
        mdl.State(**{**st.__dict__, "r_c": -1.0})
    with pytest.raises(ValueError):
        mdl.State(**{**st.__dict__, "chi": 2.0 * st.chi})
    with pytest.raises(ValueError):
        mdl.State(**{**st.__dict__, "T": math.nan})


def test_step_is_pure_and_updates_e_by_Eq3():
    st = mdl.initial_state(P, 0.727, 150e3)
    deps = 1e-4 * DEV + np.eye(3) * 1e-5
    a = mdl.step(P, st, deps, 1e-5)
    b = mdl.step(P, st, deps, 1e-5)
    np.testing.assert_array_equal(a.sig, b.sig)
    assert st.t == 0.0 and np.all(st.eps == 0.0)  # the input state is untouched
    assert 1.0 + a.e == pytest.approx(1.727 * math.exp(-3e-5), rel=1e-14)
    np.testing.assert_allclose(a.eps, deps)


def test_temperature_relaxes_to_the_collisional_steady_state():
    """Steady isochoric shearing at fixed e: the backward-Euler T converges to the T of
    sigma_col : D = Gamma (collisional.steady_temperature), whatever the step."""
    e, rate = 0.70, 100.0
    st = mdl.initial_state(P, e, 150e3)
    dt = 2e-4
    for _ in range(40):
        st = mdl.step(P, st, rate * dt * DEV, dt)  # isochoric: e stays e
    assert st.e == pytest.approx(e, abs=1e-14)
    T_ss = col.steady_temperature(st.e, rate, 0.0, P)
    assert st.T == pytest.approx(T_ss, rel=1e-6)


def test_small_initial_temperature_does_not_change_the_response():
    """T0 = 0 is safe: a small T0 gives the same stresses after a few steps."""
    out = []
    for T0 in (0.0, 1e-10):
        st = mdl.initial_state(P, 0.727, 150e3, T0=T0)
        for _ in range(30):
            st = mdl.step(P, st, 1e-5 * DEV, 1e-6)
        out.append(st)
    np.testing.assert_allclose(out[0].sig, out[1].sig, rtol=1e-5, atol=1e-9 * 50e3)  # measured: 1.05e-6
    assert out[0].T == pytest.approx(out[1].T, rel=1e-3)


def test_a_model_process_never_imports_scipy_linalg():
    """Start-up: numba's BLAS probe would import scipy.linalg (0.25 s of CPU per process) and so
    would a kernel calling LAPACK (`plasticity._set_up_numba`, `plasticity._lin_solve`). A fresh
    process running a heating test and a collapsed-cap backward-Euler step must not import it."""
    import subprocess
    import sys

    code = (
        "import sys, numpy as np\n"
        "from constitutive import driver as dr, plasticity as pl\n"
        "from constitutive.params import Params\n"
        "P = Params()\n"
        "dr.run_heating(P, 0.727, 150e3, 30.0, 'drained', 10.0, 1e6, 0.01)\n"
        "s, chi = np.diag([34.0, 19.8, 19.8]), np.diag([0.688, 0.5132, 0.5132])\n"
        "chi /= np.linalg.norm(chi)\n"
        "u = pl.update(s, chi, pl.r_c_through(s, chi, P), np.zeros((3, 3)), 0.69, np.diag([8e-3, -4e-3, -4e-3]), P)\n"
        "assert u.taus[-1] == 2.0 and u.ok\n"
        "print(sorted(m for m in sys.modules if m.startswith('scipy.linalg')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout

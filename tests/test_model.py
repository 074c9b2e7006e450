"""The model step (Eqs. 1-4): state validation, initial state on the yield surface, Eq. 3
exact, the backward-Euler energy balance (Eq. 4) at steady state, and insensitivity to T0."""

import math

import numpy as np
import pytest

from constitutive import collisional as col
from constitutive import model as mdl
from constitutive import plastic_law as law
from constitutive.params import Params

P = Params()
DEV = np.diag([2.0, -1.0, -1.0]) / math.sqrt(6.0)  # unit deviatoric direction, compression


def test_initial_state_is_isotropic_at_rest_on_the_yield_surface():
    st = mdl.initial_state(P, 0.727, 150e3)
    np.testing.assert_allclose(st.sig, np.eye(3) * 50e3)
    assert st.T == 0.0 and np.all(st.sig_col == 0.0)
    np.testing.assert_allclose(st.chi, np.eye(3) / math.sqrt(3.0))
    assert abs(law.yield_function(st.sig_qs, st.chi, st.r_c, P)) < 1e-14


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
    """T0 = 0 is safe, and what a T0 > 0 changes is the physics of Eq. 4, not an artefact.

    While T << T_ss (here T ~ 3e-8 against T_ss = 1.3e-4 m^2/s^2 at e = 0.727, 10/s) Eq. 4
    reads (3/2) rho_p nu dT/dt = 2 rho_p d f_shear T^(1/2) Je_dot^2 (Eqs. 7, 9, 11 rigid:
    f_r ~ 1e-4; Gamma ~ T^2 with L ~ T^-1/2 is ~(T/T_ss)^(3/2) of it): T^(1/2) grows at the
    constant rate a/2 = (2/3) d f_shear (1+e) Je_dot^2, whatever T. So T0 shifts T^(1/2) by a
    conserved offset (T = 0 is an unstable, non-Lipschitz equilibrium) until T nears T_ss:
    with T0 = 1e-10 (T0^(1/2) = 1e-5 m/s, 5% of T^(1/2) after 30 steps) T is 5.3% larger
    after 30 steps, as it must be. The backward-Euler step of that law, s' = (h a +
    ((h a)^2 + 4 s^2)^(1/2))/2, must reproduce the model's T^(1/2) at every step from any
    T0 (within f_r ~ 1e-4); it maps T0^(1/2) << h a to h a + T0/(h a): a T0 that small
    (1e-16 here) leaves T unchanged (7.5e-8 relative). The stresses do not depend on T0
    (sigma_col << sigma_qs)."""
    from constitutive import kinetic as kin

    e0, Je_dot, dt, n = 0.727, 10.0, 1e-6, 30
    kc = kin.kinetic_consts(P.micro, P.collisional)
    a = 4.0 / 3.0 * P.micro.d * kin.f_all(e0, P.collisional.e_cc, kc)[1] * (1.0 + e0) * Je_dot**2
    out, law = {}, {}
    for T0 in (0.0, 1e-16, 1e-10):
        st = mdl.initial_state(P, e0, 150e3, T0=T0)
        s = math.sqrt(T0)
        for _ in range(n):
            st = mdl.step(P, st, Je_dot * dt * DEV, dt)  # isochoric: e stays e0
            s = 0.5 * (dt * a + math.sqrt((dt * a) ** 2 + 4.0 * s * s))
            assert math.sqrt(st.T) == pytest.approx(s, rel=3e-4)  # f_r-order terms; measured <= 1e-4
        out[T0], law[T0] = st, s * s
    for T0 in (1e-16, 1e-10):
        np.testing.assert_allclose(out[T0].sig, out[0.0].sig, rtol=1e-5, atol=1e-9 * 50e3)  # measured 2e-7
    assert out[1e-16].T == pytest.approx(out[0.0].T, rel=1e-6)
    assert out[1e-10].T / out[0.0].T == pytest.approx(law[1e-10] / law[0.0], rel=1e-4)  # the law's 5.3%


def test_a_model_process_never_imports_scipy_linalg():
    """Start-up: numba's BLAS probe would import scipy.linalg (0.25 s of CPU per process) and so
    would a kernel calling LAPACK (`jit._set_up_numba`, `kernels.lin_solve`). A fresh
    process running a heating test and a collapsed-cap backward-Euler step must not import it."""
    import subprocess
    import sys

    code = (
        "import sys, numpy as np\n"
        "from constitutive import driver as dr, integrator as itg, plastic_law as law\n"
        "from constitutive.params import Params\n"
        "P = Params()\n"
        "dr.run_heating(P, 0.727, 150e3, 30.0, 'drained', 10.0, 1e6, 0.01)\n"
        "s, chi = np.diag([34.0, 19.8, 19.8]), np.diag([0.688, 0.5132, 0.5132])\n"
        "chi /= np.linalg.norm(chi)\n"
        "u = itg.update(s, chi, law.r_c_through(s, chi, P), np.zeros((3, 3)), 0.69, np.diag([8e-3, -4e-3, -4e-3]), P)\n"
        "assert u.substeps.kind[-1] == itg.SubstepKind.BACKWARD_EULER and u.substeps.t[-1] == 1.0 and u.ok\n"
        "print(sorted(m for m in sys.modules if m.startswith('scipy.linalg')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout

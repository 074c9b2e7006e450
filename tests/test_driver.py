"""The element-test driver: J_e-dot programs (Eqs. 37, 38), control accuracy in every phase
(I1 within 0.1 %, alpha within 0.1 deg, |tr eps| < 1e-6, J_e-dot within 0.1 %), a
component-controlled test, and the table schema."""

import math
from pathlib import Path

import numpy as np
import pytest

from constitutive import driver as dr
from constitutive import mixed_step, step_loop, step_solver, uniqueness
from constitutive import model as mdl
from constitutive.loading import StrainRate, StressComponent
from constitutive.params import Params, load_params
from pipeline.model_run import control_accuracy
from pipeline.tables import COLUMNS, MODEL_COLUMNS

P = Params()
#: a stage-wise calibration on the damping-0.7 DEM that `make calibrate` rejects
S11_STAGED = Path(__file__).parent / "data" / "calibration_s11_staged.toml"


def test_rate_programs_follow_Eqs_37_38():
    h = dr.RateProgram.heating(10.0, 1e6)
    assert h.rate(0.0) == 0.0 and h.rate(5e-6) == pytest.approx(5.0) and h.rate(1.0) == 10.0
    assert h.increment(0.0, 2e-5) == pytest.approx(0.5 * 10.0 * 1e-5 + 10.0 * 1e-5)
    c = dr.RateProgram.cooling(100.0, 1e4)
    assert c.rate(0.005) == pytest.approx(50.0) and c.rate(0.02) == 0.0
    assert c.increment(0.0, 1.0) == pytest.approx(0.5 * 100.0 * 0.01)
    with pytest.raises(ValueError):
        dr.RateProgram(((0.0, 1.0), (0.0, 2.0)))


def _check_control(res, drained=True):
    """Issue 2, item 2: I1 within 0.1% and alpha within 0.1 deg (drained), |tr eps| < 1e-6
    (constant volume), J_e-dot within 0.1% of Eq. 37/38 (pipeline.model_run.control_accuracy)."""
    acc = control_accuracy(res)
    assert acc["Je_dot_rel_max"] < 1e-3
    assert acc["alpha_deg_max"] < 0.1
    if drained:
        assert acc["I1_rel_max"] < 1e-3
    else:
        assert acc["tr_eps_max"] < 1e-6


def test_cooling_follows_eq38_to_rest():
    """The step that ends on Eq. 38's knot carries a round-off remainder of the ramp (~1e-29 /s
    programmed) and is rightly solved as rest: the J_e-dot check must not count it as a 100%
    error, and every other step follows the ramp within 0.1%."""
    from pipeline.campaign import load_campaign
    from pipeline.model_run import run_test

    res = run_test(load_campaign().test("C_10-0_6"), P)
    _check_control(res)
    s = res.steps
    assert np.any((s.Je_dot_program > 0) & (s.Je_dot_program < 1e-20)), "no round-off step: the case is not exercised"


@pytest.mark.parametrize("lode_deg", [0.0, 30.0, 60.0])
def test_drained_heating_holds_I1_and_the_Lode_angle(lode_deg):
    res = dr.run_heating(P, 0.727, 150e3, lode_deg, "drained", 10.0, 1e6, 0.02)
    _check_control(res)
    tb = res.table
    assert tb["J_e"][-1] >= 0.02 * (1 - 1e-9)
    assert np.all(np.abs(tb["I1"] / 150e3 - 1.0) < 1e-3)
    assert np.all(np.abs(tb["alpha_sigma"][5:] - lode_deg) < 0.1)
    assert res.stats["fallbacks"] == 0


def test_constant_volume_heating_keeps_the_volume():
    res = dr.run_heating(P, 0.727, 150e3, 0.0, "constant_volume", 100.0, 1e6, 0.01)
    _check_control(res, drained=False)
    assert np.all(np.abs(res.table["e"] - 0.727) < 1e-6 * 1.727)


def test_constant_volume_liquefaction_slides_to_the_apex_and_goes_on():
    """A loose state far above e_c (DEM critical states, e_cc 0.660: Psi ~ 0.067) sheared at
    constant volume: the skeleton sheds its load along the surface to the vertex of Eq. 15
    within J_e ~ 6e-5, before the collisional stress has built up (T ~ 1e-10). Two things let
    the run go on (without either, its steps collapse): the stress change of a step
    is measured against at least 1e-3 of the initial stress (driver.Limits.sig_floor), and an
    isochoric shear whose elastic trial lies outside the surface keeps the stress at the apex
    (integrator.at_apex). The values are a calibration on our DEM."""
    import dataclasses

    from constitutive.params import Collisional
    qs = dataclasses.replace(P.quasi_static, E=2.853e9, nu=0.01702, beta=0.3967, gamma=3.063, delta_1=14.67,
                             delta_2=0.2878, theta_cc=0.1167, theta_ce=0.1132, theta_psi=1.391, c_pc=481.0,
                             c_ppsi=384.6, B_p=0.009574, xi_psi=1.332)
    params = dataclasses.replace(P, quasi_static=qs, collisional=Collisional(e_cc=0.6598, e_ce=0.6685))
    res = dr.run_heating(params, 0.727, 150e3, 0.0, "constant_volume", 10.0, 1e6, 1.0)
    tb = res.table
    assert tb["J_e"][-1] == pytest.approx(1.0, rel=1e-6)
    assert np.all(np.abs(tb["e"] - 0.727) < 1e-6 * 1.727)
    early = tb["J_e"] < 1e-3
    assert tb["I1"][early].min() < 1e-3 * 150e3        # liquefied at once
    assert 0 < tb["I1"][-1] < 1e-2 * 150e3             # carried by the collisional part at 10/s


def _rest_decay_slope(params, e, T):
    """d(T^(-1/2))/dt at rest of the model's Eq. 4, from Eqs. 5-8 and 11 directly: with D = 0
    (J_e-dot = 0, so L = d) dE_f/dt = -Gamma = -rho_p F4 T^(3/2) / d, hence
    d(T^(-1/2))/dt = rho_p F4 / (2 d dE_f/dT), E_f = (3/2) rho_p T (1 + f_r) / (1+e). For
    T^(1/2) << (5 sqrt(pi)/24) sqrt(E_p/rho_p)/G (f_r -> 0, F4 -> f4) it is the constant
    f4 (1+e) / (3 d) of Haff's law, T = (3 d / (f4 (1+e)))^2 / (t - t0)^2 [1/(m/s) per s]."""
    from constitutive import kinetic as kin

    mic, colp = params.micro, params.collisional
    e_c = colp.e_cc  # Lode angle 0 (Eq. 12)

    def E_f(T_):
        return 1.5 * mic.rho_p * T_ * (1.0 + kin.f_r(e, T_, e_c, mic, colp)) / (1.0 + e)

    h = 1e-6 * T
    dEf_dT = (E_f(T + h) - E_f(T - h)) / (2.0 * h)
    return mic.rho_p * kin.F_coeffs(e, T, e_c, mic, colp)[3] / (2.0 * mic.d * dEf_dT)


def test_cooling_starts_from_the_heating_end_and_ends_at_rest():
    """From the end of a 100/s heating, Eq. 38 down to rest in 1e-4 s, then 2 ms at rest.

    At rest the agitation does not vanish exponentially: for e > e_c (here e = 0.713 > 0.69)
    Eq. 4 with D = 0 is dE_f/dt = -Gamma ~ T^(3/2) (Eq. 5 with L = d), a homogeneous cooling
    granular gas: T^(-1/2) grows linearly in t (Haff's law, T ~ (t - t0)^-2), at the rate
    `_rest_decay_slope` (0.8% below the rigid f4 (1+e)/(3d) here, f_r ~ 2e-3). T therefore falls only to
    ~7.6e-4 of the heating's T in 2 ms (a fall to 1e-6 would need ~0.1 s of rest).
    Checked: J_e-dot = 0 and T strictly falling at rest; T^(-1/2) linear over the second
    half of the rest (Haff's law) and its slope the model's: the driver's backward Euler in T
    underestimates it at first order in the step (measured -6.5%, -3.3% at half the steps:
    2 u_n^2/((u_n + du)(2 u_n + du)) per step, u = T^(-1/2), du/u ~ dT_rel/2 of the step
    limits), so the Richardson extrapolation of the two runs must give the exact slope
    within the second-order remainder (~ 0.065^2 < 0.5%; measured 0.1%)."""
    heat = dr.run_heating(P, 0.727, 150e3, 0.0, "drained", 100.0, 1e6, 0.02)
    t1, rest = 1e-4, 0.002
    slopes = []
    for refine in (1.0, 0.5):
        cool = dr.run_cooling(P, heat, 1e6, rest, refine=refine)
        _check_control(cool)
        tb = cool.table
        t, T, e = tb["t"], tb["T"], tb["e"]
        assert t[0] == 0.0 and t[-1] == pytest.approx(t1 + rest)
        np.testing.assert_allclose(tb["eps_x"][0], heat.table["eps_x"][-1])
        assert np.nanmax(cool.steps.I1_err) < 1e-3
        at_rest = t >= t1 * (1.0 + 1e-9)
        assert np.all(tb["Je_dot"][at_rest] < 1e-12 * 100.0)  # round-off of the isotropic increments
        assert tb["Je_dot"][-1] == 0.0
        assert np.all(np.diff(T[t >= t1 * (1.0 - 1e-9)]) < 0.0)
        assert np.all(e[at_rest] > P.collisional.e_cc)  # the kinetic branch of Eq. 11
        late = t >= t1 + 0.5 * rest
        u = T[late] ** -0.5
        fit = np.polyfit(t[late], u, 1)
        assert np.max(np.abs(np.polyval(fit, t[late]) - u)) < 1e-3 * u.max()  # measured 6e-4, 2.5e-4
        exact = np.mean([_rest_decay_slope(P, ei, Ti) for ei, Ti in zip(e[late], T[late])])
        slopes.append(fit[0] / exact)
    assert slopes[0] < slopes[1] < 1.0  # backward Euler lags, less with smaller steps
    assert (1.0 - slopes[0]) / (1.0 - slopes[1]) == pytest.approx(2.0, rel=0.15)  # first order
    assert 2.0 * slopes[1] - slopes[0] == pytest.approx(1.0, abs=5e-3)


def _lateral_step(st, dex, dt, k, guess):
    """The model's pure step with deps = diag(dex, y, z), y and z solved in the test (Newton,
    forward-difference 2x2 Jacobian) so that sigma_y = sigma_z = 50 kPa at the step's end."""
    def res(yz):
        s = mdl.step_info(P, st, np.diag([dex, yz[0], yz[1]]), dt, consts=k)[0]
        return np.array([s.sig[1, 1] - 50e3, s.sig[2, 2] - 50e3]), s

    yz = np.array(guess, dtype=float)
    for _ in range(30):
        r, s = res(yz)
        if np.max(np.abs(r)) < 1e-9 * 50e3:
            return s
        h = 1e-6 * abs(dex)
        jac = np.column_stack([(res(yz + h * np.eye(2)[j])[0] - r) / h for j in range(2)])
        yz = yz - np.linalg.solve(jac, r)
    raise AssertionError("lateral stresses not solved")


def test_component_control_triaxial():
    """Strain-controlled x at 1/s, stress-controlled y and z at 50 kPa (the classical triaxial
    test) from the isotropic 50 kPa state of the loose specimen (e0 = 0.727).

    sigma_x is the model's, not a bound's (the model
    gives 58.7 kPa at eps_x = 0.005, the loose specimen compacting while it hardens towards
    critical state). Checked independently of the driver's solver: (1) the model's pure step,
    with the lateral strains solved here for sigma_y = sigma_z = 50 kPa, over the driver's
    own eps_x increments and at a tighter substep tolerance (1e-6), gives the driver's sigma_x
    within the driver's quasi-static error control, stol |sigma| = 1e-4 x 86.6 kPa (measured
    2.6 Pa); (2) the step's initial tangent d sigma_x/d eps_x (increment 1e-10) is Eq. 13's
    D_qs with d sigma_y = d sigma_z = 0, 1/(D_qs^-1)_xxxx = 236.8 MPa, within the secant's
    curvature (3e-4 at 1e-10; the response softens within ~1e-6 of strain: the flow rule's
    vertex regularisation at the isotropic start); (3) sigma_x rises monotonically, stays
    above sigma_y and below the critical state, q/p < M_cs(0) (Eq. 36), i.e. < 84.2 kPa."""
    from constitutive import critical_state as cs
    from constitutive import plastic_law as law

    st0 = mdl.initial_state(P, 0.727, 150e3)
    rate, stol = 1.0, 1e-4
    ctl = dr.Control((StrainRate(0, rate), StressComponent(1, 50e3, 50e3), StressComponent(2, 50e3, 50e3)),
                     (StrainRate(0, 0.0), StressComponent(1, 50e3, 50e3), StressComponent(2, 50e3, 50e3)))
    prog = dr.RateProgram(((0.0, rate),))  # only used to size the steps here
    tb = dr.run(P, st0, prog, ctl, t_end=0.005, stol=stol).table
    np.testing.assert_allclose(tb["sig_y"], 50e3, rtol=1e-6)
    np.testing.assert_allclose(tb["sig_z"], 50e3, rtol=1e-6)
    np.testing.assert_allclose(tb["eps_x"], rate * tb["t"], rtol=1e-9, atol=1e-15)

    k = mdl.model_consts(P, stol=1e-6)  # (1) the same path by the pure step
    st, sx = st0, [st0.sig[0, 0]]
    for i in range(1, len(tb["t"])):
        d = {c: tb[c][i] - tb[c][i - 1] for c in ("t", "eps_x", "eps_y", "eps_z")}
        st = _lateral_step(st, d["eps_x"], d["t"], k, (d["eps_y"], d["eps_z"]))
        sx.append(st.sig[0, 0])
    assert np.max(np.abs(np.array(sx) - tb["sig_x"])) < stol * np.linalg.norm(st0.sig)

    dex = 1e-10  # (2) the initial tangent, Eq. 13
    s = _lateral_step(st0, dex, dex / rate, mdl.model_consts(P), (0.0, 0.0))
    Dq = law.D_qs(st0.sig_qs, st0.chi, st0.r_c, st0.e, P)
    C = np.array([[Dq[i, i, j, j] for j in range(3)] for i in range(3)])
    assert (s.sig[0, 0] - 50e3) / dex == pytest.approx(1.0 / np.linalg.inv(C)[0, 0], rel=1e-3)

    sig_x = tb["sig_x"]  # (3)
    assert np.all(np.diff(sig_x) > 0.0) and np.all(sig_x[1:] > tb["sig_y"][1:])
    q, p = sig_x - tb["sig_y"], (sig_x + 2.0 * tb["sig_y"]) / 3.0
    assert np.all(q / p < cs.M_cs(0.0, P.quasi_static.gamma))


def test_table_has_the_design_schema():
    res = dr.run_heating(P, 0.727, 150e3, 0.0, "drained", 10.0, 1e6, 0.002)
    tb = res.table
    expected = set(COLUMNS + MODEL_COLUMNS) - set()
    assert expected <= set(tb)
    n = len(tb["t"])
    assert all(len(v) == n for v in tb.values())
    np.testing.assert_allclose(tb["E_el"], tb["E_qs_el"] + tb["E_f_el"])
    np.testing.assert_allclose(tb["E_kf"], tb["E_f_k"])
    np.testing.assert_allclose(tb["sig_x"], tb["sigqs_x"] + tb["sigcol_x"])
    assert tb["eta"][-1] == pytest.approx(3 * math.sqrt(1.5) * tb["J_s"][-1] / tb["I1"][-1])


def test_bad_loading_is_rejected():
    with pytest.raises(ValueError):
        dr.Heating(0.727, 150e3, 0.0, "undrained", 10.0, 1e6, 1.0)
    with pytest.raises(ValueError):
        dr.Heating(0.727, -1.0, 0.0, "drained", 10.0, 1e6, 1.0)
    with pytest.raises(ValueError):
        dr.Heating(0.727, 150e3, 75.0, "drained", 10.0, 1e6, 1.0)


def test_a_heating_test_is_deterministic_across_fresh_processes(tmp_path):
    """The same run in two fresh processes writes the same table, bit for bit (an
    uninitialised substep buffer in the quasi-static update once made runs differ)."""
    import subprocess
    import sys

    outs = []
    for i in range(2):
        out = tmp_path / f"run{i}.csv"
        subprocess.run([sys.executable, "-m", "pipeline.cli", "model", "run", "H_0-10_1", "--out", str(out)],
                       check=True, capture_output=True, cwd=Path(__file__).resolve().parent.parent)
        outs.append(out.read_bytes())
    assert outs[0] == outs[1]


_PAIRS = {0.0: ("y", "z"), 60.0: ("x", "y")}  # the principal components equal by symmetry


@pytest.mark.parametrize("lode_deg", [0.0, 60.0])
def test_axisymmetric_steps_keep_the_symmetry_and_agree_with_the_general_solve(lode_deg, monkeypatch):
    """At Lode 0 (y = z) and 60 deg (x = y) the driver solves along the fixed axisymmetric
    strain direction (`mixed_step.axisymmetric`): the pair of principal components stays equal to
    round-off in the total, quasi-static and collisional stress and in chi, and the run agrees
    with the general two-unknown solve (v, b; forced here) within the solver's tolerance
    (1e-9 on the residuals). Up to J_e = 0.05: further on, the general solve may drift off the
    symmetric path (its asymmetric mode is unstable: with the forward-difference backward-Euler
    Jacobian's round-off it did, by 3e-5 in J_s by J_e = 0.2, with fallbacks; with the analytic
    one the pair stays exactly equal at 0 deg, so the general solve is told by its unknowns)."""
    i, j = _PAIRS[lode_deg]
    axi = dr.run_heating(P, 0.727, 150e3, lode_deg, "drained", 10.0, 1e6, 0.05)
    tb = axi.table
    for col in ("sig_", "sigqs_", "sigcol_"):
        assert np.max(np.abs(tb[col + i] - tb[col + j]) / tb["I1"]) < 1e-13, col
    assert np.max(np.abs(tb[f"chi_{i}{i}"] - tb[f"chi_{j}{j}"])) < 1e-13
    monkeypatch.setattr(mixed_step, "axisymmetric", lambda cons, st: None)
    modes, run_steps = [], step_loop.run_steps
    monkeypatch.setattr(step_loop, "run_steps", lambda *args: modes.append(args[3][0, 0]) or run_steps(*args))
    gen = dr.run_heating(P, 0.727, 150e3, lode_deg, "drained", 10.0, 1e6, 0.05)
    assert gen.stats["fallbacks"] == 0
    assert modes and set(modes) == {step_solver.DEV}  # really general: the unknowns (v, b) of every moving step
    assert gen.table["J_s"][-1] == pytest.approx(tb["J_s"][-1], rel=1e-8)
    assert gen.table["e"][-1] == pytest.approx(tb["e"][-1], abs=1e-10)


def test_the_stop_at_the_cap_tip_says_the_plastic_response_is_not_unique():
    """uniqueness.stop_reason: the Fig. 19 arrest from 100/s over 0.1 s with the DEM
    calibration (below) stops (uniqueness.stop_reason) at the tip of the cap (r = r_c, sigma_qs along chi,
    whose obliquity is near critical: Phi = -0.10), in a dense state (e 0.6526 < e_cc:
    Psi = -0.011). There the normal m is almost isotropic and the flow of Eq. 21, F_d =
    delta_1 Psi - delta_2 Phi (ERRATA B8) = -0.157 with the calibrated delta_2 = 0.031,
    dilates: m : D_el : n + H < 0, no increment has a unique plastic response, and the stop
    reason says so. Table 3's delta_2 = 0.8 still dilates there; with delta_2 = 3 the flow compacts
    and the note is empty."""
    import dataclasses
    from types import SimpleNamespace

    from constitutive.params import Collisional, QuasiStatic
    qs = QuasiStatic(E=749998380.5224015, nu=1.8471421607388002e-05, beta=0.595193055491388, gamma=3.0456071999713807,
                     delta_1=14.877478725636363, delta_2=0.03127437136068956, theta_cc=0.11499292084673413,
                     theta_ce=0.11232690692088647, theta_psi=1.431809149330305, c_pc=499.9999999996375,
                     c_ppsi=10.810978520529979, B_p=0.015633670701812836, xi_psi=-3.4253920769151858)
    cal = dataclasses.replace(Params(), collisional=Collisional(e_cc=0.6633052623297768, e_ce=0.6686979671817785),
                              quasi_static=qs)
    st = SimpleNamespace(sig_qs=np.diag([24.017644583866744, 20.375804032748697, 20.375804032748697]),
                         chi=np.diag([0.6405161948631207, 0.5430188781792347, 0.5430188781792347]),
                         r_c=37.51331486531692, e=0.6525563748514303,
                         sig_col=np.diag([56471.654596773435, 46731.788087876, 46731.788087876]))
    st.sig = st.sig_qs + st.sig_col
    note = uniqueness.stop_reason(cal, st, 0.0878)
    assert note.startswith("loss of uniqueness: m : D_el : n + H = -1.26e+05 < 0 at t = 0.0878 s")
    assert "r/r_c = 1.0000" in note
    for delta_2, empty in ((0.8, False), (3.0, True)):
        other = dataclasses.replace(cal, quasi_static=dataclasses.replace(qs, delta_2=delta_2))
        assert (uniqueness.stop_reason(other, st, 0.0) == "") == empty


def test_constant_volume_liquefaction_with_a_wide_surface_goes_on():
    """A stage-wise calibration on the damping-0.7 DEM tables has beta at its upper
    bound (5, unidentifiable), so A = 3 beta (gamma - 3) = 1.68 (Eq. 15): the surface is wide at
    small r/r_c. At constant volume from e0 0.727 the skeleton sheds its load (I1 150 kPa -> 460 Pa
    by J_e 2.99e-4, T ~ 7e-9) along the surface at rising obliquity, still at r/r_c = 0.003, until
    its lateral stress is gone (sigma_qs = (456, 1.3, 1.3) Pa, eta -> 3; near its vertex Eq. 15
    reaches eta = 2B/gamma = 3.05 > 3, i.e. lateral tension): every further step's update ends in
    tension and fails, so 'steps collapsed' (H_0-10_1_CV, H_0-100_2_CV; S_300_150kPa alike). With
    beta <= 2 the path reaches the vertex first and all three run; like the constant-volume case above,
    the run should go on (a skeleton that cannot carry tension has shed its load)."""
    params = load_params(S11_STAGED)
    tb = dr.run_heating(params, 0.727, 150e3, 0.0, "constant_volume", 10.0, 1e6, 2e-3).table
    assert tb["J_e"][-1] == pytest.approx(2e-3, rel=1e-6)
    assert tb["I1"][tb["J_e"] > 1e-3].max() < 1e-2 * 150e3


def test_the_rate_program_reads_as_np_interp_does():
    """RateProgram.rate, in plain floats, equals np.interp on its knots bit for bit: at the knots,
    the floats next to them, before the first and after the last, and inside."""
    import math

    rng = np.random.default_rng(0)
    for prog in (dr.RateProgram.heating(10.0, 1e6), dr.RateProgram.cooling(100.0, 1e4), dr.RateProgram(((0.0, 1.0),)),
                 dr.RateProgram(((0.0, 0.0), (1e-5, 10.0), (3e-3, 2.0)))):
        ts, rs = zip(*prog.knots)
        pts = [-1.0, 1e300, *ts, *(math.nextafter(t, 1.0) for t in ts), *(math.nextafter(t, -1.0) for t in ts),
               *rng.uniform(0.0, 1.5 * max(ts[-1], 1e-6), 2000)]
        for t in pts:
            assert prog.rate(float(t)) == float(np.interp(float(t), ts, rs)), (prog, t)


TABLE4 = ("H_0-10_1", "H_0-100_2", "H_0-10_3", "H_0-10_4", "H_0-10_5", "H_0-10_10", "H_0-10_1_CV", "H_0-100_2_CV")


@pytest.mark.parametrize("name", TABLE4)
def test_table4_runs_agree_with_halved_steps_within_the_step_error(name):
    """The eight Table 4 tests (Table 3 parameters) by the compiled run loop and the analytic
    backward-Euler Jacobian (NUMERICS.md, "Speed") against the same runs with halved steps
    (refine 0.5): J_s within 2e-2 of its largest value and e within 3e-5 relative at every J_e
    of the halved run. The driver's steps are first order (e.g. backward Euler in T), so these
    differences are its step error at refine 1; measured at most 1.1e-2 (H_0-100_2_CV, whose
    J_s falls by orders as the skeleton liquefies at constant volume; 1.5e-3 for the drained
    tests) and 1.1e-5 (H_0-10_10). The old path (forward-difference Jacobian, the Python run
    loop) differs from these runs by at most 0.74 of that error (H_0-10_10), most by ~1e-9."""
    from pipeline.campaign import load_campaign
    from pipeline.model_run import run_test

    test = load_campaign().test(name)
    a, b = (run_test(test, P, refine=r).table for r in (1.0, 0.5))
    J_s = np.interp(b["J_e"], a["J_e"], a["J_s"])
    assert np.max(np.abs(J_s - b["J_s"])) < 2e-2 * np.max(b["J_s"])
    assert np.max(np.abs(np.interp(b["J_e"], a["J_e"], a["e"]) / b["e"] - 1.0)) < 3e-5


def test_a_cpu_time_limit_stops_a_run_within_a_chunk_of_evaluations():
    """The compiled run loop returns to the driver every `step_loop.CHUNK` evaluations of the
    step kernel, where a CPU-time limit's signal is taken (`pipeline.model_run.cpu_limit`):
    H_0-10_10 (~2500 evaluations) under a limit of 0.01 s stops long before its whole run's CPU
    time (within 0.3 of it; a chunk is ~64 evaluations, ~5 ms)."""
    import time

    from pipeline.campaign import load_campaign
    from pipeline.model_run import RunTimeout, cpu_limit, run_test

    test = load_campaign().test("H_0-10_10")
    run_test(test, P)
    c = time.process_time()
    run_test(test, P)
    whole, c = time.process_time() - c, time.process_time()
    with pytest.raises(RunTimeout):
        with cpu_limit(0.01):
            run_test(test, P)
    assert time.process_time() - c < 0.3 * whole

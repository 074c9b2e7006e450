"""Quasi-static elastoplasticity (Eqs. 13-33) against independent properties: the yield
surface closed and through the initial state, gradients against finite differences, elastic
unloading equal to D_el, f = 0 after plastic steps, r_c-dot = chi-dot = 0 at critical state
(ERRATA B7), the dilatancy sign (ERRATA B8), frame indifference of the 3D update."""

import math
from pathlib import Path

import numpy as np
import pytest

from constitutive import critical_state as cs
from constitutive import integrator as itg
from constitutive import plastic_law as law
from constitutive.integrator import SubstepKind
from constitutive.kernels import lin_solve, lode_lin
from constitutive.params import Params, load_params
from constitutive.tensors import eta, principal_from_invariants

P = Params()
#: a stage-wise calibration on the damping-0.7 DEM that `make calibrate` rejects
S11_STAGED = Path(__file__).parent / "data" / "calibration_s11_staged.toml"
K = law.qs_consts(P)
CHI0 = np.eye(3) / math.sqrt(3.0)
DEG = math.pi / 180.0
APEX, BACKWARD_EULER, MODIFIED_EULER = SubstepKind.APEX, SubstepKind.BACKWARD_EULER, SubstepKind.MODIFIED_EULER


def _finished_by_backward_euler(u) -> bool:
    """Whether the update's last substep is backward Euler and ends the path (t = 1)."""
    kind, t = u.substeps
    return bool(t.size) and kind[-1] == BACKWARD_EULER and t[-1] == 1.0


def _rotation(seed: int) -> np.ndarray:
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q * np.sign(np.diag(r))


def _stress(I1, eta_, alpha):
    """Diagonal stress with trace I1, stress ratio eta (= q/p) and Lode angle alpha [rad]."""
    J_s = eta_ * I1 / (3.0 * math.sqrt(1.5))
    return np.diag(principal_from_invariants(I1, J_s, alpha))


def _on_surface(seed):
    """A random anisotropic state on the yield surface (sigma, chi, r_c)."""
    rng = np.random.default_rng(seed)
    chi = CHI0 + 0.1 * rng.normal(size=(3, 3))
    chi = 0.5 * (chi + chi.T)
    chi /= np.linalg.norm(chi)
    sig = _stress(150e3, rng.uniform(0.1, 0.5), rng.uniform(0, math.pi / 3))
    R = _rotation(seed)
    sig = R @ sig @ R.T
    return sig, chi, law.r_c_through(sig, chi, P)


def test_surface_passes_through_the_isotropic_initial_state():
    sig = np.eye(3) * 50e3
    r_c = law.r_c_through(sig, CHI0, P)
    assert r_c == pytest.approx(150e3 / math.sqrt(3.0), rel=1e-14)  # r = sigma:chi = I1/sqrt(3)
    assert abs(law.yield_function(sig, CHI0, r_c, P)) < 1e-14
    for seed in range(3):
        s, c, rc = _on_surface(seed)
        assert abs(law.yield_function(s, c, rc, P)) < 1e-12


@pytest.mark.parametrize("alpha_deg", [0.0, 30.0, 60.0])
def test_surface_is_closed_in_the_meridian_plane(alpha_deg):
    """Along each stress ratio the surface is crossed once (f increases as A ln(p)), its p
    decreases from the cap (p = r_c/sqrt(3) at eta = 0) to the apex at the origin, and beyond
    the apex (compression: eta > 2B/gamma) nothing is admissible: the domain is bounded."""
    r_c = 1.0e5
    etas = np.linspace(0.0, 4.0, 401)
    p_star = []
    for et in etas:
        s_hat = _stress(3.0, et, alpha_deg * DEG)  # p = 1
        f1 = law.yield_function(s_hat, CHI0, r_c, P)
        if math.isinf(f1):
            p_star.append(0.0)
            continue
        # f(lambda s_hat) = f(s_hat) + A ln(lambda): one crossing
        A = K.A
        lam = math.exp(-f1 / A)
        assert abs(law.yield_function(lam * s_hat, CHI0, r_c, P)) < 1e-10
        p_star.append(lam)
    p_star = np.array(p_star)
    assert p_star[0] == pytest.approx(r_c / math.sqrt(3.0), rel=1e-12)
    assert np.all(np.diff(p_star) <= 1e-12 * r_c)  # monotone from cap to apex
    assert p_star[-1] < 1e-12 * r_c and np.max(p_star * etas) < r_c  # bounded, closed at the origin
    if alpha_deg == 0.0:
        apex = 2.0 * K.B / K.gamma
        assert p_star[etas < apex - 0.05].min() > 0.0
        assert np.all(p_star[etas > apex + 0.01] == 0.0)
        assert p_star[np.searchsorted(etas, apex) - 1] < 1e-12 * r_c


def test_gradients_match_finite_differences():
    for seed in range(4):
        sig, chi, rc = _on_surface(seed)
        sig = sig * 1.01
        f, m, dchi, drc = law.yield_gradients(sig, chi, rc, P)
        h = 1e-3
        for i in range(3):
            for j in range(3):
                E = np.zeros((3, 3))
                E[i, j] = 1.0
                fd = (law.yield_function(sig + h * E, chi, rc, P)
                      - law.yield_function(sig - h * E, chi, rc, P)) / (2 * h)
                assert fd == pytest.approx(m[i, j], rel=1e-5, abs=1e-12)
                hc = 1e-6
                fd = (law.yield_function(sig, chi + hc * E, rc, P)
                      - law.yield_function(sig, chi - hc * E, rc, P)) / (2 * hc)
                assert fd == pytest.approx(dchi[i, j], rel=1e-5, abs=1e-8)
        fd = (law.yield_function(sig, chi, rc + 1.0, P) - law.yield_function(sig, chi, rc - 1.0, P)) / 2.0
        assert fd == pytest.approx(drc, rel=1e-6)


def test_yield_function_is_homogeneous_of_degree_zero():
    sig, chi, rc = _on_surface(7)
    f = law.yield_function(1.1 * sig, chi, rc, P)
    assert law.yield_function(3.7 * 1.1 * sig, chi, 3.7 * rc, P) == pytest.approx(f, rel=1e-12)


def test_small_unloading_step_is_elastic_with_D_el():
    D = law.D_el(P)
    for seed in range(4):
        sig, chi, rc = _on_surface(seed)
        m = law.yield_gradients(sig, chi, rc, P)[1]
        deps = -1e-6 * m / np.linalg.norm(m)  # m : D : deps < 0: unloading
        out = itg.update(sig, chi, rc, np.zeros((3, 3)), 0.7, deps, P)
        assert not out.plastic
        np.testing.assert_allclose(out.sig - sig, np.tensordot(D, deps, 2), rtol=1e-12, atol=1e-9)
        assert out.r_c == rc and np.array_equal(out.chi, chi)
        assert 1.0 + out.e == pytest.approx(1.7 * math.exp(-np.trace(deps)), rel=1e-14)  # Eq. 3


def test_D_el_is_isotropic_linear_elasticity():
    D = law.D_el(P)
    E, nu = P.quasi_static.E, P.quasi_static.nu
    eps = np.diag([1e-4, 0.0, 0.0])
    s = np.tensordot(D, eps, 2)
    # uniaxial strain: sigma_xx = E(1-nu)/((1+nu)(1-2nu)) eps
    assert s[0, 0] == pytest.approx(E * (1 - nu) / ((1 + nu) * (1 - 2 * nu)) * 1e-4, rel=1e-12)
    assert law.elastic_energy(s, P) == pytest.approx(0.5 * float(np.vdot(s, eps)), rel=1e-12)


def _random_loading(seed):
    """A state on the surface (`_on_surface`) and a random 2e-4 strain increment that loads it."""
    rng = np.random.default_rng(seed)
    sig, chi, rc = _on_surface(seed)
    m = law.yield_gradients(sig, chi, rc, P)[1]
    deps = rng.normal(size=(3, 3)) * 2e-4
    deps = 0.5 * (deps + deps.T)
    if np.vdot(np.tensordot(law.D_el(P), deps, 2), m) < 0:
        deps = -deps  # loading
    return sig, chi, rc, deps


#: seeds of `_random_loading` whose dilation slides the stress down to the apex of the surface
APEX_SEEDS = (1, 2, 3, 5, 6, 11)


@pytest.mark.parametrize("seed", range(12))
def test_plastic_step_ends_on_the_yield_surface(seed):
    sig, chi, rc, deps = _random_loading(seed)
    out = itg.update(sig, chi, rc, np.zeros((3, 3)), 0.7, deps, P)
    assert out.plastic and out.ok
    assert abs(law.yield_function(out.sig, out.chi, out.r_c, P)) <= 1e-9
    assert np.linalg.norm(out.chi) == pytest.approx(1.0, abs=1e-12)
    assert bool(np.any(out.substeps.kind == APEX)) == (seed in APEX_SEEDS)  # ended at the apex (`apex_rest`)


@pytest.mark.parametrize("seed", APEX_SEEDS)
def test_a_path_to_the_apex_agrees_with_the_same_path_in_pieces(seed):
    """The stress slides down to the vertex (r < APEX_RATIO r_c) and the rest of the strain is
    plastic; one update agrees with 100 updates of deps/100, which reach the vertex region in
    other pieces and follow it there: both shed 98.7% of the load or more, r_c agrees within
    2e-3 (the apex rest takes the plastic strain along deps, a followed path along n (Eq. 20):
    1e-5 to 1.2e-3 in these seeds) and eps_pl within the elastic strain the remaining stress
    holds, |sigma|/(2 mu); the recorded substeps replay the update."""
    sig, chi, rc, deps = _random_loading(seed)
    one = itg.update(sig, chi, rc, np.zeros((3, 3)), 0.7, deps, P)
    assert np.any(one.substeps.kind == APEX) and np.vdot(one.sig, one.chi) < itg.APEX_RATIO * one.r_c
    s, c, r, ep, e = sig, chi, rc, np.zeros((3, 3)), 0.7
    for _ in range(100):
        o = itg.update(s, c, r, ep, e, deps / 100, P)
        assert o.ok
        s, c, r, ep, e = o.sig, o.chi, o.r_c, o.eps_pl, o.e
    assert max(np.linalg.norm(one.sig), np.linalg.norm(s)) < 0.013 * np.linalg.norm(sig)
    assert one.r_c == pytest.approx(r, rel=2e-3)
    mu = P.quasi_static.E / (2.0 * (1.0 + P.quasi_static.nu))
    np.testing.assert_allclose(one.eps_pl, ep, rtol=0, atol=max(np.linalg.norm(one.sig), np.linalg.norm(s)) / (2 * mu))
    again = itg.update(sig, chi, rc, np.zeros((3, 3)), 0.7, deps, P, substeps=one.substeps)
    assert again.ok and again.r_c == pytest.approx(one.r_c, rel=1e-12)
    np.testing.assert_allclose(again.sig, one.sig, rtol=1e-9, atol=1e-12 * np.linalg.norm(sig))


def test_update_from_inside_finds_the_crossing():
    sig = np.eye(3) * 50e3
    rc = 1.2 * law.r_c_through(sig, CHI0, P)  # inside
    deps = np.diag([2.0, -1.0, -1.0]) * 1e-3
    out = itg.update(sig, CHI0, rc, np.zeros((3, 3)), 0.7, deps, P)
    assert out.plastic and abs(law.yield_function(out.sig, out.chi, out.r_c, P)) <= 1e-9
    # the same path cut at the crossing: first part elastic, up to f = 0
    a = itg.elastic_fraction(K, sig, CHI0, rc, deps)
    assert 0.0 < a < 1.0
    s_a = sig + a * np.tensordot(law.D_el(P), deps, 2)
    assert abs(law.yield_function(s_a, CHI0, rc, P)) < 1e-9


def test_large_increment_cannot_jump_across_the_surface():
    """An elastic trial landing beyond the apex (spurious f < 0 branch) is plastic."""
    sig = np.eye(3) * 1e3
    rc = law.r_c_through(sig, CHI0, P)
    deps = np.diag([2.0, -1.0, -1.0]) * 1e-3  # D_el : deps ~ 4e5 Pa >> r_c
    out = itg.update(sig, CHI0, rc, np.zeros((3, 3)), 0.7, deps, P)
    assert out.plastic and out.ok


def test_tangent_D_qs_is_the_limit_of_the_update():
    sig, chi, rc = _on_surface(3)
    e = 0.71
    m = law.yield_gradients(sig, chi, rc, P)[1]
    d = np.diag([2.0, -1.0, -1.0]) / math.sqrt(6.0)
    if np.vdot(np.tensordot(law.D_el(P), d, 2), m) < 0:
        d = -d
    h = 1e-9
    out = itg.update(sig, chi, rc, np.zeros((3, 3)), e, h * d, P)
    Dqs = law.D_qs(sig, chi, rc, e, P)
    expected = np.tensordot(Dqs, d, 2)
    np.testing.assert_allclose((out.sig - sig) / h, expected, rtol=1e-4, atol=1e-3 * np.linalg.norm(expected))


def _critical_state(alpha):
    """sigma with eta = M_cs(alpha), e with Psi = 0 (Eq. 34), chi = chi_hat (Eq. 28, fixed
    point: chi_hat depends on chi through s*), r_c on the yield surface."""
    I1 = 150e3
    sig = _stress(I1, cs.M_cs(alpha, P.quasi_static.gamma), alpha)
    col = P.collisional
    e = cs.e_c(alpha, col.e_cc, col.e_ce) - 2.0 * I1 / (3.0 * cs.a(P.micro.mu_p) * P.micro.E_p)
    chi = CHI0.copy()
    for _ in range(200):
        fl = law.flow(sig, chi, 1.0, e, P)
        step = fl["h_chi"] / (np.linalg.norm(fl["n"]) * (P.quasi_static.c_pc))  # = chi_hat - chi (chi:chi_hat)
        chi = chi + step
        chi /= np.linalg.norm(chi)
    return sig, chi, law.r_c_through(sig, chi, P), e


@pytest.mark.parametrize("alpha_deg", [0.0, 60.0])
def test_critical_state_is_stationary_ERRATA_B7(alpha_deg):
    """At critical state (Psi = 0, Phi = 0, chi = chi_hat): no volumetric plastic flow,
    chi-dot = 0 and r_c-dot = 0 with ERRATA B7's sqrt(3) (eps_p-dot : chi) in Eq. 31."""
    alpha = alpha_deg * DEG
    sig, chi, rc, e = _critical_state(alpha)
    _, psi, phi = law.state_functions(sig, e, P)
    assert abs(psi) < 1e-12 and abs(phi) < 1e-12
    fl = law.flow(sig, chi, rc, e, P)
    n = fl["n"]
    assert abs(np.trace(n)) < 1e-12  # F_d = 0 (Eq. 21)
    assert np.linalg.norm(fl["h_chi"]) < 1e-10  # Eq. 25
    assert abs(fl["h_rc"]) < 1e-9 * rc  # Eq. 31 with Eq. 33
    # the other reading of B7 (eps_p-dot : chi without sqrt(3)) does not vanish there
    nc = float(np.vdot(n, chi))
    xi = cs.xi_hat(alpha, P.quasi_static.theta_cc, P.quasi_static.theta_ce)
    other = (nc + xi * np.linalg.norm(n - nc * chi)) / P.quasi_static.B_p
    assert abs(other) > 10.0


def test_dilatancy_sign_ERRATA_B8():
    """F_d = delta_1 Psi - delta_2 Phi: a loose state (Psi > 0) below the critical ratio
    compacts, a dense one (Psi < 0) near it dilates; as printed (+delta_2 Phi) the loose one
    would dilate from the start (the paper's Fig. 8B shows it compacting)."""
    loose = _stress(150e3, 0.05, 0.0)
    assert law.dilatancy(loose, 0.727, P) > 0.0
    assert law.dilatancy(_stress(150e3, 0.55, 0.0), 0.657, P) < 0.0
    printed = law.qs_consts(P, b8_sign=1.0)
    fl = law.flow_qs(printed, loose, CHI0, law.r_c_through(loose, CHI0, P), 0.727, 1.0)
    assert np.trace(fl[2]) < 0.0  # the printed sign dilates the loose specimen at eta ~ 0


def test_kernel_lode_interpolations_equal_critical_state():
    qs, col = P.quasi_static, P.collisional
    for alpha in np.linspace(0, math.pi / 3, 7):
        c3 = math.cos(3 * alpha)
        assert lode_lin(K.ec_0, K.ec_60, c3) == pytest.approx(cs.e_c(alpha, col.e_cc, col.e_ce), rel=1e-14)
        assert lode_lin(K.th_0, K.th_60, c3) == pytest.approx(
            cs.theta_hat(0.0, alpha, qs.theta_cc, qs.theta_ce, qs.theta_psi), rel=1e-14)
        assert lode_lin(K.xi_0, K.xi_60, c3) == pytest.approx(cs.xi_hat(alpha, qs.theta_cc, qs.theta_ce), rel=1e-14)
        sig = _stress(150e3, 0.3, alpha)
        a, psi, phi = law.state_functions(sig, 0.7, P)
        assert a == pytest.approx(alpha, abs=1e-7)
        assert phi == pytest.approx(eta(sig) - cs.M_cs(alpha, qs.gamma), abs=1e-12)


def test_update_is_frame_indifferent():
    sig, chi, rc = _on_surface(5)
    deps = np.diag([3e-4, -1e-4, -2e-4])
    R = _rotation(11)
    a = itg.update(sig, chi, rc, np.zeros((3, 3)), 0.7, deps, P)
    b = itg.update(R @ sig @ R.T, R @ chi @ R.T, rc, np.zeros((3, 3)), 0.7, R @ deps @ R.T, P, substeps=a.substeps)
    np.testing.assert_allclose(b.sig, R @ a.sig @ R.T, rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(b.chi, R @ a.chi @ R.T, atol=1e-10)
    assert b.r_c == pytest.approx(a.r_c, rel=1e-10)


def _split_reference(sig, chi, rc, e, deps, n, stol):
    """`itg.update` over n equal pieces of deps at stol: a reference solution of the rate
    equations along the path, checked to need no backward-Euler finish in any piece."""
    k = law.qs_consts(P, stol=stol)
    epl = np.zeros((3, 3))
    for _ in range(n):
        u = itg.update(sig, chi, rc, epl, e, deps / n, P, consts=k)
        assert not _finished_by_backward_euler(u), "reference piece finished by backward Euler"
        sig, chi, rc, epl, e = u.sig, u.chi, u.r_c, u.eps_pl, u.e
    return sig


def test_substep_error_control_converges():
    """Tightening the local tolerance stol must not make a plastic increment less accurate.

    Errors are measured against a reference (the increment split into pieces that the
    explicit substeps resolve at a tight stol; 200 x 1e-9 and 3000 x 1e-6 pieces agree with
    10x finer splits to 1e-9) from the isotropic 50 kPa start (e = 0.727), deviatoric paths:
    - 5e-5 (|D_el : deps| = 0.22 |sigma|, not stiff): the error must fall with stol down to
      1e-6 and stay below stol |sigma_ref| (modified Euler's error estimate is that of the
      embedded Euler step: the accepted result is more accurate than stol);
    - 5e-3 (22 elastic ranges; the mean stress collapses to ~50 Pa): the path ends with the
      backward-Euler step by design (the last substep), but its error must not grow as stol
      tightens (within 10%: the cap moves with the substeps' layout).
    An earlier form (halving stol changes the 5e-3 result by < 1e-4) asked what the capped
    scheme cannot give; the present one asks only what any error control must give."""
    sig = np.eye(3) * 50e3
    rc = law.r_c_through(sig, CHI0, P)
    direction = np.diag([2.0, -1.0, -1.0]) / math.sqrt(6.0)
    stols = (1e-2, 1e-3, 1e-4, 1e-5, 1e-6)
    for amp, n_ref, stol_ref, capped in ((5e-5, 200, 1e-9, False), (5e-3, 3000, 1e-6, True)):
        deps = amp * direction
        ref = _split_reference(sig, CHI0, rc, 0.727, deps, n_ref, stol_ref)
        errs, finish = [], []
        for s in stols:
            u = itg.update(sig, CHI0, rc, np.zeros((3, 3)), 0.727, deps, P, consts=law.qs_consts(P, stol=s))
            assert u.ok and (_finished_by_backward_euler(u) or not capped)
            errs.append(np.linalg.norm(u.sig - ref) / np.linalg.norm(ref))
            finish.append(_finished_by_backward_euler(u))
        errs = np.array(errs)
        if capped:
            assert np.all(errs[1:] <= 1.1 * errs[0]), (amp, errs)
        else:
            assert np.all(np.diff(errs) < 0.0) and np.all(errs < np.array(stols)), (amp, errs, finish)


def test_backward_euler_pieces_are_error_controlled_and_replay_exactly():
    """The capped 5e-3 path of the test above at stol 1e-4 goes on by backward Euler in
    error-controlled pieces (recorded as BACKWARD_EULER with their ends t, the last 1), more of
    them at a tighter stol; replaying the recorded substeps (as a driver's Newton iterations
    do) gives the adaptive result to round-off, since both start each piece's Newton solve
    by the same rule."""
    sig = np.eye(3) * 50e3
    rc = law.r_c_through(sig, CHI0, P)
    deps = 5e-3 * np.diag([2.0, -1.0, -1.0]) / math.sqrt(6.0)
    n_be = []
    for s in (1e-3, 1e-4):
        k = law.qs_consts(P, stol=s)
        u = itg.update(sig, CHI0, rc, np.zeros((3, 3)), 0.727, deps, P, consts=k)
        kind, t = u.substeps
        be = t[kind == BACKWARD_EULER]
        assert u.ok and _finished_by_backward_euler(u) and not np.any(kind == APEX)
        assert np.all(np.diff(np.concatenate(([0.0], be))) > 0.0)
        n_be.append(be.size)
        v = itg.update(sig, CHI0, rc, np.zeros((3, 3)), 0.727, deps, P, consts=k, substeps=u.substeps)
        assert np.linalg.norm(v.sig - u.sig) <= 1e-13 * np.linalg.norm(u.sig)
        assert v.r_c == pytest.approx(u.r_c, rel=1e-13)
    assert 10 < n_be[0] < n_be[1]


@pytest.mark.parametrize("seed", range(6))
def test_the_principal_backward_euler_jacobian_is_the_residuals_derivative(seed):
    """`be_tangent.jacobian`, the analytic Jacobian of the principal backward-Euler residual,
    equals its central differences (step 1e-6, error ~1e-12 relative) within 1e-5 of each
    column's largest entry, at principal states off the surface (f != 0, dLambda > 0) between
    compression and extension, with isotropic and anisotropic chi, the Lode angle 0 and 60 deg
    (cos 3 alpha clipped) among them: 7 columns by the flow rule's tangent (Eqs. 15-33),
    dLambda's by its linear share."""
    from constitutive import backward_euler as be
    from constitutive import be_tangent

    rng = np.random.default_rng(seed)
    k = law.qs_consts(P, stol=1e-4)
    for alpha in (0.0, math.pi / 3, rng.uniform(0, math.pi / 3)):
        sig = _stress(rng.uniform(1e3, 2e5), rng.uniform(0.0, 0.5), alpha)
        chi = np.diag(np.ones(3) + (seed % 2) * rng.uniform(-0.2, 0.2, 3))
        chi /= np.linalg.norm(chi)
        rc = law.r_c_through(sig, chi, P) * rng.uniform(1.0, 1.3)
        deps = np.diag(rng.normal(0.0, 1e-4, 3))
        dsig = law.elastic_qs(k, deps)
        args = (sig + dsig, chi, math.log(rc), rng.uniform(0.6, 0.75), np.linalg.norm(sig) + np.linalg.norm(dsig),
                np.linalg.norm(deps), rng.uniform(0.3, 1.0))
        y = be.unknowns(sig / rc, chi, math.log(rc), rng.uniform(0.1, 2.0), 8)
        ws = np.empty((be.BE_SLOTS, 3, 3))
        fd = np.empty((8, 8))
        for j in range(8):
            h = 1e-6 * max(1.0, abs(y[j]))
            e = np.eye(8)[j] * h
            fd[:, j] = (be.be_residual(k, y + e, *args, ws) - be.be_residual(k, y - e, *args, ws)) / (2.0 * h)
        J = be_tangent.jacobian(k, y, args[0], chi, *args[3:])
        assert np.all(np.abs(J - fd) <= 1e-5 * np.abs(fd).max(axis=0)), (alpha, np.abs(J - fd).max(axis=0))


def test_lin_solve_is_gaussian_elimination_equal_to_lapack():
    """`lin_solve` (hand-written, so that no kernel needs LAPACK) agrees with numpy's LAPACK
    solve to round-off on a pivoting-heavy 14x14 system (the backward-Euler step's size), and
    reports a singular matrix instead of dividing by zero."""
    rng = np.random.default_rng(7)
    A = rng.normal(size=(14, 14)) * np.logspace(-6, 6, 14)[:, None]
    b = rng.normal(size=14)
    ok, x = lin_solve(A, b)
    assert ok
    np.testing.assert_allclose(x, np.linalg.solve(A, b), rtol=1e-9, atol=0.0)
    A[:, 3] = 2.0 * A[:, 5]
    A[:, 3] = A[:, 5] = 0.0
    assert not lin_solve(A, b)[0]


def test_collapsed_cap_takes_the_backward_euler_step_and_stays_on_the_surface():
    """A strain increment spanning far more than the elastic range (|D_el : deps| > COLLAPSED_RATIO
    |sigma|: the liquefied material's collapsed cap, here a state like H_0-100_2's end, with
    sigma and r_c scaled up together, which leaves f unchanged) is one backward-Euler step
    (the last substep backward Euler), which ends on f = 0."""
    chi = np.diag([0.688, 0.5132, 0.5132])
    chi /= np.linalg.norm(chi)
    sig = np.diag([34.0, 19.8, 19.8])
    r_c = law.r_c_through(sig, chi, P)
    deps = np.diag([2.0, -1.0, -1.0]) * 4e-3
    assert np.linalg.norm(law.elastic_qs(K, deps)) > itg.COLLAPSED_RATIO * np.linalg.norm(sig)
    u = itg.update(sig, chi, r_c, np.zeros((3, 3)), 0.69, deps, P)
    assert u.ok and u.plastic and _finished_by_backward_euler(u)
    assert abs(law.yield_function(u.sig, u.chi, u.r_c, P)) <= 10.0 * K.ftol


def test_a_dilating_path_on_an_elongated_surface_is_followed_not_cut_at_the_apex():
    """A state at full load with r/r_c = 5e-8 (seed 8 of `_on_surface`: r_c ~ 1e12 Pa) is not at
    the apex (APEX_SHED: it has not shed its load): a plastic, dilating increment (chi : D_el :
    deps < 0) slides it down the surface, in one update as in 100 pieces (|sigma| 87 -> 43 kPa)."""
    sig, chi, rc = _on_surface(8)
    assert np.vdot(sig, chi) < itg.APEX_RATIO * rc
    D, m = law.D_el(P), law.yield_gradients(sig, chi, rc, P)[1]
    deps = np.random.default_rng(0).normal(size=(3, 3)) * 2e-4
    deps = 0.5 * (deps + deps.T)
    dsig = np.tensordot(D, deps, 2)
    assert np.vdot(dsig, m) > 0 and np.vdot(dsig, chi) < 0  # plastic, towards the vertex
    one = itg.update(sig, chi, rc, np.zeros((3, 3)), 0.7, deps, P)
    assert one.ok and not np.any(one.substeps.kind == APEX)
    s, c, r, ep, e = sig, chi, rc, np.zeros((3, 3)), 0.7
    for _ in range(100):
        o = itg.update(s, c, r, ep, e, deps / 100, P)
        s, c, r, ep, e = o.sig, o.chi, o.r_c, o.eps_pl, o.e
    assert np.linalg.norm(one.sig) < 0.6 * np.linalg.norm(sig)
    np.testing.assert_allclose(one.sig, s, rtol=0, atol=1e-3 * np.linalg.norm(s))
    assert one.r_c == pytest.approx(r, rel=1e-3)


def test_a_liquefied_skeleton_below_the_resolution_near_the_vertex_ends_at_the_apex():
    """APEX_NEAR: H_0-100_2 with a DEM-calibrated set (the one below) liquefies its
    skeleton at 100/s: sigma_qs slides toward the vertex (r/r_c 0.016) while the collisional
    part takes the load. Below the substeps' resolution s_floor (1% of the total stress,
    877 Pa here) the path ends at the apex at once (chi kept, sigma following a shrinking r_c);
    with no floor (s_floor = 0) it is followed on the curvature (218 pieces here; along the
    whole run such updates took minutes each, inside one kernel call)."""
    import dataclasses

    from constitutive.params import Collisional, QuasiStatic
    cal = dataclasses.replace(P, collisional=Collisional(e_cc=0.6633, e_ce=0.6687), quasi_static=QuasiStatic(
        E=750e6, nu=1.536e-08, beta=0.1402, gamma=3.108, delta_1=13.62, delta_2=0.1552, theta_cc=0.1176,
        theta_ce=0.1151, theta_psi=1.366, c_pc=500.0, c_ppsi=2.867e-05, B_p=0.03813, xi_psi=1.407))
    scale = 0.3  # the run's state at J_e 0.0858 (|sigma_qs| 2.0 kPa), scaled below the floor on the surface
    sig = scale * np.diag([1509.6544601236126, 958.2567539094513, 958.2567539094513])
    rc = scale * 128997.26982350963
    chi = np.diag([0.659809726914725, 0.5313431679567906, 0.5313431679567906])
    epl = np.diag([0.07761290662025222, -0.02745538963450325, -0.02745538963450325])
    deps = np.diag([0.00026178804867989, -0.00011721189590106, -0.00011721189590106])
    assert law.yield_function(sig, chi, rc, cal) == pytest.approx(0.0, abs=1e-8)
    assert np.linalg.norm(sig) < 877.0 and np.sum(sig * chi) < itg.APEX_NEAR * rc
    apex = itg.update(sig, chi, rc, epl, 0.6721389698683009, deps, cal, s_floor=877.0)
    assert apex.ok and apex.plastic and list(apex.substeps.kind) == [APEX] and list(apex.substeps.t) == [0.0]
    assert np.array_equal(apex.chi, chi)
    assert np.allclose(apex.sig, sig * min(1.0, apex.r_c / rc), rtol=1e-12)  # follows a shrinking cap only
    followed = itg.update(sig, chi, rc, epl, 0.6721389698683009, deps, cal, s_floor=0.0)
    assert followed.ok and followed.n_substeps > 100 and not np.any(followed.substeps.kind == APEX)
    # the two differ by less than the floor they are resolved to
    assert np.linalg.norm(apex.sig - followed.sig) < 877.0


def test_a_compacting_increment_reloads_a_liquefied_skeleton_off_the_vertex():
    """`returns_to_vertex`: C_100-0_7 (arrest from 100/s at constant I1) with a DEM-calibrated
    set (the one below), J_e 1.003 into the arrest. The skeleton sits at the vertex
    (|sigma_qs| 443 Pa, below the floor of 869 Pa; r_c 2.8e5 Pa); as T falls, the collisional
    pressure drops and the specimen compacts (tr deps > 0). The elastic trial lies outside the
    surface, yet the return along the flow meets the surface off the vertex: the path is
    followed and the skeleton takes load back. Taken to the apex (as the isochoric case is,
    `integrator.at_apex`) sigma_qs would stay at 1e-3 r_c, the I1 residual is flat in the strain and the
    arrest's steps collapse (dt 7e-11 s). The isochoric part of the same increment (a constant-
    volume shear) still ends at the apex."""
    import dataclasses

    from constitutive.params import Collisional, QuasiStatic
    cal = dataclasses.replace(P, collisional=Collisional(e_cc=0.6633, e_ce=0.6687), quasi_static=QuasiStatic(
        E=750e6, nu=1.847e-05, beta=0.5952, gamma=3.046, delta_1=14.88, delta_2=0.03127, theta_cc=0.115,
        theta_ce=0.1123, theta_psi=1.432, c_pc=500.0, c_ppsi=10.81, B_p=0.01563, xi_psi=-3.425))
    sig = np.diag([350.7339953371834, 199.23555975062524, 199.23555975062524])
    chi = np.diag([0.6357770201091163, 0.5457964733768315, 0.5457964733768315])
    rc, e, floor, w = 281020.8230238432, 0.6802815677083147, 869.238532927817, 0.9969277552018366
    epl = np.diag([0.8281662913038218, -0.4002715516029733, -0.4002715516029733])
    deps = np.diag([1.1212152126908204e-04, -3.9746842783475110e-05, -3.9746842783475110e-05])
    trial = sig + np.tensordot(law.D_el(cal), deps)
    assert np.trace(deps) > 0.0 and law.yield_function(trial, chi, rc, cal) > 0.0
    assert np.linalg.norm(sig) < floor and np.sum(sig * chi) < itg.APEX_NEAR * rc
    out = itg.update(sig, chi, rc, epl, e, deps, cal, s_floor=floor, w=w)
    assert out.ok and out.plastic and out.substeps.kind[0] == MODIFIED_EULER and out.substeps.t[0] < 1.0  # not APEX
    assert np.linalg.norm(out.sig) > 1.4 * np.linalg.norm(sig)  # 672 Pa against 443 Pa
    shear = deps - np.trace(deps) / 3.0 * np.eye(3)
    apex = itg.update(sig, chi, rc, epl, e, shear, cal, s_floor=floor, w=w)
    assert apex.ok and list(apex.substeps.kind) == [APEX] and list(apex.substeps.t) == [0.0]


def test_the_backward_euler_rest_of_a_path_is_bounded_in_pieces():
    """MAX_IMPLICIT_TRIES: the collapsing-cap path of test_substep_error_control_converges
    (5e-3 deviatoric from the isotropic 50 kPa start) at a stol far below the driver's
    (1e-10) would take ~10^5 backward-Euler pieces; the rest of the path gives up after
    MAX_IMPLICIT_TRIES of them and the update fails (a driver then takes a smaller step), so
    that one update cannot run for minutes inside a compiled call. At stol 1e-6 the same path
    is well within the limit and succeeds."""
    sig = np.eye(3) * 50e3
    rc = law.r_c_through(sig, CHI0, P)
    deps = 5e-3 * np.diag([2.0, -1.0, -1.0]) / math.sqrt(6.0)
    u = itg.update(sig, CHI0, rc, np.zeros((3, 3)), 0.727, deps, P, consts=law.qs_consts(P, stol=1e-10))
    pieces = np.sum(u.substeps.kind == BACKWARD_EULER)  # backward-Euler half steps
    assert not u.ok and pieces <= 2 * itg.MAX_IMPLICIT_TRIES
    fine = itg.update(sig, CHI0, rc, np.zeros((3, 3)), 0.727, deps, P, consts=law.qs_consts(P, stol=1e-6))
    assert fine.ok and _finished_by_backward_euler(fine)


def test_a_compacting_increment_at_the_cap_tip_is_integrated():
    """A stage-wise calibration on the damping-0.7 DEM tables (the values below)
    cannot run C_100-0_7/8: in the cooling from 100/s, as the collisional stress hands the load
    back to the skeleton, sigma_qs sits at the tip of the cap (sigma along an anisotropic chi,
    r/r_c = 0.99999, e 0.6605 just below e_cc) and compacts. There the deviatoric flow of Eq. 20
    (inside the VERTEX_ANGLE regularisation) turns with the stress: one modified-Euler substep
    of 7e-8 strain has |ds2 - ds1| ~ 1000 |ds1|, so ~4100 explicit substeps; the backward-Euler
    rest does not converge for a volumetric increment of 1e-5 and the update fails (the driver's
    steps then collapse to 6e-11 s). A driver step at J_e-dot ~ 10/s needs increments of this size."""
    params = load_params(S11_STAGED)
    sig = np.diag([29912.056843244198, 29055.20359067393, 29055.20359067393])
    chi = np.diag([0.589230139606196, 0.5713177060881549, 0.5713177060881549])
    eps_pl = np.diag([1.2360890939197389, -0.5983595852894045, -0.5983595852894045])
    deps = np.diag(np.array([1.0, -0.5, -0.5]) * 4e-6 * math.sqrt(2.0 / 3.0) + 1e-5 / 3.0)
    u = itg.update(sig, chi, 50824.90921236823, eps_pl, 0.6604657737374668, deps, params, s_floor=867.48,
                  w=0.9832460873435583)
    assert u.ok
    assert u.n_substeps < 1000

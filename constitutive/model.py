"""The model's state and one integration step (Eqs. 1-4, 25, 31).

`State` holds every state variable (apart from the parameters); `step(params, state, deps,
dt)` is pure and returns the state after the strain increment deps [-] (3x3, compression
positive) applied at the constant rate D = deps/dt over dt [s]:

- quasi-static part: `plastic_law` (Eqs. 13-33) integrated along the path by `integrator`,
  Eq. 25's rate weighted by how far the cap has collapsed (`chi_weight`);
- void ratio: Eq. 3 integrated exactly, 1 + e = (1 + e_n) exp(-tr deps);
- fluctuating energy: Eq. 4 by backward Euler (the collisional part is stiff: T relaxes in
  ~1e-5 s while a test lasts 1e-2 to 1e-1 s), E_f(e, T) - E_f,n = dt (sigma_col : D - Gamma),
  solved for T >= 0 (unique positive root, bracketed);
- stress: sigma = sigma_qs + sigma_col (Eq. 1), sigma_col = H_col : D + h_col (Eqs. 2, 9, 10)
  at the end-of-step (e, T).

Eq. 2 is the paper's explicit form of the same update; this step is its implicit counterpart
(f = 0 after a plastic step, no restriction of dt by the collisional time scale).
The Lode angle in e_c(alpha_sigma) of Eq. 11 and in the correlation length is that of the
total stress at the start of the step (of D when that stress is isotropic).
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from constitutive import collisional as col
from constitutive import critical_state as cs
from constitutive import kinetic as kin
from constitutive.integrator import NO_SUBSTEPS, update_qs
from constitutive.jit import njit
from constitutive.kernels import cos3, dev, iso, lin, lode_lin, norm, trace
from constitutive.params import Params
from constitutive.plastic_law import M_cs_compiled, QSConsts, elastic_energy, qs_consts, r_c_through

_K = col.jit_kernels(njit(cache=True))  # the collisional and kinetic kernels, compiled
_point = _K.point_kc
_E_f = _K.E_f_kc
_g2 = _K.g2_kc


class ModelConsts(NamedTuple):
    """Kernel constants of a parameter set (`model_consts`)."""

    qs: QSConsts
    kin: kin.KineticConsts
    s_floor_rel: float  # quasi-static error control relative to this fraction of |sigma|


@functools.lru_cache(maxsize=64)
def model_consts(params: Params, ftol: float = 1e-10, stol: float = 1e-5, s_floor_rel: float = 0.01) -> ModelConsts:
    """Kernel constants of `params` (cached); ftol, stol as in `plastic_law.qs_consts`;
    s_floor_rel: the quasi-static substeps control their stress error relative to
    max(|sigma_qs|, s_floor_rel |sigma|)."""
    return ModelConsts(qs_consts(params, ftol, stol), kin.kinetic_consts(params.micro, params.collisional),
                       s_floor_rel)


def _mat(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    if a.shape != (3, 3) or not np.all(np.isfinite(a)):
        raise ValueError(f"expected a finite 3x3 tensor, got {a!r}")
    a.flags.writeable = False
    return a


@dataclass(frozen=True)
class State:
    """Model state at time t [s]. Tensors are 3x3, compression positive.

    eps: total (log) strain [-] since the start of the test; sig_qs, sig_col: quasi-static and
    collisional stresses [Pa]; chi: back-stress (unit norm); r_c: cap size [Pa]; eps_pl:
    plastic strain [-]; e: void ratio [-]; T: granular temperature [m^2/s^2]; f_r: collision
    over collision-plus-flight time [-] at (e, T) (Eq. 8); D: strain rate of the last step [1/s].
    """

    t: float
    eps: np.ndarray
    sig_qs: np.ndarray
    sig_col: np.ndarray
    chi: np.ndarray
    r_c: float
    eps_pl: np.ndarray
    e: float
    T: float
    f_r: float
    D: np.ndarray = field(default_factory=lambda: _mat(np.zeros((3, 3))))

    def __post_init__(self):
        for name in ("eps", "sig_qs", "sig_col", "chi", "eps_pl", "D"):
            object.__setattr__(self, name, _mat(getattr(self, name)))
        if not (math.isfinite(self.r_c) and self.r_c > 0.0):
            raise ValueError(f"r_c = {self.r_c!r} must be finite and > 0 [Pa]")
        if not (math.isfinite(self.e) and self.e > 0.0):
            raise ValueError(f"e = {self.e!r} must be finite and > 0")
        if not (math.isfinite(self.T) and self.T >= 0.0):
            raise ValueError(f"T = {self.T!r} must be finite and >= 0 [m^2/s^2]")
        if abs(float(np.vdot(self.chi, self.chi)) - 1.0) > 1e-8:
            raise ValueError("chi must have unit norm")

    @property
    def sig(self) -> np.ndarray:
        """Total stress sigma = sigma_qs + sigma_col (Eq. 1) [Pa]."""
        return self.sig_qs + self.sig_col

    def E_f_k(self, params: Params) -> float:
        """Kinetic fluctuating energy (3/2) rho_p T/(1+e) [J/m^3] (Eq. 7)."""
        return 1.5 * params.micro.rho_p * self.T / (1.0 + self.e)

    def E_f_el(self, params: Params) -> float:
        """Elastic energy stored in collisions E_f,k f_r [J/m^3] (Eq. 8)."""
        return self.E_f_k(params) * self.f_r

    def E_qs_el(self, params: Params) -> float:
        """Elastic energy of the force chains (1/2) D_el : eps_el : eps_el [J/m^3]."""
        return elastic_energy(self.sig_qs, params)


def initial_state(params: Params, e0: float, I1: float, T0: float = 0.0) -> State:
    """At rest under isotropic sigma_qs = (I1/3) I [Pa] with void ratio e0, chi = I/sqrt(3) and
    r_c on the yield surface through that stress (r_c = I1/sqrt(3), Eq. 15).

    T0 = 0 (the specimen is static) is safe: the collisional stress, energy and dissipation are
    finite at T = 0 in both branches of Eq. 11, and the backward-Euler step takes the unique
    positive root, so T leaves 0 at the first sheared step (T = 0 is an unstable equilibrium of
    Eq. 4 for e > e_c); tests check that a small T0 gives the same response.
    """
    if not (math.isfinite(I1) and I1 > 0.0):
        raise ValueError(f"I1 = {I1!r} must be > 0 [Pa]")
    sig = np.eye(3) * (I1 / 3.0)
    chi = np.eye(3) / math.sqrt(3.0)
    k = model_consts(params)
    ec = k.qs.ec_0
    p, eta, kappa, gam, fr = _point(e0, T0, 0.0, ec, _g2(ec, cs.M_cs(0.0, params.quasi_static.gamma), k.kin), k.kin)
    return State(t=0.0, eps=np.zeros((3, 3)), sig_qs=sig - p * np.eye(3), sig_col=p * np.eye(3), chi=chi,
                 r_c=r_c_through(sig - p * np.eye(3), chi, params), eps_pl=np.zeros((3, 3)), e=e0, T=T0, f_r=fr)


# --- the step kernel -------------------------------------------------------------------------


@njit(cache=True)
def _fluct_residual(kc, e1, u, Ef0, dt, D, Je_dot, ec, g2):
    """Backward-Euler residual of Eq. 4 at T = u^2 and the collisional coefficients there
    (u >= 1e-30: kinetic.f_r_kc is 0/0 at T = 0 for e <= e_c)."""
    u = max(u, 1e-30)
    p, eta, kappa, gam, fr = _point(e1, u * u, Je_dot, ec, g2, kc)
    trD = trace(D)
    power = 2.0 * eta * Je_dot * Je_dot + kappa * trD * trD + p * trD  # sigma_col : D
    return _E_f(e1, u * u, ec, kc) - Ef0 - dt * (power - gam), p, eta, kappa, fr


@njit(cache=True)
def _solve_T(kc, e1, T0, Ef0, dt, D, Je_dot, ec, g2):
    """T >= 0 with zero backward-Euler residual of Eq. 4: the largest root, bracketed in
    u = T^(1/2) within a factor 4 (up from max(T0^(1/2), 1e-6) until the residual is positive,
    then down until it is negative), then the Illinois method to 1e-13 relative. T = 0 when
    no negative residual is found down to u = 1e-30 (nothing produced, nothing stored).
    Returns (T, iterations)."""
    u_hi = max(math.sqrt(T0), 1e-6)
    r_hi = _fluct_residual(kc, e1, u_hi, Ef0, dt, D, Je_dot, ec, g2)[0]
    it = 0
    while r_hi <= 0.0 and it < 200:
        u_hi *= 4.0
        r_hi = _fluct_residual(kc, e1, u_hi, Ef0, dt, D, Je_dot, ec, g2)[0]
        it += 1
    u_lo, r_lo = u_hi, r_hi
    while r_lo >= 0.0:
        u_hi, r_hi = u_lo, r_lo
        u_lo *= 0.25
        if u_lo < 1e-30:
            return 0.0, it
        r_lo = _fluct_residual(kc, e1, u_lo, Ef0, dt, D, Je_dot, ec, g2)[0]
        it += 1
    side = 0
    u = u_hi
    while it < 400:
        it += 1
        u = 0.5 * (u_lo + u_hi) if r_hi == r_lo else u_hi - r_hi * (u_hi - u_lo) / (r_hi - r_lo)
        r = _fluct_residual(kc, e1, u, Ef0, dt, D, Je_dot, ec, g2)[0]
        if r == 0.0 or (u_hi - u_lo) <= 1e-13 * u_hi:
            break
        if r > 0.0:
            u_hi, r_hi = u, r
            if side == 1:
                r_lo *= 0.5
            side = 1
        else:
            u_lo, r_lo = u, r
            if side == -1:
                r_hi *= 0.5
            side = -1
    return u * u, it


#: the cap size, relative to the one of the isotropic solid state at the total mean stress
#: (r_c = I1/sqrt(3) there), below which the back stress freezes (`chi_weight`)
CHI_FREEZE = 0.01


@njit(cache=True)
def chi_weight(rc, sig):
    """The weight w of Eq. 25's rate (`plastic_law.flow_qs`, READINGS R1):
    w = r_c / (r_c + CHI_FREEZE I1/sqrt(3)), I1 = tr(sigma) [Pa] of the total stress (w = 1 where I1 <= 0).

    Our reading of the paper's Sections 1 and 5.2 (not an ERRATA item): "when solid to fluid
    phase transition occurs ... the second invariant of the back-stress is assumed not to
    evolve"; kinetic theories have no anisotropy, so "in the collisional regime the model back
    stress tensor is 'freezed'". w ~ 1 while the skeleton holds (r_c ~ I1/sqrt(3) and up),
    w -> 0 once the cap has collapsed (liquefaction: r_c falls by orders of magnitude), so
    chi keeps the orientation it had when the material fluidised. Taking w = the quasi-static
    share of the mean stress instead freezes chi before it has aligned (share 0.14 at J_e 0.1
    in H_0-100_2): Eq. 31 then collapses r_c to 1e-30 Pa and the arrests C_100-0_7/8 cannot
    re-form the skeleton (tests/test_chi_frozen_collisional.py)."""
    I1 = trace(sig)
    if not I1 > 0.0:
        return 1.0
    return rc / (rc + CHI_FREEZE * I1 / math.sqrt(3.0))


@njit(cache=True)
def lode_at_rest(Dd, D, chi):
    """cos 3 alpha where the total stress is isotropic: that of the deviatoric strain rate Dd, or,
    where that too is below 1e-9 of |D| (an isotropic increment at rest, whose deviator is
    rounding), that of the back stress chi, the fabric's memory (1, compression, if chi is
    isotropic too). The rounding's sign would flip e_c (Eq. 12) between e_cc and e_ce."""
    if norm(Dd) > 1e-9 * norm(D):
        return cos3(Dd)
    cd = dev(chi)
    return cos3(cd) if norm(cd) > 1e-9 else 1.0


@njit(cache=True)
def step_kernel(k, sig_qs, chi, rc, epl, e, T, sig_prev, deps, dt, substeps):
    """One step (see the module docstring); substeps as in `integrator.update_qs`; chi's rate
    weighted by `chi_weight` at the start of the step. Returns
    (sig_qs, chi, r_c, eps_pl, e, T, f_r, sig_col, substeps used, qs_ok, T_iterations)."""
    kq, kc, s_floor_rel = k
    s1, c1, rc1, p1, e1, substeps, plastic, ok = update_qs(kq, sig_qs, chi, rc, epl, e, deps, substeps,
                                                           s_floor_rel * norm(sig_prev), chi_weight(rc, sig_prev))
    D = lin(1.0 / dt, deps, 0.0, deps)
    Dd = dev(D)
    Je_dot = norm(Dd)
    sd = dev(sig_prev)
    c3 = cos3(sd) if norm(sd) > 1e-12 * abs(trace(sig_prev)) else lode_at_rest(Dd, D, chi)
    ec = lode_lin(kq.ec_0, kq.ec_60, c3)  # Eq. 12 at the total stress' Lode angle
    g2 = _g2(ec, M_cs_compiled(math.acos(c3) / 3.0, kq.gamma), kc)
    Ef0 = _E_f(e, T, ec, kc) if T > 0.0 else 0.0  # E_f(T = 0) = 0 (Eqs. 6-8)
    T1, it = _solve_T(kc, e1, T, Ef0, dt, D, Je_dot, ec, g2)
    r, p, eta, kappa, fr = _fluct_residual(kc, e1, math.sqrt(T1), Ef0, dt, D, Je_dot, ec, g2)
    sig_col = iso(lin(2.0 * eta, D, 0.0, D), (kappa - 2.0 * eta / 3.0) * trace(D) + p)  # Eqs. 9, 10
    return s1, c1, rc1, p1, e1, T1, fr, sig_col, substeps, ok, it


class StepInfo(NamedTuple):
    """How a step was computed: quasi-static substeps, whether every substep returned to
    f = 0, iterations of the temperature solve."""

    n_substeps: int
    qs_ok: bool
    T_iterations: int


def step_info(params: Params, state: State, deps, dt: float,
              consts: ModelConsts | None = None) -> tuple[State, StepInfo]:
    """`step`, with the StepInfo."""
    if not dt > 0.0:
        raise ValueError(f"dt = {dt!r} must be > 0 [s]")
    k = consts if consts is not None else model_consts(params)
    deps = np.ascontiguousarray(deps, dtype=float)
    s1, c1, rc1, p1, e1, T1, fr, sc, substeps, ok, it = step_kernel(
        k, state.sig_qs, state.chi, state.r_c, state.eps_pl, state.e, state.T, state.sig, deps, dt, NO_SUBSTEPS)
    new = State(t=state.t + dt, eps=state.eps + deps, sig_qs=s1, sig_col=sc, chi=c1, r_c=rc1, eps_pl=p1,
                e=e1, T=T1, f_r=fr, D=deps / dt)
    return new, StepInfo(int(substeps[1].size), bool(ok), int(it))


def step(params: Params, state: State, deps, dt: float) -> State:
    """The state after the strain increment deps (3x3) at constant rate over dt [s]."""
    return step_info(params, state, deps, dt)[0]

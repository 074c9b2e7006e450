"""Element tests under mixed control (Section 5): heating (Eq. 37), cooling (Eq. 38) and
constant-volume tests, returning the table of the DESIGN schema.

Loading stays principal (x major, y intermediate, z minor; no shear strain): the unknowns of
a step are the three principal strain increments, fixed by three constraints, each a
residual of (deps, sigma) at the end of the step, as matmodlab2 does for component control:
a strain component or a stress component may be prescribed, and so may an invariant
(I1 of the total stress, its Lode angle, the deviatoric strain rate J_e-dot of Eq. 37/38, the
volume). A step is solved by Newton's method on these residuals with a forward-difference
Jacobian, reused between steps and updated by Broyden's rule, compiled together with the
model's step kernel (`step_solver`); if Newton fails, a bracketed secant (one unknown) or
scipy's hybrid method is tried, and if that fails too the step is cut. The quasi-static substeps of the
first evaluation of a step are reused by its other evaluations, so the residual is smooth.

Steps are adaptive: each is limited by the changes it makes (deviatoric strain, void ratio,
quasi-static stress, r_c, T) and by the kinks of the J_e-dot program; `refine` scales every
limit (refine = 0.5 halves the steps, for convergence checks).

Public API: `run_heating`, `run_cooling`, `run` (any `Control` and `RateProgram`),
`Result` (table, final State, loading, statistics and per-step control record).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from constitutive import model as mdl
from constitutive import plastic_law as law
from constitutive import step_solver as ss
from constitutive import uniqueness
from constitutive.params import Params
from constitutive.tensors import SQRT2_3, SQRT3

DEG = math.pi / 180.0


# --- J_e-dot programs (Eqs. 37, 38) ---------------------------------------------------------


@dataclass(frozen=True)
class RateProgram:
    """Piecewise-linear J_e-dot(t) [1/s] through knots (t_i [s], rate_i), constant after the
    last knot; t = 0 at the start of the test."""

    knots: tuple[tuple[float, float], ...]

    def __post_init__(self):
        ts = [t for t, _ in self.knots]
        if not self.knots or ts[0] != 0.0 or any(b <= a for a, b in zip(ts, ts[1:])):
            raise ValueError(f"knots must start at t = 0 and increase: {self.knots}")
        if any(not (math.isfinite(r) and r >= 0.0) for _, r in self.knots):
            raise ValueError(f"rates must be finite and >= 0: {self.knots}")

    @classmethod
    def heating(cls, Je_dot_f: float, accel: float) -> "RateProgram":
        """Eq. 37: J_e-dot = (Je_dot_f / t1) t up to t1 = Je_dot_f / accel, then Je_dot_f."""
        return cls(((0.0, 0.0), (Je_dot_f / accel, Je_dot_f)))

    @classmethod
    def cooling(cls, Je_dot_0: float, decel: float) -> "RateProgram":
        """Eq. 38: J_e-dot = Je_dot_0 (1 - t/t1) up to t1 = Je_dot_0 / decel, then 0."""
        return cls(((0.0, Je_dot_0), (Je_dot_0 / decel, 0.0)))

    def rate(self, t: float) -> float:
        ts, rs = zip(*self.knots)
        return float(np.interp(t, ts, rs))

    def increment(self, t0: float, t1: float) -> float:
        """Exact integral of J_e-dot over [t0, t1] (the rate is linear between knots)."""
        pts = [t0] + [t for t, _ in self.knots if t0 < t < t1] + [t1]
        return sum(0.5 * (self.rate(a) + self.rate(b)) * (b - a) for a, b in zip(pts, pts[1:]))

    def next_knot(self, t: float) -> float:
        """The first knot after t (inf when none)."""
        return next((k for k, _ in self.knots if k > t * (1.0 + 1e-12) + 1e-300), math.inf)


# --- constraints ------------------------------------------------------------------------------
# Each constraint is a residual of the principal strain increments and the end-of-step total
# stress, evaluated by the compiled step solver (`step_solver`, which writes them out) from
# its row (kind, a, b, c).


@dataclass(frozen=True)
class StressComponent:
    """sigma_i = value [Pa] (i = 0, 1, 2 for x, y, z); residual relative to `scale` [Pa]."""

    i: int
    value: float
    scale: float

    def row(self):
        return (ss.STRESS, self.i, self.value, self.scale)


@dataclass(frozen=True)
class StrainRate:
    """eps-dot_i = rate [1/s] (i = 0, 1, 2)."""

    i: int
    rate: float

    def row(self):
        return (ss.STRAIN_RATE, self.i, self.rate, 0.0)


@dataclass(frozen=True)
class MeanStress:
    """I1 of the total stress = I1 [Pa]."""

    I1: float

    def row(self):
        return (ss.MEAN_STRESS, self.I1, 0.0, 0.0)


@dataclass(frozen=True)
class LodeAngle:
    """Lode angle of the total stress = alpha [rad], written linearly in sigma:
    sqrt(3)(s_y - s_z) cos(alpha) - (2 s_x - s_y - s_z) sin(alpha) = 0 (DESIGN definition,
    with 2 s_x - s_y - s_z > 0); residual relative to `scale` [Pa]."""

    alpha: float
    scale: float

    def row(self):
        return (ss.LODE, self.alpha, self.scale, 0.0)


@dataclass(frozen=True)
class DeviatoricRate:
    """|dev deps| = dJ, the increment of J_e-dot's program over the step (Eq. 37/38)."""

    def row(self):
        return (ss.DEV_RATE, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Isochoric:
    """tr deps = 0 (constant volume)."""

    def row(self):
        return (ss.ISOCHORIC, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class EqualStrain:
    """deps_i = deps_j (with J_e-dot = 0 only isotropic strain increments remain)."""

    i: int
    j: int

    def row(self):
        return (ss.EQUAL, self.i, self.j, 0.0)


@dataclass(frozen=True)
class Control:
    """Three constraints while shearing (dJ > 0) and three at rest (dJ = 0)."""

    moving: tuple
    rest: tuple

    def __post_init__(self):
        if len(self.moving) != 3 or len(self.rest) != 3:
            raise ValueError("a principal test needs three constraints per phase")

    @classmethod
    def drained(cls, I1: float, lode_deg: float) -> "Control":
        """Constant I1 [Pa] and Lode angle of the total stress, J_e-dot prescribed."""
        return cls((MeanStress(I1), LodeAngle(lode_deg * DEG, I1), DeviatoricRate()),
                   (MeanStress(I1), EqualStrain(0, 1), EqualStrain(1, 2)))

    @classmethod
    def constant_volume(cls, I1_scale: float, lode_deg: float) -> "Control":
        """Constant volume and Lode angle of the total stress, J_e-dot prescribed."""
        return cls((Isochoric(), LodeAngle(lode_deg * DEG, I1_scale), DeviatoricRate()),
                   (Isochoric(), EqualStrain(0, 1), EqualStrain(1, 2)))


# --- loadings and results ------------------------------------------------------------------


CONTROLS = ("drained", "constant_volume")


@dataclass(frozen=True)
class Heating:
    """A heating test (Table 4): isotropic start at e0 [-] under I1 [Pa]; Lode angle
    lode_deg [deg]; control "drained" (constant I1) or "constant_volume"; J_e-dot by Eq. 37
    up to Je_dot_f [1/s] at accel [1/s^2]; ends at J_e = Je_end [-]."""

    e0: float
    I1: float
    lode_deg: float
    control: str
    Je_dot_f: float
    accel: float
    Je_end: float

    def __post_init__(self):
        if self.control not in CONTROLS:
            raise ValueError(f"control = {self.control!r}; allowed: {', '.join(CONTROLS)}")
        for name, lo in (("e0", 0.0), ("I1", 0.0), ("Je_dot_f", 0.0), ("accel", 0.0), ("Je_end", 0.0)):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > lo):
                raise ValueError(f"{name} = {v!r} must be finite and > {lo}")
        if not 0.0 <= self.lode_deg <= 60.0:
            raise ValueError(f"lode_deg = {self.lode_deg!r} must lie in [0, 60]")

    def control_spec(self) -> Control:
        if self.control == "drained":
            return Control.drained(self.I1, self.lode_deg)
        return Control.constant_volume(self.I1, self.lode_deg)


@dataclass(frozen=True)
class Cooling:
    """A cooling test (Table 5): from the end state of `heating`, J_e-dot by Eq. 38 from
    Je_dot_0 [1/s] (default: the heating's Je_dot_f) to 0 at decel [1/s^2], then rest_time [s]
    at rest; same control, I1 and Lode angle as the heating test."""

    heating: Heating
    decel: float
    rest_time: float
    Je_dot_0: float | None = None

    def __post_init__(self):
        if self.Je_dot_0 is None:
            object.__setattr__(self, "Je_dot_0", self.heating.Je_dot_f)
        for name in ("decel", "Je_dot_0"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} = {v!r} must be finite and > 0")
        if not (math.isfinite(self.rest_time) and self.rest_time >= 0.0):
            raise ValueError(f"rest_time = {self.rest_time!r} must be finite and >= 0")

    @property
    def t1(self) -> float:
        """End of the deceleration [s] (Eq. 38)."""
        return self.Je_dot_0 / self.decel


@dataclass(frozen=True)
class Steps:
    """Per-step record of the control: start time t [s], dt [s], the achieved and the
    programmed mean J_e-dot [1/s] over the step, |I1 - target|/target, |alpha - target| [deg]
    (nan while the deviator is below 1e-6 I1), tr eps [-], Newton iterations, final residual,
    whether a fallback solver was needed."""

    t: np.ndarray
    dt: np.ndarray
    Je_dot: np.ndarray
    Je_dot_program: np.ndarray
    I1_err: np.ndarray
    alpha_err_deg: np.ndarray
    tr_eps: np.ndarray
    iterations: np.ndarray
    residual: np.ndarray
    fallback: np.ndarray


@dataclass(frozen=True)
class Result:
    """A model test: `table` (DESIGN schema, one row per step, the first row the initial
    state), `final` State, its `loading`, the per-step control record `steps` and `stats`
    (steps, rejected steps, Newton iterations, Jacobians, fallbacks, wall time [s]);
    stop_reason: '' or the physical cause that stopped it early (`uniqueness.stop_reason`)."""

    table: dict
    final: mdl.State
    loading: object
    steps: Steps
    stats: dict = field(default_factory=dict)
    stop_reason: str = ""  # why the run ended before its end, '' when it reached it (`uniqueness`)


# --- the step solver ------------------------------------------------------------------------


#: the strain directions that keep a state symmetric about the axisymmetric Lode angles,
#: with the pair of principal components they keep equal: 0 (compression, y = z) and 60 deg
#: (extension, x = y)
_AXI = ((0.0, (1, 2), SQRT2_3 * np.array([1.0, -0.5, -0.5])),
        (math.pi / 3.0, (0, 1), SQRT2_3 * np.array([0.5, 0.5, -1.0])))


def _axisymmetric(cons, st: mdl.State):
    """The index in _AXI of the phase's Lode angle when it is 0 or 60 deg and `st` is
    symmetric about it (the pair's principal components of sigma_qs, sigma_col, chi and
    eps_pl equal within round-off, 1e-12 relative), else None. The Lode constraint then holds
    by symmetry along _AXI's direction: fixing it (rather than solving for the strain Lode
    angle b) and the state's symmetry (`_symmetrised`) keeps the response symmetric where
    it is unstable (the quasi-static update amplifies a y-z asymmetry of 1e-13 in the strain
    increment to ~1 Pa in one step, which a finite-difference step in b cannot resolve)."""
    alpha = next((c.alpha for c in cons if isinstance(c, LodeAngle)), None)
    for n, (a, (i, j), _) in enumerate(_AXI):
        if alpha is not None and abs(alpha - a) < 1e-12:
            near = all(abs(m[i, i] - m[j, j]) <= 1e-12 * max(abs(m[i, i]), abs(m[j, j]))
                       for m in (st.sig_qs, st.sig_col, st.chi, st.eps_pl))
            return n if near else None
    return None


def _symmetrised(m, axi: int | None) -> np.ndarray:
    """A copy of the 3x3 m with the pair of _AXI[axi] set to its mean (m itself copied when
    axi is None): the round-off asymmetry of the last step (e.g. of the pivoting in
    the quasi-static backward-Euler solve) removed."""
    m = np.array(m)
    if axi is not None:
        i, j = _AXI[axi][1]
        m[i, i] = m[j, j] = 0.5 * (m[i, i] + m[j, j])
    return m


class _Unknowns:
    """The unknowns z of a step and their map to the principal strain increments x
    (`step_solver.x_of_z`).

    When the phase prescribes J_e-dot (DeviatoricRate) and the step moves (dJ > 0),
    x = (v/3)(1, 1, 1) + dJ d(b) with d(b) the unit deviatoric direction at the strain Lode
    angle b: DeviatoricRate then holds exactly and z = (v, b); Isochoric fixes v = 0 exactly
    (z = (b,)); on an axisymmetric state (`_axisymmetric`, index axi) d is fixed and so is
    the Lode constraint: z = (v,) (or nothing under Isochoric). At rest with two EqualStrain
    constraints, x = (v/3)(1, 1, 1), z = (v,) (or nothing under Isochoric). Otherwise z = x.
    The constraints left (`rows`, for the compiled solver) are those z must satisfy (as many
    as unknowns)."""

    def __init__(self, cons, moving: bool, axi: int | None):
        kinds = [type(c) for c in cons]
        self.fix_v = Isochoric in kinds
        dev = moving and DeviatoricRate in kinds
        self.mode = (ss.AXI if dev and axi is not None else ss.DEV if dev else
                     ss.ISO if not moving and kinds.count(EqualStrain) == 2 else ss.FREE)
        self.d = _AXI[axi][2] if self.mode == ss.AXI else np.zeros(3)
        drop = {ss.FREE: (), ss.AXI: (DeviatoricRate, Isochoric, LodeAngle)}.get(
            self.mode, (DeviatoricRate, EqualStrain, Isochoric))
        kept = [c for c in cons if not isinstance(c, drop)]
        n = {ss.DEV: 2, ss.AXI: 1, ss.ISO: 1, ss.FREE: 3}[self.mode] - (self.fix_v and self.mode != ss.FREE)
        if len(kept) != n:
            raise ValueError(f"{len(cons)} constraints do not fix the strain increment: {cons}")
        self.n = n
        self.rows = np.array([c.row() for c in kept], dtype=float).reshape(n, 4)

    def spec(self, dJ: float) -> tuple:
        """The unknowns' description for `step_solver` (its docstring)."""
        return (self.mode, self.fix_v, dJ, self.d)

    def z(self, x) -> np.ndarray:
        """The z whose x is closest to x (inverse of `x_of_z` on its range)."""
        if self.mode == ss.FREE:
            return np.array(x, dtype=float)
        v = [] if self.fix_v else [float(np.sum(x))]
        if self.mode in (ss.ISO, ss.AXI):
            return np.array(v)
        d = np.asarray(x) - np.sum(x) / 3.0
        return np.array(v + [math.atan2(SQRT3 * (d[1] - d[2]), 2.0 * d[0] - d[1] - d[2])])


class _Solver:
    """Newton with backtracking on the constraints of a step (`step_solver.newton`, compiled),
    in the reduced unknowns of `_Unknowns`, with the Jacobian reused between steps (Broyden
    updates; a fresh one when dt changed by more than a factor 1.5); iterates outside the
    model's domain (e.g. e <= e_rcp) count as failed trials and are backtracked. Falls back to
    a bracketed secant (one unknown) or scipy's hybrid method."""

    def __init__(self, params: Params, stol: float):
        self.k = mdl.model_consts(params, stol=stol)
        self.unknowns = {}  # (constraints, moving, axi) -> _Unknowns
        self.J = {}  # (mode, fix_v) -> (Jacobian, dt)
        self.n_jac = 0
        self.n_fallback = 0
        self.n_eval = 0
        self.tol = 1e-9

    def solve(self, st: mdl.State, x0, dt: float, cons, dJ: float, strain_scale: float):
        """(x, kernel output, iterations, residual, fallback) or None if unsolved."""
        key = (cons, dJ > 0.0, _axisymmetric(cons, st))
        u = self.unknowns.get(key)
        if u is None:
            u = self.unknowns[key] = _Unknowns(*key)
        us = u.spec(dJ)
        axi = key[2]  # writable copies: one compiled signature for all calls
        sv = (_symmetrised(st.sig_qs, axi), _symmetrised(st.chi, axi), st.r_c, _symmetrised(st.eps_pl, axi), st.e,
              st.T, _symmetrised(st.sig, axi))
        jkey = (u.mode, u.fix_v)
        J, J_dt = self.J.get(jkey, (None, None))
        fresh = J is None or abs(math.log(dt / J_dt)) > math.log(1.5)
        if J is None:
            J = np.zeros((u.n, u.n))
        status, z, out, its, res, J, substeps, n_eval, n_jac = ss.newton(
            self.k, sv, us, u.rows, dt, strain_scale, u.z(x0), J, fresh, self.tol)
        self.n_eval += n_eval
        self.n_jac += n_jac
        if status == ss.CONVERGED:
            self.J[jkey] = (J, dt)
            return ss.x_of_z(us, z), out, its, res, False
        if status != ss.NOT_CONVERGED:
            return None
        self.J.pop(jkey, None)

        def F(z):
            """(kernel output, residuals) at z, or (None, None) outside the model's domain."""
            self.n_eval += 1
            ok, r, out = ss.evaluate(self.k, sv, us, u.rows, dt, strain_scale, substeps, z)
            return (out, r) if ok else (None, None)

        z0 = z if np.all(np.isfinite(z)) else u.z(x0)
        return self._fallback(F, u, us, z0, dJ)

    def _fallback(self, F, u: _Unknowns, us: tuple, z0, dJ: float):
        self.n_fallback += 1
        if u.n == 1:
            z = self._bracketed(F, z0[0], u, dJ)
        else:
            from scipy.optimize import root  # rare: only when Newton failed

            def G(z):
                r = F(z)[1]
                return np.full(u.n, 1e6) if r is None else r

            z = root(G, z0, method="hybr", options={"xtol": 1e-13}).x
        if z is None:
            return None
        z = np.atleast_1d(np.asarray(z, dtype=float))
        out, r = F(z)
        if r is not None and np.max(np.abs(r)) <= 10.0 * self.tol:
            return ss.x_of_z(us, z), out, 0, float(np.max(np.abs(r))), True
        return None

    def _bracketed(self, F, z0: float, u: _Unknowns, dJ: float):
        """One unknown: bracket a sign change of the residual around z0 (steps growing by 2
        from the FD scale) and close it by the Illinois method; robust to the kink of the
        collisional law at e = e_c. None when no bracket is found."""
        def r(z):
            res = F(np.array([z]))[1]
            return None if res is None else float(res[0])

        r0 = r(z0)
        if r0 is None:
            return None
        step = ss.fd_steps(u.mode, np.array([z0]), max(dJ, 1e-9))[0] * 10.0
        a, ra, b, rb = z0, r0, None, None
        for _ in range(60):
            for zt in (z0 + step, z0 - step):
                rt = r(zt)
                if rt is not None and rt * r0 <= 0.0:
                    b, rb = zt, rt
                    break
            if b is not None:
                break
            step *= 2.0
        if b is None:
            return None
        side = 0
        for _ in range(200):
            if abs(rb) <= self.tol:
                return b
            if abs(ra) <= self.tol:
                return a
            if abs(b - a) <= 1e-15 * max(abs(a), abs(b)):
                return None
            zm = b - rb * (b - a) / (rb - ra)
            rm = r(zm)
            if rm is None:
                zm = 0.5 * (a + b)
                rm = r(zm)
                if rm is None:
                    return None
            if rm * rb < 0.0:
                a, ra = b, rb
                side = 0
            else:
                ra = 0.5 * ra if side == 1 else ra
                side = 1
            b, rb = zm, rm
        return b


# --- the run loop ---------------------------------------------------------------------------


@dataclass(frozen=True)
class _Limits:
    """Largest change per step, times refine: deviatoric strain dJ_max and dJ_rel J_e (plus
    floor), void ratio, relative quasi-static stress, ln r_c, relative T (above T_floor)."""

    dJ_max: float = 2e-3
    dJ_rel: float = 0.05
    de: float = 2e-4
    dsig_rel: float = 0.03
    dlnrc: float = 0.03
    dT_rel: float = 0.1
    knot_fraction: float = 0.02  # dt <= this fraction of the time between kinks of J_e-dot
    qs_share: float = 0.1  # see `_changes`
    sig_floor: float = 1e-3  # see `_changes`: of the run's initial stress norm


def _changes(a: mdl.State, b: mdl.State, dJ: float, J_e: float, T_floor: float, lim: _Limits, refine: float,
             sig_floor: float):
    """Ratios (change made by the step a -> b) / (allowed change). The quasi-static stress and
    r_c are weighed by the quasi-static share of the stress (at least lim.qs_share): once
    liquefied, their relative changes no longer matter to the response. The stress change is
    relative to at least sig_floor [Pa]: a stress sliding to the vertex of Eq. 15 with no
    collisional part to carry the load (constant volume, a loose state) would otherwise need
    ever smaller steps to shed its last pascals."""
    n_qs, n = _norm(a.sig_qs), _norm(a.sig)
    ds = _norm(b.sig_qs - a.sig_qs) / max(n_qs, lim.qs_share * n, sig_floor)
    w = min(1.0, n_qs / (lim.qs_share * n))
    return (
        dJ / (lim.dJ_max * refine),
        dJ / (lim.dJ_rel * refine * max(J_e, 1e-4)),
        abs(b.e - a.e) / (lim.de * refine),
        ds / (lim.dsig_rel * refine),
        w * abs(math.log(b.r_c / a.r_c)) / (lim.dlnrc * refine),
        abs(b.T - a.T) / (lim.dT_rel * refine * (max(a.T, b.T) + T_floor)),
    )


def _norm(a) -> float:
    return math.sqrt(float(np.vdot(a, a)))


def _J(x) -> float:
    """Norm of the deviator of principal values x (3,)."""
    m = (x[0] + x[1] + x[2]) / 3.0
    return math.sqrt((x[0] - m) ** 2 + (x[1] - m) ** 2 + (x[2] - m) ** 2)


class _Point(NamedTuple):
    """A State's values without its checks, eps and D as principal values (3,): the run
    loop's per-step record (the final one becomes a State)."""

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
    D: np.ndarray

    @property
    def sig(self) -> np.ndarray:
        return self.sig_qs + self.sig_col  # Eq. 1


def run(params: Params, state: mdl.State, program: RateProgram, control: Control, *, Je_end: float = math.inf,
        t_end: float = math.inf, refine: float = 1.0, stol: float = 1e-4, lode_deg: float = 0.0, loading=None,
        max_steps: int = 20000, trace=None) -> Result:
    """Integrate from `state` (its t is the program's t = 0) until J_e >= Je_end or
    t >= t_end. refine scales every step limit; stol is the quasi-static substeps' local
    error (scaled by refine too). lode_deg is the target used to start the first step's
    strain direction and to report alpha errors. Stops early, with the Result's stop_reason,
    where the steps collapse at a loss of uniqueness (`uniqueness`); raises RuntimeError when a
    step cannot be solved otherwise. trace: a list to which every step's figures are appended (diagnostics)."""
    if not (math.isfinite(Je_end) or math.isfinite(t_end)):
        raise ValueError("give Je_end or t_end")
    wall = time.perf_counter()
    lim = _Limits()
    solver = _Solver(params, stol * refine)
    alpha_t = lode_deg * DEG
    t0_state = state.t
    # first guess: deviatoric along the target Lode angle (x major)
    direction = np.array([math.cos(alpha_t), math.cos(alpha_t - 2 * math.pi / 3), math.cos(alpha_t + 2 * math.pi / 3)])
    direction *= math.sqrt(2.0 / 3.0)
    moved, v_rate = [], 0.0  # (x/dJ, dt) of the last two moving steps; volumetric rate [1/s]
    rate_max = max(r for _, r in program.knots)
    T_floor = (1e-3 * params.micro.d * max(rate_max, 1e-3)) ** 2
    sig_floor = lim.sig_floor * _norm(state.sig_qs + state.sig_col)
    knots = [k for k, _ in program.knots[1:]]
    span = min([b - a for a, b in zip([0.0] + knots, knots)] or [math.inf])
    dt = min(span * lim.knot_fraction * refine, 1e-4 * refine / max(rate_max, 1e-6))
    dt_min = 1e-4 * dt  # steps collapsing below this: the path is not integrable here, fail fast
    states, recs = [state], []  # recs: (dt, dJ programmed, dJ achieved, iterations, residual, fallback)
    rejected, stop_reason = 0, ""
    scale_strain = 1e-9
    state = _Point(state.t, np.diag(state.eps).copy(), state.sig_qs, state.sig_col, state.chi, state.r_c,
                   state.eps_pl, state.e, state.T, state.f_r, np.diag(state.D).copy())
    states[0] = state
    eps = state.eps
    while True:
        t = state.t - t0_state
        J_e = _J(eps)
        if J_e >= Je_end * (1.0 - 1e-9) or t >= t_end * (1.0 - 1e-12):
            break
        if len(recs) >= max_steps:
            raise RuntimeError(f"more than {max_steps} steps at t = {t:g} s")
        if knots and t < knots[-1]:
            dt = min(dt, span * lim.knot_fraction * refine)  # resolve the ramp of Eq. 37/38
        dt = min(dt, program.next_knot(t) - t, t_end - t)
        r_now = program.rate(t)
        if math.isfinite(Je_end) and r_now > 0.0:
            dt = min(dt, max((Je_end - J_e) / r_now * (1.0 + 1e-6), 1e-12))
        dJ = program.increment(t, t + dt)
        cons = control.moving if dJ > 0.0 else control.rest
        if dJ > 0.0:
            scale_strain = dJ
        if moved and dJ > 0.0:  # x/dJ extrapolated linearly in t from the last two steps' midpoints
            (q0, dt0), (q1, dt1) = moved if len(moved) == 2 else (moved[0], moved[0])
            x0 = (q1 + (q1 - q0) * (dt1 + dt) / (dt0 + dt1)) * dJ
        elif dJ > 0.0:
            x0 = direction * dJ
        else:  # at rest: the last step's volumetric rate
            x0 = np.full(3, v_rate * dt / 3.0)
        if dt < dt_min and dt < program.next_knot(t) - t and dt < t_end - t and \
                not (math.isfinite(Je_end) and r_now > 0.0 and dt * r_now >= Je_end - J_e):
            stop_reason = uniqueness.stop_reason(params, state, t)
            if stop_reason:
                break
            raise RuntimeError(f"steps collapsed to dt = {dt:.2g} s at t = {t:g} s (J_e = {J_e:g}, e = {state.e:.5f}, "
                               f"r_c = {state.r_c:.3g} Pa)")
        sol = solver.solve(state, x0, dt, cons, dJ, scale_strain)
        if sol is None:
            rejected += 1
            dt *= 0.25
            if dt < 1e-15:
                raise RuntimeError(f"step not solvable at t = {t:g} s (J_e = {J_e:g})")
            continue
        x, out, its, res, fb = sol
        s1, c1, rc1, p1, e1, T1, fr, sc = out[:8]
        new = _Point(state.t + dt, None, s1, sc, c1, rc1, p1, e1, T1, fr, x / dt)
        dJ_x = _J(x)
        ratios = _changes(state, new, dJ_x, J_e, T_floor, lim, refine, sig_floor)
        ratio = max(ratios)
        if ratio > 2.0 and dt > 1e-14:
            if trace is not None:
                trace.append(("rej", dt, ratio, ratios))
            rejected += 1
            dt *= max(0.5 / ratio, 0.1)
            continue
        eps = eps + x
        new = new._replace(eps=eps)
        recs.append((dt, dJ, dJ_x, its, res, fb))
        states.append(new)
        if trace is not None:  # (t, dt, J_e, e, r_c, T, ratio, iterations, limiting change, substeps)
            trace.append((t, dt, J_e, new.e, new.r_c, new.T, ratio, its, int(np.argmax(ratios)), out[8][1].size))
        state = new
        v_rate = float(np.sum(x)) / dt
        if dJ > 0.0:
            moved = (moved + [(x / dJ, dt)])[-2:]
        dt *= min(2.0, max(0.3, 0.9 / max(ratio, 1e-12)))
    tb = table(params, states, t0_state)
    steps = _steps(tb, recs, control, alpha_t)
    stats = {
        "steps": len(recs), "rejected": rejected, "newton_iterations": int(steps.iterations.sum()),
        "max_iterations": int(steps.iterations.max()) if recs else 0,
        "max_residual": float(steps.residual.max()) if recs else 0.0,
        "jacobians": solver.n_jac, "fallbacks": solver.n_fallback, "evaluations": solver.n_eval,
        "wall_time": time.perf_counter() - wall,
    }
    final = mdl.State(**{**state._asdict(), "eps": np.diag(state.eps), "D": np.diag(state.D)})
    return Result(table=tb, final=final, loading=loading, steps=steps, stats=stats, stop_reason=stop_reason)


def _steps(tb: dict, recs, control: Control, alpha_t: float) -> Steps:
    """The per-step control record from a run's table and its `recs`."""
    dt, dJ, dJ_x, its, res, fb = (np.array(c, dtype=float).reshape(-1) for c in (zip(*recs) if recs else [()] * 6))
    I1_t = control.moving[0].I1 if isinstance(control.moving[0], MeanStress) else None
    sx, sy, sz = (tb[c][1:] for c in ("sig_x", "sig_y", "sig_z"))
    I1 = sx + sy + sz
    alpha = np.arctan2(SQRT3 * (sy - sz), 2 * sx - sy - sz)
    return Steps(t=tb["t"][:-1], dt=dt, Je_dot=dJ_x / dt, Je_dot_program=dJ / dt,
                 I1_err=np.abs(I1 - I1_t) / I1_t if I1_t else np.full(dt.size, np.nan),
                 alpha_err_deg=np.where(tb["J_s"][1:] > 1e-6 * np.abs(I1), np.abs(alpha - alpha_t) / DEG, np.nan),
                 tr_eps=tb["eps_x"][1:] + tb["eps_y"][1:] + tb["eps_z"][1:], iterations=its, residual=res,
                 fallback=fb)


def table(params: Params, states, t0: float = 0.0) -> dict:
    """The DESIGN-schema columns (model ones included) of the run loop's _Points."""
    sqs_t = np.array([s.sig_qs for s in states])
    sqs, scol, chi = (np.array([getattr(s, n) for s in states])[:, [0, 1, 2], [0, 1, 2]] for n in ("sig_qs", "sig_col", "chi"))
    eps, D = np.array([s.eps for s in states]), np.array([s.D for s in states])
    sig = sqs + scol  # Eq. 1
    t = np.array([s.t for s in states]) - t0
    I1 = sig.sum(axis=1)
    dev = sig - I1[:, None] / 3.0
    J_s = np.linalg.norm(dev, axis=1)
    J_e = np.linalg.norm(eps - eps.mean(axis=1)[:, None], axis=1)
    Je_dot = np.linalg.norm(D - D.mean(axis=1)[:, None], axis=1)
    alpha = np.degrees(np.arctan2(SQRT3 * (sig[:, 1] - sig[:, 2]), 2 * sig[:, 0] - sig[:, 1] - sig[:, 2]))
    rho = params.micro.rho_p
    e = np.array([s.e for s in states])
    T = np.array([s.T for s in states])
    E_f_k = 1.5 * rho * T / (1.0 + e)  # Eq. 7
    E_f_el = E_f_k * np.array([s.f_r for s in states])  # Eq. 8
    E_qs_el = law.elastic_energy(sqs_t, params)
    cols = {
        "t": t, "eps_x": eps[:, 0], "eps_y": eps[:, 1], "eps_z": eps[:, 2],
        "sig_x": sig[:, 0], "sig_y": sig[:, 1], "sig_z": sig[:, 2],
        "I1": I1, "J_s": J_s, "J_e": J_e, "Je_dot": Je_dot, "alpha_sigma": alpha,
        "eta": 3.0 * math.sqrt(1.5) * J_s / I1, "e": e, "T": T,
        "chi_xx": chi[:, 0], "chi_yy": chi[:, 1], "chi_zz": chi[:, 2],
        "E_el": E_qs_el + E_f_el, "E_kf": E_f_k,
        "sigqs_x": sqs[:, 0], "sigqs_y": sqs[:, 1], "sigqs_z": sqs[:, 2],
        "sigcol_x": scol[:, 0], "sigcol_y": scol[:, 1], "sigcol_z": scol[:, 2],
        "r_c": np.array([s.r_c for s in states]), "E_qs_el": E_qs_el, "E_f_el": E_f_el, "E_f_k": E_f_k,
    }
    return cols


# --- the paper's tests ------------------------------------------------------------------------


def run_heating(params: Params, e0: float, I1: float, lode_deg: float, control: str, Je_dot_f: float,
                accel: float, Je_end: float, *, refine: float = 1.0, T0: float = 0.0) -> Result:
    """A heating test (Table 4, Eq. 37) from the isotropic state (`model.initial_state`);
    I1 [Pa], lode_deg [deg], control "drained" | "constant_volume", Je_dot_f [1/s],
    accel [1/s^2], up to J_e = Je_end."""
    h = Heating(e0, I1, lode_deg, control, Je_dot_f, accel, Je_end)
    st = mdl.initial_state(params, e0, I1, T0)
    return run(params, st, RateProgram.heating(Je_dot_f, accel), h.control_spec(), Je_end=Je_end,
               refine=refine, lode_deg=lode_deg, loading=h)


def run_cooling(params: Params, start: Result, decel: float, rest_time: float, *, Je_dot_0: float | None = None,
                refine: float = 1.0) -> Result:
    """A cooling test (Table 5, Eq. 38) from the final state of the heating Result `start`:
    J_e-dot from Je_dot_0 (default the heating's Je_dot_f) down to 0 at decel [1/s^2], then
    rest_time [s] at rest. The table's t restarts at 0; strains continue."""
    if not isinstance(start.loading, Heating):
        raise ValueError("a cooling test starts from a heating test's Result")
    c = Cooling(start.loading, decel, rest_time, Je_dot_0)
    h = c.heating
    st = replace(start.final, t=0.0)
    return run(params, st, RateProgram.cooling(c.Je_dot_0, decel), h.control_spec(), t_end=c.t1 + rest_time,
               refine=refine, lode_deg=h.lode_deg, loading=c)

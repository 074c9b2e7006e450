"""One step of a principal element test under mixed control (the constraints of
`constitutive.loading`): the reduced unknowns of the step and their solution.

A step is solved by Newton's method on the constraints' residuals with a forward-difference
Jacobian, reused between steps and updated by Broyden's rule, compiled together with the
model's step kernel (`step_solver`); if Newton fails, a bracketed secant (one unknown) or
scipy's hybrid method is tried (the driver then cuts the step when that fails too). The
quasi-static substeps of the first evaluation of a step are reused by its other evaluations,
so the residual is smooth.
"""
from __future__ import annotations

import math

import numpy as np

from constitutive import model as mdl
from constitutive import step_solver as ss
from constitutive.loading import DeviatoricRate, EqualStrain, Isochoric, LodeAngle
from constitutive.params import Params
from constitutive.tensors import SQRT2_3, SQRT3

#: the strain directions that keep a state symmetric about the axisymmetric Lode angles,
#: with the pair of principal components they keep equal: 0 (compression, y = z) and 60 deg
#: (extension, x = y)
AXI = ((0.0, (1, 2), SQRT2_3 * np.array([1.0, -0.5, -0.5])),
        (math.pi / 3.0, (0, 1), SQRT2_3 * np.array([0.5, 0.5, -1.0])))


def axisymmetric(cons, st: mdl.State):
    """The index in AXI of the phase's Lode angle when it is 0 or 60 deg and `st` is
    symmetric about it (the pair's principal components of sigma_qs, sigma_col, chi and
    eps_pl equal within round-off, 1e-12 relative), else None. The Lode constraint then holds
    by symmetry along AXI's direction: fixing it (rather than solving for the strain Lode
    angle b) and the state's symmetry (`symmetrised`) keeps the response symmetric where
    it is unstable (the quasi-static update amplifies a y-z asymmetry of 1e-13 in the strain
    increment to ~1 Pa in one step, which a finite-difference step in b cannot resolve)."""
    alpha = next((c.alpha for c in cons if isinstance(c, LodeAngle)), None)
    for n, (a, (i, j), _) in enumerate(AXI):
        if alpha is not None and abs(alpha - a) < 1e-12:
            near = all(abs(m[i, i] - m[j, j]) <= 1e-12 * max(abs(m[i, i]), abs(m[j, j]))
                       for m in (st.sig_qs, st.sig_col, st.chi, st.eps_pl))
            return n if near else None
    return None


def symmetrised(m, axi: int | None) -> np.ndarray:
    """A copy of the 3x3 m with the pair of AXI[axi] set to its mean (m itself copied when
    axi is None): the round-off asymmetry of the last step (e.g. of the pivoting in
    the quasi-static backward-Euler solve) removed."""
    m = np.array(m)
    if axi is not None:
        i, j = AXI[axi][1]
        m[i, i] = m[j, j] = 0.5 * (m[i, i] + m[j, j])
    return m


class Unknowns:
    """The unknowns z of a step and their map to the principal strain increments x
    (`step_solver.x_of_z`).

    When the phase prescribes J_e-dot (DeviatoricRate) and the step moves (dJ > 0),
    x = (v/3)(1, 1, 1) + dJ d(b) with d(b) the unit deviatoric direction at the strain Lode
    angle b: DeviatoricRate then holds exactly and z = (v, b); Isochoric fixes v = 0 exactly
    (z = (b,)); on an axisymmetric state (`axisymmetric`, index axi) d is fixed and so is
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
        self.d = AXI[axi][2] if self.mode == ss.AXI else np.zeros(3)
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


class Solver:
    """Newton with backtracking on the constraints of a step (`step_solver.newton`, compiled),
    in the reduced unknowns of `Unknowns`, with the Jacobian reused between steps (Broyden
    updates; a fresh one when dt changed by more than a factor 1.5); iterates outside the
    model's domain (e.g. e <= e_rcp) count as failed trials and are backtracked. Falls back to
    a bracketed secant (one unknown) or scipy's hybrid method."""

    def __init__(self, params: Params, stol: float):
        self.k = mdl.model_consts(params, stol=stol)
        self.unknowns = {}  # (constraints, moving, axi) -> Unknowns
        self.J = {}  # (mode, fix_v) -> (Jacobian, dt)
        self.n_jac = 0
        self.n_fallback = 0
        self.n_eval = 0
        self.tol = 1e-9

    def solve(self, st: mdl.State, x0, dt: float, cons, dJ: float, strain_scale: float):
        """(x, kernel output, iterations, residual, fallback) or None if unsolved."""
        key = (cons, dJ > 0.0, axisymmetric(cons, st))
        u = self.unknowns.get(key)
        if u is None:
            u = self.unknowns[key] = Unknowns(*key)
        us = u.spec(dJ)
        axi = key[2]  # writable copies: one compiled signature for all calls
        sv = (symmetrised(st.sig_qs, axi), symmetrised(st.chi, axi), st.r_c, symmetrised(st.eps_pl, axi), st.e,
              st.T, symmetrised(st.sig, axi))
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

    def _fallback(self, F, u: Unknowns, us: tuple, z0, dJ: float):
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

    def _bracketed(self, F, z0: float, u: Unknowns, dJ: float):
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

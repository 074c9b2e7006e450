"""One step of a principal element test under mixed control (the constraints of
`constitutive.loading`): the reduced unknowns of the step, and its solution when Newton fails.

A step is solved by Newton's method on the constraints' residuals with a forward-difference
Jacobian, reused between steps and updated by Broyden's rule, compiled together with the
model's step kernel and the run loop (`step_solver`, `step_loop`); if Newton fails, a bracketed
secant (one unknown) or scipy's hybrid method is tried here (`Fallback`; the run loop then cuts
the step when that fails too). The quasi-static substeps of the first evaluation of a step are
reused by its other evaluations, so the residual is smooth.
"""
from __future__ import annotations

import functools
import math

import numpy as np

from constitutive import model as mdl
from constitutive import step_solver as ss
from constitutive.loading import Control, DeviatoricRate, EqualStrain, Isochoric, LodeAngle
from constitutive.tensors import SQRT2_3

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
    angle b) and the state's symmetry (`step_loop.symmetrised`) keeps the response symmetric where
    it is unstable (the quasi-static update amplifies a y-z asymmetry of 1e-13 in the strain
    increment to ~1 Pa in one step, which a finite-difference step in b cannot resolve)."""
    alpha = lode_target(cons)
    if alpha is None:
        return None
    for n, (a, (i, j), _) in enumerate(AXI):
        if abs(alpha - a) < 1e-12:
            for m in (st.sig_qs, st.sig_col, st.chi, st.eps_pl):
                mi, mj = float(m[i, i]), float(m[j, j])
                if not abs(mi - mj) <= 1e-12 * max(abs(mi), abs(mj)):
                    return None
            return n
    return None


@functools.lru_cache(maxsize=64)
def lode_target(cons) -> float | None:
    """The Lode angle [rad] a phase's constraints prescribe (its LodeAngle), None if none."""
    return next((c.alpha for c in cons if isinstance(c, LodeAngle)), None)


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



def phase_table(control: Control, st: mdl.State):
    """The unknowns of both phases of `control` from the state st, for `step_loop.run_steps`:
    (phases (2, 7), rows (2, 3, 4)), row 0 moving (dJ > 0), 1 at rest; the axisymmetric index of a
    phase is that of `axisymmetric` at st (-1: none): the steps keep the state symmetric
    (`step_loop.symmetrised`), so a phase that starts axisymmetric stays so."""
    phases, rows = np.zeros((2, 7)), np.zeros((2, 3, 4))
    for p, (cons, moving) in enumerate(((control.moving, True), (control.rest, False))):
        axi = axisymmetric(cons, st)
        u = Unknowns(cons, moving, axi)
        phases[p] = (u.mode, u.fix_v, u.n, -1 if axi is None else axi, *u.d)
        rows[p, :u.n] = u.rows
    return phases, rows


class Fallback:
    """A step Newton did not solve (`step_loop.run_steps`' FALLBACK): a bracketed secant (one
    unknown) or scipy's hybrid method on the residuals of the step kernel at the unknowns z,
    replaying the substeps of the step's first evaluation; `evaluations` counts them."""

    def __init__(self, k, tol: float):
        self.k, self.tol, self.evaluations = k, tol, 0

    def solve(self, sv, us, cons, dt: float, strain_scale: float, substeps, z0):
        """The unknowns z that solve the step within 10 tol, or None."""
        def F(z):
            """The residuals at z, or None outside the model's domain."""
            self.evaluations += 1
            ok, r, _ = ss.evaluate(self.k, sv, us, cons, dt, strain_scale, substeps, z)
            return r if ok else None

        n = z0.size
        if n == 1:
            z = self._bracketed(F, z0[0], us[0], us[2])
        else:
            from scipy.optimize import root  # rare: only when Newton failed

            def G(z):
                r = F(z)
                return np.full(n, 1e6) if r is None else r

            z = root(G, z0, method="hybr", options={"xtol": 1e-13}).x
        if z is None:
            return None
        z = np.atleast_1d(np.asarray(z, dtype=float))
        r = F(z)
        return z if r is not None and np.max(np.abs(r)) <= 10.0 * self.tol else None

    def _bracketed(self, F, z0: float, mode: int, dJ: float):
        """One unknown: bracket a sign change of the residual around z0 (steps growing by 2
        from the FD scale) and close it by the Illinois method; robust to the kink of the
        collisional law at e = e_c. None when no bracket is found."""
        def r(z):
            res = F(np.array([z]))
            return None if res is None else float(res[0])

        r0 = r(z0)
        if r0 is None:
            return None
        step = ss.fd_steps(mode, np.array([z0]), max(dJ, 1e-9))[0] * 10.0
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

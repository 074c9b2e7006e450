"""The solve of one element-test step, compiled (numba): Newton's method with backtracking on
the constraints of a principal step (`constitutive.driver`), in its reduced unknowns z,
calling the model's step kernel (`model.step_kernel`) directly.

Constraints are rows (kind, a, b, c) of a float array, residuals of the principal strain
increments x [-] and the end-of-step total stress s [Pa] (the driver's classes build them):

    STRESS       (s[a] - b) / c                    a stress component b [Pa], scale c [Pa]
    STRAIN_RATE  (x[a] - b dt) / strain_scale      a strain rate b [1/s]
    MEAN_STRESS  (s_x + s_y + s_z - a) / a         I1 = a [Pa]
    LODE         (sqrt3 (s_y - s_z) cos a - (2 s_x - s_y - s_z) sin a) / b
                                                   Lode angle a [rad], scale b [Pa]
    DEV_RATE     (|dev x| - dJ) / dJ               J_e-dot of Eq. 37/38 over the step
    ISOCHORIC    (x_x + x_y + x_z) / strain_scale  constant volume
    EQUAL        (x[a] - x[b]) / strain_scale      equal strain increments

Unknowns u = (mode, fix_v, dJ, d): FREE z = x; DEV x = (v/3)(1, 1, 1) + dJ d(b), z = (v, b)
with d(b) the unit deviatoric direction at the strain Lode angle b [rad] (z = (b,) when fix_v:
v = 0); AXI x = (v/3)(1, 1, 1) + dJ d with the given axisymmetric unit direction d (3,),
z = (v,) (nothing when fix_v); ISO x = (v/3)(1, 1, 1), z = (v,) (nothing when fix_v).
"""
from __future__ import annotations

import math

import numpy as np

from constitutive.integrator import no_substeps
from constitutive.jit import njit
from constitutive.kernels import lin_solve
from constitutive.model import step_kernel

STRESS, STRAIN_RATE, MEAN_STRESS, LODE, DEV_RATE, ISOCHORIC, EQUAL = range(7)
FREE, DEV, AXI, ISO = range(4)
#: Newton's outcome: converged; base point outside the model's domain; no Jacobian there;
#: not converged (the driver's fallbacks take over)
CONVERGED, NO_BASE, NO_JACOBIAN, NOT_CONVERGED = range(4)

_SQRT3 = math.sqrt(3.0)
_SQRT2_3 = math.sqrt(2.0 / 3.0)
_TWO_PI_3 = 2.0 * math.pi / 3.0


@njit(cache=True)
def x_of_z(u, z):
    """Principal strain increments x [-] of the unknowns z (module docstring)."""
    mode, fix_v, dJ, d = u
    x = np.empty(3)
    if mode == FREE:
        x[:] = z
        return x
    v = 0.0 if fix_v else z[0]
    x[:] = v / 3.0
    if mode == DEV:
        b = z[z.size - 1]
        x[0] += dJ * (_SQRT2_3 * math.cos(b))
        x[1] += dJ * (_SQRT2_3 * math.cos(b - _TWO_PI_3))
        x[2] += dJ * (_SQRT2_3 * math.cos(b + _TWO_PI_3))
    elif mode == AXI:
        for i in range(3):
            x[i] += dJ * d[i]
    return x


@njit(cache=True)
def _residual(c, x, s, dt, dJ, strain_scale):
    """The residual of constraint row c (module docstring)."""
    kind, a, b = int(c[0]), c[1], c[2]
    if kind == STRESS:
        return (s[int(a)] - b) / c[3]
    if kind == STRAIN_RATE:
        return (x[int(a)] - b * dt) / strain_scale
    if kind == MEAN_STRESS:
        return (s[0] + s[1] + s[2] - a) / a
    if kind == LODE:
        return (_SQRT3 * (s[1] - s[2]) * math.cos(a) - (2.0 * s[0] - s[1] - s[2]) * math.sin(a)) / b
    if kind == DEV_RATE:
        m = (x[0] + x[1] + x[2]) / 3.0
        return (math.sqrt((x[0] - m) ** 2 + (x[1] - m) ** 2 + (x[2] - m) ** 2) - dJ) / dJ
    if kind == ISOCHORIC:
        return (x[0] + x[1] + x[2]) / strain_scale
    return (x[int(a)] - x[int(b)]) / strain_scale  # EQUAL


@njit(cache=True)
def _no_out():
    """A placeholder of `model.step_kernel`'s output type (for evaluations that failed)."""
    z = np.zeros((3, 3))
    return z, z.copy(), 1.0, z.copy(), 0.0, 0.0, 0.0, z.copy(), no_substeps(), False, 0


@njit(cache=True)
def evaluate(k, st, u, cons, dt, strain_scale, substeps, z):
    """(ok, residuals, kernel output) of the step to the unknowns z from the state
    st = (sig_qs, chi, r_c, eps_pl, e, T, sig) over dt [s], replaying the quasi-static substep
    record `substeps` (`integrator.update_qs`; empty: adaptive); ok is False outside the model's
    domain (the kernel raised, or its stress update did not end on f = 0, or the stress or T
    is not finite)."""
    x = x_of_z(u, z)
    dJ = u[2]
    deps = np.zeros((3, 3))
    for i in range(3):
        deps[i, i] = x[i]
    r = np.empty(cons.shape[0])
    try:
        out = step_kernel(k, st[0], st[1], st[2], st[3], st[4], st[5], st[6], deps, dt, substeps)
    except Exception:
        return False, r, _no_out()
    s = np.empty(3)
    for i in range(3):
        s[i] = out[0][i, i] + out[7][i, i]  # Eq. 1
    if not (out[9] and np.all(np.isfinite(s)) and math.isfinite(out[5])):
        return False, r, out
    for c in range(cons.shape[0]):
        r[c] = _residual(cons[c], x, s, dt, dJ, strain_scale)
    return True, r, out


@njit(cache=True)
def _norm(r):
    return math.sqrt(np.sum(r * r))


@njit(cache=True)
def _matvec(A, v):
    o = np.zeros(v.size)
    for i in range(v.size):
        for j in range(v.size):
            o[i] += A[i, j] * v[j]
    return o


@njit(cache=True)
def fd_steps(mode, z, strain_scale):
    """Finite-difference steps per unknown: strains relative to the step's strain scale,
    the strain Lode angle (DEV's last unknown) 1e-7 rad."""
    h = np.empty(z.size)
    for i in range(z.size):
        h[i] = 1e-7 if (mode == DEV and i == z.size - 1) else 1e-7 * max(abs(z[i]), strain_scale)
    return h


@njit(cache=True)
def _jacobian(k, st, u, cons, dt, strain_scale, substeps, z, r, h):
    """(ok, forward-difference Jacobian dr/dz, evaluations made); a column whose forward point
    lies outside the model's domain is taken backwards."""
    n = z.size
    J = np.empty((n, n))
    n_eval = 0
    for j in range(n):
        zp = z.copy()
        zp[j] += h[j]
        hj = h[j]
        ok, rp, _ = evaluate(k, st, u, cons, dt, strain_scale, substeps, zp)
        n_eval += 1
        if not ok:
            zp[j] -= 2.0 * h[j]
            hj = -h[j]
            ok, rp, _ = evaluate(k, st, u, cons, dt, strain_scale, substeps, zp)
            n_eval += 1
            if not ok:
                return False, J, n_eval
        J[:, j] = (rp - r) / hj
    return True, J, n_eval


@njit(cache=True)
def newton(k, st, u, cons, dt, strain_scale, z, J, fresh_jacobian, tol):
    """Newton's method on the constraints `cons` in the unknowns z from the given start, with
    the Jacobian J from an earlier step and Broyden's update after every iteration; a fresh
    forward-difference Jacobian first when fresh_jacobian, and whenever a full step along an
    old one does not decrease |r|; along a fresh one, backtracking (halving down to 1/64,
    sufficient decrease 1e-4). The first evaluation's quasi-static substeps are reused by all
    others (a smooth residual), except for a zero increment (whose layout is empty).

    Returns (outcome, z, kernel output at z, iterations, max |residual|, J, substeps of the
    first evaluation, evaluations, Jacobians)."""
    ok, r, out = evaluate(k, st, u, cons, dt, strain_scale, no_substeps(), z)
    n_eval, n_jac = 1, 0
    if not ok:
        return NO_BASE, z, out, 0, 0.0, J, no_substeps(), n_eval, n_jac
    substeps = out[8] if np.any(x_of_z(u, z) != 0.0) else no_substeps()
    if z.size == 0:
        return CONVERGED, z, out, 0, 0.0, J, substeps, n_eval, n_jac
    h = fd_steps(u[0], z, strain_scale)
    fresh = fresh_jacobian
    if fresh:
        ok, J, ne = _jacobian(k, st, u, cons, dt, strain_scale, substeps, z, r, h)
        n_eval += ne
        n_jac += ok
        if not ok:
            return NO_JACOBIAN, z, out, 0, 0.0, J, substeps, n_eval, n_jac
    zn, r_n, out_n = z, r, out
    for it in range(1, 25):
        res = np.max(np.abs(r))
        if res <= tol:
            return CONVERGED, z, out, it - 1, res, J, substeps, n_eval, n_jac
        solved, dz = lin_solve(J, -r)
        nr, lam, accepted = _norm(r), 1.0, False
        while solved and lam > 1.0 / 64.0:
            zn = z + lam * dz
            ok, r_n, out_n = evaluate(k, st, u, cons, dt, strain_scale, substeps, zn)
            n_eval += 1
            if ok and _norm(r_n) < (1.0 - 1e-4 * lam) * nr:
                accepted = True
                break
            if not fresh:
                break  # a Jacobian of earlier steps: refresh it rather than backtrack along it
            lam *= 0.5
        if not accepted:
            if fresh:
                break
            ok, J, ne = _jacobian(k, st, u, cons, dt, strain_scale, substeps, z, r, h)
            n_eval += ne
            n_jac += ok
            fresh = True
            if not ok:
                break
            continue
        sz = zn - z
        J = J + np.outer(r_n - r - _matvec(J, sz), sz) / np.sum(sz * sz)  # Broyden
        z, out, r, fresh = zn, out_n, r_n, False
    return NOT_CONVERGED, z, out, 0, 0.0, J, substeps, n_eval, n_jac

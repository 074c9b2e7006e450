"""Small compiled kernels on 3x3 tensors (numpy arrays, any unit) and a dense linear solve.

Explicit loops rather than array expressions: numba compiles them much faster. No kernel
here needs BLAS or LAPACK (`lin_solve` is hand-written: see `jit._set_up_numba`).
"""
from __future__ import annotations

import math

import numpy as np

from constitutive.jit import njit


@njit(cache=True)
def lin_to(o, a, x, b, y):
    """o = a x + b y of 3x3 tensors x, y (o may be x or y); returns o. The `*_to` kernels write
    into a given array: a new 3x3 array costs ~60 ns, more than the arithmetic of most kernels."""
    for i in range(3):
        for j in range(3):
            o[i, j] = a * x[i, j] + b * y[i, j]
    return o


@njit(cache=True)
def lin(a, x, b, y):
    """a x + b y of 3x3 tensors x, y (new array)."""
    return lin_to(np.empty((3, 3)), a, x, b, y)


@njit(cache=True)
def iso_to(o, x, c):
    """o = x + c I (o may be x); returns o."""
    for i in range(3):
        for j in range(3):
            o[i, j] = x[i, j]
    for i in range(3):
        o[i, i] += c
    return o


@njit(cache=True)
def iso(x, c):
    """x + c I (new array)."""
    return iso_to(np.empty((3, 3)), x, c)


@njit(cache=True)
def ddot(a, b):
    """a:b of 3x3 tensors."""
    s = 0.0
    for i in range(3):
        for j in range(3):
            s += a[i, j] * b[i, j]
    return s


@njit(cache=True)
def norm(a):
    """sqrt(a:a)."""
    return math.sqrt(ddot(a, a))


@njit(cache=True)
def trace(a):
    return a[0, 0] + a[1, 1] + a[2, 2]


@njit(cache=True)
def dev_to(o, a):
    """o = the deviator of a (o may be a); returns o."""
    return iso_to(o, a, -trace(a) / 3.0)


@njit(cache=True)
def dev(a):
    """Deviator of a 3x3 tensor (new array)."""
    return dev_to(np.empty((3, 3)), a)


@njit(cache=True)
def det(a):
    return (a[0, 0] * (a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1])
            - a[0, 1] * (a[1, 0] * a[2, 2] - a[1, 2] * a[2, 0])
            + a[0, 2] * (a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]))


@njit(cache=True)
def cof_to(o, aa, a):
    """o = d det(a) / d a for symmetric a: a.a - tr(a) a + (1/2)(tr^2 a - tr a.a) I
    (Cayley-Hamilton), aa (for a.a) and o neither of them a; returns o."""
    for i in range(3):
        for j in range(3):
            aa[i, j] = a[i, 0] * a[0, j] + a[i, 1] * a[1, j] + a[i, 2] * a[2, j]
    tr = trace(a)
    return iso_to(o, lin_to(o, 1.0, aa, -tr, a), 0.5 * (tr * tr - trace(aa)))


@njit(cache=True)
def cof(a):
    """`cof_to` into a new array."""
    return cof_to(np.empty((3, 3)), np.empty((3, 3)), a)


@njit(cache=True)
def normalised_to(o, a):
    """o = a / |a| (o may be a); returns o."""
    return lin_to(o, 1.0 / norm(a), a, 0.0, a)


@njit(cache=True)
def normalised(a):
    """a / |a| (new array)."""
    return normalised_to(np.empty((3, 3)), a)


@njit(cache=True)
def cos3_to(s, u):
    """cos 3 alpha of a deviator s: (3 sqrt 3 / 2) det s / J2^(3/2), J2 = s:s/2; 1 if s = 0.
    Evaluated on u = s/|s| (J2 = 1/2; u a scratch array): det s would underflow for
    |s| < 1e-100 (a liquefied quasi-static stress under constant volume falls that far)."""
    n = norm(s)
    if not n > 0.0:
        return 1.0
    c = 3.0 * math.sqrt(6.0) * det(lin_to(u, 1.0 / n, s, 0.0, s))  # (3 sqrt 3 / 2) det(u) / (1/2)^(3/2)
    return min(1.0, max(-1.0, c))


@njit(cache=True)
def cos3(s):
    """`cos3_to` with its own scratch array."""
    return cos3_to(s, np.empty((3, 3)))


@njit(cache=True)
def lode_lin(x0, x60, c3):
    """Value at cos 3 alpha = c3 of a quantity linear in cos 3 alpha, x0 at alpha = 0 and x60
    at pi/3 (Eqs. 12, 30, 33)."""
    return 0.5 * ((x0 + x60) + (x0 - x60) * c3)


@njit(cache=True)
def pack(a, v, off):
    """The six components of the symmetric 3x3 a into v[off:off + 6] (xx, yy, zz, xy, yz, xz)."""
    v[off], v[off + 1], v[off + 2] = a[0, 0], a[1, 1], a[2, 2]
    v[off + 3], v[off + 4], v[off + 5] = a[0, 1], a[1, 2], a[0, 2]


@njit(cache=True)
def unpack_to(a, v, off):
    """a = the symmetric 3x3 tensor of v[off:off + 6] (inverse of `pack`); returns a."""
    a[0, 0], a[1, 1], a[2, 2] = v[off], v[off + 1], v[off + 2]
    a[0, 1] = a[1, 0] = v[off + 3]
    a[1, 2] = a[2, 1] = v[off + 4]
    a[0, 2] = a[2, 0] = v[off + 5]
    return a


@njit(cache=True)
def unpack(v, off):
    """The symmetric 3x3 tensor of v[off:off + 6] (inverse of `pack`)."""
    return unpack_to(np.empty((3, 3)), v, off)


@njit(cache=True)
def pivot(M, p):
    """The row q >= p of the largest |M[q, p]|, the first of equal ones or the first NaN
    (np.argmax's choice, without its temporary arrays)."""
    q, best = p, abs(M[p, p])
    for i in range(p, M.shape[0]):
        v = abs(M[i, p])
        if v != v:
            return i
        if v > best:
            q, best = i, v
    return q


@njit(cache=True)
def lu_factor(A):
    """Gaussian elimination with partial pivoting of A, kept for `lu_solve`: (False, ...) when A
    is singular, else (True, M (upper triangle: U), F (the multipliers of each elimination
    step, in the row order of that step), the pivot row of each step)."""
    n = A.shape[0]
    M = A.copy()
    F = np.zeros((n, n))
    piv = np.empty(n, np.int64)
    for p in range(n):
        q = pivot(M, p)
        piv[p] = q
        if M[q, p] == 0.0:
            return False, M, F, piv
        if q != p:
            for j in range(n):
                M[p, j], M[q, j] = M[q, j], M[p, j]
        for i in range(p + 1, n):
            f = M[i, p] / M[p, p]
            F[i, p] = f
            for j in range(p, n):
                M[i, j] -= f * M[p, j]
    return True, M, F, piv


@njit(cache=True)
def lu_solve(M, F, piv, b):
    """x with A x = b from `lu_factor`'s elimination of A: the same operations on b, in the same
    order, as `lin_solve` (so the same x, bit for bit)."""
    n = b.size
    x = b.copy()
    for p in range(n):
        q = piv[p]
        if q != p:
            x[p], x[q] = x[q], x[p]
        for i in range(p + 1, n):
            x[i] -= F[i, p] * x[p]
    for i in range(n - 1, -1, -1):
        for j in range(i + 1, n):
            x[i] -= M[i, j] * x[j]
        x[i] /= M[i, i]
    return x


@njit(cache=True)
def lin_solve(A, b):
    """x with A x = b (Gaussian elimination with partial pivoting, as LAPACK's gesv);
    (False, x) when A is singular."""
    ok, M, F, piv = lu_factor(A)
    if not ok:
        return False, b.copy()
    return True, lu_solve(M, F, piv, b)

"""Tensor utilities: invariants, deviators, Lode angle, b <-> alpha, 4th-order helpers.

Conventions (DESIGN.md): compression positive, 3x3 numpy arrays, principal axes x major,
y intermediate, z minor. J_s = sqrt(s:s) is the norm of the deviator (ERRATA B10), so that
eta = 3 sqrt(3/2) J_s / I1 = q/p with q = sqrt(3/2) J_s and p = I1/3.
Lode angle alpha (radians here; degrees only in tables): 0 compression (b = 0),
pi/6 (b = 1/2), pi/3 extension (b = 1); alpha = atan[sqrt(3)(s_y - s_z)/(2 s_x - s_y - s_z)]
(Section 3.1, text after Eq. 11).
"""

from __future__ import annotations

import math

import numpy as np

SQRT3 = math.sqrt(3.0)
SQRT2_3 = math.sqrt(2.0 / 3.0)
SQRT3_2 = math.sqrt(1.5)
TWO_PI_3 = 2.0 * math.pi / 3.0
#: eta = ETA_FACTOR J_s / I1 = q/p (Eq. 24, ERRATA B10): q = sqrt(3/2) J_s, p = I1/3
ETA_FACTOR = 3.0 * SQRT3_2

#: 2nd-order identity (read-only).
I2 = np.eye(3)
I2.flags.writeable = False
#: delta_ij delta_kl (I (x) I), read-only.
IXI = np.einsum("ij,kl->ijkl", I2, I2)
IXI.flags.writeable = False
#: symmetric 4th-order identity (delta_ik delta_jl + delta_il delta_jk)/2, read-only.
I4_SYM = 0.5 * (np.einsum("ik,jl->ijkl", I2, I2) + np.einsum("il,jk->ijkl", I2, I2))
I4_SYM.flags.writeable = False
#: deviatoric projector I4_sym - (I (x) I)/3, read-only: I4_DEV : A = dev(A) for symmetric A.
I4_DEV = I4_SYM - IXI / 3.0
I4_DEV.flags.writeable = False


def I1(A: np.ndarray) -> float:
    """First invariant tr A (same unit as A)."""
    return float(A[0, 0] + A[1, 1] + A[2, 2])


def dev(A: np.ndarray) -> np.ndarray:
    """Deviator A - (tr A / 3) I (new array)."""
    s = np.array(A, dtype=float)
    m = (s[0, 0] + s[1, 1] + s[2, 2]) / 3.0
    s[0, 0] -= m
    s[1, 1] -= m
    s[2, 2] -= m
    return s


def ddot2(A: np.ndarray, B: np.ndarray) -> float:
    """Double contraction A:B = A_ij B_ij of two 2nd-order tensors."""
    return float(np.vdot(A, B))


def ddot(A4: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A4:B = A_ijkl B_kl, a 2nd-order tensor (3x3)."""
    return np.tensordot(A4, B, axes=2)


def J_norm(A: np.ndarray) -> float:
    """Norm of the deviator, sqrt(dev A : dev A) (ERRATA B10: J_s, J_e, J_e-dot)."""
    s = dev(A)
    return math.sqrt(float(np.vdot(s, s)))


def q_from(A: np.ndarray) -> float:
    """Von Mises equivalent q = sqrt(3/2) J (for a diagonal stress: sqrt of half the sum of
    squared principal differences)."""
    return SQRT3_2 * J_norm(A)


def eta(sig: np.ndarray) -> float:
    """Stress ratio eta = 3 sqrt(3/2) J_s / I1 = q/p (Eq. 24, ERRATA B10)."""
    return ETA_FACTOR * J_norm(sig) / I1(sig)


def _lode_arguments(s_x, s_y, s_z):
    """(y, x) of the Lode angle's atan2: sqrt(3)(s_y - s_z), 2 s_x - s_y - s_z."""
    return SQRT3 * (s_y - s_z), 2.0 * s_x - s_y - s_z


def lode_angle_principal(s_x: float, s_y: float, s_z: float) -> float:
    """Lode angle (rad) of principal values: atan2(sqrt(3)(s_y - s_z), 2 s_x - s_y - s_z).

    In [0, pi/3] when s_x >= s_y >= s_z; outside that range the signed value continues
    smoothly (through 0 in particular), which is what a controller on alpha needs.
    Zero deviator gives 0.
    """
    return math.atan2(*_lode_arguments(s_x, s_y, s_z))


def lode_angle_deg(s_x, s_y, s_z):
    """`lode_angle_principal` [deg] of arrays of principal values (table columns, stresses or
    strains)."""
    s_x, s_y, s_z = (np.asarray(v, dtype=float) for v in (s_x, s_y, s_z))
    return np.degrees(np.arctan2(*_lode_arguments(s_x, s_y, s_z)))


def lode_angle_invariant(sig: np.ndarray) -> float:
    """Lode angle (rad, in [0, pi/3]) of any symmetric tensor from its invariants:
    cos 3 alpha = (3 sqrt(3)/2) J3 / J2^(3/2), J2 = s:s/2, J3 = det s.
    Zero deviator gives 0."""
    s = dev(sig)
    J2 = 0.5 * float(np.vdot(s, s))
    if J2 <= 0.0:
        return 0.0
    c = 1.5 * SQRT3 * float(np.linalg.det(s)) / J2**1.5
    return math.acos(min(1.0, max(-1.0, c))) / 3.0


def lode_angle(sig: np.ndarray) -> float:
    """Lode angle alpha_sigma (rad).

    Diagonal tensor: the principal form `lode_angle_principal` on (sig_xx, sig_yy, sig_zz)
    (x major, y intermediate, z minor). Otherwise: `lode_angle_invariant`. Both agree on
    diagonal tensors ordered x >= y >= z.
    """
    off = abs(sig[0, 1]) + abs(sig[0, 2]) + abs(sig[1, 2]) + abs(sig[1, 0]) + abs(sig[2, 0]) + abs(sig[2, 1])
    scale = abs(sig[0, 0]) + abs(sig[1, 1]) + abs(sig[2, 2])
    if off <= 1e-14 * scale:
        return lode_angle_principal(float(sig[0, 0]), float(sig[1, 1]), float(sig[2, 2]))
    return lode_angle_invariant(sig)


def b_from_alpha(alpha: float) -> float:
    """Intermediate principal stress ratio b = (s_y - s_z)/(s_x - s_z) from alpha (rad):
    tan alpha = sqrt(3) b / (2 - b), i.e. b = 2 sin a / (sqrt(3) cos a + sin a)."""
    sa = math.sin(alpha)
    return 2.0 * sa / (SQRT3 * math.cos(alpha) + sa)


def alpha_from_b(b: float) -> float:
    """Lode angle (rad) from b = (s_y - s_z)/(s_x - s_z): atan2(sqrt(3) b, 2 - b)."""
    return math.atan2(SQRT3 * b, 2.0 - b)


def principal_from_invariants(I1_: float, J_s: float, alpha: float) -> tuple[float, float, float]:
    """Principal values (s_x, s_y, s_z) with trace I1_, deviator norm J_s and Lode angle
    alpha (rad): s_k = I1/3 + sqrt(2/3) J_s cos(alpha - 2 pi k / 3), k = 0, 1, -1.
    Inverse of (I1, J_norm, lode_angle_principal)."""
    p = I1_ / 3.0
    r = SQRT2_3 * J_s
    return (
        p + r * math.cos(alpha),
        p + r * math.cos(alpha - TWO_PI_3),
        p + r * math.cos(alpha + TWO_PI_3),
    )


def inertial_number(Je_dot, d: float, rho_p: float, I1_):
    """Inertial number I = J_e-dot d sqrt(rho_p / p), p = I1/3 (DESIGN conventions), of numbers
    or arrays. Je_dot in 1/s, d in m, rho_p in kg/m^3, I1_ in Pa."""
    return np.asarray(Je_dot, dtype=float) * d * np.sqrt(rho_p / (np.asarray(I1_, dtype=float) / 3.0))

"""Appendix A.3: the macroscopic quantities (1)-(8) of a periodic YADE specimen.

THE one place where YADE's tension-positive tensors become compression positive: `cp()`.
Everything this module returns is compression positive (stress, strain, strain rate);
`velgrad_from_rates` is the way back for the servo. Units SI; energies are densities [J/m^3].
"""
import math

import numpy as np

from yade import *  # noqa: F401,F403
from yade.minieigenHP import Matrix3  # noqa: E402
from yade import utils

# Columns of raw.csv: the DESIGN table schema's DEM columns, then extras.
COLUMNS = (
    "t", "eps_x", "eps_y", "eps_z", "sig_x", "sig_y", "sig_z",
    "I1", "J_s", "J_e", "Je_dot", "alpha_sigma", "eta", "e", "T",
    "chi_xx", "chi_yy", "chi_zz", "E_el", "E_kf", "Z",
    "sigc_x", "sigc_y", "sigc_z", "sigk_x", "sigk_y", "sigk_z",
    # extras (DEM only)
    "I", "Z_nr", "unbalanced", "step", "eps_v",
)


def np3(m):
    """YADE Matrix3 -> 3x3 numpy array."""
    return np.array([[m[i, j] for j in range(3)] for i in range(3)], dtype=float)


def cp(m_tension_positive):
    """Symmetrised compression-positive tensor from a tension-positive YADE Matrix3."""
    a = np3(m_tension_positive)
    return -0.5 * (a + a.T)


def velgrad_from_rates(rates_cp):
    """Compression-positive principal strain rates (x, y, z) -> diagonal YADE velGrad."""
    return Matrix3(-rates_cp[0], 0, 0, 0, -rates_cp[1], 0, 0, 0, -rates_cp[2])


def velgrad_from_tensor(rate_cp):
    """Compression-positive symmetric strain-rate tensor (3x3 numpy) -> YADE velGrad (no spin)."""
    r = -0.5 * (rate_cp + rate_cp.T)
    return Matrix3(*[float(r[i, j]) for i in range(3) for j in range(3)])


def stresses():
    """(contact, kinetic, total) stress tensors, compression positive [Pa], A.3 (2).

    getStress() is the Love-Weber contact stress, tension positive. getTotalDynamicStress()
    returns +sum(m u'u')/V (YADE_NOTES), so the tension-positive kinetic stress is its
    negative; the total is their sum.
    """
    contact = cp(utils.getStress())
    kinetic = cp(-1.0 * utils.getTotalDynamicStress())
    return contact, kinetic, contact + kinetic


def principal_total_stress():
    """Axis components (x, y, z) of the total stress, compression positive [Pa] (servo path).

    Same conversion as stresses(): total tension positive = getStress() - getTotalDynamicStress().
    """
    s = utils.getStress()
    k = utils.getTotalDynamicStress()
    return (k[0, 0] - s[0, 0], k[1, 1] - s[1, 1], k[2, 2] - s[2, 2])


def log_strain(f0_inv):
    """A.3 (1): logarithmic strain since the reference state, compression positive.

    F = trsf F0^-1 (trsf is integrated from velGrad), eps = 1/2 log(F F^T).
    """
    f = np3(O.cell.trsf) @ f0_inv
    w, q = np.linalg.eigh(f @ f.T)
    eps_tp = q @ np.diag(0.5 * np.log(w)) @ q.T
    return -eps_tp


def strain_rate():
    """Current strain-rate tensor (symmetric part of velGrad), compression positive [1/s]."""
    return cp(O.cell.velGrad)


def dev_norm(a):
    """sqrt(s:s) of the deviator of a 3x3 tensor (ERRATA B10: J_s, J_e, J_e-dot)."""
    s = a - np.trace(a) / 3.0 * np.eye(3)
    return float(math.sqrt(max(np.tensordot(s, s), 0.0)))


def stress_ratio(sig):
    """eta = q/p = 3 sqrt(3/2) J_s / I1 of a compression-positive stress (nan if I1 <= 0)."""
    i1 = float(np.trace(sig))
    return 3.0 * math.sqrt(1.5) * dev_norm(sig) / i1 if i1 > 0 else float("nan")


def lode_deg(sig):
    """Lode angle alpha_sigma [deg] from the axis components: 0 compression, 60 extension."""
    sx, sy, sz = sig[0, 0], sig[1, 1], sig[2, 2]
    return math.degrees(math.atan2(math.sqrt(3.0) * (sy - sz), 2.0 * sx - sy - sz))


def elastic_energy():
    """A.3 (7): sum over contacts of |Fn|^2/(2 kn) + |Fs|^2/(2 ks) [J] (elastic parts only).

    FrictViscoPhys.normalForce is the elastic kn*delta less the dashpot's normalViscous, so the
    elastic normal force is their sum (the viscous part is not stored energy); shearForce is
    elastic (no tangential viscosity). Equal spheres of one material: every contact has the
    same kn and ks, read from one of them (the loop is the costly part of a row).
    """
    fn2 = fs2 = 0.0
    phys = None
    for i in O.interactions:
        phys = i.phys
        fn = phys.normalForce + phys.normalViscous
        fs = phys.shearForce
        fn2 += fn.dot(fn)
        fs2 += fs.dot(fs)
    if phys is None:
        return 0.0
    return 0.5 * (fn2 / phys.kn + fs2 / phys.ks)


class Specimen:
    """Constants of one specimen needed by the measurements (SI)."""

    def __init__(self, rho_p, d, f0):
        self.rho_p = rho_p
        self.d = d
        self.f0_inv = np.linalg.inv(np3(f0))
        self.v_solid = sum(4.0 / 3.0 * math.pi * b.shape.radius ** 3 for b in O.bodies)
        self.mass = sum(b.state.mass for b in O.bodies)
        self.n = len(O.bodies)


def row(spec, t, with_energy=True):
    """One output row of A.3 (1)-(8) plus invariants, as a dict of floats (columns above)."""
    contact, kinetic, total = stresses()
    eps = log_strain(spec.f0_inv)
    rate = strain_rate()
    volume = O.cell.volume
    e = volume / spec.v_solid - 1.0                                   # A.3 (3)
    # A.3 (8): T = 1/(3 Np) sum |u'|^2 for equal masses = tr(m u'u')/(3 M); u' = vel - velGrad pos
    temp = np.trace(kinetic) * volume / (3.0 * spec.mass)
    e_kf = 1.5 * spec.rho_p * temp / (1.0 + e)                        # A.3 (8)
    e_el = elastic_energy() / volume if with_energy else float("nan")  # A.3 (7), per volume
    fabric = np3(utils.fabricTensor()[0]) if len(O.interactions) else np.eye(3) / 3.0  # A.3 (5)
    chi = fabric / np.linalg.norm(fabric)
    i1 = float(np.trace(total))
    j_s = dev_norm(total)
    je_dot = dev_norm(rate)
    p = i1 / 3.0
    return {
        "t": t,
        "eps_x": eps[0, 0], "eps_y": eps[1, 1], "eps_z": eps[2, 2],
        "sig_x": total[0, 0], "sig_y": total[1, 1], "sig_z": total[2, 2],
        "I1": i1, "J_s": j_s, "J_e": dev_norm(eps), "Je_dot": je_dot,
        "alpha_sigma": lode_deg(total),
        "eta": stress_ratio(total),
        "e": e, "T": temp,
        "chi_xx": chi[0, 0], "chi_yy": chi[1, 1], "chi_zz": chi[2, 2],
        "E_el": e_el, "E_kf": e_kf,
        "Z": utils.avgNumInteractions(),                 # A.3 (4): 2 Nc/Np, rattlers counted
        "sigc_x": contact[0, 0], "sigc_y": contact[1, 1], "sigc_z": contact[2, 2],
        "sigk_x": kinetic[0, 0], "sigk_y": kinetic[1, 1], "sigk_z": kinetic[2, 2],
        "I": je_dot * spec.d * math.sqrt(spec.rho_p / p) if p > 0 else float("nan"),
        "Z_nr": utils.avgNumInteractions(skipFree=True),  # rattlers excluded
        "unbalanced": utils.unbalancedForce(),
        "step": O.iter,
        "eps_v": float(np.trace(eps)),
    }

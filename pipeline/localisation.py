"""Where a DEM specimen's velocity fluctuations sit: profiles of the fluctuating kinetic energy
across the periodic cell, to tell a homogeneous flow from a localised one (a shear band).

The fluctuating velocity of a particle is v' = v - L x (L the cell's velocity gradient, x its
position, as YADE's homogeneous deformation moves it; Appendix A.3's granular temperature is
the mean of |v'|^2 / 3). For each family of lattice planes of the cell (normal m in cell
coordinates: the axes and the face diagonals), the particles are binned by their wrapped
coordinate s . m (mod 1) into `bins` slabs, and the profile is the slabs' mean |v'|^2 over the
whole mean. A homogeneous flow gives profiles flat to sampling noise; a band gives slabs well
above the mean in one family.
"""
from __future__ import annotations

import numpy as np

#: the plane families: cell axes and face diagonals (normals in cell coordinates)
FAMILIES = {"x": (1, 0, 0), "y": (0, 1, 0), "z": (0, 0, 1), "x+y": (1, 1, 0), "x-y": (1, -1, 0),
            "x+z": (1, 0, 1), "x-z": (1, 0, -1), "y+z": (0, 1, 1), "y-z": (0, 1, -1)}


def fluctuating_energy(pos, vel, vel_grad) -> np.ndarray:
    """|v'|^2 = |v - L x|^2 [m^2/s^2] per particle (pos [m], vel [m/s]: (N, 3); vel_grad [1/s])."""
    return np.sum((np.asarray(vel, float) - np.asarray(pos, float) @ np.asarray(vel_grad, float).T) ** 2, axis=1)


def fluctuation_profiles(pos, vel, vel_grad, h_size, bins: int = 10) -> dict[str, np.ndarray]:
    """{family: mean |v'|^2 per slab / mean |v'|^2 over all particles} (FAMILIES; `bins`
    slabs each). pos [m], vel [m/s]: (N, 3); vel_grad [1/s], h_size [m] (columns: the cell's
    base vectors): 3x3."""
    pos, vel = np.asarray(pos, float), np.asarray(vel, float)
    if pos.shape != vel.shape or pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"pos and vel must be (N, 3), got {pos.shape} and {vel.shape}")
    if bins < 2 or pos.shape[0] < 5 * bins:
        raise ValueError(f"{bins} slabs need at least 5 particles each, got {pos.shape[0]} particles")
    e2 = fluctuating_energy(pos, vel, vel_grad)
    frac = np.linalg.solve(np.asarray(h_size, float), pos.T).T % 1.0
    out = {}
    for name, m in FAMILIES.items():
        slab = np.minimum(((frac @ np.array(m, float)) % 1.0 * bins).astype(int), bins - 1)
        out[name] = np.bincount(slab, e2, bins) / np.bincount(slab, None, bins) / e2.mean()
    return out


def contrast(profiles: dict[str, np.ndarray]) -> tuple[str, float]:
    """(family, max/min of its profile) for the family with the largest contrast."""
    name = max(profiles, key=lambda k: profiles[k].max() / profiles[k].min())
    return name, float(profiles[name].max() / profiles[name].min())

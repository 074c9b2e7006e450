"""Quantities the figures read off a table (DESIGN schema): invariants of stress parts,
strain Lode angle, energy fractions, the energetic transition, Z_T, the state at rest.

Tables are DataFrames (DEM) or dicts of 1-D arrays (model runs). Nothing here is part of the model or of the metrics of
pipeline.compare; these are the read-outs that the paper's figures plot.
"""
from __future__ import annotations

import numpy as np

from constitutive.tensors import lode_angle_deg


def invariants(table: dict, prefix: str) -> tuple[np.ndarray, np.ndarray]:
    """(I1 [Pa], J_s [Pa]) of the principal stresses prefix_x, prefix_y, prefix_z
    (prefix "sig", "sigqs", "sigcol", "sigc" or "sigk"); J_s = sqrt(s:s) (ERRATA B10)."""
    sx, sy, sz = (np.asarray(table[f"{prefix}_{a}"], float) for a in "xyz")
    i1 = sx + sy + sz
    m = i1 / 3.0
    return i1, np.sqrt((sx - m) ** 2 + (sy - m) ** 2 + (sz - m) ** 2)


def strain_lode_deg(table: dict) -> np.ndarray:
    """Lode angle of the total strain [deg]: atan2(sqrt(3)(e_y - e_z), 2 e_x - e_y - e_z),
    the stress formula of Section 3.1 applied to the strains (Fig. 7C)."""
    return lode_angle_deg(table["eps_x"], table["eps_y"], table["eps_z"])


def model_elastic_energy(table: dict) -> np.ndarray:
    """Model elastic energy E_el = E_qs,el + E_f,el [J/m^3] (Section 5.1.4, item ii)."""
    return np.asarray(table["E_qs_el"], float) + np.asarray(table["E_f_el"], float)


def elastic_kinetic(table: dict) -> tuple[np.ndarray, np.ndarray]:
    """(E_el, E_kf) [J/m^3]: DEM columns as measured (A.3 (7), (8)); the model's E_el is
    E_qs,el + E_f,el and its E_kf is E_f,k (Eq. 7), as Fig. 12 compares them."""
    if "E_qs_el" in table:
        return model_elastic_energy(table), np.asarray(table["E_f_k"], float)
    return np.asarray(table["E_el"], float), np.asarray(table["E_kf"], float)


def first_crossing(x: np.ndarray, y: np.ndarray, level: float = 0.0) -> float | None:
    """x at which y first goes from below `level` to at or above it, interpolated linearly
    between the two bracketing rows; None if it never does. Rows with NaN are skipped."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    below = y < level
    for k in range(1, len(y)):
        if below[k - 1] and not below[k]:
            y0, y1 = y[k - 1], y[k]
            return float(x[k - 1] + (level - y0) / (y1 - y0) * (x[k] - x[k - 1]))
    return None


def energetic_transition_Je(table: dict) -> float | None:
    """J_e at which the kinetic fluctuating energy first reaches the elastic one
    (E_kf = E_el, the energetic phase transition of Section 5.1.4), interpolated in
    log(E_kf/E_el); None if E_kf stays below E_el."""
    el, kf = elastic_kinetic(table)
    with np.errstate(divide="ignore", invalid="ignore"):
        lr = np.log(kf / el)
    return first_crossing(table["J_e"], lr, 0.0)


def energy_ratio(table: dict) -> np.ndarray:
    """E_el / E_kf [-] (Fig. 2); inf where E_kf = 0."""
    el, kf = elastic_kinetic(table)
    with np.errstate(divide="ignore", invalid="ignore"):
        return el / kf


def transition_Z(Z: np.ndarray, ratio: np.ndarray) -> float | None:
    """Z_T: the coordination number where the steady locus crosses E_el/E_kf = 1 (Section 2:
    the intersection of Z = Z_T and E_el/E_kf = 1 belongs to the steady locus), by linear
    interpolation of log(E_el/E_kf) against Z between the two steady points that bracket 1.
    None if no two steady points bracket it."""
    Z = np.asarray(Z, float)
    lr = np.log(np.asarray(ratio, float))
    ok = np.isfinite(Z) & np.isfinite(lr)
    order = np.argsort(Z[ok], kind="stable")
    return first_crossing(Z[ok][order], lr[ok][order], 0.0)


def at_rest(table: dict) -> dict:
    """The last row of a cooling table (the state at rest): eta, alpha_sigma [deg], J_s, e, T."""
    return {k: float(np.asarray(table[k], float)[-1]) for k in ("eta", "alpha_sigma", "J_s", "e", "T", "J_e")}


def tail_mean(table: dict, column: str, fraction: float = 0.1) -> float:
    """Mean of `column` over the last `fraction` of the rows (a steady value read-out for
    figure captions; the report's steady errors come from pipeline.compare)."""
    v = np.asarray(table[column], float)
    n = max(1, int(round(fraction * len(v))))
    return float(np.nanmean(v[-n:]))


def since_start(table: dict, column: str = "J_e") -> np.ndarray:
    """column minus its first value (a cooling test's J_e counted from the start of cooling)."""
    v = np.asarray(table[column], float)
    return v - v[0]

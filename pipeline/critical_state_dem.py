"""Critical-state parameters from the DEM's steady states (Section 4; issue 20, item 2).

Critical state is the steady state at a vanishing inertial number. From the steady table of a
preset (pipeline.postprocess.preset_tables, read with pipeline.tables.read_records) or the same
columns of some tests' tables (steady_records), drained tests whose last window meets the steady
criterion, at I <= I_QS (the quasi-static end of Fig. 1):
  - each point's jamming void ratio from Eq. 22 at Psi = 0: e_c = e + 2 I1 / (3 a E_p), a(mu_p) of
    Eq. 23 (I1 of the total stress: the kinetic part is below 1e-3 of it at these I);
  - compression (alpha 0): e_cc and M_cs(0) as the intercepts at I = 0 of straight lines through the
    points in I when they span a factor I_SPAN in I (else their mean: one point, or the loose and
    dense tests at the same rate); gamma from M_cs(0) by inverting Eq. 36;
  - extension (alpha 60 deg): e_ce likewise, when a steady extension point exists.
A quantity without a steady point is None, with the reason.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
from scipy.optimize import brentq

from constitutive import critical_state as cs
from constitutive.params import Micro
from pipeline.postprocess import detect_steady, window_inertial

I_QS = 0.01          # [-] largest inertial number taken as quasi-static
#: what must be steady at a critical state (steady_records): stress and volume. The paper reads
#: the critical state as "a limit steady state for T going to zero" (Section 3.2); the granular
#: temperature's own trend is not part of it (at I <= I_QS the kinetic stress is below 1e-3 of
#: the total). The full criterion (J_s, e, T) makes the phase diagram's steady table (Fig. 2).
CRITICAL_QUANTITIES = ("J_s", "e")
I_SPAN = 2.0        # [-] a line in I is fitted only through points spanning this factor in I
GAMMA_MAX = 1.0e3    # Eq. 36 needs gamma > 3; M_cs(0) rises from 0 at gamma = 3 toward 3 as gamma grows


@dataclasses.dataclass(frozen=True)
class CriticalState:
    """e_cc, e_ce [-], M_cs(0) [-] and gamma [-] (None where no steady point), the tests used, why not."""

    e_cc: float | None
    e_ce: float | None
    M_cs0: float | None
    gamma: float | None
    used: dict
    missing: dict


def gamma_from_M(M0: float) -> float:
    """gamma of Eq. 36 such that M_cs(0, gamma) = M0."""
    lo, hi = 3.0 + 1e-9, GAMMA_MAX
    f = lambda g: cs.M_cs(0.0, g) - M0   # noqa: E731
    if f(lo) * f(hi) > 0:
        raise ValueError(f"M_cs(0) = {M0:g} is outside Eq. 36's range [{cs.M_cs(0.0, hi):.4f}, {cs.M_cs(0.0, lo):.4f}]")
    return brentq(f, lo, hi, xtol=1e-12)


def steady_records(tables: dict, campaign, micro: Micro) -> pd.DataFrame:
    """The steady-table columns from_steady reads (test, control, lode_deg, steady, I, e, eta, I1) of
    heating tables {test: columns} (DEM or model tables) of `campaign`: each test's last window by
    the post-processing's criterion (detect_steady) on CRITICAL_QUANTITIES, I its window mean
    (window_inertial)."""
    rows = []
    for name, columns in tables.items():
        test, r = campaign.test(name), detect_steady(columns, quantities=CRITICAL_QUANTITIES)
        rows.append({"test": name, "control": test.control, "lode_deg": test.lode_deg, "steady": float(r.steady),
                     "I": window_inertial(columns, r, micro),
                     **{k: r.means[k] for k in ("e", "eta", "I1")}})
    return pd.DataFrame(rows, columns=["test", "control", "lode_deg", "steady", "I", "e", "eta", "I1"])


def _intercept(inertial: np.ndarray, y: np.ndarray) -> float:
    """y at I = 0 of the straight line through (I, y) when the points span a factor I_SPAN in I;
    else (one point, or points at about the same I: a slope from them would be noise) their mean."""
    if inertial.max() < I_SPAN * inertial.min():
        return float(np.mean(y))
    return float(np.polyval(np.polyfit(inertial, y, 1), 0.0))


def from_steady(records: pd.DataFrame, micro: Micro) -> CriticalState:
    """The critical-state parameters of a steady table (pipeline.tables.read_records)."""
    a = cs.a(micro.mu_p)
    qs = records[(records["control"] == "drained") & (records["steady"] == 1.0) & (records["I"] <= I_QS)]
    out, used, missing = {}, {}, {}
    for key, lode in (("compression", 0.0), ("extension", 60.0)):
        sel = qs[(qs["lode_deg"] - lode).abs() < 1e-6]
        if sel.empty:
            missing[key] = f"no steady drained test at alpha = {lode:g} deg and I <= {I_QS:g}"
            continue
        inertial = sel["I"].to_numpy()
        ec = cs.Psi(sel["e"].to_numpy(), 0.0, sel["I1"].to_numpy(), a, micro.E_p)   # e_c: Eq. 22 at Psi = 0
        used[key] = sel["test"].tolist()
        out[key] = (_intercept(inertial, ec), _intercept(inertial, sel["eta"].to_numpy()))
    comp, ext = out.get("compression"), out.get("extension")
    M0 = comp[1] if comp else None
    return CriticalState(e_cc=comp[0] if comp else None, e_ce=ext[0] if ext else None, M_cs0=M0,
                         gamma=gamma_from_M(M0) if M0 is not None else None, used=used, missing=missing)

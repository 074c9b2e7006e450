"""The critical-state inputs of a calibration (Section 4): e_cc and e_ce and, with the spec's
[critical] source "steady", gamma, from the reference's steady states (spec.Critical)."""
from __future__ import annotations

from dataclasses import dataclass

import pandas as pd

from constitutive.params import Collisional, Micro, Params, QuasiStatic
from pipeline import critical_state_dem as csd
from pipeline.calibrate.reference import Reference, critical_void_ratio
from pipeline.calibrate.spec import Spec
from pipeline.errors import UserError

#: the columns of CriticalInputs.points (I and eta: NaN for source "ends", which reads neither)
POINT_COLUMNS = ("test", "lode_deg", "steady", "I", "e", "I1", "eta", "e_c", "used")

@dataclass(frozen=True)
class CriticalInputs:
    """e_cc, e_ce [-]; gamma [-] and M_cs(0) [-] when set by the steady states (None: gamma is
    fitted); points: one row per test read (test, lode_deg, steady, I, e, I1 [Pa], eta, e_c,
    used: whether the value came from it); source and, where a mode had no point, why not."""

    source: str
    e_cc: float
    e_ce: float
    gamma: float | None
    M_cs0: float | None
    points: pd.DataFrame
    missing: dict

    def params(self, micro: Micro, quasi_static: dict) -> Params:
        """Table 1 (micro), these e_cc and e_ce, e_m (ERRATA A3) and the 13, gamma replaced by
        the steady states' when they set it."""
        qs = dict(quasi_static, **({"gamma": self.gamma} if self.gamma is not None else {}))
        return Params(micro=micro, collisional=Collisional(e_cc=self.e_cc, e_ce=self.e_ce),
                      quasi_static=QuasiStatic(**qs))


def derive(reference: Reference, spec: Spec, campaign, micro: Micro) -> CriticalInputs:
    """The critical-state inputs of `spec` on `reference` (tests of `campaign`, particles `micro`);
    UserError (one line) where the steady states give no compression or no extension point."""
    if spec.critical.source == "ends":
        rows = [{"test": t, "lode_deg": campaign.test(t).lode_deg, "steady": float(reference.steady[t][2]),
                 "e": reference.steady[t][0], "I1": reference.steady[t][1],
                 "e_c": critical_void_ratio(*reference.steady[t][:2], micro), "used": True}
                for t in spec.calibration_tests]
        rec = pd.DataFrame(rows, columns=POINT_COLUMNS)
        return CriticalInputs("ends", float(rec["e_c"][0]), float(rec["e_c"][1]), None, None, rec, {})
    missing = [t for t in spec.critical.tests if t not in reference.tables]
    if missing:
        raise UserError(f"{reference.source}: no reference table for critical-state test(s) {', '.join(missing)}")
    rec = csd.steady_records({t: reference.tables[t] for t in spec.critical.tests}, campaign, micro)
    try:
        c = csd.from_steady(rec, micro)
    except ValueError as exc:   # M_cs(0) outside Eq. 36's range
        raise UserError(f"{reference.source}: critical state: {exc}") from None
    rec["e_c"] = [critical_void_ratio(e, I1, micro) for e, I1 in zip(rec["e"], rec["I1"])]
    used = {t for ts in c.used.values() for t in ts}
    rec["used"] = rec["test"].isin(used)
    rec = rec[list(POINT_COLUMNS)]
    for key, value in (("compression", c.e_cc), ("extension", c.e_ce)):
        if value is None:
            raise UserError(f"{reference.source}: critical state ({key}): {c.missing[key]} among critical.tests "
                            f"({_states(rec)}); run them until steady, or set [critical] source = \"ends\"")
    return CriticalInputs("steady", c.e_cc, c.e_ce, c.gamma, c.M_cs0, rec, c.missing)


def _states(rec: pd.DataFrame) -> str:
    return ", ".join(f"{r.test}: {'steady' if r.steady else 'not steady'}, alpha {r.lode_deg:g} deg, I {r.I:.2g}"
                     for r in rec.itertuples())


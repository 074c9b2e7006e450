"""Issue 20, item 2: gamma, e_cc and e_ce from the DEM's steady states (Section 4)."""
import math

import pandas as pd
import pytest

from constitutive import critical_state as cs
from pipeline import critical_state_dem as csd
from pipeline.campaign import load_campaign
from pipeline.tables import ROOT, read_records

MICRO = load_campaign().micro


def test_gamma_inverts_Eq_36():
    assert csd.gamma_from_M(cs.M_cs(0.0, 3.185)) == pytest.approx(3.185, rel=1e-10)   # M_cs(0) = 0.557
    with pytest.raises(ValueError, match="outside Eq. 36's range"):
        csd.gamma_from_M(3.5)


def test_the_viscelmat_steady_states():
    """The ViscElMat campaign: six steady drained compression points at I <= 0.01 (H_0-10_1 is not
    steady by the criterion there, so it is not used), no steady extension point (H_0-10_5)."""
    rec = read_records(ROOT / "data" / "dem" / "paper-viscel" / "steady.csv")[0]
    c = csd.from_steady(rec, MICRO)
    assert sorted(c.used["compression"]) == ["H_0-10_10", "H_0-10_3", "S_10_500kPa", "S_10_50kPa", "S_30_150kPa",
                                             "S_3_150kPa"]
    assert c.e_ce is None and "alpha = 60 deg" in c.missing["extension"]
    assert cs.M_cs(0.0, c.gamma) == pytest.approx(c.M_cs0, rel=1e-9)
    assert 0.40 < c.M_cs0 < 0.46 and 0.65 < c.e_cc < 0.67   # the points span eta 0.43-0.46, e 0.661-0.670


def test_one_point_per_mode_gives_its_own_values():
    """With one steady point each, e_c = e + 2 I1/(3 a E_p) (Eq. 22 at Psi = 0) and M_cs(0) = eta."""
    rec = pd.DataFrame({"test": ["C", "E", "F"], "control": ["drained"] * 3, "lode_deg": [0.0, 60.0, 0.0],
                        "steady": [1.0, 1.0, 1.0],
           "I": [0.002, 0.002, 0.05], "e": [0.70, 0.72, 0.80], "eta": [0.60, 0.50, 0.9], "I1": [150e3, 150e3, 150e3]})
    c = csd.from_steady(rec, MICRO)
    shift = 2.0 * 150e3 / (3.0 * cs.a(MICRO.mu_p) * MICRO.E_p)
    assert (c.e_cc, c.e_ce, c.M_cs0) == (pytest.approx(0.70 + shift), pytest.approx(0.72 + shift), 0.60)
    assert c.used == {"compression": ["C"], "extension": ["E"]}          # F is past I_QS
    assert math.isfinite(c.gamma) and c.gamma > 3.0

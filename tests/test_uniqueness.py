"""Issue 20 item 6: the model runs the report draws complete, or stop with a physical cause
(NUMERICS.md, "Collapsed caps" and "Loss of uniqueness"), with the DEM calibration of the
ViscElMat campaign (data/calibration/paper-viscel.toml) and with Table 3's parameters."""

import numpy as np
import pytest

from constitutive import driver as dr
from constitutive import uniqueness
from constitutive.params import Params, load_params
from pipeline.tables import ROOT

CAL = load_params(ROOT / "data" / "calibration" / "paper-viscel.toml")
E0_LOOSE = 0.7102  # the ViscElMat DEM's loose specimen (the model's measured start)


@pytest.mark.parametrize("which", ["cal", "paper"])
def test_the_1000_per_s_steady_point_completes_and_converges(which):
    """Fig. 1's 1000/s point (F_S_1000_150kPa): the skeleton liquefies at the apex, where r_c
    followed Eq. 31 to 1e-307 Pa (Table 3: below the floats' range) or sigma_qs grew with a
    cap growing to 1e11 Pa (calibrated xi_psi < 0) until the apex and the followed path
    disagreed; both collapsed their steps. Now both reach J_e = 1, and halving the steps moves
    the end state by less than 1e-3 in e and eta."""
    params = CAL if which == "cal" else Params()
    ends = [dr.run_heating(params, E0_LOOSE, 150e3, 0.0, "drained", 1000.0, 1e6, 1.0, refine=r).table
            for r in (1.0, 0.5)]
    for tb in ends:
        assert tb["J_e"][-1] == pytest.approx(1.0, rel=1e-6)
        assert abs(tb["I1"][-1] / 150e3 - 1.0) < 1e-3
        assert np.max(np.abs(tb["sigqs_x"])) < 0.5 * 150e3  # liquefied: the collisional part carries it
    for c in ("e", "eta"):
        assert ends[0][c][-1] == pytest.approx(ends[1][c][-1], abs=1e-3)


def _criterion(params, tb, i):
    sqs = np.diag([tb[f"sigqs_{a}"][i] for a in "xyz"])
    chi = np.diag([tb[f"chi_{a}{a}"][i] for a in "xyz"])
    sig = sqs + np.diag([tb[f"sigcol_{a}"][i] for a in "xyz"])
    r = float(np.sum(sqs * chi))
    at = r * chi if r >= uniqueness.TIP_NEAR * tb["r_c"][i] else sqs
    return uniqueness.criterion(params, at, chi, tb["r_c"][i], tb["e"][i], sig)


def test_an_arrest_that_reaches_the_cap_tip_stops_by_loss_of_uniqueness():
    """Fig. 19's arrest over 0.1 s from 100/s at 60 deg (F_C_F_H_100_60deg_1e-01s): dense
    (e 0.658 < e_ce, Psi = -0.011), the stress slides to the tip of the cap, where the flow of
    Eq. 21 dilates (tr n = -0.154) and m : D_el : n + H = -1.6e3 < 0. The run stops there with
    that reason instead of a step collapse; the criterion is positive 0.5 ms before."""
    h = dr.run_heating(CAL, E0_LOOSE, 150e3, 60.0, "drained", 100.0, 1e6, 1.0)
    c = dr.run_cooling(CAL, h, 100.0 / 0.1, 0.02)
    assert c.stop_reason.startswith("loss of uniqueness: m : D_el : n + H = -")
    tb = c.table
    assert 0.08 < tb["t"][-1] < 0.1
    assert _criterion(CAL, tb, -1) < 0.0
    before = int(np.searchsorted(tb["t"], tb["t"][-1] - 5e-4))
    assert _criterion(CAL, tb, before) > 0.0

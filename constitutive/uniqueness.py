"""Loss of uniqueness of the quasi-static plastic response (Eqs. 13-14): the denominator of the
plastic multiplier, m : D_el : n + H (m = df/dsigma, n the flow direction of Eq. 20, H of
Eq. 14), is not positive. Then no strain increment, strain- or stress-controlled, has a unique
plastic response; the driver stops there with the criterion as its stop reason (NUMERICS.md,
"Loss of uniqueness")."""
from __future__ import annotations

import numpy as np

from constitutive import model as mdl
from constitutive import plastic_law as law
from constitutive.params import Params

#: r/r_c above which a state counts as at the tip of the cap (r = r_c, s* = 0), where the path
#: is heading: its criterion is taken there too
TIP_NEAR = 0.99


def criterion(params: Params, sig_qs, chi, r_c: float, e: float, sig) -> float:
    """m : D_el : n + H [1/1] (Eqs. 13-14; m in 1/Pa, D_el in Pa) at sigma_qs on the yield
    surface, with chi's rate weighted as in the step (`model.chi_weight` at the total stress sig)."""
    sig_qs, chi = np.asarray(sig_qs, float), np.asarray(chi, float)
    fl = law.flow(sig_qs, chi, r_c, e, params, mdl.chi_weight(float(r_c), np.array(sig, float)))
    return float(np.sum(fl["m"] * np.tensordot(law.D_el(params), fl["n"]))) + fl["H"]


def stop_reason(params: Params, st, t: float) -> str:
    """'' or, when the quasi-static stress of state st is on the yield surface and the criterion
    is not positive there, or st is at the tip of the cap (r/r_c >= TIP_NEAR) and the criterion is
    not positive at the tip (sigma_qs = r chi), the stop reason naming the criterion's value."""
    sig_qs, chi = np.asarray(st.sig_qs, float), np.asarray(st.chi, float)
    if not abs(law.yield_function(sig_qs, chi, st.r_c, params)) < 1e-6:
        return ""
    r = float(np.sum(sig_qs * chi))
    points = [("", sig_qs)] + ([(" at the tip of the cap", r * chi)] if r >= TIP_NEAR * st.r_c else [])
    for where, s in points:
        c = criterion(params, s, chi, st.r_c, st.e, st.sig)
        if not c > 0.0:
            return (f"loss of uniqueness: m : D_el : n + H = {c:.3g} < 0{where} at t = {t:.6g} s "
                    f"(Eqs. 13-14; r/r_c = {r / st.r_c:.4f}, e = {st.e:.5f})")
    return ""

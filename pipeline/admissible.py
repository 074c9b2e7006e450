"""Admissible parameter sets (issue 20): a calibrated set must have an attracting critical state.

Two checks. The a-priori one is the sign of the linearised evolution of the cap size near critical
state: on the zero-dilatancy manifold, Eqs. 30-33 give d ln r_c ~ -S Psi with
S = sqrt(3) sec^2(theta_cc) theta_psi + xi_psi, so Psi decays (the critical state attracts) only
if S > 0 (Table 3: S = 4.28; the ViscElMat calibration: S = -0.91). The authority is the run:
the calibration tests' programs continued to J_e = JE_END (5) must end at Psi ~ 0 (|Psi| <=
PSI_TOL) and at the critical stress ratio, eta_qs = M_cs(alpha) (Eq. 36) within ETA_TOL (1%),
eta_qs being q/p of the quasi-static stress.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from constitutive import critical_state as cs
from constitutive.driver import run_heating
from constitutive.params import Params
from constitutive.tensors import eta
from pipeline.campaign import Campaign, Heating

JE_END = 5.0       # [-] the calibration tests' programs are continued to this J_e
PSI_TOL = 1.0e-3   # [-] |Psi| at the end
ETA_TOL = 0.01     # [-] |eta_qs / M_cs(alpha) - 1| at the end


def stability_margin(params: Params) -> float:
    """S = sqrt(3) sec^2(theta_cc) theta_psi + xi_psi [-]: the critical state attracts if S > 0."""
    q = params.quasi_static
    return math.sqrt(3.0) * q.theta_psi / math.cos(q.theta_cc) ** 2 + q.xi_psi


@dataclasses.dataclass(frozen=True)
class EndState:
    """Where a heating program continued to JE_END ends: Psi (Eq. 22), eta_qs and M_cs(alpha)."""

    test: str
    Je: float
    Psi: float
    eta_qs: float
    M_cs: float
    error: str | None = None

    @property
    def eta_ratio(self) -> float:
        return self.eta_qs / self.M_cs

    @property
    def ok(self) -> bool:
        return self.error is None and abs(self.Psi) <= PSI_TOL and abs(self.eta_ratio - 1.0) <= ETA_TOL

    def describe(self) -> str:
        if self.error is not None:
            return f"{self.test}: no end state ({self.error})"
        return (f"{self.test} at J_e {self.Je:g}: Psi {self.Psi:+.2e} (tolerance {PSI_TOL:g}), "
                f"eta_qs/M_cs {self.eta_ratio:.4f} (tolerance {ETA_TOL:.0%})")


def end_state(params: Params, test: Heating, e0: float, Je_end: float = JE_END) -> EndState:
    """Run `test`'s program from e0 to Je_end and read Psi and eta_qs at its last row."""
    try:
        tb = run_heating(params, e0, test.I1, test.lode_deg, test.control, test.Je_dot_f, test.accel, Je_end).table
    except (RuntimeError, FloatingPointError) as exc:   # the model's own non-convergence
        return EndState(test.name, math.nan, math.nan, math.nan, math.nan, f"{type(exc).__name__}: {exc}")
    sig_qs = np.diag([float(tb[f"sigqs_{k}"][-1]) for k in "xyz"])
    i1 = float(np.trace(sig_qs))
    alpha = math.radians(test.lode_deg)
    e_c = cs.e_c(alpha, params.collisional.e_cc, params.collisional.e_ce)
    psi = cs.Psi(float(tb["e"][-1]), e_c, i1, cs.a(params.micro.mu_p), params.micro.E_p)
    return EndState(test.name, float(tb["J_e"][-1]), psi, eta(sig_qs), cs.M_cs(alpha, params.quasi_static.gamma))


def check(params: Params, campaign: Campaign, tests, e0: dict[str, float] | None = None) -> list[EndState]:
    """End states of the calibration tests `tests` (names) continued to JE_END, each from its
    specimen's e0 (or e0[test], the DEM's start)."""
    out = []
    for name in tests:
        t = campaign.test(name)
        out.append(end_state(params, t, (e0 or {}).get(name, t.specimen.e0)))
    return out


def verdict(params: Params, ends: list[EndState]) -> str | None:
    """None if the set is admissible, else one line saying why."""
    bad = [e.describe() for e in ends if not e.ok]
    margin = stability_margin(params)
    if not bad:
        return None
    S = f"S = sqrt(3) sec^2(theta_cc) theta_psi + xi_psi = {margin:.3g}"
    if margin <= 0:
        return f"the critical state does not attract ({S} <= 0): " + "; ".join(bad)
    return (f"the critical state is not reached by J_e {JE_END:g} ({S} > 0: it attracts near critical state, "
            "but the run has not got there): " + "; ".join(bad))


def section(params: Params, ends: list[EndState]) -> str:
    """The calibration report's Markdown section on admissibility."""
    why = verdict(params, ends)
    lines = ["", "## Admissibility (critical state)", "",
             f"The calibration tests' programs continued to J_e = {JE_END:g}: "
             + ("**admissible**." if why is None else f"**not admissible**: {why}."), ""]
    lines += [f"- {e.describe()}" for e in ends]
    lines += ["", f"Linearised margin S = sqrt(3) sec^2(theta_cc) theta_psi + xi_psi = {stability_margin(params):.3g} "
              "(the critical state attracts for S > 0).", ""]
    return "\n".join(lines)

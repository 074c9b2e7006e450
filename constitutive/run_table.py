"""What a driver run returns: the table of the DESIGN schema (model columns included), the
per-step control record and the `Result` that carries them with the final State.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from constitutive import model as mdl
from constitutive import plastic_law as law
from constitutive.loading import DEG, Control, MeanStress
from constitutive.params import Params
from constitutive.tensors import SQRT3


@dataclass(frozen=True)
class Steps:
    """Per-step record of the control: start time t [s], dt [s], the achieved and the
    programmed mean J_e-dot [1/s] over the step, |I1 - target|/target, |alpha - target| [deg]
    (nan while the deviator is below 1e-6 I1), tr eps [-], Newton iterations, final residual,
    whether a fallback solver was needed."""

    t: np.ndarray
    dt: np.ndarray
    Je_dot: np.ndarray
    Je_dot_program: np.ndarray
    I1_err: np.ndarray
    alpha_err_deg: np.ndarray
    tr_eps: np.ndarray
    iterations: np.ndarray
    residual: np.ndarray
    fallback: np.ndarray


@dataclass(frozen=True)
class Result:
    """A model test: `table` (DESIGN schema, one row per step, the first row the initial
    state), `final` State, its `loading`, the per-step control record `steps` and `stats`
    (steps, rejected steps, Newton iterations, Jacobians, fallbacks, wall time [s]);
    stop_reason: '' or the physical cause that stopped it early (`uniqueness.stop_reason`)."""

    table: dict
    final: mdl.State
    loading: object
    steps: Steps
    stats: dict = field(default_factory=dict)
    stop_reason: str = ""  # why the run ended before its end, '' when it reached it (`uniqueness`)


class Point(NamedTuple):
    """A State's values without its checks, eps and D as principal values (3,): a row of a
    run's record (`row_point`; the final one becomes a State)."""

    t: float
    eps: np.ndarray
    sig_qs: np.ndarray
    sig_col: np.ndarray
    chi: np.ndarray
    r_c: float
    eps_pl: np.ndarray
    e: float
    T: float
    f_r: float
    D: np.ndarray

    @property
    def sig(self) -> np.ndarray:
        return self.sig_qs + self.sig_col  # Eq. 1


def row_point(st, i: int) -> Point:
    """Row i of a run's record (`step_loop.Store`) as a Point (copies)."""
    t, r_c, e, T, f_r = (float(v) for v in st.scal[i])
    sig_qs, sig_col, chi, eps_pl = st.tens[i].copy()
    return Point(t, st.vecs[i, 0].copy(), sig_qs, sig_col, chi, r_c, eps_pl, e, T, f_r, st.vecs[i, 1].copy())


def step_record(tb: dict, recs, control: Control, alpha_t: float) -> Steps:
    """The per-step control record from a run's table and its per-step figures recs (steps, 6:
    `step_loop.Store`)."""
    dt, dJ, dJ_x, its, res, fb = recs.T.copy()
    I1_t = control.moving[0].I1 if isinstance(control.moving[0], MeanStress) else None
    sx, sy, sz = (tb[c][1:] for c in ("sig_x", "sig_y", "sig_z"))
    I1 = sx + sy + sz
    alpha = np.arctan2(SQRT3 * (sy - sz), 2 * sx - sy - sz)
    return Steps(t=tb["t"][:-1], dt=dt, Je_dot=dJ_x / dt, Je_dot_program=dJ / dt,
                 I1_err=np.abs(I1 - I1_t) / I1_t if I1_t else np.full(dt.size, np.nan),
                 alpha_err_deg=np.where(tb["J_s"][1:] > 1e-6 * np.abs(I1), np.abs(alpha - alpha_t) / DEG, np.nan),
                 tr_eps=tb["eps_x"][1:] + tb["eps_y"][1:] + tb["eps_z"][1:], iterations=its, residual=res,
                 fallback=fb)


def dev_norm(x) -> np.ndarray:
    """|dev x| of principal values x (n, 3), from their differences: exactly 0 for equal ones
    (an isotropic strain increment at rest has J_e-dot 0, not the round-off of a mean)."""
    return np.sqrt(((x[:, 0] - x[:, 1]) ** 2 + (x[:, 1] - x[:, 2]) ** 2 + (x[:, 2] - x[:, 0]) ** 2) / 3.0)


def table(params: Params, st, t0: float = 0.0) -> dict:
    """The DESIGN-schema columns (model ones included) of a run's record (`step_loop.Store`)."""
    sqs_t = st.tens[:, 0]
    sqs, scol, chi = (st.tens[:, m][:, [0, 1, 2], [0, 1, 2]] for m in (0, 1, 2))
    eps, D = st.vecs[:, 0], st.vecs[:, 1]
    sig = sqs + scol  # Eq. 1
    t = st.scal[:, 0] - t0
    I1 = sig.sum(axis=1)
    J_s, J_e, Je_dot = dev_norm(sig), dev_norm(eps), dev_norm(D)
    alpha = np.degrees(np.arctan2(SQRT3 * (sig[:, 1] - sig[:, 2]), 2 * sig[:, 0] - sig[:, 1] - sig[:, 2]))
    rho = params.micro.rho_p
    e, T, f_r = st.scal[:, 2].copy(), st.scal[:, 3].copy(), st.scal[:, 4]
    E_f_k = 1.5 * rho * T / (1.0 + e)  # Eq. 7
    E_f_el = E_f_k * f_r  # Eq. 8
    E_qs_el = law.elastic_energy(sqs_t, params)
    cols = {
        "t": t, "eps_x": eps[:, 0], "eps_y": eps[:, 1], "eps_z": eps[:, 2],
        "sig_x": sig[:, 0], "sig_y": sig[:, 1], "sig_z": sig[:, 2],
        "I1": I1, "J_s": J_s, "J_e": J_e, "Je_dot": Je_dot, "alpha_sigma": alpha,
        "eta": 3.0 * math.sqrt(1.5) * J_s / I1, "e": e, "T": T,
        "chi_xx": chi[:, 0], "chi_yy": chi[:, 1], "chi_zz": chi[:, 2],
        "E_el": E_qs_el + E_f_el, "E_kf": E_f_k,
        "sigqs_x": sqs[:, 0], "sigqs_y": sqs[:, 1], "sigqs_z": sqs[:, 2],
        "sigcol_x": scol[:, 0], "sigcol_y": scol[:, 1], "sigcol_z": scol[:, 2],
        "r_c": st.scal[:, 1].copy(), "E_qs_el": E_qs_el, "E_f_el": E_f_el, "E_f_k": E_f_k,
    }
    return cols

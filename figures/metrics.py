"""The report's numbers per test: fit quality (pipeline.compare) and the energetic transition.

Heating tests are compared against J_e (the paper's planes); cooling tests against the J_e
accumulated since cooling began, and their end values at rest (the last tenth of the
time since cooling began, where J_e no longer moves). The energetic transition is where
E_kf first reaches E_el (heating: J_e) or E_el comes back above E_kf (cooling: time since
cooling began).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from figures.derived import elastic_kinetic, energetic_transition_Je, first_crossing
from pipeline.campaign import Cooling
from pipeline.compare import CURVES, nrmse, steady_errors

#: thresholds the report's text uses to say 'follows' (stated in the report)
NRMSE_OK = 0.10  # normalised RMSE of a curve
JS_OK = 0.10  # relative steady J_s error
E_OK = 0.01  # absolute steady void-ratio error


@dataclass(frozen=True)
class TestMetrics:
    """Metrics of one test for one parameter set: nrmse per curve [-], steady errors (J_s and
    T relative, e absolute), transition in DEM and model (J_e for heating, seconds since the
    start of cooling for cooling; None if there is none)."""

    name: str
    kind: str
    nrmse: dict
    steady: dict
    transition_dem: float | None
    transition_model: float | None


def relative_to_start(table: dict) -> dict:
    """A copy of a cooling table with J_e and t counted from its first row."""
    out = dict(table)
    for c in ("J_e", "t"):
        v = np.asarray(table[c], float)
        out[c] = v - v[0]
    return out


def resolidification_time(table: dict) -> float | None:
    """Seconds from the start of cooling until E_el first comes back to E_kf or above;
    None if E_el never was below E_kf or never recovers."""
    el, kf = elastic_kinetic(table)
    with np.errstate(divide="ignore", invalid="ignore"):
        lr = np.log(el / kf)
    t = np.asarray(table["t"], float)
    return first_crossing(t - t[0], lr, 0.0)


def fit(model: dict, dem: dict, column: str, hi: float | None = None) -> float:
    """pipeline.compare.nrmse on [0, hi] (default: the DEM's span), or NaN where the DEM curve is
    flat (no range to scale by)."""
    y = np.asarray(dem[column], float)
    y = y[np.isfinite(y)]
    if y.size < 2 or not np.ptp(y) > 0:
        return float("nan")
    return nrmse(model, dem, column, hi=hi)


def test_metrics(test, dem: dict, model: dict) -> TestMetrics:
    """All the report's numbers of one test."""
    if isinstance(test, Cooling):
        d, m = relative_to_start(dem), relative_to_start(model)
        fits = {c: fit(m, d, c) for c in CURVES}
        st = steady_errors(m, d, axis="t")
        return TestMetrics(test.name, "cooling", fits, st, resolidification_time(dem), resolidification_time(model))
    # over the test as defined, [0, Je_end], where the model ends: a DEM test with Je_max goes on until steady
    fits = {c: fit(model, dem, c, hi=test.Je_end) for c in CURVES}
    return TestMetrics(test.name, "heating", fits, steady_errors(model, dem),
                       energetic_transition_Je(dem), energetic_transition_Je(model))


def all_metrics(inp, which: str) -> list[TestMetrics]:
    """Metrics of every campaign test that has DEM data, model parameter set `which`."""
    return [test_metrics(t, inp.dem(t.name), inp.model(t, which))
            for t in inp.campaign.tests.values() if inp.dem(t.name) is not None]

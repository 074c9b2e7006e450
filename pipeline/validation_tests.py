"""The held-out tests of the validation figures, as the report runs them with the model (issue 20, item 4).

`phasebench figures` (figures/sources.py) runs every campaign test with the model from the DEM
specimen's initial void ratio (campaign.measured_start: the first row of its heating tests) and
each heating test to Je_end times the preset's Je_end_scale, as the preset's DEM runs do
(`scaled`). The posterior-predictive bands of those figures (pipeline.validation_bands) are of
the same runs, so both take the tests from here.

PANELS: the held-out tests whose model curves the validation figures draw against J_e (a cooling
test: against J_e since the start of cooling), and the columns those panels plot: Fig. 7 (A, B)
H_0-10_4; Fig. 8 H_0-10_3; Figs. 9, 10 (B), 11 (B) H_0-100_2 (not its r_c of Fig. 11 (D), a
model-only panel on a linear axis that a band decades wide would flatten); Fig. 13 (A) H_0-10_10;
Fig. 14 (A, B, D) the constant-volume tests (their e is constant, not drawn); Figs. 15, 16 the
arrests from 100/s, Fig. 18 those from 10/s. A test the spec fits (the extended protocol fits H_0-100_2)
is not held out and gets no band.
"""
from __future__ import annotations

import dataclasses

from pipeline.calibrate.reference import dem_starts
from pipeline.calibrate.spec import Spec
from pipeline.campaign import Campaign, Cooling, Heating, specimens_started_at
from pipeline.protocols import held_out

PANELS = {
    "H_0-10_4": ("J_s", "e"),
    "H_0-10_3": ("J_s", "e", "chi_xx"),
    "H_0-100_2": ("J_s", "e", "chi_xx"),
    "H_0-10_10": ("J_s",),
    "H_0-10_1_CV": ("J_s", "r_c"),
    "H_0-100_2_CV": ("J_s", "r_c"),
    "C_100-0_7": ("J_s", "e", "chi_xx"),
    "C_100-0_8": ("J_s", "e", "chi_xx"),
    "C_10-0_6": ("J_s", "e"),
    "C_10-0_9": ("J_s", "e"),
}


def scaled(campaign: Campaign, factor: float) -> Campaign:
    """The campaign with every heating test's Je_end times `factor` (a preset's Je_end_scale,
    as its DEM runs use it) and each cooling test starting from the scaled heating test."""
    if factor == 1.0:
        return campaign
    tests = {}
    for name, t in campaign.tests.items():
        if isinstance(t, Heating):
            tests[name] = dataclasses.replace(t, Je_end=t.Je_end * factor)
    for name, t in campaign.tests.items():
        if isinstance(t, Cooling):
            tests[name] = dataclasses.replace(t, source=tests[t.source.name])
    return dataclasses.replace(campaign, tests={n: tests[n] for n in campaign.tests})


def as_reported(campaign: Campaign, preset: str, dem_dir) -> Campaign:
    """The campaign as `phasebench figures --preset PRESET --data DEM_DIR` runs it with the model."""
    campaign = scaled(campaign, campaign.preset(preset).Je_end_scale)
    return specimens_started_at(campaign, dem_starts(campaign, dem_dir))


def banded(campaign: Campaign, spec: Spec) -> dict[str, tuple[str, ...]]:
    """{test: columns} of PANELS for the campaign's tests that `spec` holds out, in PANELS' order."""
    out = set(held_out(campaign, spec))
    return {t: cols for t, cols in PANELS.items() if t in out}

"""The reference data of a calibration: DEM tables (or model tables standing in for them), their
steady points and initial void ratios, and the critical void ratios they give."""
from __future__ import annotations

import dataclasses
import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

from constitutive import critical_state
from constitutive.params import Micro, Params
from pipeline.campaign import Heating, load_campaign, measured_start
from pipeline.compare import CURVES
from pipeline.errors import UserError
from pipeline.postprocess import detect_steady
from pipeline.tables import read_table, rel


@dataclass(frozen=True)
class Reference:
    """Reference curves per test, the steady point (e [-], I1 [Pa], steady?) of each, and
    where they come from (`source`, per-test `version`: content hash and producer).
    e0: each test's initial void ratio [-] (its first row): the model runs start there, not at
    the campaign's e0 (campaign.started_at)."""

    source: str
    tables: dict
    steady: dict
    version: dict

    @property
    def e0(self) -> dict:
        return {t: float(tb["e"][0]) for t, tb in self.tables.items()}


def steady_point(table) -> tuple[float, float, bool]:
    """(e [-], I1 [Pa], steady?) at the end of a test: the post-processing's steady point
    (pipeline.postprocess.detect_steady, the criterion behind steady.csv: means over the last
    J_e window, steady if no trend or scatter beyond its tolerances)."""
    res = detect_steady(table)
    return res.means["e"], res.means["I1"], bool(res.steady)


def steady_window(table) -> tuple[float, float]:
    """[Je_start, Je_end] [-] of the window detect_steady judges a test's end by (its last
    window_Je of J_e): where a steady-state curve of a spec (Je = "steady") is compared."""
    res = detect_steady(table)
    return res.Je_start, res.Je_end


def load_reference(dem_dir: str | os.PathLike, tests) -> Reference:
    """The DEM tables data/dem/<preset>/<test>.csv of `tests`; UserError if one is missing."""
    dem_dir = Path(dem_dir)
    tables, steady, version = {}, {}, {}
    for name in tests:
        path = dem_dir / f"{name}.csv"
        if not path.exists():
            raise UserError(f"{path}: no DEM table for calibration test {name} (run `make dem PRESET={dem_dir.name}` "
                            f"or `phasebench dem run {name} --preset {dem_dir.name}`)")
        table, meta = read_table(path)
        for col in ("J_e", "I1", "T") + CURVES:
            if col not in table:
                raise UserError(f"{path}: no column {col!r}")
        tables[name] = table
        steady[name] = steady_point(table)
        digest = hashlib.sha256(path.read_bytes()).hexdigest()[:12]
        producer = (meta.get("code_version")
                    or meta.get("postprocess", {}).get("provenance", {}).get("code_version", "?"))
        version[name] = (f"sha256 {digest}, {meta.get('rows', len(table['J_e']))} rows, "
                         f"N = {meta.get('n_particles', '?')}, produced by {producer}")
    return Reference(rel(dem_dir), tables, steady, version)


def model_table(params: Params, test: Heating, refine: float) -> dict:
    """The model's table of heating `test` (constitutive.driver), from the same test definition
    as the DEM; refine scales the driver's adaptive step limits (1: its default)."""
    from constitutive.driver import run_heating
    return run_heating(params, test.specimen.e0, test.I1, test.lode_deg, test.control, test.Je_dot_f, test.accel,
                       test.Je_end, refine=refine).table


def synthetic_reference(params: Params, tests, campaign_path=None, simulate=None, refine: float = 1.0) -> Reference:
    """Model tables with `params` standing in for the DEM (identifiability tests), run with
    the driver's step factor `refine`, steady points as for the DEM."""
    simulate = simulate or model_table
    campaign = load_campaign(campaign_path)
    tables = {t: simulate(params, campaign.test(t), refine) for t in tests}
    qs = ", ".join(f"{k} = {v:g}" for k, v in dataclasses.asdict(params.quasi_static).items())
    return Reference(f"synthetic: the model itself ({qs}; e_cc = {params.collisional.e_cc:g}, "
                     f"e_ce = {params.collisional.e_ce:g}), driver refine {refine:g}",
                     tables, {t: steady_point(tb) for t, tb in tables.items()}, {t: "model table" for t in tables})


def critical_void_ratio(e_steady: float, I1: float, micro: Micro) -> float:
    """e_c from a steady (critical) state: Psi = 0 (Eq. 22) => e_c = e + 2 I1/(3 a E_p), a of Eq. 23."""
    return critical_state.Psi(e_steady, 0.0, I1, critical_state.a(micro.mu_p), micro.E_p)


def dem_starts(campaign, dem_dir) -> dict:
    """{specimen: e0} of the DEM tables in dem_dir (the first row of each specimen's first
    heating test there; measured_start), the initial states the figures run the model from."""
    tables = {n: read_table(Path(dem_dir) / f"{n}.csv")[0] for n, t in campaign.tests.items()
              if isinstance(t, Heating) and (Path(dem_dir) / f"{n}.csv").exists()}
    return {s: e for s, (_, e) in measured_start(campaign, tables)[1].items()}

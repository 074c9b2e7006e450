"""What the figures are drawn from: the DEM tables of a preset, its steady table, the
calibrated and the paper's parameters, and model runs of any campaign-style test.

The DEM side is read from files (data/dem/<preset>/<test>.csv + .json, steady.csv); the
model side is run on demand through constitutive.driver and kept in memory for the rest of
the report (nothing is cached on disk). Model runs are labelled by parameter set:
"cal" (data/calibration/<preset>.toml) and "paper" (constitutive.params defaults, Table 3).
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from tqdm import tqdm

from constitutive.params import Params, load_params
from pipeline.campaign import Campaign, Cooling, Heating, measured_start
from pipeline.errors import UserError
from pipeline.model_run import cpu_limit, with_retry
from pipeline.tables import ROOT, read_records, read_table
from pipeline.validation_bands_file import BandsStatus, status
from pipeline.validation_tests import scaled

DEM_ROOT = ROOT / "data" / "dem"
CAL_ROOT = ROOT / "data" / "calibration"
STEADY_FILE = "steady.csv"  # pipeline.postprocess.preset_tables writes both
PHASE_FILE = "phase_diagram.csv"

Runner = Callable[[Heating | Cooling, Params], dict]
#: [s] CPU-time limit of one model-only run (the figure sweeps), so one slow run cannot
#: take the report's budget; beyond it the run is left out and named in the report
OPTIONAL_CPU_LIMIT = 60.0


class DriverRunner:
    """Model runs through constitutive.driver (run_heating, run_cooling), from the same test
    definition as the DEM. Each heating Result is kept, so every cooling test from it starts
    from its end state without rerunning it (the Fig. 19 sweep has dozens per heating test).
    A run that fails is retried once with halved steps (the driver's `refine`), as the
    calibration does; `retried` counts those. A run the driver stopped early for a physical
    cause (its Result's stop_reason) keeps its table up to there; `stopped` maps its test name
    to the cause."""

    def __init__(self):
        self._heating = {}
        self.retried = 0
        self.stopped = {}

    def __call__(self, test, params: Params) -> dict:
        from constitutive.driver import run_cooling  # the model is imported only when a run is needed

        if isinstance(test, Cooling):
            start = self.heating(test.source, params)
            result = self.retry(lambda refine: run_cooling(params, start, test.decel, test.rest_time, refine=refine),
                                table=False)
        else:
            result = self.heating(test, params)
        if result.stop_reason:
            self.stopped[test.name] = result.stop_reason
        return result.table

    def heating(self, test: Heating, params: Params):
        """The driver's Result of heating `test` (kept for the cooling tests that start from it)."""
        from constitutive.driver import run_heating

        key = (test, params)
        if key not in self._heating:
            self._heating[key] = self.retry(lambda refine: run_heating(
                params, test.specimen.e0, test.I1, test.lode_deg, test.control, test.Je_dot_f, test.accel,
                test.Je_end, refine=refine), table=False)
        return self._heating[key]

    def retry(self, run, table=True):
        """The run with the model's retry at halved steps (model_run.with_retry)."""
        result = with_retry(run, on_retry=self._count_retry)
        return result.table if table else result

    def _count_retry(self):
        self.retried += 1


def file_digest(paths) -> str:
    """Short SHA-256 over the bytes of `paths` (sorted by name): the data version."""
    h = hashlib.sha256()
    for p in sorted(paths, key=lambda p: p.name):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:12]


@dataclass
class Inputs:
    """Everything one report is drawn from. `dem` and `dem_meta` hold the DEM tables found
    for the preset (missing tests are listed in `missing`); model runs go through `model()`."""

    campaign: Campaign
    preset: str
    dem_dir: Path
    calibration: Path
    params: dict[str, Params]
    dem_tables: dict[str, dict]
    dem_meta: dict[str, dict]
    steady: dict | None
    phase: dict | None
    missing: list[str]
    e0_measured: dict  # specimen -> (campaign e0, DEM e0): the model starts at the DEM's (measured_start)
    bands: BandsStatus  # the posterior-predictive bands of the held-out tests, if they belong to these inputs
    runner: Runner = field(default_factory=lambda: DriverRunner())
    quick: bool = False  # smaller model sweeps (Figs. 1 and 19), for tests
    _runs: dict = field(default_factory=dict, repr=False)
    failed: dict = field(default_factory=dict)  # model-only runs that failed: name -> error text

    @property
    def n_runs(self) -> int:
        """How many model runs the report has made (each (test, parameter set) once)."""
        return len(self._runs)

    def dem(self, name: str) -> dict | None:
        """The DEM table of test `name`, or None if the preset has none."""
        return self.dem_tables.get(name)

    def test(self, name: str):
        return self.campaign.test(name)

    def model(self, test, which: str = "cal") -> dict | None:
        """The model table of `test` (a campaign test or its name) with parameter set `which`;
        None for a model-only run (see run_all) that failed."""
        if isinstance(test, str):
            test = self.campaign.test(test)
        key = (test, which)
        if key in self.failed:
            return None
        if key not in self._runs:
            self._runs[key] = self.runner(test, self.params[which])
        return self._runs[key]

    def run_all(self, plan, optional=()) -> None:
        """Run every (test, which) of `plan` and `optional` not yet run, with a progress bar on
        stderr. A failure of an `optional` run (the figures' own model-only sweeps), or one
        using more CPU time than OPTIONAL_CPU_LIMIT, is recorded in `failed` and its point left out;
        a failure of a `plan` run (a campaign test, which the calibrated set is checked to run)
        is a UserError naming the test and the parameter set."""
        optional = [k for k in dict.fromkeys(optional) if k not in set(plan)]
        todo = [(k, False) for k in dict.fromkeys(plan)] + [(k, True) for k in optional]
        todo = [(k, opt) for k, opt in todo if k not in self._runs and k not in self.failed]
        for (test, which), opt in tqdm(todo, desc="model runs", unit="run", leave=False):
            if not opt:
                try:
                    self.model(test, which)
                except (ArithmeticError, ValueError, RuntimeError) as exc:
                    name = test if isinstance(test, str) else test.name
                    raise UserError(f"the model run of {name} with the {which!r} parameters failed "
                                    f"({type(exc).__name__}: {exc}); the report needs every campaign test") from None
                continue
            try:
                with cpu_limit(OPTIONAL_CPU_LIMIT):
                    self.model(test, which)
            except (ArithmeticError, ValueError, RuntimeError) as exc:  # non-convergence, invalid state, too slow
                self.failed[(test, which)] = f"{type(exc).__name__}: {exc}"

    def data_version(self) -> str:
        """Digest of the DEM tables, their metadata, the steady table, the calibration and the
    posterior bands file when its bands are drawn."""
        files = [p for n in self.dem_tables for p in (self.dem_dir / f"{n}.csv", self.dem_dir / f"{n}.json")
                 if p.exists()]
        files += [self.dem_dir / f for f in (STEADY_FILE, PHASE_FILE) if (self.dem_dir / f).exists()]
        files.append(self.calibration)
        if self.bands.bands is not None:
            files.append(self.bands.path)
        return file_digest(files)

    def fixture_note(self) -> str | None:
        """If the DEM tables say they are not DEM (a test fixture), what they say."""
        notes = sorted({m["fixture"] for m in self.dem_meta.values() if m.get("fixture")})
        return "; ".join(notes) or None


def load_inputs(campaign: Campaign, preset: str, dem_dir=None, calibration=None,
                runner: Runner | None = None, quick: bool = False) -> Inputs:
    """Collect the inputs of preset `preset`; UserError (one line) if there are no DEM tables
    for it or no calibration: a report without either would compare nothing. The model runs
    the preset's tests as its DEM does (heating tests to Je_end times the preset's Je_end_scale)."""
    campaign = scaled(campaign, campaign.preset(preset).Je_end_scale)  # unknown preset: one line
    dem_dir = Path(dem_dir) if dem_dir is not None else DEM_ROOT / preset
    calibration = Path(calibration) if calibration is not None else CAL_ROOT / f"{preset}.toml"
    tables, metas, missing = {}, {}, []
    for name in campaign.tests:
        path = dem_dir / f"{name}.csv"
        if path.exists():
            tables[name], metas[name] = read_table(path)
        else:
            missing.append(name)
    if not tables:
        raise UserError(f"no DEM tables for preset {preset!r} in {dem_dir}: run `make dem PRESET={preset}` first")
    campaign, e0_measured = measured_start(campaign, tables)
    if not calibration.exists():
        raise UserError(f"{calibration}: no calibration for preset {preset!r}: "
                        f"run `make calibrate PRESET={preset}` first")
    steady, phase = (read_records(dem_dir / f)[0] if (dem_dir / f).exists() else None
                     for f in (STEADY_FILE, PHASE_FILE))
    params = {"cal": load_params(calibration), "paper": Params()}
    return Inputs(campaign=campaign, preset=preset, dem_dir=dem_dir, calibration=calibration, params=params,
                  dem_tables=tables, dem_meta=metas, steady=steady, phase=phase, missing=missing,
                  e0_measured=e0_measured, bands=status(calibration, campaign, preset, dem_dir),
                  runner=runner or DriverRunner(), quick=quick)

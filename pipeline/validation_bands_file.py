"""The file of the validation figures' posterior-predictive bands (issue 20, item 4) and whether
it belongs to the figures' calibration.

`phasebench posterior` writes <stem>_posterior_bands.npz beside the posterior file (the grids, the
quantiles, the posterior sample rows drawn and the header) and the header beside it as JSON,
each atomically (a temporary file, then rename), the npz first (pipeline.posterior_file's order).
The header records the seed, the draws, the draws that failed per test and why, the CPU time
per draw, each test's definition as run, and the digest of what the bands are computed from,
part by part (short sha256s):
- inputs: the posterior's calibrate.inputs_digest (DEM tables, spec, campaign, model and
  calibration code);
- calibration: the calibrated set's bytes (the figures' dashed line, the posterior's start set);
- posterior: the posterior file's bytes (its samples);
- tests: the banded tests as the report runs them (e0, Je_end, rates: pipeline.validation_tests);
- code: the bands' own modules (CODE).
`phasebench figures` draws the bands only when every part is that of its own inputs (`status`);
else the report names the parts that differ and the figures are drawn without bands.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.calibrate.cli import CODE_ROOT, inputs_digest
from pipeline.campaign import Cooling
from pipeline.posterior_file import QUANTILES, file_sha, read_npz
from pipeline.tables import ROOT, rel
from pipeline.validation_bands import ValidationBands, axis_end

SUFFIX = "_posterior_bands.npz"
#: the modules whose code decides the bands
CODE = ("validation_tests", "validation_bands", "validation_bands_file")
#: what each part of the digest covers, for the reports
PARTS = {
    "inputs": "the DEM tables, spec, campaign, model and calibration code (calibrate.inputs_digest)",
    "calibration": "the calibrated set",
    "posterior": "the posterior file",
    "tests": "the banded tests as the report runs them (e0, Je_end)",
    "code": "the bands' code (pipeline/validation_*.py)",
}


def bands_path(folder, stem: str) -> Path:
    """<folder>/<stem>_posterior_bands.npz: beside the calibrated set <stem>.toml and its posterior."""
    return Path(folder) / f"{stem}{SUFFIX}"


def tests_sha(tests: dict) -> str:
    """Short sha256 of the test definitions {name: Heating | Cooling} (their fields, sorted)."""
    text = json.dumps({n: dataclasses.asdict(t) for n, t in tests.items()}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def code_sha() -> str:
    h = hashlib.sha256()
    for m in CODE:
        h.update((CODE_ROOT / "pipeline" / f"{m}.py").read_bytes())
    return h.hexdigest()[:16]


def digest_parts(inputs: str | None, calibration, posterior, tests: dict) -> dict:
    """{part: short sha256} of PARTS (None: that file is missing)."""
    return {"inputs": inputs, "calibration": file_sha(calibration), "posterior": file_sha(posterior),
            "tests": tests_sha(tests), "code": code_sha()}


def combined(parts: dict) -> str:
    """The bands' digest: short sha256 of all parts."""
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:16]


def write(path, bands: ValidationBands, plan, meta: dict) -> dict:
    """Write the bands file (npz, then its JSON header, each atomically); returns the header (as
    read back).
    meta: provenance, command, seed, posterior file, spec, the digest's parts."""
    from constitutive.params import atomic_output, atomic_write

    path = Path(path)
    head = dict(meta, **{
        "quantiles": list(QUANTILES),
        "draws": len(bands.rows),
        "refine": plan.refine,
        "run_cpu_limit": plan.cpu_limit,
        "digest": combined(meta["digest_parts"]),
        "digest_of": PARTS,
        "tests": {t: {"columns": list(plan.columns[t]),
                      "axis": "J_e since the start of cooling" if isinstance(test, Cooling) else "J_e",
                      "axis_end": axis_end(test),
                      "ok": bands.ok[t], "failed": bands.failed[t], "failure_causes": bands.causes[t],
                      "cpu_seconds_per_draw": round(bands.cpu_seconds[t], 3),
                      "definition": dataclasses.asdict(test)}
                  for t, test in plan.tests.items()},
    })
    text = json.dumps(head, indent=2, sort_keys=True, default=str)
    arrays = {"rows": bands.rows, "header": np.array(text)}
    arrays.update({f"grid:{t}": g for t, g in bands.grid.items()})
    arrays.update({f"q:{t}:{c}": q for (t, c), q in bands.q.items()})
    atomic_output(path, lambda fh: np.savez_compressed(fh, **arrays))
    atomic_write(path.with_suffix(".json"), text + "\n")
    return json.loads(text)


def read(path) -> tuple[ValidationBands, dict]:
    """(bands, header) of a bands file; UserError if there is none."""
    arrays, head = read_npz(path, "bands file")
    tests = head["tests"]
    bands = ValidationBands(
        grid={t: arrays[f"grid:{t}"] for t in tests},
        q={(t, c): arrays[f"q:{t}:{c}"] for t, v in tests.items() for c in v["columns"]},
        ok={t: v["ok"] for t, v in tests.items()},
        failed={t: v["failed"] for t, v in tests.items()},
        causes={t: v["failure_causes"] for t, v in tests.items()},
        cpu_seconds={t: v["cpu_seconds_per_draw"] for t, v in tests.items()},
        rows=arrays["rows"],
    )
    return bands, head


@dataclass(frozen=True)
class BandsStatus:
    """What the figures draw: `bands` when the file at `path` belongs to their inputs, else None;
    `note`: the report's sentence on them (where they come from and what failed, or why not drawn)."""

    bands: ValidationBands | None
    path: Path
    note: str


def status(calibration, campaign, preset: str, dem_dir) -> BandsStatus:
    """The bands beside the calibrated set `calibration` (<stem>_posterior_bands.npz), checked
    part by part against the figures' inputs: the campaign as run (`campaign`, its file), the
    preset and the DEM folder."""
    calibration, dem_dir = Path(calibration), Path(dem_dir)
    path = bands_path(calibration.parent, calibration.stem)
    how = f"`phasebench posterior --preset {preset} --data {rel(dem_dir)}`"
    if not path.exists():
        return BandsStatus(None, path, f"No posterior-predictive bands: there is no `{path.name}` beside "
                                       f"`{calibration.name}`, so the validation figures are drawn without them "
                                       f"(made by {how}).")
    bands, head = read(path)
    spec = Path(head["spec"]) if Path(head["spec"]).is_absolute() else ROOT / head["spec"]
    inputs = inputs_digest(campaign.path, spec, dem_dir) if spec.exists() else None
    tests = {t: test for t, test in campaign.tests.items() if t in head["tests"]}  # in campaign order
    now = digest_parts(inputs, calibration, path.with_name(head["posterior"]), tests)
    if len(tests) < len(head["tests"]) or combined(now) != head["digest"]:
        was = head["digest_parts"]
        diff = [f"{PARTS[k]} (recorded {was.get(k)}, now {now[k]})" for k in PARTS if was.get(k) != now[k]]
        if len(tests) < len(head["tests"]):
            diff.append("tests this campaign does not have: " + ", ".join(t for t in head["tests"] if t not in tests))
        return BandsStatus(None, path, f"**Posterior-predictive bands not drawn: `{path.name}` is stale.** It was "
                                       f"computed from other inputs than this report's: {'; '.join(diff)}. Rerun "
                                       f"{how}.")
    failed = [f"{t} {v['failed']} ({'; '.join(f'{c}: {k}' for c, k in v['failure_causes'].items())})"
              for t, v in ((t, head["tests"][t]) for t in tests) if v["failed"]]
    return BandsStatus(bands, path, (
        f"Shaded: the calibrated model's posterior-predictive 5-95% band, from `{path.name}` ({head['draws']} draws of "
        f"the posterior `{head['posterior']}`, seed {head['seed']}; digest {head['digest']}), on the held-out tests "
        f"{', '.join(tests)}. Draws whose run failed, left out of a test's band: "
        + (", ".join(failed) if failed else "none") + "."))


def markdown(head: dict) -> str:
    """The posterior report's section on the validation bands."""
    lines = ["### Posterior-predictive bands of the validation tests", "",
             f"{head['draws']} posterior draws (the rows of the calibration tests' bands, seed {head['seed']}), each "
             f"held-out test run as `phasebench figures` runs it (driver step factor {head['refine']:g}, at most "
             f"{head['run_cpu_limit']:g} s of CPU time per run); file `{head['file']}`, digest {head['digest']}. The "
             "figures draw them only while every part of the digest is that of their inputs.", "",
             "| test | columns | axis | draws ok | failed | why | CPU s per draw |", "|---|---|---|---|---|---|---|"]
    for t, v in head["tests"].items():
        why = "; ".join(f"{c}: {k}" for c, k in v["failure_causes"].items()) or "-"
        lines.append(f"| {t} | {', '.join(v['columns'])} | {v['axis']} | {v['ok']} | {v['failed']} | {why} "
                     f"| {v['cpu_seconds_per_draw']:.2f} |")
    return "\n".join(lines) + "\n"

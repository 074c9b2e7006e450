"""What dem/Snakefile needs besides rules: run inputs and their hash, stamps, checkpoint
validity, and the end-of-campaign status read from the job logs.

A DEM run (a specimen or a test) is determined by its definition in campaign.toml (tags
excluded), the preset, the DEM numerics, the micro parameters and the content of
dem/yade_scripts/*.py. Their hash is written to a stamp file (rewritten only when it changes,
so its mtime drives Snakemake) and recorded in every finalized table (so a committed table
stays final on a fresh clone).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
import shutil
import time
from pathlib import Path

from pipeline.campaign import Campaign, Cooling, Heating
from pipeline.errors import UserError

ROOT = Path(__file__).resolve().parent.parent
SCRIPTS_DIR = ROOT / "dem" / "yade_scripts"
FAILED = "phasebench-dem: FAILED"  # the line a failed job's log ends with (dem/Snakefile appends it)
PROGRESS = "PHASEBENCH "           # progress lines of the YADE scripts


# A specimen depends on prepare.py and what it imports, and on the [dem] keys it reads, only:
# editing the servo or an output interval must not redo hours of specimen preparation.
SPECIMEN_SCRIPTS = ("prepare.py", "common.py", "measure.py")
SPECIMEN_DEM_KEYS = ("kt_kn", "rotations", "dt_fraction", "unbalanced_tol", "prep_strain_rate")
SPECIMEN_DEM_PREFIX = "prep_"


def scripts_hash(directory: str | os.PathLike = SCRIPTS_DIR, names: tuple[str, ...] | None = None) -> str:
    """Content hash (sha256, hex) of the *.py in `directory` (all, or those in `names`):
    names and bytes, sorted by name."""
    h = hashlib.sha256()
    for path in sorted(Path(directory).glob("*.py")):
        if names is not None and path.name not in names:
            continue
        h.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def _definition(obj) -> dict:
    """A test or specimen as plain data, without `groups` (tags that change no run)."""
    d = dataclasses.asdict(obj)
    d.pop("groups", None)
    if isinstance(obj, (Heating, Cooling)):
        d["kind"] = obj.kind
    for h in (d, d.get("source")):  # not set: the definition of a heating test without the key
        if isinstance(h, dict) and "Je_max" in h and h["Je_max"] is None:
            h.pop("Je_max")
    if isinstance(obj, Cooling):
        d["source"].pop("groups", None)
        if d["output_dt"] is None:  # not set: the definition (and its hash) of a test without the key
            d.pop("output_dt")
    return d


def run_inputs(campaign: Campaign, preset: str, *, test: str | None = None, specimen: str | None = None,
               scripts: str | None = None) -> dict:
    """Everything that determines one DEM run (give test= or specimen=), as plain data.

    scripts: the scripts_hash() to record for a test (computed if None). A specimen records
    the hash of SPECIMEN_SCRIPTS and only the [dem] keys preparation reads.
    """
    if (test is None) == (specimen is None):
        raise ValueError("give exactly one of test= and specimen=")
    preset_d = dataclasses.asdict(campaign.preset(preset))
    micro = dataclasses.asdict(campaign.micro)
    if test is not None:
        return dict(test=_definition(campaign.test(test)), preset=preset_d, micro=micro,
                    dem=dataclasses.asdict(campaign.dem),
                    scripts_sha256=scripts if scripts is not None else scripts_hash())
    if specimen not in campaign.specimens:
        raise UserError(f"unknown specimen {specimen!r} in {campaign.path}; known: {', '.join(campaign.specimens)}")
    dem = {k: v for k, v in dataclasses.asdict(campaign.dem).items()
           if k in SPECIMEN_DEM_KEYS or k.startswith(SPECIMEN_DEM_PREFIX)}
    return dict(specimen=_definition(campaign.specimens[specimen]),
                preset={k: preset_d[k] for k in ("name", "n_particles", "seed")}, micro=micro, dem=dem,
                scripts_sha256=scripts_hash(names=SPECIMEN_SCRIPTS))


def stage2_key(campaign: Campaign, preset: str, specimen: str) -> str:
    """Hash naming the end state of a specimen's stages I-II (prepare.py): its run inputs
    without its name, final I1 and target e0, so specimens differing only in I1 share it."""
    inputs = run_inputs(campaign, preset, specimen=specimen)
    for key in ("name", "I1", "e0"):
        inputs["specimen"].pop(key)
    return inputs_hash(inputs)[:16]


def inputs_hash(inputs: dict) -> str:
    """sha256 (hex) of the canonical JSON of run_inputs(...)."""
    return hashlib.sha256(json.dumps(inputs, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def write_stamp(path: str | os.PathLike, inputs: dict) -> str:
    """Write {inputs_hash, inputs} to `path` unless it already holds exactly that; return the hash.

    Unchanged content keeps the file's mtime: Snakemake then sees nothing new.
    """
    path = Path(path)
    digest = inputs_hash(inputs)
    text = json.dumps({"inputs_hash": digest, "inputs": inputs}, indent=1, sort_keys=True) + "\n"
    if not path.exists() or path.read_text() != text:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
    return digest


def table_is_current(out_csv: str | os.PathLike, digest: str) -> bool:
    """True if out_csv and its JSON exist and the JSON's inputs_hash equals `digest`."""
    out_csv = Path(out_csv)
    meta = out_csv.with_suffix(".json")
    if not (out_csv.exists() and meta.exists()):
        return False
    try:
        return json.loads(meta.read_text()).get("inputs_hash") == digest
    except (OSError, json.JSONDecodeError):
        return False


END_STATES = "end_states"   # data/dem/P/end_states/TEST.yade.gz (+ .json): committed heating end states
SPECIMENS = "specimens"     # data/dem/P/specimens/NAME.{yade.gz,spherepack.txt,json} (+ NAME.inputs.json)
SPECIMEN_EXTS = ("yade.gz", "spherepack.txt", "json")
STAGE2 = "stage2"           # .../specimens/stage2/KEY.yade.gz: shared stage I-II states (+ partial checkpoints)


def store_committed(files: dict[Path, Path], side: Path, name: str, digest: str) -> None:
    """Copy each source to its destination (files: {dest: source}) beside the tables, then write
    `side`, a JSON recording the run's inputs_hash and each file's sha256; all atomically."""
    shas = {}
    for dest, source in files.items():
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = dest.with_name(dest.name + ".tmp")
        shutil.copyfile(source, tmp)
        os.replace(tmp, dest)
        shas[dest.name] = hashlib.sha256(dest.read_bytes()).hexdigest()
    side_tmp = side.with_name(side.name + ".tmp")
    side_tmp.write_text(json.dumps({"name": name, "inputs_hash": digest, "sha256": shas}, indent=1) + "\n")
    os.replace(side_tmp, side)


def is_committed(side: Path, digest: str) -> bool:
    """True if `side` (store_committed) records inputs_hash `digest` and its files have the
    recorded bytes."""
    try:
        rec = json.loads(side.read_text())
        return rec.get("inputs_hash") == digest and bool(rec.get("sha256")) and all(
            hashlib.sha256((side.parent / f).read_bytes()).hexdigest() == sha for f, sha in rec["sha256"].items())
    except (OSError, json.JSONDecodeError, AttributeError):
        return False


def end_state_path(data_dir: str | os.PathLike, test: str) -> Path:
    """Where the committed end state of heating test `test` lives (a cooling test's start)."""
    return Path(data_dir) / END_STATES / f"{test}.yade.gz"


def store_end_state(run_dir: str | os.PathLike, data_dir: str | os.PathLike, test: str, digest: str) -> Path:
    """Commit run_dir/end.yade.gz (YADE's gzip state, 3-4 MB at 5000 spheres) beside the tables,
    with its inputs_hash and sha256 (END_STATES/TEST.json)."""
    dest = end_state_path(data_dir, test)
    store_committed({dest: Path(run_dir) / "end.yade.gz"}, dest.with_name(f"{test}.json"), test, digest)
    return dest


def committed_end_state(data_dir: str | os.PathLike, test: str, digest: str) -> Path | None:
    """The committed end state of `test` if it was made with the inputs of `digest` and its
    bytes are those recorded; else None (the heating stage then runs for it)."""
    state = end_state_path(data_dir, test)
    return state if is_committed(state.with_name(f"{test}.json"), digest) else None


def specimen_files(folder: str | os.PathLike, name: str) -> dict[str, Path]:
    """{ext: path} of specimen `name`'s files in `folder` (work/dem/P/specimens or its data twin)."""
    return {x: Path(folder) / f"{name}.{x}" for x in SPECIMEN_EXTS}


def store_specimen(work_dir: str | os.PathLike, data_dir: str | os.PathLike, name: str, digest: str,
                   stage2: str) -> None:
    """Commit specimen `name` (its three files in work_dir = work/dem/P/specimens) to
    data/dem/P/specimens/ with NAME.inputs.json, and its shared stage I-II state stage2/STAGE2.yade.gz
    if not there yet (so that the other specimens of that key start from it on a fresh clone)."""
    dest = Path(data_dir) / SPECIMENS
    src = specimen_files(work_dir, name)
    store_committed({dest / p.name: p for p in src.values()}, dest / f"{name}.inputs.json", name, digest)
    shared = Path(work_dir) / STAGE2 / f"{stage2}.yade.gz"
    if shared.exists() and not (dest / STAGE2 / shared.name).exists():
        (dest / STAGE2).mkdir(parents=True, exist_ok=True)
        tmp = dest / STAGE2 / (shared.name + ".tmp")
        shutil.copyfile(shared, tmp)
        os.replace(tmp, dest / STAGE2 / shared.name)


def committed_specimen(data_dir: str | os.PathLike, name: str, digest: str) -> dict[str, Path] | None:
    """{ext: path} of specimen `name` committed in data/dem/P/specimens/ if made with the inputs of
    `digest` and unchanged since; else None (rule specimen then makes it in work/)."""
    folder = Path(data_dir) / SPECIMENS
    return specimen_files(folder, name) if is_committed(folder / f"{name}.inputs.json", digest) else None


def seed_stage2(data_dir: str | os.PathLike, work_dir: str | os.PathLike, key: str) -> list[Path]:
    """Copy the committed stage I-II states of `key` (done, KEY.yade.gz, or a partial checkpoint,
    KEY.DIGEST.partial.yade.gz) into work/dem/P/specimens/stage2/ where missing, so that prepare.py
    starts from them (it discards a checkpoint made with other scripts); return the copies."""
    src, dest = Path(data_dir) / SPECIMENS / STAGE2, Path(work_dir) / STAGE2
    copied = []
    for f in sorted(src.glob(f"{key}.yade.gz")) + sorted(src.glob(f"{key}.*.partial.yade.gz")):
        if not (dest / f.name).exists():
            dest.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(f, dest / (f.name + ".tmp"))
            os.replace(dest / (f.name + ".tmp"), dest / f.name)
            copied.append(dest / f.name)
    return copied


def mark_stale(marker: str | os.PathLike, out_csv: str | os.PathLike, digest: str) -> bool:
    """Make `marker` newer than out_csv if out_csv exists with another inputs_hash; True then.

    Snakemake compares mtimes only: a stale table newer than its stamp (pulled from git, say)
    would pass for up to date. The marker, an input of the table's rule, forces the rebuild.
    A marker no longer needed is removed.
    """
    marker, out_csv = Path(marker), Path(out_csv)
    if not out_csv.exists() or table_is_current(out_csv, digest):
        marker.unlink(missing_ok=True)
        return False
    t_table = max(out_csv.stat().st_mtime, out_csv.with_suffix(".json").stat().st_mtime
                  if out_csv.with_suffix(".json").exists() else 0.0)
    if not marker.exists() or marker.stat().st_mtime <= t_table:
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.write_text(f"{out_csv} was made with other inputs than {digest}\n")
        t = max(time.time(), t_table + 1.0)
        os.utime(marker, (t, t))
    return True


def discard_stale_checkpoints(run_dir: str | os.PathLike, stamp: str | os.PathLike) -> bool:
    """Before a stage runs: remove run_dir/checkpoints/ if they were made with other inputs.

    run_dir/inputs.json records the stamp the checkpoints belong to; it is replaced by the
    current one. Returns True if checkpoints were discarded.
    """
    run_dir = Path(run_dir)
    record, current = run_dir / "inputs.json", Path(stamp).read_text()
    stale = record.exists() and record.read_text() != current
    if stale:
        shutil.rmtree(run_dir / "checkpoints", ignore_errors=True)
    run_dir.mkdir(parents=True, exist_ok=True)
    record.write_text(current)
    return stale


def log_status(path: str | os.PathLike) -> tuple[str | None, str]:
    """(state, detail) of one job log: ("FAILED", exit and last error line), ("ran", last
    progress or output line), or (None, "") if there is no log."""
    p = Path(path)
    if not p.exists():
        return None, ""
    lines = [line.rstrip() for line in p.read_text(errors="replace").splitlines() if line.strip()]
    if lines and lines[-1].startswith(FAILED):
        body = lines[:-1]
        errors = [line for line in body if re.search(r"error|exception|killed|traceback", line, re.I)]
        why = (errors or body or [""])[-1].strip()
        return "FAILED", f"{lines[-1][len(FAILED):].strip()} {why[:200]}".strip()
    progress = [line for line in lines if line.startswith(PROGRESS)]
    return "ran", (progress or lines or [""])[-1][:200]


def wall_time(benchmark: str | os.PathLike, meta: str | os.PathLike | None = None) -> float | None:
    """Wall time [s] of a job: Snakemake's benchmark.tsv (first column, s), else the
    'wall_time' of a run's JSON metadata, else None."""
    try:
        return float(Path(benchmark).read_text().splitlines()[1].split("\t")[0])
    except (OSError, IndexError, ValueError):
        pass
    try:
        return float(json.loads(Path(meta).read_text())["wall_time"]) if meta else None
    except (OSError, KeyError, TypeError, ValueError, json.JSONDecodeError):
        return None


def campaign_status(campaign: Campaign, preset: str, work: str | os.PathLike, data: str | os.PathLike,
                    scripts: str | None = None) -> list[tuple[str, str, str]]:
    """(name, state, detail) per specimen and test of a preset: done (wall time, if known),
    FAILED (why), incomplete (killed: last progress line), or not run (what it waits for).

    work, data: work/dem/P and data/dem/P; logs in work/logs/ named as in dem/Snakefile.
    """
    work, data = Path(work), Path(data)
    logs = work / "logs"
    scripts = scripts if scripts is not None else scripts_hash()
    out = []
    specimens = sorted({t.specimen.name for t in campaign.tests.values() if isinstance(t, Heating)})
    for s in specimens:
        if all((work / "specimens" / f"{s}.{x}").exists() for x in ("yade.gz", "spherepack.txt", "json")):
            wall = _wall(logs / f"specimen_{s}.benchmark.tsv", work / "specimens" / f"{s}.json")
            out.append((f"specimen {s}", "done", wall))
            continue
        state, detail = log_status(logs / f"specimen_{s}.log")
        status = {"ran": "incomplete (killed or interrupted)"}.get(state, state or "not run")
        out.append((f"specimen {s}", status, detail))
    for name, test in campaign.tests.items():
        digest = inputs_hash(run_inputs(campaign, preset, test=name, scripts=scripts))
        if table_is_current(data / f"{name}.csv", digest):
            out.append((name, "done", _wall(logs / f"stage_{name}.benchmark.tsv", data / f"{name}.json")))
            continue
        stage, detail = log_status(logs / f"stage_{name}.log")
        fin, fin_detail = log_status(logs / f"finalize_{name}.log")
        if fin == "FAILED":
            out.append((name, "FAILED (post-processing)", fin_detail))
        elif stage == "FAILED":
            out.append((name, "FAILED", detail))
        elif stage == "ran" and not (work / "runs" / name / "end.yade.gz").exists():
            out.append((name, "incomplete (killed or interrupted)", detail))
        else:
            needs = test.source.name if isinstance(test, Cooling) else f"specimen {test.specimen.name}"
            out.append((name, "not run", f"waits for {needs}"))
    return out


def _wall(benchmark, meta) -> str:
    w = wall_time(benchmark, meta)
    return "" if w is None else f"wall {w:.0f} s"


def summary_text(campaign: Campaign, preset: str, work, data, scripts: str | None = None) -> str:
    """The campaign_status table as text, headed by a one-line verdict."""
    rows = campaign_status(campaign, preset, work, data, scripts)
    bad = [r for r in rows if r[1] != "done"]
    walls = [float(d.split()[1]) for _, s, d in rows if s == "done" and d.startswith("wall ")]
    head = (f"DEM campaign, preset {preset}: "
            + ("complete" if not bad else f"{len(bad)} of {len(rows)} not done "
               f"({sum('FAILED' in r[1] for r in rows)} failed)")
            + f"; wall time of the runs done {sum(walls) / 3600:.2f} h; logs in {Path(work) / 'logs'}/")
    return "\n".join([head] + [f"  {n:22s} {s:34s} {d}".rstrip() for n, s, d in rows]) + "\n"

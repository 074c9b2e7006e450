"""dem/Snakefile as a DAG: jobs, their order, and what reruns (dry runs of the tiny preset).

Each dry run (snakemake -n) happens in a temporary working directory with a temporary copy
of campaign.toml (--config campaign=...), so the repository's work/ and data/ are never
touched. "Running" a job is simulated by giving its outputs mtimes later than its inputs:
the YADE runs themselves are tested elsewhere; here only Snakemake's decisions are.
"""
from __future__ import annotations

import dataclasses
import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest
import tomli_w
import yaml

from pipeline import dem_engine as eng
from pipeline.campaign import Cooling, Heating, load_campaign
from pipeline.dem_run import Layout, specimen_start

ROOT = Path(__file__).resolve().parent.parent
SNAKEFILE = ROOT / "dem" / "Snakefile"
SNAKEMAKE = Path(sys.executable).parent / "snakemake"
PRESET = "tiny"


def snakemake(workdir: Path, campaign: Path, *args: str, preset: str = PRESET) -> subprocess.CompletedProcess:
    cmd = [str(SNAKEMAKE), "-s", str(SNAKEFILE), "--directory", str(workdir), "--cores", "1",
           "--config", f"preset={preset}", f"campaign={campaign}", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


def dry_run(workdir: Path, campaign: Path) -> list[dict]:
    """The jobs a run would execute: [{rule, wildcards, input, output}] (parsed from -n)."""
    res = snakemake(workdir, campaign, "-n")
    assert res.returncode == 0, res.stderr + res.stdout
    jobs = []
    for block in re.split(r"\n(?=\[[^\]]+\]\nrule )", res.stdout)[1:]:
        lines = block.splitlines()
        job = {"rule": re.match(r"rule (\w+):", lines[1]).group(1), "wildcards": {}, "input": [], "output": []}
        for line in lines[2:]:
            key, _, value = line.strip().partition(": ")
            if key in ("input", "output"):
                job[key] = value.split(", ")
            elif key == "wildcards":
                job["wildcards"] = dict(kv.split("=", 1) for kv in value.split(", "))
        jobs.append(job)
    if not jobs:
        assert "Nothing to be done" in res.stdout + res.stderr, res.stdout
    return jobs


def name(job) -> str:
    """'rule' or 'rule:wildcard' (finalize jobs named after their test)."""
    wc = job["wildcards"]
    return job["rule"] + (":" + next(iter(wc.values())) if wc else "")


def names(jobs) -> set[str]:
    return {name(j) for j in jobs}


def edges(jobs) -> set[tuple[str, str]]:
    """(upstream, downstream) job pairs: downstream reads a file that upstream writes."""
    producer = {f: name(j) for j in jobs for f in j["output"]}
    return {(producer[f], name(j)) for j in jobs for f in j["input"] if f in producer}


def execute(workdir: Path, jobs) -> None:
    """Stand-in for running the jobs: create each output, later than everything it depends on.

    Times lie in the past (existing files moved back before them), so that a stamp the next
    parse rewrites is newer, as it would be after a real run.
    """
    base = time.time() - 1000
    for p in workdir.rglob("*"):
        if p.is_file() and p.stat().st_mtime > base:
            os.utime(p, (base, base))
    level: dict[str, int] = {}
    deps = edges(jobs)

    def depth(n):
        if n not in level:
            level[n] = 1 + max((depth(u) for u, d in deps if d == n), default=0)
        return level[n]

    for j in jobs:
        for f in j["output"]:
            p = workdir / f
            p.parent.mkdir(parents=True, exist_ok=True)
            p.touch()
            if j["rule"] == "finalize" and f.endswith(".json"):  # finalize records the inputs' hash
                stamp = workdir / "work" / "dem" / PRESET / "inputs" / f"test_{j['wildcards']['test']}.json"
                p.write_text(json.dumps({"inputs_hash": json.loads(stamp.read_text())["inputs_hash"]}))
            os.utime(p, (base + depth(name(j)), base + depth(name(j))))


@pytest.fixture()
def campaign_copy(tmp_path):
    """(workdir, campaign path, edit) with edit(test, key, value) rewriting the copy."""
    path = tmp_path / "campaign.toml"
    shutil.copy(ROOT / "campaign.toml", path)
    work = tmp_path / "run"
    work.mkdir()

    def edit(test, key, value):
        data = tomllib.loads(path.read_text())
        data["tests"][test][key] = value
        path.write_text(tomli_w.dumps(data))
    return work, path, edit


def test_dag_has_every_test_in_order(campaign_copy):
    work, path, _ = campaign_copy
    c = load_campaign(path)
    jobs = dry_run(work, path)
    specimens = {t.specimen.name for t in c.tests.values() if isinstance(t, Heating)}
    assert names(jobs) == ({f"specimen:{s}" for s in specimens} | {f"stage:{t}" for t in c.tests}
                           | {f"finalize:{t}" for t in c.tests} | {"tables", "all"})
    e = edges(jobs)
    for t in c.tests.values():
        up = f"stage:{t.source.name}" if isinstance(t, Cooling) else f"specimen:{t.specimen.name}"
        assert {u for u, d in e if d == f"stage:{t.name}"} == {up}, t.name  # and nothing else
        assert (f"stage:{t.name}", f"finalize:{t.name}") in e
        assert (f"finalize:{t.name}", "tables") in e
    assert ("stage:H_0-100_2", "stage:C_100-0_8") in e and ("specimen:dense", "stage:H_0-10_3") in e
    # the loose specimens at other pressures wait for loose's stage I-II state (shared)
    assert {u for u, d in e if d == "specimen:loose_15kPa"} == {"specimen:loose"}
    assert not {u for u, d in e if d in ("specimen:loose", "specimen:dense")}
    assert ("tables", "all") in e
    # every output is a file under work/dem/tiny or data/dem/tiny; checkpoints are not outputs
    outputs = [f for j in jobs for f in j["output"]]
    assert all(f.startswith(("work/dem/tiny/", "data/dem/tiny/")) for f in outputs)
    assert not any("checkpoint" in f for f in outputs)
    assert {"data/dem/tiny/steady.csv", "data/dem/tiny/phase_diagram.csv"} <= set(outputs)


def test_only_yade_jobs_hold_a_yade_slot(campaign_copy):
    """`make dem` gives snakemake JOBS + 1 cores and JOBS yade slots: the YADE jobs (specimen,
    stage) each hold one, so the cheap finalize and tables jobs always find a core free and a
    table lands in data/ as soon as its run ends."""
    work, path, _ = campaign_copy
    res = snakemake(work, path, "-n", "--cores", "3", "--resources", "yade=2")
    assert res.returncode == 0, res.stderr + res.stdout
    held = {}
    for block in re.split(r"\n(?=\[[^\]]+\]\n(?:local)?rule )", res.stdout)[1:]:
        rule = re.search(r"rule (\w+):", block).group(1)
        held.setdefault(rule, set()).add(bool(re.search(r"resources: .*\byade=1\b", block)))
    assert held["specimen"] == held["stage"] == {True}
    assert held["finalize"] == held["tables"] == {False}
    assert "yade=$(JOBS)" in (ROOT / "Makefile").read_text()


def test_unchanged_skips_changed_reruns_with_its_descendants(campaign_copy):
    work, path, edit = campaign_copy
    execute(work, dry_run(work, path))
    assert dry_run(work, path) == []                       # unchanged: nothing to do
    edit("H_0-10_1", "groups", ["calibration"])            # groups are tags, not inputs
    assert dry_run(work, path) == []
    edit("C_100-0_8", "decel", 2.0e4)                      # a cooling test's definition
    jobs = dry_run(work, path)
    assert names(jobs) == {"stage:C_100-0_8", "finalize:C_100-0_8", "tables", "all"}
    execute(work, jobs)
    edit("H_0-100_2", "Je_dot_f", 90.0)                    # a heating test: its cooling tests follow
    jobs = dry_run(work, path)
    assert names(jobs) == {"stage:H_0-100_2", "finalize:H_0-100_2", "stage:C_100-0_7", "finalize:C_100-0_7",
                           "stage:C_100-0_8", "finalize:C_100-0_8", "tables", "all"}
    execute(work, jobs)
    data = tomllib.loads(path.read_text())                 # the preset: everything
    data["presets"][PRESET]["seed"] = 2
    path.write_text(tomli_w.dumps(data))
    c = load_campaign(path)
    specimens = {f"specimen:{t.specimen.name}" for t in c.tests.values() if isinstance(t, Heating)}
    stages = {f"{r}:{t}" for t in c.tests for r in ("stage", "finalize")}
    assert names(dry_run(work, path)) == specimens | stages | {"tables", "all"}


def test_committed_tables_are_final_without_work(campaign_copy):
    """A fresh clone: data/dem/P/*.json with the current inputs_hash, no work/ -> nothing reruns;
    a stale one reruns that test only (and its heating stage for the end state)."""
    work, path, _ = campaign_copy
    c = load_campaign(path)
    data = work / "data" / "dem" / PRESET
    data.mkdir(parents=True)
    scripts = eng.scripts_hash()
    for t in c.tests:
        (data / f"{t}.csv").write_text("t\n0.0\n")
        digest = eng.inputs_hash(eng.run_inputs(c, PRESET, test=t, scripts=scripts))
        (data / f"{t}.json").write_text(json.dumps({"inputs_hash": digest}))
    jobs = dry_run(work, path)
    assert names(jobs) == {"tables", "all"}  # only the steady tables are missing
    execute(work, jobs)
    (data / "C_10-0_6.json").write_text(json.dumps({"inputs_hash": "older"}))
    assert names(dry_run(work, path)) == {"specimen:loose", "stage:H_0-10_1", "stage:C_10-0_6",
                                          "finalize:C_10-0_6", "tables", "all"}


def test_a_committed_end_state_spares_the_heating_stage(campaign_copy, tmp_path):
    """Issue 19: a cooling test whose heating table is current and whose heating end state is
    committed (data/dem/P/end_states/, with the same inputs_hash and sha256) reruns alone; an end
    state recorded for other inputs, or whose bytes changed, is not used."""
    work, path, _ = campaign_copy
    c = load_campaign(path)
    data = work / "data" / "dem" / PRESET
    data.mkdir(parents=True)
    scripts = eng.scripts_hash()
    digests = {t: eng.inputs_hash(eng.run_inputs(c, PRESET, test=t, scripts=scripts)) for t in c.tests}
    for t in c.tests:
        (data / f"{t}.csv").write_text("t\n0.0\n")
        (data / f"{t}.json").write_text(json.dumps({"inputs_hash": "older" if t == "C_10-0_6" else digests[t]}))
    run = tmp_path / "heating_run"
    run.mkdir()
    (run / "end.yade.gz").write_bytes(b"state of H_0-10_1")
    state = eng.store_end_state(run, data, "H_0-10_1", digests["H_0-10_1"])
    assert eng.committed_end_state(data, "H_0-10_1", digests["H_0-10_1"]) == state
    assert names(dry_run(work, path)) == {"stage:C_10-0_6", "finalize:C_10-0_6", "tables", "all"}
    assert eng.committed_end_state(data, "H_0-10_1", "other inputs") is None
    state.write_bytes(b"another state")
    assert eng.committed_end_state(data, "H_0-10_1", digests["H_0-10_1"]) is None
    assert "stage:H_0-10_1" in names(dry_run(work, path))


def test_a_committed_specimen_spares_its_preparation(campaign_copy, tmp_path):
    """Issue 19: a specimen committed in data/dem/P/specimens/ (rule specimen does it, with
    NAME.inputs.json recording its inputs_hash and the sha256 of its three files) is not prepared
    again: its heating tests start from it, and the specimens sharing its stage I-II state start
    from the committed state (eng.seed_stage2). Other inputs, or changed bytes: prepared again."""
    work, path, _ = campaign_copy
    c = load_campaign(path)
    data = work / "data" / "dem" / PRESET
    scripts = eng.scripts_hash()
    digest = eng.inputs_hash(eng.run_inputs(c, PRESET, specimen="loose", scripts=scripts))
    made = tmp_path / "specimens"
    (made / "stage2").mkdir(parents=True)
    for ext in eng.SPECIMEN_EXTS:
        (made / f"loose.{ext}").write_text(f"loose {ext}")
    key = eng.stage2_key(c, PRESET, "loose")
    (made / "stage2" / f"{key}.yade.gz").write_text("stage I-II of the loose specimens")
    eng.store_specimen(made, data, "loose", digest, key)
    committed = eng.committed_specimen(data, "loose", digest)
    assert committed == {x: data / "specimens" / f"loose.{x}" for x in eng.SPECIMEN_EXTS}
    assert (data / "specimens" / "stage2" / f"{key}.yade.gz").read_text() == "stage I-II of the loose specimens"
    jobs = dry_run(work, path)
    assert "specimen:loose" not in names(jobs) and "specimen:dense" in names(jobs)
    heating_on_loose = [t for t in c.tests.values() if isinstance(t, Heating) and t.specimen.name == "loose"]
    for t in heating_on_loose:
        job = next(j for j in jobs if name(j) == f"stage:{t.name}")
        assert f"data/dem/{PRESET}/specimens/loose.yade.gz" in job["input"]
    assert {u for u, d in edges(jobs) if d == "specimen:loose_15kPa"} == set()
    # a fresh work/ gets the committed stage I-II state, not twice, and never another key's
    fresh = tmp_path / "fresh"
    assert [p.name for p in eng.seed_stage2(data, fresh, key)] == [f"{key}.yade.gz"]
    assert eng.seed_stage2(data, fresh, key) == [] and eng.seed_stage2(data, fresh, "0" * 16) == []
    lay = Layout(PRESET, work)
    assert specimen_start(c, PRESET, "loose", lay) == data / "specimens" / "loose.yade.gz"   # dem stage
    assert eng.committed_specimen(data, "loose", "other inputs") is None
    (data / "specimens" / "loose.spherepack.txt").write_text("another packing")
    assert eng.committed_specimen(data, "loose", digest) is None
    assert specimen_start(c, PRESET, "loose", lay) == lay.specimen("loose", "yade.gz")
    assert "specimen:loose" in names(dry_run(work, path))


def test_bad_preset_is_one_clear_error(campaign_copy):
    work, path, _ = campaign_copy
    res = snakemake(work, path, "-n", preset="huge")
    assert res.returncode != 0
    out = res.stdout + res.stderr
    assert "unknown preset 'huge'" in out and "known: paper, quick, tiny" in out


def test_profiles(campaign_copy):
    default = yaml.safe_load((ROOT / "dem" / "profiles" / "default" / "config.yaml").read_text())
    assert default["rerun-triggers"] == ["mtime"] and default["rerun-incomplete"] is True
    cfg = yaml.safe_load((ROOT / "dem" / "profiles" / "slurm" / "config.yaml").read_text())
    assert cfg["executor"] == "slurm" and cfg["default-resources"]["cpus_per_task"] == 1
    if importlib.util.find_spec("snakemake_executor_plugin_slurm") is None:
        pytest.skip("snakemake-executor-plugin-slurm not installed (pip install -e '.[slurm]'): profile not dry-run")
    work, path, _ = campaign_copy
    res = snakemake(work, path, "-n", "--profile", str(ROOT / "dem" / "profiles" / "slurm"))
    assert res.returncode == 0, res.stdout + res.stderr
    stage = res.stdout[res.stdout.index("rule stage:"):]
    assert "cpus_per_task=1" in stage.split("\n[")[0] and "runtime=360" in stage.split("\n[")[0]


# ----- pipeline.dem_engine: the pieces the Snakefile's decisions rest on

def test_inputs_cover_code_definition_and_source_but_not_tags(tmp_path):
    scripts = tmp_path / "yade_scripts"
    scripts.mkdir()
    (scripts / "triaxial.py").write_text("GAIN = 1\n")
    h0 = eng.scripts_hash(scripts)
    (scripts / "triaxial.py").write_text("GAIN = 2\n")
    assert eng.scripts_hash(scripts) != h0                           # a code change is an input change
    c = load_campaign()
    cool = eng.run_inputs(c, PRESET, test="C_100-0_7", scripts=h0)
    assert cool["test"]["source"]["Je_dot_f"] == 100.0              # the heating it starts from
    assert "groups" not in cool["test"] and "groups" not in cool["test"]["source"]
    assert cool["preset"]["n_particles"] == 500 and cool["scripts_sha256"] == h0
    assert eng.inputs_hash(cool) != eng.inputs_hash(eng.run_inputs(c, PRESET, test="C_100-0_8", scripts=h0))


def test_stamp_keeps_its_mtime_unless_its_content_changes(tmp_path):
    c = load_campaign()
    stamp = tmp_path / "test_H.json"
    inputs = eng.run_inputs(c, PRESET, test="H_0-10_1", scripts="x")
    eng.write_stamp(stamp, inputs)
    os.utime(stamp, (1e9, 1e9))
    assert eng.write_stamp(stamp, inputs) == eng.inputs_hash(inputs) and stamp.stat().st_mtime == 1e9
    eng.write_stamp(stamp, eng.run_inputs(c, PRESET, test="H_0-10_1", scripts="y"))
    assert stamp.stat().st_mtime > 1e9


def test_checkpoints_survive_only_with_the_inputs_they_were_made_with(tmp_path):
    run, stamp = tmp_path / "runs" / "H", tmp_path / "stamp.json"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "step_20000.yade.gz").write_text("state")
    stamp.write_text('{"inputs_hash": "a"}')
    assert not eng.discard_stale_checkpoints(run, stamp)              # first run: kept, recorded
    assert not eng.discard_stale_checkpoints(run, stamp)              # resume with the same inputs: kept
    assert (run / "checkpoints" / "step_20000.yade.gz").exists()
    stamp.write_text('{"inputs_hash": "b"}')
    assert eng.discard_stale_checkpoints(run, stamp) and not (run / "checkpoints").exists()


def test_campaign_status_says_what_failed_and_why(tmp_path):
    c = load_campaign()
    work, data = tmp_path / "work", tmp_path / "data"
    logs = work / "logs"
    logs.mkdir(parents=True)
    for s in ("loose", "dense"):
        for x in ("yade.gz", "spherepack.txt", "json"):
            (work / "specimens").mkdir(exist_ok=True)
            (work / "specimens" / f"{s}.{x}").touch()
    data.mkdir()
    digest = eng.inputs_hash(eng.run_inputs(c, PRESET, test="H_0-10_1", scripts="s"))
    (data / "H_0-10_1.csv").touch()
    (data / "H_0-10_1.json").write_text(json.dumps({"inputs_hash": digest, "wall_time": 99.0}))
    (logs / "stage_H_0-10_1.benchmark.tsv").write_text("s\th:m:s\tmax_rss\n412.5\t0:06:52\t80.1\n")
    (logs / "stage_H_0-10_3.log").write_text('PHASEBENCH {"J_e": 0.31}\nTraceback (most recent call last):\n'
                                            "RuntimeError: servo lost I1 (2.4e5 Pa)\n" + eng.FAILED + " (exit 1)\n")
    (logs / "stage_H_0-100_2.log").write_text('PHASEBENCH {"J_e": 0.52, "step": 11000}\n')   # killed mid-run
    status = {n: (s, d) for n, s, d in eng.campaign_status(c, PRESET, work, data, scripts="s")}
    assert status["H_0-10_1"] == ("done", "wall 412 s")             # Snakemake's benchmark first
    assert status["H_0-10_3"][0] == "FAILED" and "exit 1" in status["H_0-10_3"][1] \
        and "servo lost I1" in status["H_0-10_3"][1]
    assert status["H_0-100_2"] == ("incomplete (killed or interrupted)", 'PHASEBENCH {"J_e": 0.52, "step": 11000}')
    assert status["C_100-0_7"] == ("not run", "waits for H_0-100_2")
    assert status["specimen loose"] == ("done", "") and status["specimen loose_15kPa"][0] == "not run"
    text = eng.summary_text(c, PRESET, work, data, scripts="s")
    assert text.splitlines()[0].startswith(f"DEM campaign, preset {PRESET}: {len(c.tests) + 3 - 1} of")
    assert "wall time of the runs done 0.11 h" in text.splitlines()[0]


def test_specimen_stamp_ignores_the_servo_and_output_settings(tmp_path):
    """Editing triaxial.py/servo.py or the servo gain redoes the tests, never the specimens."""
    c = load_campaign()
    spec = eng.run_inputs(c, PRESET, specimen="loose")
    test = eng.run_inputs(c, PRESET, test="H_0-10_1", scripts="a")
    c2 = dataclasses.replace(c, dem=dataclasses.replace(c.dem, gain=2 * c.dem.gain, output_dJe=2 * c.dem.output_dJe))
    assert eng.inputs_hash(eng.run_inputs(c2, PRESET, specimen="loose")) == eng.inputs_hash(spec)
    assert eng.inputs_hash(eng.run_inputs(c2, PRESET, test="H_0-10_1", scripts="a")) != eng.inputs_hash(test)
    c3 = dataclasses.replace(c, dem=dataclasses.replace(c.dem, prep_nu0=0.5 * c.dem.prep_nu0))
    assert eng.inputs_hash(eng.run_inputs(c3, PRESET, specimen="loose")) != eng.inputs_hash(spec)
    loose = c.specimens["loose"]
    c4 = dataclasses.replace(c, specimens=dict(c.specimens, loose=dataclasses.replace(loose,
                                                                                      prep_rate=2.0 * loose.prep_rate)))
    assert eng.inputs_hash(eng.run_inputs(c4, PRESET, specimen="loose")) != eng.inputs_hash(spec)
    assert set(eng.SPECIMEN_SCRIPTS) <= {p.name for p in eng.SCRIPTS_DIR.glob("*.py")}


def test_stage_II_is_shared_by_specimens_differing_only_in_I1():
    c = load_campaign()
    key = {n: eng.stage2_key(c, PRESET, n) for n in c.specimens}
    assert key["loose"] == key["loose_15kPa"] == key["loose_50kPa"] == key["loose_500kPa"] != key["dense"]
    faster = dataclasses.replace(c, specimens=dict(c.specimens, loose=dataclasses.replace(
        c.specimens["loose"], prep_hold_rate=2.0 * c.specimens["loose"].prep_hold_rate)))
    assert eng.stage2_key(faster, PRESET, "loose") != key["loose"]
    other_preset = eng.stage2_key(c, "quick" if PRESET != "quick" else "tiny", "loose")
    assert other_preset != key["loose"]

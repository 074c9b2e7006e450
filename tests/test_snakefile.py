"""dem/Snakefile as a DAG: jobs, their order, and what reruns (dry runs of the tiny preset).

Each dry run (snakemake -n) happens in a temporary working directory with a temporary copy
of campaign.toml (--config campaign=...), so the repository's work/ and data/ are never
touched. "Running" a job is simulated by giving its outputs mtimes later than its inputs:
the YADE runs themselves are tested elsewhere; here only Snakemake's decisions are.
"""
from __future__ import annotations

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
    assert ("tables", "all") in e
    # every output is a file under work/dem/tiny or data/dem/tiny; checkpoints are not outputs
    outputs = [f for j in jobs for f in j["output"]]
    assert all(f.startswith(("work/dem/tiny/", "data/dem/tiny/")) for f in outputs)
    assert not any("checkpoint" in f for f in outputs)
    assert {"data/dem/tiny/steady.csv", "data/dem/tiny/phase_diagram.csv"} <= set(outputs)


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
    assert names(dry_run(work, path)) == ({f"specimen:{t.specimen.name}" for t in c.tests.values() if isinstance(t, Heating)}
                                          | {f"{r}:{t}" for t in c.tests for r in ("stage", "finalize")} | {"tables", "all"})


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


def test_bad_preset_is_one_clear_error(campaign_copy):
    work, path, _ = campaign_copy
    res = snakemake(work, path, "-n", preset="huge")
    assert res.returncode != 0
    out = res.stdout + res.stderr
    assert "unknown preset 'huge'" in out and "known: paper, quick, tiny" in out


def test_slurm_profile():
    cfg = yaml.safe_load((ROOT / "dem" / "profiles" / "slurm" / "config.yaml").read_text())
    assert cfg["executor"] == "slurm" and cfg["default-resources"]["cpus_per_task"] == 1
    default = yaml.safe_load((ROOT / "dem" / "profiles" / "default" / "config.yaml").read_text())
    assert default["rerun-triggers"] == ["mtime"] and default["rerun-incomplete"] is True

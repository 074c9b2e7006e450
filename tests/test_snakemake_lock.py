"""`make dem` resumes after a killed run: the lock Snakemake leaves is removed, a live run's never."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from pipeline.snakemake_lock import is_snakemake, main, running_in

SNAKEMAKE = Path(sys.executable).with_name("snakemake")
SNAKEFILE = 'rule all:\n    output: "done"\n    shell: "sleep 120 && touch {output}"\n'
ROOT = Path(__file__).resolve().parents[1]


def start(workdir: Path) -> subprocess.Popen:
    """A real Snakemake in `workdir`, in its own process group, once it holds its lock."""
    (workdir / "Snakefile").write_text(SNAKEFILE)
    proc = subprocess.Popen([str(SNAKEMAKE), "--cores", "1", "--quiet"], cwd=workdir,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    for _ in range(600):
        if list((workdir / ".snakemake" / "locks").glob("*.lock")):
            return proc
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)
    raise AssertionError("Snakemake took no lock in 60 s")


def quick_run(workdir: Path) -> subprocess.CompletedProcess:
    """Snakemake again in `workdir`, on a rule that ends at once (a dry run does not lock)."""
    (workdir / "Snakefile").write_text(SNAKEFILE.replace("sleep 120 && ", ""))
    return subprocess.run([str(SNAKEMAKE), "--cores", "1"], cwd=workdir, capture_output=True, text=True)


def test_snakemake_command_lines():
    assert is_snakemake(["/repo/.venv/bin/python3", "/repo/.venv/bin/snakemake", "-s", "dem/Snakefile"])
    assert is_snakemake(["python", "-m", "snakemake", "--target-jobs", "stage:test=H_0-10_1"])
    assert is_snakemake(["snakemake", "--cores", "2"])
    assert not is_snakemake(["yade", "-n", "-j1", "-x", "triaxial.py", "work/snakemake/spec.json"])
    assert not is_snakemake(["bash", "-c", "tail work/dem/paper/logs/stage_H.log"])


def test_a_killed_runs_lock_is_removed_and_snakemake_runs_again(tmp_path, capsys):
    proc = start(tmp_path)
    os.killpg(proc.pid, signal.SIGKILL)         # as at the end of a session
    proc.wait()
    assert running_in(tmp_path) == []
    stuck = quick_run(tmp_path)
    assert stuck.returncode != 0 and "LockException" in stuck.stdout + stuck.stderr
    assert main([str(tmp_path)]) == 0
    assert "removed the lock a killed run left" in capsys.readouterr().out
    assert not list((tmp_path / ".snakemake" / "locks").glob("*.lock"))
    assert quick_run(tmp_path).returncode == 0 and (tmp_path / "done").exists()


def test_a_running_snakemakes_lock_is_kept(tmp_path, capsys):
    proc = start(tmp_path)
    try:
        assert proc.pid in running_in(tmp_path)
        assert main([str(tmp_path)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"a Snakemake runs in {tmp_path.resolve()}" in err
        assert list((tmp_path / ".snakemake" / "locks").glob("*.lock"))
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def test_no_lock_is_a_no_op(tmp_path, capsys):
    assert main([str(tmp_path)]) == 0
    assert capsys.readouterr().out == ""


def test_make_dem_clears_a_stale_lock_before_snakemake():
    recipe = (ROOT / "Makefile").read_text().split("\ndem:")[1].split("\n\n")[0]
    lines = [ln.strip() for ln in recipe.splitlines()[1:]]
    assert lines[0].startswith("$(PY) -m pipeline.snakemake_lock") and "snakemake -s" in lines[1]

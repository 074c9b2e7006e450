"""dem/cluster (`make cluster-test`): its bad input, fast. The cluster run itself is the
make target, not part of this suite."""
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CLUSTER = ROOT / "dem" / "cluster"


def ours(conf: Path) -> list[int]:
    """Pids of the processes that run with this cluster's slurm.conf in their environment."""
    found = []
    for env in Path("/proc").glob("[0-9]*/environ"):
        try:
            if f"SLURM_CONF={conf}".encode() in env.read_bytes().split(b"\0"):
                found.append(int(env.parent.name))
        except OSError:
            pass
    return found


def test_no_slurm_on_path_is_one_line(tmp_path):
    p = subprocess.run(["/bin/bash", str(CLUSTER / "cluster_test.sh")], env={"PATH": str(tmp_path)},
                       capture_output=True, text=True, timeout=30)
    assert p.returncode == 2
    lines = p.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("cluster-test: not on PATH: ") and "slurmctld" in lines[0]
    assert p.stdout == ""


@pytest.mark.skipif(shutil.which("slurmctld") is None or shutil.which("mariadbd") is None,
                    reason="SLURM, munge and MariaDB not installed (make cluster-test installs them)")
def test_daemon_not_up_in_time_is_one_line_and_stops_what_started(tmp_path):
    script = f'set -e; source {CLUSTER / "onenode.sh"}; trap cluster_stop EXIT; cluster_start "$1"'
    p = subprocess.run(["bash", "-c", script, "_", str(tmp_path / "c")], env={"PATH": "/usr/sbin:/usr/bin:/bin",
                       "CLUSTER_TIMEOUT": "0"}, capture_output=True, text=True, timeout=120)
    assert p.returncode == 1
    lines = p.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("cluster: ") and "did not come up within 0 s (see " in lines[0]
    assert list((tmp_path / "c" / "pids").iterdir()) == []
    assert ours(tmp_path / "c" / "slurm.conf") == []

"""`phasebench model run`: a table in the DESIGN schema with its JSON, and bad input as one
line, a non-zero exit and no output file."""

import json

import pytest

from pipeline.cli import main
from pipeline.tables import COLUMNS, MODEL_COLUMNS, read_table

SHORT = """
[tests."H_short"]
kind = "heating"
specimen = "loose"
lode_deg = 0.0
control = "drained"
Je_dot_f = 10.0
accel = 1.0e6
Je_end = 0.01
groups = ["test"]
"""


@pytest.fixture
def campaign(tmp_path):
    from pipeline.campaign import DEFAULT_CAMPAIGN

    path = tmp_path / "campaign.toml"
    path.write_text(DEFAULT_CAMPAIGN.read_text() + SHORT)
    return path


def test_run_writes_table_and_metadata(campaign, tmp_path):
    out = tmp_path / "M.csv"
    assert main(["--campaign", str(campaign), "model", "run", "H_short", "--out", str(out)]) == 0
    cols, meta = read_table(out)
    assert set(COLUMNS + MODEL_COLUMNS) <= set(cols)
    assert cols["J_e"].iloc[-1] >= 0.01 * (1 - 1e-9)
    assert meta["test"] == "H_short" and meta["control"]["I1_rel_max"] < 1e-3
    assert json.loads(out.with_suffix(".json").read_text())["rows"] == len(cols["t"])


@pytest.mark.parametrize("argv, words", [
    (["model", "run", "NO_SUCH_TEST"], "unknown test"),
    (["model", "run", "H_0-10_1", "--params", "/nonexistent.toml"], "no such parameter file"),
])
def test_bad_input_one_line_nonzero_no_output(argv, words, tmp_path, capsys):
    out = tmp_path / "M.csv"
    assert main(argv + ["--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0]
    assert not out.exists() and not out.with_suffix(".json").exists()


@pytest.mark.parametrize("edit, words", [
    (("E = 500000000.0", "E = -5.0"), "quasi_static.E"),
    (("B_p = 0.001", "B_p = 0.001\nB_q = 1.0"), "unknown key"),
])
def test_bad_parameter_file(edit, words, tmp_path, capsys):
    from constitutive.params import Params, save_params

    good = tmp_path / "p.toml"
    save_params(Params(), good)
    bad = tmp_path / "bad.toml"
    bad.write_text(good.read_text().replace(*edit))
    out = tmp_path / "M.csv"
    assert main(["model", "run", "H_0-10_1", "--params", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0]
    assert not out.exists()


def test_unreadable_parameter_file(tmp_path, capsys):
    bad = tmp_path / "garbage.toml"
    bad.write_bytes(b"\x00\xff = = [")
    out = tmp_path / "M.csv"
    assert main(["model", "run", "H_0-10_1", "--params", str(bad), "--out", str(out)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert not out.exists()


def test_the_command_loads_numpy_with_one_blas_thread():
    """OpenBLAS's idle threads spin (~5% of a model run's CPU, and a core YADE could use): the
    front door sets OPENBLAS_NUM_THREADS=1 before numpy loads, unless the caller set it."""
    import os
    import subprocess
    import sys

    code = "import pipeline.cli, numpy, os; print(os.environ['OPENBLAS_NUM_THREADS'])"
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "1"
    out = subprocess.run([sys.executable, "-c", code], env={**env, "OPENBLAS_NUM_THREADS": "2"}, capture_output=True,
                         text=True, check=True)
    assert out.stdout.strip() == "2"

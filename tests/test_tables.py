"""Table I/O: schema order, metadata beside every CSV, atomic writes."""
import csv
import json
import subprocess

import numpy as np
import pandas as pd
import pytest

from pipeline.errors import UserError
from pipeline.tables import (
    COLUMNS,
    ROOT,
    TEXT_COLUMNS,
    code_version,
    read_records,
    read_table,
    write_records,
    write_table,
)


def test_round_trip_with_schema_order_and_metadata(tmp_path):
    cols = {"extra": np.array([1.0, 2.0]), "J_e": np.array([0.0, 0.5]), "t": np.array([0.0, 1e-3])}
    path = tmp_path / "sub" / "T.csv"
    write_table(path, cols, {"test": "T"})
    back, meta = read_table(path)
    assert list(back) == ["t", "J_e", "extra"]  # schema columns first, then extras
    assert np.array_equal(back["J_e"], cols["J_e"]) and meta["test"] == "T" and meta["rows"] == 2
    assert json.loads(path.with_suffix(".json").read_text())["columns"] == ["t", "J_e", "extra"]
    assert sorted(p.name for p in path.parent.iterdir()) == ["T.csv", "T.json"]
    assert COLUMNS[0] == "t"


def test_unequal_columns_write_nothing(tmp_path):
    path = tmp_path / "T.csv"
    with pytest.raises(ValueError):
        write_table(path, {"t": np.zeros(2), "e": np.zeros(3)}, {})
    assert not path.exists() and not path.with_suffix(".json").exists()


def test_missing_table_is_a_user_error(tmp_path):
    with pytest.raises(UserError, match="no such table"):
        read_table(tmp_path / "none.csv")


def test_written_files_are_readable_by_others(tmp_path):
    path = tmp_path / "T.csv"
    write_table(path, {"t": np.zeros(1)}, {})
    assert path.stat().st_mode & 0o044 == 0o044 and path.with_suffix(".json").stat().st_mode & 0o044 == 0o044


def test_code_version_dirty_ignores_data(tmp_path):
    """Provenance: an edited table under data/ (what the campaign writes) leaves the version
    clean; an edited tracked code file marks it '-dirty'; outside git it is 'unknown'."""
    def git(*args):
        subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=tmp_path,
                       check=True, capture_output=True)

    assert code_version(tmp_path) == "unknown"
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "T.csv").write_text("a\n1\n")
    (tmp_path / "model.py").write_text("x = 1\n")
    git("init", "-q")
    git("add", ".")
    git("commit", "-q", "-m", "c")
    clean = code_version(tmp_path)
    assert clean and not clean.endswith("-dirty") and clean != "unknown"
    (tmp_path / "data" / "T.csv").write_text("a\n2\n")
    (tmp_path / "untracked.txt").write_text("scratch\n")
    assert code_version(tmp_path) == clean
    (tmp_path / "model.py").write_text("x = 2\n")
    assert code_version(tmp_path) == clean + "-dirty"


COMMITTED = sorted((ROOT / "data" / "dem" / "paper-viscel").glob("*.csv"))


@pytest.mark.parametrize("path", COMMITTED, ids=lambda p: p.name)
def test_a_committed_table_reads_back_bit_for_bit_and_rewrites_to_the_same_text(path, tmp_path):
    """Every float64 of a committed table (data/dem/paper-viscel) is the double Python's float()
    makes of its CSV field (what np.genfromtxt gave before pandas), and writing the table back
    gives the same bytes."""
    rows = list(csv.reader(path.open()))
    record = path.stem in ("steady", "phase_diagram")
    frame, meta = (read_records if record else read_table)(path)
    assert list(frame.columns) == rows[0]
    for i, name in enumerate(rows[0]):
        if record and name in TEXT_COLUMNS:
            assert list(frame[name]) == [r[i] for r in rows[1:]]
            continue
        want = np.array([float(r[i]) for r in rows[1:]])
        got = frame[name].to_numpy()
        assert got.dtype == np.float64
        assert np.array_equal(got, want, equal_nan=True) and np.array_equal(np.signbit(got), np.signbit(want)), name
    out = tmp_path / path.name
    (write_records if record else write_table)(out, frame, meta)
    assert out.read_bytes() == path.read_bytes()


def test_non_finite_values_are_written_as_nan_in_a_table_and_kept_in_records(tmp_path):
    write_table(tmp_path / "T.csv", {"t": [0.0, 1.0], "e": [np.inf, -0.0]}, {})
    assert (tmp_path / "T.csv").read_text() == "t,e\n0.0,nan\n1.0,-0.0\n"
    write_records(tmp_path / "R.csv", pd.DataFrame({"test": ["a"], "rows": [3], "r": [np.inf]}), {})
    assert (tmp_path / "R.csv").read_text() == "test,rows,r\na,3.0,inf\n"
    back, _ = read_records(tmp_path / "R.csv")
    assert back["test"].tolist() == ["a"] and back["r"].tolist() == [np.inf]

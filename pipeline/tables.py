"""The table schema shared by DEM and model (DESIGN), and atomic CSV + JSON I/O through pandas.

A table is a pandas DataFrame, one float64 column per schema column, with its metadata: the
JSON file beside each CSV records what produced it (test, preset, parameters, code version,
wall time...). `read_table` gives (frame, meta), `write_table` takes a frame or any mapping of
equal-length columns. A record table (steady.csv, phase_diagram.csv) has text columns too.
Text format and exactness: pipeline/NOTES.md, "Tables".
"""
from __future__ import annotations

import datetime
import json
import os
import platform
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd

from constitutive.params import atomic_write  # noqa: F401 (re-exported: the one atomic writer)
from pipeline.errors import UserError

ROOT = Path(__file__).resolve().parent.parent


def rel(path) -> str:
    """path relative to the repository if inside it, else absolute (for reports and provenance)."""
    p = Path(path).resolve()
    return str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else str(p)

# DESIGN "Table schema": common columns first, then DEM-only and model-only ones.
COLUMNS = (
    "t", "eps_x", "eps_y", "eps_z", "sig_x", "sig_y", "sig_z",
    "I1", "J_s", "J_e", "Je_dot", "alpha_sigma", "eta", "e", "T",
    "chi_xx", "chi_yy", "chi_zz", "E_el", "E_kf",
)
DEM_COLUMNS = ("Z", "sigc_x", "sigc_y", "sigc_z", "sigk_x", "sigk_y", "sigk_z")
MODEL_COLUMNS = (
    "sigqs_x", "sigqs_y", "sigqs_z", "sigcol_x", "sigcol_y", "sigcol_z",
    "r_c", "E_qs_el", "E_f_el", "E_f_k",
)
#: the text columns of a record table (every other column is a float)
TEXT_COLUMNS = ("test", "kind", "control")


def ordered_columns(names) -> list[str]:
    """Schema columns first (in schema order), then any extra columns in their given order."""
    names = list(names)
    schema = [c for c in COLUMNS + DEM_COLUMNS + MODEL_COLUMNS if c in names]
    return schema + [c for c in names if c not in schema]


def as_frame(columns) -> pd.DataFrame:
    """A table (DataFrame or mapping of 1-D columns) as a float64 DataFrame in schema order;
    ValueError if the columns differ in length."""
    names = ordered_columns(columns)
    arrays = {n: np.asarray(columns[n], dtype=float).ravel() for n in names}
    if len({len(a) for a in arrays.values()}) > 1:
        raise ValueError(f"columns of unequal length: {({n: len(a) for n, a in arrays.items()})}")
    return pd.DataFrame(arrays, columns=names)


def csv_text(frame: pd.DataFrame, header: bool = True) -> str:
    """CSV text: floats as repr (the shortest string that reads back to the same double), NaN
    as "nan", text as it is; header and quoting as Python's csv module writes them."""
    return frame.to_csv(index=False, header=header, lineterminator="\n", na_rep="nan", float_format=float.__repr__)


def _write(path: Path, frame: pd.DataFrame, meta: dict) -> None:
    """The JSON first, the CSV last (each atomically), so a CSV on disk always has its metadata."""
    meta = dict(meta, columns=list(frame.columns), rows=len(frame))
    atomic_write(path.with_suffix(".json"), json.dumps(meta, indent=2, sort_keys=True, default=str) + "\n")
    atomic_write(path, csv_text(frame))


def _meta(path: Path) -> dict:
    meta_path = path.with_suffix(".json")
    return json.loads(meta_path.read_text()) if meta_path.exists() else {}


def write_table(path: str | os.PathLike, columns, meta: dict) -> None:
    """Write a table as CSV (non-finite values as nan) and `meta` as JSON beside it (same stem)."""
    frame = as_frame(columns)
    _write(Path(path), frame.where(np.isfinite(frame)), meta)


def read_table(path: str | os.PathLike) -> tuple[pd.DataFrame, dict]:
    """Read a table written by write_table: (float64 frame, meta). UserError if missing."""
    path = Path(path)
    if not path.exists():
        raise UserError(f"{path}: no such table")
    return pd.read_csv(path, dtype=float), _meta(path)


def write_records(path: str | os.PathLike, frame: pd.DataFrame, meta: dict) -> None:
    """A table with text columns (TEXT_COLUMNS) and float columns (inf kept), + JSON beside it."""
    frame = frame.astype({c: float for c in frame.columns if c not in TEXT_COLUMNS})
    _write(Path(path), frame, meta)


def read_records(path: str | os.PathLike) -> tuple[pd.DataFrame, dict]:
    """Read a write_records table: text columns as str, the others as float64."""
    path = Path(path)
    if not path.exists():
        raise UserError(f"{path}: no such table")
    names = pd.read_csv(path, nrows=0).columns
    frame = pd.read_csv(path, keep_default_na=False, na_values={
        c: ["nan"] for c in names if c not in TEXT_COLUMNS},
        dtype={c: (str if c in TEXT_COLUMNS else float) for c in names})
    return frame, _meta(path)


def code_version(root: str | os.PathLike = ROOT) -> str:
    """`git describe --always --tags` of the repository at root, '-dirty' if a tracked file
    outside data/ differs from the commit, or 'unknown' outside git. data/ is excluded because
    it holds the results themselves: a table written by the campaign must not mark the code
    that wrote it as modified."""
    def git(*args: str) -> str:
        return subprocess.run(["git", *args], cwd=root, capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
    try:
        version = git("describe", "--always", "--tags")
        changed = git("status", "--porcelain", "--untracked-files=no", "--", ".", ":(exclude)data")
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return f"{version}-dirty" if changed else (version or "unknown")


def provenance() -> dict:
    """Where and when a result was produced: code version, host, Python, UTC time."""
    return {
        "code_version": code_version(),
        "host": platform.node(),
        "python": platform.python_version(),
        "created_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }

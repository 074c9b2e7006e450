"""The table schema shared by DEM and model (DESIGN), and atomic CSV + JSON I/O.

A table is a dict of equal-length 1-D float arrays keyed by column name; beside each CSV a
JSON file records what produced it (test, preset, parameters, code version, wall time...).
"""
from __future__ import annotations

import csv
import datetime
import io
import json
import os
import platform
import subprocess
from pathlib import Path

import numpy as np

from constitutive.params import atomic_write  # noqa: F401 (re-exported: the one atomic writer)
from pipeline.errors import UserError

ROOT = Path(__file__).resolve().parent.parent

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


def ordered_columns(names) -> list[str]:
    """Schema columns first (in schema order), then any extra columns in their given order."""
    names = list(names)
    schema = [c for c in COLUMNS + DEM_COLUMNS + MODEL_COLUMNS if c in names]
    return schema + [c for c in names if c not in schema]


def _cells(a: np.ndarray) -> list[str]:
    """The CSV fields of a float column: repr of each value (shortest round-trip), "nan" for
    a non-finite one."""
    if np.isfinite(a).all():
        return list(map(float.__repr__, a.tolist()))
    return [float.__repr__(x) if f else "nan" for x, f in zip(a.tolist(), np.isfinite(a).tolist())]


def write_table(path: str | os.PathLike, columns: dict, meta: dict) -> None:
    """Write the table as CSV and `meta` as JSON beside it (same stem), each atomically.

    The JSON is written first and the CSV last, so a CSV on disk always has its metadata.
    """
    path = Path(path)
    names = ordered_columns(columns)
    arrays = [np.asarray(columns[n], dtype=float).ravel() for n in names]
    n = {len(a) for a in arrays}
    if len(n) != 1:
        raise ValueError(f"columns of unequal length: {dict(zip(names, map(len, arrays)))}")
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(names)
    cells = [_cells(a) for a in arrays]  # the rows' fields need no quoting: ',' joins them as csv would
    buf.writelines(",".join(row) + "\n" for row in zip(*cells))
    meta = dict(meta, columns=names, rows=n.pop())
    atomic_write(path.with_suffix(".json"), json.dumps(meta, indent=2, sort_keys=True, default=str) + "\n")
    atomic_write(path, buf.getvalue())


def read_table(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict]:
    """Read a table written by write_table: (columns, meta). UserError if missing."""
    path = Path(path)
    if not path.exists():
        raise UserError(f"{path}: no such table")
    data = np.genfromtxt(path, delimiter=",", names=True, dtype=float, deletechars="", ndmin=1)
    columns = {n: np.asarray(data[n], dtype=float) for n in data.dtype.names}
    meta_path = path.with_suffix(".json")
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    return columns, meta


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

"""Raw DEM series -> tidy reference tables; steady-state detection; steady and phase tables.

- `finalize(run_dir, out_csv)`: the raw series of one YADE run (work/dem/P/runs/TEST/raw.csv +
  meta.json, already in the DESIGN schema, compression positive) -> data/dem/P/TEST.csv + .json,
  rows of an overlapping restart dropped, decimated for storage (first and last rows and the
  ramp kept), raw metadata merged with provenance, post-processing settings and the hash of
  the run's inputs (pipeline.dem_engine: what dem/Snakefile compares to decide whether a
  committed table is current).
- `detect_steady(columns)`: a windowed test on J_s, e and T (criterion in SteadyCriterion).
- `preset_tables(data_dir, preset)`: the steady points of a preset (Fig. 1; `steady_point`)
  and the paths E_el/E_kf against Z (the phase diagram, Fig. 2; `phase_rows`).
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from constitutive.tensors import inertial_number
from pipeline.campaign import Campaign, Heating, load_campaign
from pipeline.dem_engine import inputs_hash, run_inputs
from pipeline.errors import UserError
from pipeline.tables import COLUMNS, DEM_COLUMNS, csv_text, provenance, read_table, write_records, write_table

MAX_ROWS = 3000          # rows kept per stored table
MAX_BYTES = 5_000_000    # hard limit on a stored CSV [bytes]
PHASE_ROWS = 1000        # rows per test in the phase-diagram series


# ---------------------------------------------------------------------------------------------
# Raw series -> stored table

def last_pass(t: np.ndarray) -> np.ndarray:
    """Rows to keep after a restart from a checkpoint: those earlier than every later row.

    A resumed run appends rows from its checkpoint on, re-covering times already written by
    the killed attempt; the later rows supersede. Returns a boolean mask.
    """
    t = np.asarray(t, dtype=float)
    later_min = np.append(np.minimum.accumulate(t[::-1])[::-1][1:], np.inf)  # min(t[i+1:])
    return t < later_min


def decimation_mask(n: int, protected: np.ndarray, max_rows: int) -> tuple[np.ndarray, int]:
    """Keep every k-th row (k as small as fits in max_rows), all `protected` rows, first and last.

    Decimation, not averaging: each kept row is a real output instant, its columns mutually
    consistent. Returns (mask, k).
    """
    keep = protected.copy()
    keep[0] = keep[-1] = True
    free = max_rows - int(keep.sum())
    rest = np.flatnonzero(~keep)
    if free <= 0:
        raise ValueError(f"{int(keep.sum())} protected rows exceed max_rows = {max_rows}")
    k = max(1, math.ceil(len(rest) / free))
    keep[rest[::k]] = True
    return keep, k


def _row_bytes(frame: pd.DataFrame) -> float:
    """Mean CSV bytes per row as write_table formats it (repr of floats), from a sample."""
    n = len(frame)
    idx = np.unique(np.linspace(0, n - 1, min(n, 200)).astype(int))
    return len(csv_text(frame.iloc[idx], header=False)) / len(idx)


def finalize(run_dir: str | os.PathLike, out_csv: str | os.PathLike, *, test: str | None = None,
             preset: str | None = None, campaign: Campaign | str | os.PathLike | None = None,
             max_rows: int = MAX_ROWS, max_bytes: int = MAX_BYTES) -> dict:
    """run_dir/raw.csv + run_dir/meta.json -> out_csv (+ .json beside it). Returns the metadata.

    test and preset default to the raw metadata's "test" and "preset". The inputs recorded
    (and their hash) are those the run was made with (run_dir/inputs.json) if known, else the
    current ones. The stored table keeps
    every schema and extra column of the raw series; rows are decimated to at most max_rows
    (and fewer if needed to stay under max_bytes), first and last rows and the ramp (t <= t1)
    always kept. Nothing is written if the raw series is incomplete.
    """
    run_dir, out_csv = Path(run_dir), Path(out_csv)
    raw_csv, raw_meta_path = run_dir / "raw.csv", run_dir / "meta.json"
    for p in (raw_csv, raw_meta_path):
        if not p.exists():
            raise UserError(f"{p}: no such file (the YADE stage has not finished)")
    frame, _ = read_table(raw_csv)
    raw_meta = json.loads(raw_meta_path.read_text())
    missing = [c for c in COLUMNS + DEM_COLUMNS if c not in frame]
    if missing:
        raise UserError(f"{raw_csv}: missing column(s) {', '.join(missing)} of the DEM schema")
    test = test or raw_meta.get("test")
    preset = preset or raw_meta.get("preset")
    if not test or not preset:
        raise UserError(f"{raw_meta_path}: no 'test'/'preset' recorded; pass test= and preset=")
    if not isinstance(campaign, Campaign):
        campaign = load_campaign(campaign)
    definition = campaign.test(test)
    n_raw = len(frame)
    if n_raw < 2:
        raise UserError(f"{raw_csv}: {n_raw} row(s); a run has at least its first and last output")

    once = last_pass(frame["t"].to_numpy())
    frame = frame[once].reset_index(drop=True)
    t1 = definition.t1  # end of the Eq. 37 ramp (heating) or of the Eq. 38 arrest (cooling) [s]
    budget = int(0.95 * max_bytes / _row_bytes(frame)) - 1
    keep, stride = decimation_mask(len(frame), (frame["t"] <= t1).to_numpy(), min(max_rows, budget))
    table = frame[keep]

    record = run_dir / "inputs.json"  # written by dem/Snakefile when the stage started
    if record.exists():
        made_with = json.loads(record.read_text())
        inputs, digest, source = made_with["inputs"], made_with["inputs_hash"], f"{record} (at the stage's start)"
    else:
        inputs = run_inputs(campaign, preset, test=test)
        digest, source = inputs_hash(inputs), "campaign and scripts at post-processing"
    meta = dict(raw_meta)
    meta.update(
        test=test, preset=preset,
        inputs=inputs, inputs_hash=digest, inputs_source=source,
        postprocess={
            "method": "decimation (every k-th output row; no averaging), first/last rows and t <= t1 kept",
            "stride": stride, "rows_raw": n_raw, "rows_overlap_dropped": int(n_raw - once.sum()),
            "rows_kept": int(keep.sum()), "t1": t1, "max_rows": max_rows, "max_bytes": max_bytes,
            "provenance": provenance(),
        },
    )
    write_table(out_csv, table, meta)
    size = out_csv.stat().st_size
    if size >= max_bytes:  # the budget above makes this a bug, not a user error
        raise RuntimeError(f"{out_csv}: {size} bytes >= {max_bytes}")
    return meta


# ---------------------------------------------------------------------------------------------
# Steady state

@dataclass(frozen=True)
class SteadyCriterion:
    """When a heating test is steady (stated criterion, applied to J_s, e and T).

    Take the last window_Je [-] of J_e (at least min_rows rows) and fit each quantity q
    linearly in J_e, q ~ a + b J_e. The test is steady when, for every q,
      trend    |b| * window_Je      <= trend_tol(q)   * scale(q)
      scatter  std(q - a - b J_e)   <= scatter_tol(q) * scale(q)
    with scale = |mean q| for J_s and T (relative) and 1 for e (absolute void ratio).
    The steady values are the means over that window. The onset is the start of the
    earliest window (same width, moved back from the end in steps of step_Je) from which
    every later window passes as well. Tolerances are dimensionless.
    """

    window_Je: float = 0.2
    step_Je: float = 0.05
    min_rows: int = 20
    trend_J_s: float = 0.05
    trend_e: float = 0.005
    trend_T: float = 0.15
    scatter_J_s: float = 0.15
    scatter_e: float = 0.005
    scatter_T: float = 0.5

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"SteadyCriterion.{f.name} = {v!r} must be a positive number")

    def tolerances(self, q: str) -> tuple[float, float, bool]:
        """(trend tolerance, scatter tolerance, relative?) for quantity q."""
        return getattr(self, f"trend_{q}"), getattr(self, f"scatter_{q}"), q != "e"


STEADY_QUANTITIES = ("J_s", "e", "T")


@dataclass(frozen=True)
class SteadyResult:
    """Outcome of detect_steady: steady or not; the window [Je_start, Je_end] (the last
    window_Je, or the whole series if shorter) and its row count; means of every column over
    it; per quantity the measured trend and scatter in units of their scale (compare with the
    criterion's tolerances); onset_Je, where steady flow began (None if not steady)."""

    steady: bool
    Je_start: float
    Je_end: float
    rows: int
    means: dict
    trend: dict
    scatter: dict
    onset_Je: float | None


def _window_stats(Je: np.ndarray, cols: dict, width: float, crit: SteadyCriterion) -> tuple[bool, dict, dict]:
    """(passes, trend, scatter) of each quantity of `cols` over one window of J_e width `width`."""
    ok, trend, scatter = True, {}, {}
    for q in cols:
        y = cols[q]
        b, a = np.polyfit(Je, y, 1)
        tt, st, relative = crit.tolerances(q)
        scale = abs(float(np.mean(y))) if relative else 1.0
        trend[q] = abs(b) * width / scale if scale > 0 else (0.0 if b == 0 else math.inf)
        scatter[q] = float(np.std(y - (a + b * Je))) / scale if scale > 0 else 0.0
        ok = ok and trend[q] <= tt and scatter[q] <= st
    return ok, trend, scatter


def detect_steady(columns: dict, criterion: SteadyCriterion = SteadyCriterion(),
                  quantities: tuple[str, ...] = STEADY_QUANTITIES) -> SteadyResult:
    """Apply `criterion` to a heating series (arrays J_e, J_s, e, T, ...; J_e non-decreasing),
    on `quantities` (some of STEADY_QUANTITIES).

    A series spanning less than window_Je, or with fewer than min_rows rows in its last
    window, is not steady (its means are then over the whole series or that window).
    """
    if not quantities or set(quantities) - set(STEADY_QUANTITIES):
        raise ValueError(f"quantities {quantities!r} must be some of {STEADY_QUANTITIES}")
    Je = np.asarray(columns["J_e"], dtype=float)
    cols = {q: np.asarray(columns[q], dtype=float) for q in quantities}
    W = criterion.window_Je

    def window(end):
        sel = (Je >= end - W - 1e-12) & (Je <= end + 1e-12)
        if sel.sum() < max(criterion.min_rows, 3):
            return sel, False, {}, {}
        return (sel, *_window_stats(Je[sel], {q: v[sel] for q, v in cols.items()}, W, criterion))

    long_enough = Je[-1] - Je[0] >= W - 1e-12
    sel, steady, trend, scatter = window(Je[-1]) if long_enough else (np.ones(len(Je), bool), False, {}, {})
    steady = steady and long_enough
    if not long_enough and len(Je) >= 3:
        _, trend, scatter = _window_stats(Je, cols, Je[-1] - Je[0], criterion)
    onset = None
    if steady:
        end = Je[-1]
        while end - W - criterion.step_Je >= Je[0] - 1e-12 and window(end - criterion.step_Je)[1]:
            end -= criterion.step_Je
        onset = float(end - W)
    means = {k: float(np.mean(np.asarray(columns[k], dtype=float)[sel])) for k in columns}
    return SteadyResult(steady=bool(steady), Je_start=float(Je[sel][0]), Je_end=float(Je[-1]), rows=int(sel.sum()),
                        means=means, trend=trend, scatter=scatter, onset_Je=onset)


# ---------------------------------------------------------------------------------------------
# Tables of a preset: steady points (Fig. 1) and the phase-diagram series (Fig. 2)

STEADY_COLUMNS = (
    "test", "control", "lode_deg", "I1_target", "Je_dot_target", "steady", "onset_Je", "Je_start", "Je_end", "rows",
    "I", "e", "eta", "T", "Z", "E_el_over_E_kf", "I1", "Je_dot", "alpha_sigma", "J_s", "E_el", "E_kf",
)


def window_inertial(columns, result: SteadyResult, micro) -> float:
    """The mean over the steady window of `result` of the per-row inertial number [-]
    (constitutive.tensors.inertial_number of Je_dot, d, rho_p and I1)."""
    sel = np.asarray(columns["J_e"]) >= result.Je_start
    return float(np.mean(inertial_number(np.asarray(columns["Je_dot"])[sel], micro.d, micro.rho_p,
                                         np.asarray(columns["I1"])[sel])))


def steady_point(test, columns, micro, criterion: SteadyCriterion = SteadyCriterion()) -> tuple[dict, SteadyResult]:
    """One row of the steady table for a heating test, and the detection behind it.

    I is the window mean of the per-row inertial number; E_el/E_kf the ratio of the window
    means (robust where E_kf fluctuates).
    """
    r = detect_steady(columns, criterion)
    m = r.means
    row = {
        "test": test.name, "control": test.control, "lode_deg": test.lode_deg, "I1_target": test.I1,
        "Je_dot_target": test.Je_dot_f, "steady": int(r.steady),
        "onset_Je": math.nan if r.onset_Je is None else r.onset_Je,
        "Je_start": r.Je_start, "Je_end": r.Je_end,
        "rows": r.rows,
        "I": window_inertial(columns, r, micro),
        "E_el_over_E_kf": m["E_el"] / m["E_kf"] if m["E_kf"] > 0 else math.inf,
    }
    row.update({k: m[k] for k in ("e", "eta", "T", "Z", "I1", "Je_dot", "alpha_sigma", "J_s", "E_el", "E_kf")})
    return row, r


PHASE_COLUMNS = ("test", "kind", "control", "t", "J_e", "Z", "E_el_over_E_kf", "e", "T")


def phase_rows(test, columns, max_rows: int = PHASE_ROWS) -> pd.DataFrame:
    """The E_el/E_kf-Z path of one test (Fig. 2), decimated to max_rows (first and last kept)."""
    n = len(columns["t"])
    keep, _ = decimation_mask(n, np.zeros(n, dtype=bool), max_rows)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.asarray(columns["E_el"], dtype=float) / np.asarray(columns["E_kf"], dtype=float)
    path = {c: np.asarray(columns[c], dtype=float)[keep] for c in ("t", "J_e", "Z")}
    path.update(E_el_over_E_kf=ratio[keep], e=np.asarray(columns["e"], dtype=float)[keep],
                T=np.asarray(columns["T"], dtype=float)[keep])
    return pd.DataFrame(dict(test=test.name, kind=test.kind, control=test.control, **path), columns=PHASE_COLUMNS)


def preset_tables(data_dir: str | os.PathLike, preset: str, *, campaign: Campaign | str | os.PathLike | None = None,
                  criterion: SteadyCriterion = SteadyCriterion()) -> dict:
    """data/dem/P/TEST.csv of every campaign test -> data/dem/P/steady.csv and phase_diagram.csv.

    Steady points for heating tests (drained and constant volume), phase paths for every
    test. Tests whose table is missing are listed in the metadata, not guessed. Returns the
    steady metadata.
    """
    data_dir = Path(data_dir)
    if not isinstance(campaign, Campaign):
        campaign = load_campaign(campaign)
    steady, phase, details, missing = [], [], {}, []
    for test in campaign.tests.values():
        path = data_dir / f"{test.name}.csv"
        if not path.exists():
            missing.append(test.name)
            continue
        columns, _ = read_table(path)
        phase.append(phase_rows(test, columns))
        if isinstance(test, Heating):
            row, r = steady_point(test, columns, campaign.micro, criterion)
            steady.append(row)
            details[test.name] = {"steady": r.steady, "trend": r.trend, "scatter": r.scatter}
    common = {"preset": preset, "campaign": str(campaign.path), "missing_tests": missing,
              "provenance": provenance()}
    meta = dict(common, criterion=dataclasses.asdict(criterion), criterion_text=SteadyCriterion.__doc__,
                detection=details,
                units={"I1": "Pa", "I1_target": "Pa", "J_s": "Pa", "T": "m^2/s^2", "E_el": "J/m^3",
                       "E_kf": "J/m^3", "Je_dot": "1/s", "Je_dot_target": "1/s", "lode_deg": "deg",
                       "alpha_sigma": "deg"})
    write_records(data_dir / "steady.csv", pd.DataFrame(steady, columns=STEADY_COLUMNS), meta)
    write_records(data_dir / "phase_diagram.csv", pd.concat(phase, ignore_index=True) if phase else
                  pd.DataFrame(columns=PHASE_COLUMNS),
                  dict(common, decimation=f"every k-th row of each stored table, at most {PHASE_ROWS} per test"))
    return meta

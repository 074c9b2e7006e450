"""pipeline.postprocess on synthetic series with known answers: storage table, steady state,
steady and phase-diagram tables."""
from __future__ import annotations

import json

import numpy as np
import pytest

from constitutive.tensors import inertial_number
from pipeline import dem_engine as eng
from pipeline import postprocess as pp
from pipeline.campaign import load_campaign
from pipeline.errors import UserError
from pipeline.tables import COLUMNS, DEM_COLUMNS, read_records, read_table, write_table

CAMPAIGN = load_campaign()
MICRO = CAMPAIGN.micro


def series(n=2001, Je_end=1.0, Je_dot=10.0, Js=lambda j: 25e3 + 0 * j, e=lambda j: 0.70 + 0 * j,
           T=lambda j: 1e-5 + 0 * j, noise=(0.0, 0.0, 0.0), seed=0, ramp_rows=0, t1=1e-5):
    """A heating series in the DEM schema: J_e uniform to Je_end at the rate Je_dot (plus
    `ramp_rows` extra rows inside the ramp t <= t1); J_s, e, T given as functions of J_e with
    relative, absolute, relative Gaussian noise."""
    rng = np.random.default_rng(seed)
    t = np.concatenate([np.linspace(0, t1, ramp_rows, endpoint=False), np.linspace(t1, Je_end / Je_dot, n)]) \
        if ramp_rows else np.linspace(0, Je_end / Je_dot, n)
    Je = t * Je_dot
    m = len(t)
    c = {k: np.zeros(m) for k in COLUMNS + DEM_COLUMNS}
    c.update(t=t, J_e=Je, Je_dot=np.full(m, Je_dot), I1=np.full(m, 150e3), alpha_sigma=np.zeros(m))
    c["J_s"] = Js(Je) * (1 + noise[0] * rng.standard_normal(m))
    c["e"] = e(Je) + noise[1] * rng.standard_normal(m)
    c["T"] = T(Je) * (1 + noise[2] * rng.standard_normal(m))
    c["eta"] = 3 * np.sqrt(1.5) * c["J_s"] / c["I1"]
    c["Z"] = np.full(m, 4.0)
    c["E_kf"] = 1.5 * MICRO.rho_p * c["T"] / (1 + c["e"])      # A.3 (8)
    c["E_el"] = np.full(m, 2.0)
    c["I"] = inertial_number(c["Je_dot"], MICRO.d, MICRO.rho_p, c["I1"])
    c["step"] = np.arange(m, dtype=float)
    return c


def run_dir(tmp_path, columns, test="H_0-10_1", **meta):
    d = tmp_path / "runs" / test
    write_table(d / "raw.csv", columns, {})
    (d / "raw.json").unlink()
    base = {"test": test, "preset": "tiny", "n_particles": 300, "dt": 4.7e-7}
    (d / "meta.json").write_text(json.dumps(dict(base, **meta)))
    return d


# ----- storage table

def test_small_series_is_stored_whole_with_merged_metadata(tmp_path):
    raw = series(n=500)
    meta = pp.finalize(run_dir(tmp_path, raw), tmp_path / "H_0-10_1.csv")
    cols, stored = read_table(tmp_path / "H_0-10_1.csv")
    assert all(np.array_equal(cols[k], raw[k]) for k in raw)           # every column, bit for bit
    assert stored["n_particles"] == 300 and stored["dt"] == 4.7e-7      # raw metadata kept
    assert stored["postprocess"]["stride"] == 1 and stored["postprocess"]["rows_kept"] == 500
    assert "code_version" in stored["postprocess"]["provenance"]
    assert stored["inputs_hash"] == eng.inputs_hash(eng.run_inputs(CAMPAIGN, "tiny", test="H_0-10_1"))
    assert meta["inputs_hash"] == stored["inputs_hash"]


def test_recorded_inputs_are_those_the_run_was_made_with(tmp_path):
    d = run_dir(tmp_path, series(n=50))
    made_with = eng.run_inputs(CAMPAIGN, "tiny", test="H_0-10_1", scripts="older scripts")
    eng.write_stamp(d / "inputs.json", made_with)       # what the Snakefile records at the stage's start
    meta = pp.finalize(d, tmp_path / "out.csv")
    assert meta["inputs_hash"] == eng.inputs_hash(made_with) and meta["inputs"]["scripts_sha256"] == "older scripts"


def test_long_series_is_decimated_keeping_first_last_and_ramp(tmp_path):
    raw = series(n=10000, ramp_rows=40, noise=(0.05, 0.001, 0.2))
    pp.finalize(run_dir(tmp_path, raw), tmp_path / "out.csv", max_rows=3000)
    cols, meta = read_table(tmp_path / "out.csv")
    n = len(cols["t"])
    assert 2500 < n <= 3000
    idx = np.searchsorted(raw["t"], cols["t"])
    assert np.array_equal(raw["t"][idx], cols["t"])                     # real rows, not averages
    assert all(np.array_equal(raw[k][idx], cols[k]) for k in ("J_s", "e", "T", "step"))
    assert idx[0] == 0 and idx[-1] == len(raw["t"]) - 1
    assert set(np.flatnonzero(raw["t"] <= 1e-5)) <= set(idx)           # ramp of Eq. 37 whole
    assert meta["postprocess"]["method"].startswith("decimation") and meta["postprocess"]["stride"] == 4
    assert (tmp_path / "out.csv").stat().st_size < 5e6


def test_byte_limit_reduces_rows(tmp_path):
    raw = series(n=5000)
    pp.finalize(run_dir(tmp_path, raw), tmp_path / "out.csv", max_bytes=300_000)
    size = (tmp_path / "out.csv").stat().st_size
    assert 0.8 * 300_000 < size < 300_000


def test_rows_of_a_resumed_run_supersede_the_killed_attempt(tmp_path):
    raw = series(n=101)
    order = np.r_[0:61, 40:101]                  # killed at row 60, resumed from a checkpoint at row 40
    resumed = {k: v[order] for k, v in raw.items()}
    resumed["J_s"][:61] += 1.0                   # the killed attempt's rows differ slightly
    pp.finalize(run_dir(tmp_path, resumed), tmp_path / "out.csv")
    cols, meta = read_table(tmp_path / "out.csv")
    assert np.all(np.diff(cols["t"]) > 0) and len(cols["t"]) == 101
    assert np.array_equal(cols["J_s"][40:], raw["J_s"][40:])             # the resumed rows
    assert meta["postprocess"]["rows_overlap_dropped"] == 21


def test_incomplete_raw_writes_nothing(tmp_path):
    raw = series(n=50)
    del raw["E_el"]
    d = run_dir(tmp_path, raw)
    with pytest.raises(UserError, match="missing column.*E_el"):
        pp.finalize(d, tmp_path / "out.csv")
    (d / "meta.json").unlink()
    with pytest.raises(UserError, match="meta.json: no such file"):
        pp.finalize(d, tmp_path / "out.csv")
    assert not list(tmp_path.glob("out.*"))


# ----- steady state

def test_plateau_is_steady_with_the_plateau_means():
    # transients decaying over J_e = 0.05: steady well before J_e = 1
    c = series(Js=lambda j: 25e3 * (1 + 0.6 * np.exp(-j / 0.05)), e=lambda j: 0.69 + 0.037 * np.exp(-j / 0.05),
               T=lambda j: 1e-5 * (1 - np.exp(-j / 0.02)))
    r = pp.detect_steady(c)
    assert r.steady and (r.Je_start, r.Je_end) == (pytest.approx(0.8), 1.0) and r.rows == 401
    # onset: first window [s, s + 0.2] whose J_s change 0.6 exp(-s/0.05) (1 - exp(-4)) is within
    # 5% of the mean: s > 0.123, so on the grid of 0.05 steps back from 0.8, s = 0.15
    assert r.onset_Je == pytest.approx(0.15)
    assert r.means["J_s"] == pytest.approx(25e3, rel=1e-3) and r.means["e"] == pytest.approx(0.69, abs=1e-4)
    assert r.means["T"] == pytest.approx(1e-5, rel=1e-3)


def test_still_trending_is_not_steady():
    c = series(Js=lambda j: 25e3 * (1 + 0.5 * j))  # +10% of J_s over the last window of 0.2
    r = pp.detect_steady(c)
    assert not r.steady
    assert r.trend["J_s"] == pytest.approx(0.5 * 0.2 / 1.45, rel=1e-6)  # measured over [0.8, 1]
    assert r.Je_start == pytest.approx(0.8) and r.onset_Je is None
    slow_e = pp.detect_steady(series(e=lambda j: 0.72 - 0.03 * j))       # e still falling 0.006 per window
    assert not slow_e.steady and slow_e.trend["e"] == pytest.approx(0.006, rel=1e-6)


def test_noisy_plateau_steady_within_noise_and_too_noisy_rejected():
    c = series(noise=(0.05, 0.001, 0.2), seed=3)
    r = pp.detect_steady(c)
    assert r.steady and r.rows == 401
    sigma_mean = 0.05 * 25e3 / np.sqrt(r.rows)
    assert abs(r.means["J_s"] - 25e3) < 4 * sigma_mean
    assert r.scatter["J_s"] == pytest.approx(0.05, rel=0.1)
    noisy = pp.detect_steady(series(noise=(0.3, 0.001, 0.2), seed=3))
    assert not noisy.steady and noisy.scatter["J_s"] > 0.15


def test_short_series_is_not_steady():
    r = pp.detect_steady(series(n=200, Je_end=0.1))
    assert not r.steady and r.rows == 200 and r.Je_start == 0.0


def test_criterion_is_validated():
    with pytest.raises(ValueError, match="trend_T"):
        pp.SteadyCriterion(trend_T=0.0)


def test_steady_point_inertial_number_and_energy_ratio():
    test = CAMPAIGN.test("H_0-100_2")
    c = series(Je_dot=100.0, T=lambda j: 1e-3 + 0 * j)
    row, r = pp.steady_point(test, c, MICRO)
    assert row["steady"] == 1 and row["test"] == "H_0-100_2" and row["control"] == "drained"
    assert row["I"] == pytest.approx(100.0 * 1e-3 * np.sqrt(2600.0 / 50e3))   # I = Je_dot d sqrt(rho_p/p)
    assert row["E_el_over_E_kf"] == pytest.approx(2.0 / (1.5 * 2600.0 * 1e-3 / 1.70))


# ----- preset tables

def test_preset_tables_from_the_stored_tables(tmp_path):
    data = tmp_path / "data"
    for name, rate in (("H_0-10_1", 10.0), ("H_0-100_2", 100.0)):
        write_table(data / f"{name}.csv", series(n=4001, Je_dot=rate), {})
    cool = series(n=300, Je_end=0.01)
    write_table(data / "C_100-0_7.csv", cool, {})
    meta = pp.preset_tables(data, "tiny", campaign=CAMPAIGN)
    steady, smeta = read_records(data / "steady.csv")
    assert list(steady["test"]) == ["H_0-10_1", "H_0-100_2"] and np.all(steady["steady"] == 1)
    assert list(steady) == list(pp.STEADY_COLUMNS)
    assert steady["I"][1] == pytest.approx(10 * steady["I"][0])
    assert "C_100-0_7" not in meta["missing_tests"] and "H_0-10_3" in meta["missing_tests"]
    assert smeta["criterion"]["window_Je"] == 0.2 and "trend" in smeta["criterion_text"]
    phase, _ = read_records(data / "phase_diagram.csv")
    counts = {str(t): int(np.sum(phase["test"] == t)) for t in set(phase["test"])}
    assert counts == {"H_0-10_1": 802, "H_0-100_2": 802, "C_100-0_7": 300}  # stride 5 of 4001; 300 whole
    assert set(phase["kind"]) == {"heating", "cooling"}

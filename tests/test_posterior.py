"""pipeline.posterior (issue 20, item 4): the emcee posterior concentrates on the parameters a
synthetic reference was made with, its width is the likelihood's, the file records its sampler,
seed and inputs digest and is written atomically, the wall-time budget stops cleanly, a resumed
chain is the uninterrupted one, the predictive bands, and the commands end to end and on bad input."""

import dataclasses
import json

import numpy as np
import pytest
from test_calibrate import CAMPAIGN, toy_model, toy_reference, toy_spec

from constitutive.params import Params
from pipeline import calibrate as cal
from pipeline import posterior as po
from pipeline import posterior_file as pf
from pipeline import posterior_sampler as ps
from pipeline.calibrate.spec import calibration_tests
from pipeline.cli import main as cli_main
from pipeline.curveset import Box, CurveSet, base_params
from pipeline.tables import write_table

COMPRESSION, EXTENSION = calibration_tests()

TRUTH = Params(micro=CAMPAIGN.micro)
NAMES = ("gamma", "c_pc")  # a linear and a log-scaled parameter
SIGMA = 0.01  # the likelihood's noise scale per point, of each curve's range


def two_parameter_spec(Je_hi=0.02):
    data = toy_spec(n_points=16)
    curves = [
        {"test": "H_0-10_1", "column": "J_s", "Je": [0.0, Je_hi]},
        {"test": "H_0-10_1", "column": "chi_xx", "Je": [0.0, Je_hi]},
    ]
    data["stages"] = [{"name": "s", "params": list(NAMES), "curves": curves}]
    data["joint"] = {"enabled": True, "params": list(NAMES), "curves": curves}
    return cal.spec_from_dict(data)


def posterior_of(ref, spec, pool, simulate=cal.model_table):
    base = base_params(ref, spec, CAMPAIGN, dataclasses.asdict(TRUTH.quasi_static))
    cs = CurveSet(spec.joint.curves, NAMES, base, ref, spec, pool, simulate)
    return ps.Posterior(cs, Box.from_spec(spec, NAMES), np.full(2, SIGMA))


def truth_x():
    return np.array([getattr(TRUTH.quasi_static, n) for n in NAMES])


@pytest.fixture(scope="module")
def synthetic():
    """The real model with Table 3 standing in for the DEM, at the spec's step factor (2)."""
    return cal.synthetic_reference(TRUTH, (COMPRESSION, EXTENSION), refine=2.0)


def test_the_posterior_concentrates_on_the_parameters_of_a_synthetic_reference(synthetic):
    """Real model, H_0-10_1's J_s and chi_xx on J_e [0, 0.02] made with Table 3, gamma and c_pc
    free, sigma = 1% of each curve's range per point. The walkers start 2 linearised standard
    deviations off the truth (a staged fit that stopped short); 8 walkers x 40 steps, the first
    20 burn-in. Tolerances from the Monte-Carlo error: emcee's autocorrelation time on this kind
    of 2-D posterior is ~20 steps (a 400-step chain on the analytic toy below), so the kept
    8 x 20 samples hold ~8 independent ones: the median's standard error is ~1.25/sqrt(8) = 0.44
    sigma_lin, and 1.5 sigma_lin is 3.4 of them; the spread must be that of the likelihood within
    a factor 3 (a likelihood off by sqrt(n_points) = 4 in scale fails it; the estimate's own
    relative error at 8 samples is ~25%)."""
    spec = two_parameter_spec()
    with cal.Pool(2, spec.run_cpu_limit) as pool:
        post = posterior_of(synthetic, spec, pool)
        vt = post.to_v(truth_x())
        s_lin = np.sqrt(np.diag(ps.gauss_newton_cov(post, vt)))
        assert np.all(s_lin < 0.01 * (post.b - post.a))  # the data pin both far inside the prior
        x0 = post.to_x(vt + np.array([2.0, -2.0]) * s_lin)
        chain = ps.sample(post, x0, walkers=8, steps=40, seconds=600, seed=3, progress=False)
    s = pf.summarise(post, chain)
    v = post.to_v(s["samples"])
    assert chain.chain.shape == (40, 8, 2) and s["burn_in"] == 20
    dev = (np.median(v, axis=0) - vt) / s_lin
    ratio = v.std(axis=0) / s_lin
    assert np.all(np.abs(dev) <= 1.5), dev
    assert np.all((ratio >= 1 / 3) & (ratio <= 3)), ratio
    assert 0.2 < s["acceptance"].mean() < 0.9


def test_on_the_toy_a_long_chain_has_the_linearised_width():
    """The analytic toy (nearly linear at this noise), 8 walkers x 400 steps (200 kept, ~80
    independent samples): the median within 0.5 sigma_lin (3.6 standard errors) of the truth
    and the spread within 30% (the estimate's relative error ~8%) of the linearised posterior's:
    the likelihood is sum (e/sigma)^2 / 2 with the points counted once."""
    spec = two_parameter_spec()
    with cal.Pool(1, spec.run_cpu_limit) as pool:
        post = posterior_of(toy_reference(TRUTH), spec, pool, toy_model)
        vt = post.to_v(truth_x())
        s_lin = np.sqrt(np.diag(ps.gauss_newton_cov(post, vt)))
        chain = ps.sample(post, post.to_x(vt + np.array([2.0, -2.0]) * s_lin), 8, 400, 600, seed=0, progress=False)
    v = post.to_v(pf.summarise(post, chain)["samples"])
    assert np.all(np.abs(np.median(v, axis=0) - vt) <= 0.5 * s_lin)
    assert np.all(np.abs(v.std(axis=0) / s_lin - 1) <= 0.3)


def toy_posterior(pool):
    return posterior_of(toy_reference(TRUTH), two_parameter_spec(), pool, toy_model)


def test_the_file_records_sampler_seed_and_digest_and_is_written_atomically(tmp_path, monkeypatch):
    import emcee

    path = tmp_path / "p_posterior.npz"
    with cal.Pool(1) as pool:
        post = toy_posterior(pool)
        chain = ps.sample(post, truth_x(), 4, 6, 600, seed=7, progress=False)
    meta = {"seed": 7, "inputs_digest": "0123abcd", "command": "test"}
    pf.write(path, post, chain, meta)
    arrays, head = pf.read(path)
    assert json.loads(path.with_suffix(".json").read_text()) == head
    assert head["sampler"].startswith(f"emcee.EnsembleSampler (emcee {emcee.__version__})")
    assert head["seed"] == 7 and head["inputs_digest"] == "0123abcd"
    assert (head["n_walkers"], head["n_steps"], head["burn_in"], head["thinning"]) == (4, 6, 3, 1)
    assert arrays["chain"].shape == (6, 4, 2) and arrays["samples"].shape == (3 * 4, 2)
    assert list(arrays["names"]) == list(NAMES) and head["parameters"] == list(NAMES)
    assert head["prior"]["c_pc"].startswith("log-uniform") and head["prior"]["gamma"].startswith("uniform")
    assert np.array_equal(arrays["accepted"], chain.accepted) and head["acceptance_mean"] == pytest.approx(
        np.mean(chain.accepted) / 6
    )
    leaves_the_old_file_whole(tmp_path, monkeypatch, lambda: pf.write(path, post, chain, dict(meta, seed=8)))


def leaves_the_old_file_whole(folder, monkeypatch, write):
    """write() failing half-way through the npz (disk full) changes nothing in `folder` and leaves
    no temporary file there."""
    before = {p.name: p.read_bytes() for p in folder.iterdir()}

    def broken(fh, **arrays):
        fh.write(b"half a file")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez_compressed", broken)
    with pytest.raises(OSError, match="disk full"):
        write()
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before


def test_the_wall_time_budget_stops_cleanly_and_writes_what_it_has(tmp_path):
    path = tmp_path / "p_posterior.npz"
    with cal.Pool(1) as pool:
        post = toy_posterior(pool)
        chain = ps.sample(
            post,
            truth_x(),
            4,
            10_000,
            seconds=0.0,
            seed=1,
            progress=False,
            checkpoint=lambda ch: pf.write(path, post, ch, {"seed": 1}),
        )
    assert chain.stopped_by == "wall-time budget" and chain.chain.shape[0] == 1
    arrays, head = pf.read(path)
    assert head["stopped_by"] == "wall-time budget" and head["n_steps"] == 1 and arrays["chain"].shape == (1, 4, 2)


def test_a_resumed_chain_is_the_uninterrupted_one(tmp_path, monkeypatch):
    """Stopped after 4 steps, written, read and resumed to 10: the chain of 10 steps in one go,
    bit for bit; and sampling in chunks (emcee preallocates per call) changes nothing either."""
    path = tmp_path / "p_posterior.npz"
    with cal.Pool(1) as pool:
        post = toy_posterior(pool)
        whole = ps.sample(post, truth_x(), 4, 10, 600, seed=5, progress=False)
        monkeypatch.setattr(ps, "CHUNK", 3)
        first = ps.sample(post, truth_x(), 4, 4, 600, seed=5, progress=False)
        pf.write(path, post, first, {"seed": 5})
        arrays, head = pf.read(path)
        resumed = ps.sample(post, truth_x(), 4, 10, 600, seed=5, progress=False, resume=pf.resume_chain(arrays, head))
    assert np.array_equal(resumed.chain, whole.chain) and np.array_equal(resumed.log_prob, whole.log_prob)
    assert np.array_equal(resumed.accepted, whole.accepted)


def test_predictive_bands_hold_the_curve_of_the_samples_centre():
    """Draws 1% around the truth: the truth's curve (through the same grids) lies in the 5-95%
    band at every point (where the curve does not depend on the two, the band is that curve)."""
    rng = np.random.default_rng(0)
    x = truth_x() * (1 + 0.01 * rng.standard_normal((40, 2)))
    spec = two_parameter_spec()
    ref = toy_reference(TRUTH)
    base = base_params(ref, spec, CAMPAIGN, dataclasses.asdict(TRUTH.quasi_static))
    kw = dict(columns=("J_s", "chi_xx"), seed=0, n_points=20, simulate=toy_model)
    bands = po.predictive_bands(x, NAMES, base, ref, spec, (COMPRESSION,), n_draws=30, **kw)
    centre = po.predictive_bands(truth_x()[None, :], NAMES, base, ref, spec, (COMPRESSION,), n_draws=1, **kw)
    assert bands.draws == 30 and bands.failed == 0
    for col in ("J_s", "chi_xx"):
        key = (COMPRESSION, col)
        q, truth = bands.q[key], centre.q[key][1]
        assert np.array_equal(bands.grid[key], centre.grid[key]) and bands.grid[key][-1] == pytest.approx(1.0)
        assert np.all(q[0] <= q[1]) and np.all(q[1] <= q[2])
        tol = 1e-12 * np.ptp(truth)
        assert np.all((q[0] - tol <= truth) & (truth <= q[2] + tol)), col
        assert np.max(q[2] - q[0]) > 0, col  # and the band is a band


# --- the commands, end to end on a synthetic data folder -----------------------------------------


@pytest.fixture(scope="module")
def folder(tmp_path_factory, synthetic):
    """data/dem/<synth>: the Table 3 model's tables of the calibration tests; a 2-parameter spec."""
    import tomli_w

    root = tmp_path_factory.mktemp("uq")
    data = root / "synth"
    data.mkdir()
    for t, table in synthetic.tables.items():
        write_table(data / f"{t}.csv", table, {"test": t, "source": "model (Table 3)"})
    spec = toy_spec(n_points=12)
    curves = [
        {"test": "H_0-10_1", "column": "J_s", "Je": [0.0, 0.01]},
        {"test": "H_0-10_5", "column": "chi_xx", "Je": [0.0, 0.01]},
    ]
    spec["stages"] = [{"name": "s", "params": list(NAMES), "curves": curves}]
    spec["joint"] = {"enabled": True, "params": list(NAMES), "curves": curves}
    (root / "spec.toml").write_text(tomli_w.dumps(spec))
    return root


def data_args(folder, out) -> list[str]:
    """The commands' options for the synthetic reference of `folder`, writing to `out`."""
    return ["--preset", "paper", "--data", str(folder / "synth"), "--spec", str(folder / "spec.toml"),
            "--out", str(out)]


def test_both_commands_write_their_files_and_the_report_sections(folder, capsys):
    out = folder / "out"
    out.mkdir(exist_ok=True)
    (out / "synth_report.md").write_text("# Calibration on the DEM: synth\n\nthe staged calibration's report\n")
    common = [
        *data_args(folder, out),
        "--jobs",
        "1",
    ]
    assert cli_main(["sensitivity", *common, "--trajectories", "2", "--seed", "4"]) == 0
    assert (
        cli_main(
            ["posterior", *common, "--walkers", "4", "--steps", "3", "--draws", "3", "--minutes", "10", "--seed", "9"]
        )
        == 0
    )
    capsys.readouterr()
    names = {p.name for p in out.iterdir()}
    assert {f"synth_sensitivity.{x}" for x in ("csv", "npz", "json", "md", "png")} <= names
    assert {
        "synth_posterior.npz",
        "synth_posterior.json",
        "synth_posterior.md",
        "synth_posterior_corner.png",
        "synth_posterior_bands.png",
    } <= names
    digest = cal.inputs_digest(CAMPAIGN.path, folder / "spec.toml", folder / "synth")
    sens = json.loads((out / "synth_sensitivity.json").read_text())
    assert sens["seed"] == 4 and sens["inputs_digest"] == digest and sens["trajectories"] == 2
    assert sens["sampler"].startswith("SALib.sample.morris")
    _, head = pf.read(out / "synth_posterior.npz")
    assert head["seed"] == 9 and head["inputs_digest"] == digest and head["n_steps"] == 3 and head["n_walkers"] == 4
    assert head["start_set"] == "the spec's start values (Table 3)"
    report = (out / "synth_report.md").read_text()
    assert report.startswith("# Calibration on the DEM: synth")
    assert report.count("<!-- phasebench sensitivity: begin -->") == 1 and "## Global sensitivity (Morris)" in report
    assert report.count("<!-- phasebench posterior: begin -->") == 1 and "## Bayesian calibration (emcee)" in report
    # what calibrate puts back when it rewrites the report: the same sections, current
    from pipeline import uq_report

    again = uq_report.sections(out / "synth", digest)
    assert "## Global sensitivity (Morris)" in again and "Computed on other inputs" not in again
    assert "Computed on other inputs" in uq_report.sections(out / "synth", "ffff")
    # a sub-box run: its own files (the fraction's dot kept) and its own section beside the full box's
    assert cli_main(["sensitivity", *common, "--trajectories", "1", "--seed", "4", "--box", "0.5"]) == 0
    capsys.readouterr()
    assert {f"synth_sensitivity-box0.5.{x}" for x in ("csv", "npz", "json", "md", "png")} <= {
        p.name for p in out.iterdir()
    }
    report = (out / "synth_report.md").read_text()
    assert report.count("<!-- phasebench sensitivity-box0.5: begin -->") == 1 and "50% of each (log-)range" in report
    assert report.count("<!-- phasebench sensitivity: begin -->") == 1
    again = uq_report.sections(out / "synth", digest)
    assert again.count("## Global sensitivity (Morris)") == 2 and "Computed on other inputs" not in again
    # --resume with other inputs: one line, the file untouched
    before = (out / "synth_posterior.npz").read_bytes()
    assert cli_main(["posterior", *common, "--walkers", "6", "--steps", "3", "--resume", "--seed", "9"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--resume" in err[0]
    assert (out / "synth_posterior.npz").read_bytes() == before


def test_posterior_bad_input_is_one_line_and_writes_nothing(folder, capsys):
    out = folder / "bad-out"
    common = data_args(folder, out)
    cases = [
        (["--minutes", "0"], "--minutes = 0.0: must be a positive"),
        (["--minutes", "-3"], "--minutes = -3.0"),
        (["--walkers", "3"], "--walkers = 3"),
        (["--walkers", "5"], "--walkers = 5"),
        (["--steps", "0"], "--steps = 0"),
        (["--draws", "0"], "--draws = 0"),
        (["--calibration", str(folder / "nonesuch.toml")], "no such parameter file"),
    ]
    for argv, message in cases:
        assert cli_main(["posterior", *common, *argv]) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], (argv, err)
        assert not out.exists(), argv
    assert cli_main(["posterior", "--preset", "nonesuch", "--out", str(out)]) == 2
    assert "unknown preset" in capsys.readouterr().err and not out.exists()

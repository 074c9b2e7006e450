"""pipeline.validation_bands (issue 20, item 4): the posterior-predictive bands of the held-out
tests on the validation figures. With the real model on the figures' fixture (tiny preset,
model tables standing in for the DEM): the plan is the figures' runs, the bands of draws around
Table 3 are the quantiles of the draws, failed draws are counted with their cause, the file
round-trips and is written atomically, `phasebench posterior` writes it, and `phasebench
figures` draws it only while it belongs to its calibration (else it says why)."""

import dataclasses
import json
import shutil

import numpy as np
import pytest
import tomli_w
from matplotlib.collections import PolyCollection
from test_calibrate import toy_spec
from test_figures import fixture  # noqa: F401  (the stand-in DEM of the figures' tests)
from test_posterior import leaves_the_old_file_whole

from constitutive.params import load_params
from figures import components, cooling, heating, panels
from figures.sources import load_inputs
from figures.style import plt
from pipeline import calibrate as cal
from pipeline import posterior, validation_bands_file
from pipeline import validation_bands as vb
from pipeline.calibrate.spec import DEFAULT_SPEC
from pipeline.campaign import Cooling, load_campaign
from pipeline.cli import main as cli_main
from pipeline.posterior_file import file_sha
from pipeline.posterior_file import read as read_posterior
from pipeline.tables import ROOT, read_table
from pipeline.validation_tests import PANELS

NAMES = ("gamma", "c_pc")


def test_the_plan_is_the_held_out_panels_as_the_figures_run_them():
    """On the repository's campaign and paper-viscel DEM tables: every PANELS test is held out by
    the paper's protocol, none fitted by the extended one (which fits H_0-100_2) is, and each starts
    at its specimen's DEM e0 (the first row of its first heating table) with the spec's CPU limit."""
    campaign = load_campaign()
    dem = ROOT / "data" / "dem" / "paper-viscel"
    plan = vb.plan_of(campaign, "paper", dem, cal.load_spec())
    assert list(plan.tests) == list(PANELS) and plan.columns == PANELS
    assert plan.refine == vb.FIGURES_REFINE == 1.0 and plan.cpu_limit == cal.load_spec().run_cpu_limit
    loose = read_table(dem / "H_0-10_1.csv")[0]["e"][0]
    assert plan.tests["H_0-10_4"].specimen.e0 == loose and plan.tests["C_100-0_8"].source.specimen.e0 == loose
    assert plan.tests["H_0-10_3"].specimen.e0 == read_table(dem / "H_0-10_3.csv")[0]["e"][0]
    extended = vb.plan_of(campaign, "paper", dem, cal.load_spec(DEFAULT_SPEC.with_name("stages_extended.toml")))
    assert "H_0-100_2" not in extended.tests and "C_100-0_8" in extended.tests


def test_the_grid_ends_where_the_figures_axis_does():
    campaign = load_campaign()
    heat, arrest = campaign.test("H_0-10_3"), campaign.test("C_100-0_8")
    g = vb.grid_of(heat)
    assert g[0] == 0.0 and g[-1] == pytest.approx(heat.Je_end) and np.all(np.diff(g) > 0)
    assert g[1] == pytest.approx(vb.GEO_FROM * heat.Je_end)  # resolves Fig. 14's magnified J_e < 1e-3
    assert vb.grid_of(arrest)[-1] == pytest.approx(100.0**2 / (2 * 1e4))  # Je_dot_0^2 / (2 decel), Eq. 38


@pytest.fixture(scope="module")
def plan(fixture):  # noqa: F811
    campaign = load_campaign(fixture["campaign"])
    return vb.plan_of(campaign, "tiny", fixture["dem"], cal.load_spec())


def draws(n, seed=0):
    """n parameter vectors (gamma, c_pc) within 2% of Table 3."""
    rng = np.random.default_rng(seed)
    return np.array([3.185, 35.0]) * (1 + 0.02 * rng.uniform(-1, 1, (n, 2)))


@pytest.fixture(scope="module")
def computed(fixture, plan):  # noqa: F811
    samples = draws(8)
    base = load_params(fixture["calibration"])
    rows = posterior.draw_rows(len(samples), 4, seed=0)
    return samples, base, vb.compute(plan, samples, NAMES, base, rows, jobs=1, progress=False)


def test_the_bands_are_ordered_and_are_the_quantiles_of_the_draws(plan, computed):
    """The real model on each held-out test: every draw runs; q05 <= q50 <= q95 at every point and
    the band has width; and each drawn set run alone (through the same job) gives curves whose
    5-50-95% quantiles are the band, within [their min, their max]."""
    samples, base, bands = computed
    assert len(bands.rows) == 4 and len(set(bands.rows)) == 4
    for t, cols in plan.columns.items():
        assert bands.ok[t] == 4 and bands.failed[t] == 0 and bands.causes[t] == {}, t
        assert bands.cpu_seconds[t] > 0
        for c in cols:
            q = bands.q[(t, c)]
            assert q.shape == (3, len(bands.grid[t])), (t, c)
            assert np.all(q[0] <= q[1]) and np.all(q[1] <= q[2]), (t, c)
            assert np.max(q[2] - q[0]) > 0, (t, c)
    t = "C_100-0_7"  # a cooling test: its heating, then the arrest and rest
    curves = []
    for i in bands.rows:
        job = vb.BandJob(vb.with_values(base, NAMES, samples[i]), plan.tests[t], plan.columns[t], bands.grid[t],
                         plan.refine, plan.cpu_limit)
        curves.append(vb.run_band_job(job)[1])
    for c in plan.columns[t]:
        y = np.array([v[c] for v in curves])
        q = bands.q[(t, c)]
        assert np.array_equal(q, np.quantile(y, (0.05, 0.5, 0.95), axis=0)), c
        assert np.all(y.min(axis=0) <= q[0]) and np.all(q[2] <= y.max(axis=0)), c


def test_failed_draws_are_counted_with_their_cause_and_left_out(fixture, plan):  # noqa: F811
    """Every run past a CPU-time limit of 0.1 ms (the model's own limit, model_run.cpu_limit):
    each draw of each test is a failure, counted, its cause kept; no quantile is made up."""
    small = dataclasses.replace(plan, tests={t: plan.tests[t] for t in ("H_0-10_3", "C_10-0_6")},
                                columns={t: plan.columns[t] for t in ("H_0-10_3", "C_10-0_6")}, cpu_limit=1e-4)
    bands = vb.compute(small, draws(3), NAMES, load_params(fixture["calibration"]), [0, 1, 2], jobs=1,
                       progress=False)
    for t in small.tests:
        assert bands.ok[t] == 0 and bands.failed[t] == 3
        assert bands.causes[t] == {"RunTimeout: model run exceeded # s of CPU time": 3}
        assert all(np.all(np.isnan(bands.q[(t, c)])) for c in small.columns[t])


def test_the_file_round_trips_and_is_written_atomically(tmp_path, plan, computed, monkeypatch):
    _, _, bands = computed
    path = tmp_path / "x_posterior_bands.npz"
    parts = {"inputs": "a", "calibration": "b", "posterior": "c", "tests": "d", "code": "e"}
    meta = {"seed": 0, "posterior": "x_posterior.npz", "spec": "s.toml", "digest_parts": parts, "file": path.name}
    head = validation_bands_file.write(path, bands, plan, meta)
    back, head2 = validation_bands_file.read(path)
    assert head2 == head == json.loads(path.with_suffix(".json").read_text())
    assert head["draws"] == 4 and head["seed"] == 0 and head["digest"] == validation_bands_file.combined(parts)
    assert np.array_equal(back.rows, bands.rows)
    for t in plan.tests:
        assert head["tests"][t]["ok"] == 4 and head["tests"][t]["failed"] == 0
        assert isinstance(plan.tests[t], Cooling) == (head["tests"][t]["axis"] == "J_e since the start of cooling")
        assert np.array_equal(back.grid[t], bands.grid[t])
        for c in plan.columns[t]:
            assert np.array_equal(back.q[(t, c)], bands.q[(t, c)])
    leaves_the_old_file_whole(tmp_path, monkeypatch,
                              lambda: validation_bands_file.write(path, bands, plan, dict(meta, seed=1)))


# --- the commands, end to end on the fixture -------------------------------------------------------


@pytest.fixture(scope="module")
def posterior_run(fixture, tmp_path_factory):  # noqa: F811
    """`phasebench posterior` on the fixture (2 parameters, 4 walkers x 3 steps, 3 draws), the
    calibrated set as data/calibration/<stem>.toml beside its outputs, as the figures look for them."""
    root = tmp_path_factory.mktemp("bands")
    spec = toy_spec(n_points=12)
    curves = [{"test": "H_0-10_1", "column": "J_s", "Je": [0.0, 0.01]},
              {"test": "H_0-10_5", "column": "chi_xx", "Je": [0.0, 0.01]}]
    spec["stages"] = [{"name": "s", "params": list(NAMES), "curves": curves}]
    spec["joint"] = {"enabled": True, "params": list(NAMES), "curves": curves}
    (root / "spec.toml").write_text(tomli_w.dumps(spec))
    out = root / "cal"
    out.mkdir()
    calibration = out / f"{fixture['dem'].name}.toml"
    shutil.copy(fixture["calibration"], calibration)
    argv = ["--campaign", fixture["campaign"], "posterior", "--preset", "tiny", "--data", fixture["dem"],
            "--spec", root / "spec.toml", "--out", out, "--calibration", calibration, "--walkers", "4",
            "--steps", "3", "--draws", "3", "--minutes", "10", "--jobs", "1", "--seed", "2"]
    assert cli_main([str(a) for a in argv]) == 0
    return {"root": root, "out": out, "calibration": calibration, "spec": root / "spec.toml"}


def test_the_posterior_command_writes_the_bands_of_its_draws(fixture, posterior_run, capsys):  # noqa: F811
    out, stem = posterior_run["out"], fixture["dem"].name
    path = out / f"{stem}_posterior_bands.npz"
    bands, head = validation_bands_file.read(path)
    arrays, post = read_posterior(out / f"{stem}_posterior.npz")
    assert head["seed"] == 2 and head["draws"] == 3 and head["posterior"] == f"{stem}_posterior.npz"
    assert np.array_equal(bands.rows, posterior.draw_rows(len(arrays["samples"]), 3, 2))
    parts = head["digest_parts"]
    assert parts["inputs"] == post["inputs_digest"] == cal.inputs_digest(fixture["campaign"], posterior_run["spec"],
                                                                         fixture["dem"])
    assert parts["posterior"] == file_sha(out / f"{stem}_posterior.npz")
    assert parts["calibration"] == file_sha(posterior_run["calibration"])
    assert set(head["tests"]) == set(PANELS)
    for t, v in head["tests"].items():
        assert v["ok"] + v["failed"] == 3, t
        for c in v["columns"]:
            q = bands.q[(t, c)]
            assert np.all(q[0] <= q[1]) and np.all(q[1] <= q[2]), (t, c)
    md = (out / f"{stem}_posterior.md").read_text()
    assert "### Posterior-predictive bands of the validation tests" in md and "| C_100-0_8 |" in md


def shaded(fig) -> dict:
    """{test: [(label, y-extent)]} of the posterior bands (PolyCollections) on the figure's panels."""
    out = {}
    for ax in fig.axes:
        for c in ax.collections:
            if isinstance(c, PolyCollection) and (c.get_gid() or "").startswith(panels.BAND_GID):
                y = np.concatenate([p.vertices[:, 1] for p in c.get_paths()])
                out.setdefault(c.get_gid()[len(panels.BAND_GID):], []).append((c.get_label(), (y.min(), y.max())))
    return out


def test_the_figures_draw_the_bands_that_belong_to_their_calibration(fixture, posterior_run):  # noqa: F811
    campaign = load_campaign(fixture["campaign"])
    inp = load_inputs(campaign, "tiny", dem_dir=fixture["dem"], calibration=posterior_run["calibration"])
    bands = inp.bands.bands
    assert bands is not None and inp.bands.note.startswith("Shaded: the calibrated model's posterior-predictive")
    label = f"model, posterior 5-95% ({bands.ok['H_0-10_3']} draws)"
    fig = heating.fig08(inp).fig  # J_s, e, chi_xx of the loose H_0-10_1 (calibration) and the dense H_0-10_3
    drawn = shaded(fig)
    assert list(drawn) == ["H_0-10_3"] and len(drawn["H_0-10_3"]) == 3
    for (lab, (lo, hi)), c in zip(drawn["H_0-10_3"], ("J_s", "e", "chi_xx")):
        q = bands.q[("H_0-10_3", c)]
        assert lab == label and lo == pytest.approx(q[0].min()) and hi == pytest.approx(q[2].max())
    assert label in [t.get_text() for t in fig.legends[0].get_texts()]
    assert panels.band_caption(fig, bands) == (
        " Shaded: the calibrated model's posterior-predictive 5-95% band (the posterior's parameter uncertainty, "
        f"not the DEM's scatter) of H_0-10_3 ({bands.ok['H_0-10_3']} draws, {bands.failed['H_0-10_3']} failed).")
    assert shaded(heating.fig05(inp).fig) == {}  # the calibration tests: no band
    cv = shaded(components.fig14(inp).fig)  # J_s twice (B magnified), r_c
    assert {t: len(v) for t, v in cv.items()} == {"H_0-10_1_CV": 3, "H_0-100_2_CV": 3}
    arrests = shaded(cooling.fig18(inp).fig)  # against J_e since the start of cooling
    assert {t: len(v) for t, v in arrests.items()} == {"C_10-0_6": 2, "C_10-0_9": 2}
    plt.close("all")


def test_stale_or_missing_bands_are_not_drawn_and_the_report_says_why(fixture, posterior_run, tmp_path):  # noqa: F811
    campaign = load_campaign(fixture["campaign"])
    # the calibrated set edited after the bands were made
    cal_dir = tmp_path / "cal"
    shutil.copytree(posterior_run["out"], cal_dir)
    edited = cal_dir / posterior_run["calibration"].name
    edited.write_text(edited.read_text() + "# edited\n")
    inp = load_inputs(campaign, "tiny", dem_dir=fixture["dem"], calibration=edited)
    note = inp.bands.note
    assert inp.bands.bands is None and "is stale" in note and "the calibrated set (recorded" in note
    assert f"now {file_sha(edited)}" in note and "Rerun `phasebench posterior --preset tiny --data" in note
    assert "the posterior file" not in note  # only what differs is named
    assert shaded(heating.fig08(inp).fig) == {}
    # a DEM table's metadata changed: the calibration's inputs digest is not the bands' any more
    dem = tmp_path / fixture["dem"].name
    shutil.copytree(fixture["dem"], dem)
    meta = dem / "H_0-10_4.json"
    meta.write_text(json.dumps(dict(json.loads(meta.read_text()), note="edited")))
    inp = load_inputs(campaign, "tiny", dem_dir=dem, calibration=posterior_run["calibration"])
    assert inp.bands.bands is None and "the DEM tables, spec, campaign, model and calibration code" in inp.bands.note
    assert shaded(heating.fig07(inp).fig) == {}
    # no bands file beside the calibrated set
    inp = load_inputs(campaign, "tiny", dem_dir=fixture["dem"], calibration=fixture["calibration"])
    assert inp.bands.bands is None and inp.bands.note.startswith(
        "No posterior-predictive bands: there is no `calibration_posterior_bands.npz` beside `calibration.toml`")
    assert shaded(heating.fig08(inp).fig) == {}
    plt.close("all")

"""`phasebench figures`: every figure and table of the report, deterministic, clear errors.

The report is run for real (the CLI, the model) on a FIXTURE generated in a temporary folder:
model tables with perturbed parameters stand in for the DEM (labelled so in their metadata and
hence in the report), with a stand-in coordination number. To keep the test fast it uses the
tiny preset (heating tests end at its Je_end_scale, as its DEM runs do), the campaign without
the S_* sweep tests, and --quick sweeps. Never DEM data, never committed.
"""
from __future__ import annotations

import dataclasses
import subprocess
import sys
import tomllib

import numpy as np
import pytest
import tomli_w

from constitutive.params import Params, QuasiStatic, save_params
from figures.derived import energetic_transition_Je, first_crossing, strain_lode_deg, transition_Z
from figures.sources import DriverRunner, scaled
from pipeline.campaign import load_campaign, measured_start
from pipeline.postprocess import preset_tables
from pipeline.tables import ROOT, write_table

STEMS = (
    "fig01_steady_states", "fig02_phase_diagram", "fig05_calibration", "fig07_lode_angle", "fig08_void_ratio",
    "fig09_strain_rate", "fig10_fabric_rate", "fig11_stress_parts", "fig12_energies", "fig13_low_pressure",
    "fig14_constant_volume", "fig15_cooling_100", "fig16_cooling_fabric", "fig17_arrest_time", "fig18_cooling_10",
    "fig19_rest_ratio",
)
TABLES = ("Heating tests, calibrated model", "Cooling tests, calibrated model",
          "Heating tests, model with the paper's parameters", "Cooling tests, model with the paper's parameters")
FIXTURE_NOTE = "model tables (E x 1.3, gamma + 0.05) standing in for DEM; Z = 2 + 3 I1_qs/I1 is a stand-in"


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "pipeline.cli", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def fixture(tmp_path_factory):
    """A campaign with short heating tests, stand-in 'DEM' tables, steady/phase tables and a calibration."""
    run_test = DriverRunner()  # the same model runs as the report's

    root = tmp_path_factory.mktemp("figures_fixture")
    data = tomllib.loads((ROOT / "campaign.toml").read_text())
    data["tests"] = {n: t for n, t in data["tests"].items() if not n.startswith("S_")}
    campaign_path = root / "campaign.toml"
    campaign_path.write_text(tomli_w.dumps(data))
    campaign = load_campaign(campaign_path)
    campaign = scaled(campaign, campaign.preset("tiny").Je_end_scale)  # as the report runs the tiny preset
    stand_in = Params(quasi_static=dataclasses.replace(QuasiStatic(), E=1.3 * QuasiStatic().E,
                                                       gamma=QuasiStatic().gamma + 0.05))
    dem = root / "dem"
    for name, test in campaign.tests.items():
        cols = dict(run_test(test, stand_in))
        share = sum(np.asarray(cols[f"sigqs_{a}"]) for a in "xyz") / np.asarray(cols["I1"])
        cols["Z"] = 2.0 + 3.0 * np.clip(share, 0.0, 1.0)
        for a in "xyz":
            cols[f"sigc_{a}"], cols[f"sigk_{a}"] = cols[f"sigqs_{a}"], cols[f"sigcol_{a}"]
        write_table(dem / f"{name}.csv", cols, {"test": name, "preset": "tiny", "fixture": FIXTURE_NOTE})
    preset_tables(dem, "tiny", campaign=campaign_path)
    calibration = root / "calibration.toml"
    save_params(Params(), calibration, header="fixture: the paper's parameters as the 'calibrated' set")
    return {"root": root, "campaign": campaign_path, "dem": dem, "calibration": calibration,
            "names": list(campaign.tests), "campaign_obj": campaign}


def _figures(fx, out, **over):
    args = dict(data=fx["dem"], calibration=fx["calibration"], out=out) | over
    return _cli("--campaign", fx["campaign"], "figures", "--preset", "tiny", "--quick",
                *[x for k, v in args.items() for x in (f"--{k}", v)])


@pytest.fixture(scope="module")
def two_runs(fixture):
    outs = [fixture["root"] / f"out{k}" for k in (1, 2)]
    for out in outs:
        r = _figures(fixture, out)
        assert r.returncode == 0, r.stderr
    return outs


def test_every_figure_and_table_is_produced(fixture, two_runs):
    out = two_runs[0]
    for stem in STEMS:
        png = out / f"{stem}.png"
        assert png.exists() and png.stat().st_size > 20_000, stem  # a drawn figure, not an empty canvas
    md = (out / "REPORT.md").read_text()
    assert "FIXTURE, NOT DEM DATA" in md and FIXTURE_NOTE in md
    for stem in STEMS:
        assert f"]({stem}.png)" in md
    campaign = fixture["campaign_obj"]
    for title in TABLES:
        block = md.split(f"### {title}\n", 1)[1].split("\n### ", 1)[0].split("\n## ", 1)[0]
        kind = "heating" if title.startswith("Heating") else "cooling"
        names = [n for n, t in campaign.tests.items() if t.kind == kind]
        for n in names:  # one row per test, with a number in every metric column
            row = next(line for line in block.splitlines() if line.startswith(f"| {n} |"))
            cells = [c.strip() for c in row.strip("|").split("|")][1:]
            assert len(cells) == 8 and all(cells[:3]), row
            assert any(c.endswith("%") for c in cells[:3]), row
    assert "n/a" not in md.split("## Section 4")[1].split("### Fig. 5")[0]  # calibration numbers all present
    assert ("No posterior-predictive bands: there is no `calibration_posterior_bands.npz` beside `calibration.toml`"
            in md and "phasebench posterior --preset tiny --data" in md)  # no bands file: says so and how
    protocols = md.split("## Protocols", 1)[1].split("\n## ", 1)[0]  # no protocols file: says so and how
    assert "no `calibration_protocols.json`" in protocols and "phasebench protocols --preset tiny --data" in protocols


def test_two_runs_give_the_same_report_and_figures(two_runs):
    a, b = two_runs
    assert (a / "REPORT.md").read_bytes() == (b / "REPORT.md").read_bytes()
    for stem in STEMS:
        assert (a / f"{stem}.png").read_bytes() == (b / f"{stem}.png").read_bytes(), stem


@pytest.mark.parametrize("what", ["data", "calibration"])
def test_missing_input_is_one_line_and_writes_nothing(fixture, tmp_path, what):
    empty = tmp_path / "empty"
    empty.mkdir()
    out = tmp_path / "out"
    over = {"data": empty} if what == "data" else {"calibration": tmp_path / "none.toml"}
    r = _figures(fixture, out, **over)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("phasebench: error:")
    assert "make dem" in lines[0] or "make calibrate" in lines[0]
    assert not out.exists()


# ---- read-outs the figures and tables rest on ----------------------------------------------

def test_first_crossing_interpolates_and_reports_none():
    x = np.array([0.0, 1.0, 2.0, 3.0])
    assert first_crossing(x, np.array([-2.0, -1.0, 1.0, 2.0])) == pytest.approx(1.5)
    assert first_crossing(x, np.array([1.0, 2.0, 3.0, 4.0])) is None  # starts above: no upward crossing
    assert first_crossing(x, np.array([-1.0, np.nan, 1.0, 2.0])) == pytest.approx(1.0)  # NaN rows skipped


def test_energetic_transition_of_a_known_table():
    je = np.linspace(0.0, 0.1, 101)
    table = {"J_e": je, "E_el": np.exp(-50 * je), "E_kf": np.full_like(je, np.exp(-2.0))}  # equal at J_e = 0.04
    assert energetic_transition_Je(table) == pytest.approx(0.04, abs=1e-9)
    model = {"J_e": je, "E_qs_el": 0.5 * table["E_el"], "E_f_el": 0.5 * table["E_el"], "E_f_k": table["E_kf"],
             "E_el": np.zeros_like(je), "E_kf": np.ones_like(je)}  # model: E_el = E_qs,el + E_f,el, E_kf = E_f,k
    assert energetic_transition_Je(model) == pytest.approx(0.04, abs=1e-9)


def test_transition_Z_on_the_steady_locus():
    Z = np.array([4.5, 3.0, 4.0, 3.5])  # unsorted on purpose
    ratio = np.array([100.0, 0.1, 10.0, 1.0])  # log-linear in Z, 1 at Z = 3.5
    assert transition_Z(Z, ratio) == pytest.approx(3.5)
    assert transition_Z(Z, ratio * 1e3) is None  # all steady points solid-like: no Z_T


def test_strain_lode_angle_of_compression_and_extension():
    comp = {"eps_x": np.array([2.0]), "eps_y": np.array([-1.0]), "eps_z": np.array([-1.0])}
    ext = {"eps_x": np.array([1.0]), "eps_y": np.array([1.0]), "eps_z": np.array([-2.0])}
    assert strain_lode_deg(comp)[0] == pytest.approx(0.0)
    assert strain_lode_deg(ext)[0] == pytest.approx(60.0)


def test_model_starts_at_the_dem_specimen_void_ratio():
    """measured_start: every test on a specimen with a DEM heating table starts at that table's
    first e (cooling tests through their source); other specimens keep the campaign's e0."""
    campaign = load_campaign(ROOT / "campaign.toml")
    tables = {"H_0-10_1": {"e": np.array([0.7102, 0.70])}}
    started, measured = measured_start(campaign, tables)
    loose = campaign.test("H_0-10_1").specimen
    assert measured == {loose.name: (loose.e0, 0.7102)}
    for name, t in started.tests.items():
        want = 0.7102 if t.specimen.name == loose.name else campaign.test(name).specimen.e0
        assert t.specimen.e0 == want, name
    assert started.test("C_100-0_7").source.specimen.e0 == 0.7102
    assert started.test("H_0-10_3").specimen.e0 == campaign.test("H_0-10_3").specimen.e0  # dense: no table given


def test_full_sweep_adds_model_only_conditions_to_both_families():
    """Without --quick, Fig. 1 extends each family with model-only runs: the extra pressures are
    the base test's specimen at another I1 (every preparation field kept), the extra rates the
    base test at another rate."""
    from types import SimpleNamespace

    from figures import steady
    campaign = load_campaign()
    inp = SimpleNamespace(campaign=campaign, test=campaign.test, quick=False)
    fam = steady.model_curve_tests(inp)
    base = campaign.test(steady.BASE)
    extra = [t for t in fam["pressure"] if t.name.startswith("F_S_")]
    assert sorted(t.I1 for t in extra) == sorted(steady.EXTRA_I1)
    for t in extra:
        assert t.specimen == dataclasses.replace(base.specimen, name=t.specimen.name, I1=t.I1)
        assert t.Je_dot_f == base.Je_dot_f and t.lode_deg == base.lode_deg
    rates = sorted(t.Je_dot_f for t in fam["rate"] if t.name.startswith("F_S_"))
    assert rates == sorted(steady.EXTRA_RATES)
    quick = steady.model_curve_tests(SimpleNamespace(campaign=campaign, test=campaign.test, quick=True))
    assert not any(t.name.startswith("F_S_") for ts in quick.values() for t in ts)


def test_a_failing_campaign_run_is_one_clear_error():
    """A campaign test the model cannot run (the calibration is checked to run them all, the
    paper's set is not) ends the report with a UserError naming test and set, not a traceback;
    an optional run's failure is recorded and the report goes on."""
    from figures.sources import Inputs
    from pipeline.errors import UserError
    from pipeline.validation_bands_file import BandsStatus

    def runner(test, params):
        raise RuntimeError(f"steps collapsed at t = 0.009 s ({test.name})")

    campaign = load_campaign()
    inp = Inputs(campaign, "paper", ROOT, ROOT, {"cal": Params(), "paper": Params()}, {}, {}, None, None, [], {},
                 BandsStatus(None, ROOT / "none", "no bands"), runner=runner)
    with pytest.raises(UserError, match=r"^the model run of C_100-0_8 with the 'paper' parameters failed "
                                        r"\(RuntimeError: steps collapsed at t = 0.009 s \(C_100-0_8\)\)"):
        inp.run_all([("C_100-0_8", "paper")])
    inp.run_all([], optional=[("H_0-10_1", "cal")])
    assert inp.failed == {("H_0-10_1", "cal"): "RuntimeError: steps collapsed at t = 0.009 s (H_0-10_1)"}


def test_a_run_that_times_out_is_not_retried_but_a_failed_one_is():
    """DriverRunner.retry: a run that fails is rerun once with halved steps, but a RunTimeout
    (its CPU-time limit, spent) is raised: a rerun would run without a limit, and one Fig. 19
    arrest (F_C_H_0-100_2_1e-01s) would then hold up the report."""
    from pipeline.model_run import RunTimeout
    runner, refines = DriverRunner(), []

    def timing_out(refine):
        refines.append(refine)
        raise RunTimeout("model run exceeded 60 s")

    with pytest.raises(RunTimeout):
        runner.retry(timing_out)
    assert refines == [1.0] and runner.retried == 0

    class Done:
        table = {"t": [0.0]}

    def failing_once(refine):
        refines.append(refine)
        if refine == 1.0:
            raise RuntimeError("steps collapsed")
        return Done()

    refines.clear()
    assert runner.retry(failing_once) == {"t": [0.0]}
    assert refines == [1.0, 0.5] and runner.retried == 1


def test_the_report_says_why_each_left_out_run_failed():
    from figures.text import failed_runs
    campaign = load_campaign()
    a, b = campaign.test("H_0-10_5"), campaign.test("C_100-0_7")
    lines = failed_runs({(a, "cal"): "RunTimeout: model run exceeded 60 s",
                         (b, "paper"): "RuntimeError: steps collapsed; m : D_el : n + H = -1e5 <= 0 there"})
    assert lines == ["  - C_100-0_7 (paper): RuntimeError: steps collapsed; m : D_el : n + H = -1e5 <= 0 there",
                     "  - H_0-10_5 (cal): RunTimeout: model run exceeded 60 s"]


def test_a_fig19_stop_note_names_the_criterion_on_whole_lines():
    """Fig. 19's note of a run stopped by a loss of uniqueness (`uniqueness.stop_reason`) names the
    run, the criterion with its value and the equations, each on one line of at most NOTE_WIDTH
    characters (the note sits inside the panel's upper-left corner)."""
    from figures.cooling import NOTE_WIDTH, stop_note

    reason = ("loss of uniqueness: m : D_el : n + H = -4.69e+04 < 0 at the tip of the cap at t = 0.0878551 s "
              "(Eqs. 13-14; r/r_c = 0.9999, e = 0.65248)")
    lines = stop_note(100.0, 0.1, reason).split("\n")
    assert lines[0] == "from 100/s, t1 = 1e-01 s: stopped,"
    assert any(ln.startswith("m : D_el : n + H = -4.69e+04 < 0") for ln in lines)
    assert lines[-1].endswith("t = 0.0878551 s (Eqs. 13-14)")
    assert all(len(ln) <= NOTE_WIDTH for ln in lines) and "r/r_c" not in " ".join(lines)


def test_fig00_draws_each_laws_critical_state_beside_the_papers(tmp_path):
    """Issue 19, item 5: fig00 draws the critical state of each campaign (from_steady of its steady
    table: the intercepts at I = 0) as a dashed line and the paper's as a dotted one (M_cs(0) 0.557
    from gamma 3.185, Eq. 36; e_cc 0.69 of ERRATA A1), and its caption gives the differences."""
    import pandas as pd
    from matplotlib.lines import Line2D

    from constitutive import critical_state as cs
    from figures import contact_law
    from pipeline.tables import write_records

    rows = pd.DataFrame({"test": ["A", "B", "X"], "control": ["drained"] * 3, "lode_deg": [0.0, 0.0, 60.0],
                         "steady": [1.0, 1.0, 1.0], "I": [0.002, 0.006, 0.002], "e": [0.680, 0.684, 0.70],
                         "eta": [0.72, 0.74, 0.6], "I1": [150e3] * 3})
    write_records(tmp_path / "steady.csv", rows, {})
    drawn = contact_law.draw(tmp_path)
    M0 = 0.72 - 0.002 * (0.74 - 0.72) / 0.004                 # the line through A and B at I = 0
    lines = {ln.get_label(): ln for ax in drawn.fig.axes for ln in ax.get_lines() if isinstance(ln, Line2D)}
    paper = lines[f"paper: M_cs(0) {cs.M_cs(0.0, 3.185):.3f} (gamma 3.185)"]
    assert paper.get_linestyle() == ":" and paper.get_ydata()[0] == pytest.approx(cs.M_cs(0.0, 3.185))
    ours = lines[f"FrictViscoMat: M_cs(0) {M0:.3f}"]
    assert ours.get_linestyle() == "--" and ours.get_ydata()[0] == pytest.approx(M0)
    assert drawn.facts["FrictViscoMat"]["used"] == ["A", "B"]
    assert f"FrictViscoMat: M_cs(0) {M0:.3f}" in drawn.caption and "+28% on the paper's" in drawn.caption
    assert "ViscElMat: M_cs(0) 0.434 (gamma 3.114), -22% on the paper's" in drawn.caption   # paper-viscel's table


def test_fig19_marks_the_rates_whose_heating_left_the_cap_at_the_floor():
    """A sweep heating whose cap reached the integrator's floor (exp(LNRC_MIN)) is flagged, so that
    Fig. 19 draws its arrests with open markers and says that their state at rest depends on the
    floor (NUMERICS.md, "Collapsed caps"); one whose cap stayed above it is not."""
    from types import SimpleNamespace

    from figures import cooling

    campaign = load_campaign()
    floor = cooling.cap_floor()

    def model(test, which):
        return {"r_c": np.array([8e4, floor if test.Je_dot_f == 300.0 else 3e-56, 9e4])}

    inp = SimpleNamespace(campaign=campaign, test=campaign.test, model=model)
    assert cooling.at_floor(inp, "H_0-10_1", 300.0)
    assert not cooling.at_floor(inp, "H_0-10_1", 100.0)


def test_fig14_reads_when_a_constant_volume_table_liquefied():
    """The first J_e where I1 is below 10% of its start, and the mean I1 over the last 0.2 of J_e."""
    from figures.components import liquefaction

    je = np.linspace(0.0, 1.0, 11)
    i1 = np.array([150e3, 20e3, 14e3, 16e3, 9e3, 1e3, 1e3, 1e3, 2e3, 2e3, 2e3])
    got = liquefaction({"J_e": je, "I1": i1})
    assert got["liquefied_row"] == 2 and got["liquefied_Je"] == pytest.approx(0.2)
    assert got["I1_tail"] == pytest.approx(2e3)
    assert liquefaction({"J_e": je, "I1": np.full(11, 150e3)})["liquefied_Je"] is None

"""campaign.toml: every test of the paper, typed and validated; bad files rejected in one line."""
import subprocess
import sys
import tomllib

import pytest
import tomli_w

from pipeline.campaign import DEFAULT_CAMPAIGN, CampaignError, Cooling, Heating, load_campaign

TABLE4 = {  # name: (e0, alpha [deg], I1 [Pa], Je_dot_f [1/s], control)
    "H_0-10_1": (0.727, 0, 150e3, 10, "drained"),
    "H_0-100_2": (0.727, 0, 150e3, 100, "drained"),
    "H_0-10_3": (0.657, 0, 150e3, 10, "drained"),
    "H_0-10_4": (0.727, 30, 150e3, 10, "drained"),
    "H_0-10_5": (0.727, 60, 150e3, 10, "drained"),
    "H_0-10_10": (0.727, 0, 15e3, 10, "drained"),
    "H_0-10_1_CV": (0.727, 0, 150e3, 10, "constant_volume"),
    "H_0-100_2_CV": (0.727, 0, 150e3, 100, "constant_volume"),
}
TABLE5 = {"C_100-0_7": ("H_0-100_2", 1e6), "C_100-0_8": ("H_0-100_2", 1e4),
          "C_10-0_6": ("H_0-10_1", 1e6), "C_10-0_9": ("H_0-10_5", 1e6)}  # ERRATA A6


def test_table4_heating_tests():
    c = load_campaign()
    for name, (e0, alpha, I1, rate, control) in TABLE4.items():
        t = c.test(name)
        assert isinstance(t, Heating)
        assert (t.specimen.e0, t.lode_deg, t.I1, t.Je_dot_f, t.control, t.accel) == (e0, alpha, I1, rate, control, 1e6)
        assert t.Je_end == 1.0
        assert t.t1 == pytest.approx(rate / 1e6)


def test_table5_cooling_tests_start_from_their_heating_test():
    c = load_campaign()
    for name, (source, decel) in TABLE5.items():
        t = c.test(name)
        assert isinstance(t, Cooling) and t.source is c.test(source) and t.decel == decel
        assert t.Je_dot_0 == c.test(source).Je_dot_f and t.t1 == pytest.approx(t.Je_dot_0 / decel)
        assert t.lode_deg == c.test(source).lode_deg and t.I1 == c.test(source).I1


def test_sweep_of_fig1_covers_pressures_and_rates():
    c = load_campaign()
    sweep = c.in_group("sweep")
    at10 = sorted(t.I1 for t in sweep if t.Je_dot_f == 10)
    at150 = sorted(t.Je_dot_f for t in sweep if t.I1 == 150e3)
    assert at10 == [15e3, 50e3, 150e3, 500e3]
    assert at150 == [3, 10, 30, 100, 300]
    assert all(t.specimen.prep_friction == 0.3 and t.lode_deg == 0 for t in sweep)


def _write(tmp_path, edit):
    data = tomllib.loads(DEFAULT_CAMPAIGN.read_text())
    edit(data)
    path = tmp_path / "campaign.toml"
    path.write_text(tomli_w.dumps(data))
    return path


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["tests"]["H_0-10_1"].update(speed=1), "unknown key(s) speed"),
    (lambda d: d["tests"]["H_0-10_1"].pop("accel"), "missing key 'accel'"),
    (lambda d: d["tests"]["H_0-10_1"].update(lode_deg=75.0), "lode_deg = 75.0 is out of range"),
    (lambda d: d["tests"]["H_0-10_1"].update(control="undrained"), "allowed: drained, constant_volume"),
    (lambda d: d["tests"]["H_0-10_1"].update(specimen="medium"), "unknown specimen 'medium'"),
    (lambda d: d["tests"]["C_10-0_6"].update({"from": "C_100-0_7"}), "'from' must name a heating test"),
    (lambda d: d["dem"].update(gain=-1.0), "dem.gain = -1.0 is out of range"),
    (lambda d: d["presets"]["tiny"].update(n_particles=2.5), "n_particles must be int"),
    (lambda d: d["micro"].update(mu_p=5.0), "mu_p = 5.0 is out of range"),
    (lambda d: d["dem"].update(servo_sample_every=3), "must be a multiple of dem.servo_sample_every (3)"),
    (lambda d: d["specimens"]["loose"].update(prep_damping=1.0), "specimens.loose.prep_damping = 1.0 is out of range"),
    (lambda d: d["specimens"]["dense"].pop("prep_damping"), "missing key 'prep_damping'"),
    (lambda d: d["specimens"]["loose"].update(prep_hold_rate=0.0),
     "specimens.loose.prep_hold_rate = 0.0 is out of range"),
    (lambda d: d["specimens"]["dense"].pop("prep_hold_rate"), "missing key 'prep_hold_rate'"),
    (lambda d: d["tests"]["C_100-0_8"].update(output_dt=0.0), "tests.C_100-0_8.output_dt = 0.0 is out of range"),
    (lambda d: d["tests"]["C_100-0_8"].update(output_dt="fine"), "output_dt must be float"),
    (lambda d: d["tests"]["H_0-10_1"].update(output_dt=1e-5), "unknown key(s) output_dt"),
])
def test_bad_campaign_files_are_rejected_with_the_key(tmp_path, edit, message):
    path = _write(tmp_path, edit)
    with pytest.raises(CampaignError) as err:
        load_campaign(path)
    assert message in str(err.value)
    assert "\n" not in str(err.value)


def test_unknown_names_list_the_known_ones():
    c = load_campaign()
    with pytest.raises(CampaignError, match="known: H_0-10_1"):
        c.test("H_0-10_99")
    with pytest.raises(CampaignError, match="known: paper, quick, tiny"):
        c.preset("huge")


def test_cli_reports_bad_input_in_one_line():
    out = subprocess.run([sys.executable, "-m", "pipeline.cli", "campaign", "list", "--preset", "huge"],
                         capture_output=True, text=True)
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0 and "unknown preset 'huge'" in out.stderr
    ok = subprocess.run([sys.executable, "-m", "pipeline.cli", "campaign", "list"], capture_output=True, text=True)
    assert ok.returncode == 0 and len(ok.stdout.splitlines()) == len(load_campaign().tests)


def test_a_cooling_test_sets_its_own_output_interval(tmp_path):
    """Cooling.output_dt reaches the test's DEM spec in place of [dem].output_dt; a test without
    the key keeps [dem]'s, and its run inputs (hence its committed table's hash) are unchanged."""
    from pipeline import dem_engine, dem_run
    c = load_campaign()
    lay = dem_run.Layout("paper", root=tmp_path)
    fast, slow = c.test("C_100-0_7"), c.test("C_100-0_8")
    assert fast.output_dt == 1e-5 and slow.output_dt is None
    end = lay.run_dir("H_0-100_2") / "end.yade.gz"   # the spec needs the source's end state to exist
    end.parent.mkdir(parents=True)
    end.touch()
    assert dem_run.stage_spec(c, "paper", "C_100-0_7", lay)["dem"]["output_dt"] == 1e-5
    assert dem_run.stage_spec(c, "paper", "C_100-0_8", lay)["dem"]["output_dt"] == c.dem.output_dt == 2e-4
    assert "output_dt" not in dem_engine.run_inputs(c, "paper", test="C_100-0_8")["test"]
    assert dem_engine.run_inputs(c, "paper", test="C_100-0_7")["test"]["output_dt"] == 1e-5

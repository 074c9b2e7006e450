"""YADE element tests on the tiny preset, for real (seeded, -j1): specimen, servo, definitions,
physics, checkpoint/resume and bad input. Run in a temporary working directory with a copy of
the repository's campaign.toml, through the `phasebench dem` command."""
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pipeline.tables import read_table

ROOT = Path(__file__).resolve().parent.parent
SCRIPTS = ROOT / "dem" / "yade_scripts"
PRESET = "tiny"
pytestmark = [pytest.mark.dem,
              pytest.mark.skipif(shutil.which("yade") is None, reason="YADE not installed (make setup)")]

sys.path.insert(0, str(SCRIPTS))
import servo  # noqa: E402  (pure module, no YADE)


def phasebench(cwd, *args, check=True):
    cmd = [sys.executable, "-m", "pipeline.cli", "--campaign", str(cwd / "campaign.toml"), *args]
    p = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)))
    if check and p.returncode != 0:
        raise AssertionError(f"{' '.join(args)} failed ({p.returncode}):\n{p.stderr[-3000:]}")
    return p


def kill_once(cwd, args, ready, timeout=1800):
    """Start `phasebench ARGS` and kill it (SIGKILL, whole group) once ready() holds (or it
    ended, or after `timeout` s, a safety net only: the caller asserts what it waited for)."""
    cmd = [sys.executable, "-m", "pipeline.cli", "--campaign", str(cwd / "campaign.toml"), *args]
    proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    deadline = time.time() + timeout
    while not ready() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
    time.sleep(1.0)
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    d = tmp_path_factory.mktemp("dem")
    shutil.copy(ROOT / "campaign.toml", d / "campaign.toml")
    return d


def arrays(path):
    """(columns as numpy arrays, meta) of a stored table."""
    frame, meta = read_table(path)
    return {c: frame[c].to_numpy() for c in frame}, meta


def table(work, test):
    """Run `dem run TEST` once (module cache) and return (columns, meta) of data/dem/tiny/TEST."""
    out = work / "data" / "dem" / PRESET / f"{test}.csv"
    if not out.exists():
        phasebench(work, "dem", "run", test, "--preset", PRESET)
    return arrays(out)


def raw(work, test):
    return arrays(work / "work" / "dem" / PRESET / "runs" / test / "raw.csv")[0]


def campaign(work):
    from pipeline.campaign import load_campaign
    return load_campaign(work / "campaign.toml")


def after_ramp(cols, test):
    return cols["t"] > 2 * test.t1 + 1e-3


# ---------------------------------------------------------------- specimen
def test_specimen_is_static_at_its_pressure(work):
    table(work, "H_0-10_1")
    meta = json.loads((work / "work" / "dem" / PRESET / "specimens" / "loose.json").read_text())
    assert meta["n_particles"] == 500
    assert meta["I1"] == pytest.approx(150e3, rel=2e-3)
    assert meta["unbalanced"] < 1e-5
    assert 0.6 < meta["e0"] < 0.8
    spec = campaign(work).specimens["loose"]   # the protocol as run is recorded (dem/README.md)
    assert (meta["protocol"]["prep_rate"], meta["protocol"]["prep_hold_rate"],
            meta["protocol"]["prep_damping"], meta["prep_friction"]) == (
        spec.prep_rate, spec.prep_hold_rate, spec.prep_damping, spec.prep_friction)
    assert meta["contact"]["kn"] == pytest.approx(750e6 * 0.5e-3, rel=1e-9)      # ERRATA A5
    assert meta["contact"]["ks"] == pytest.approx(0.3 * meta["contact"]["kn"], rel=1e-9)  # ERRATA A4


def shared_specimen(work):
    """loose_50kPa made in the module's work/ from loose's stage I-II state (module cache)."""
    spec_dir = work / "work" / "dem" / PRESET / "specimens"
    table(work, "H_0-10_1")
    if not (spec_dir / "loose_50kPa.json").exists():
        phasebench(work, "dem", "specimen", "loose_50kPa", "--preset", PRESET)
    return spec_dir


def test_specimens_differing_in_I1_share_stage_II(work):
    """loose_50kPa reuses loose's stage I-II state (that this is the state it would have made
    itself is checked by test_killed_preparation_resumes_to_the_same_specimen)."""
    spec_dir = shared_specimen(work)
    loose, shared = (json.loads((spec_dir / f"{n}.json").read_text()) for n in ("loose", "loose_50kPa"))
    assert shared["stage_II_shared_from"] == "loose" and loose["stage_II_shared_from"] is None
    assert shared["e_after_stage_II"] == loose["e_after_stage_II"]
    stages = ("IIa", "IIb", "IIc")
    assert {k: shared["steps"][k] for k in stages} == {k: loose["steps"][k] for k in stages}
    assert shared["I1"] == pytest.approx(50e3, rel=2e-3)
    assert shared["e0"] > loose["e0"]                     # less compressed in stage III


def test_killed_preparation_resumes_to_the_same_specimen(work, tmp_path):
    """From scratch in a new folder: loose_50kPa, killed in stage II and started again, then
    loose from that stage I-II state, killed in stage III and started again. Each equals, byte
    for byte, the module's uninterrupted one, which came the other way round (loose made stages
    I-II, loose_50kPa shared them). So a resumed preparation is the uninterrupted one
    (checkpoints saved and loaded again, -j1), and a shared stage I-II state is the one the
    specimen would have made itself. A checkpoint named for other inputs (another digest) is not
    resumed but removed."""
    reference = shared_specimen(work)
    shutil.copy(work / "campaign.toml", tmp_path / "campaign.toml")
    spec_dir = tmp_path / "work" / "dem" / PRESET / "specimens"
    spec_dir.mkdir(parents=True)
    foreign = spec_dir / "loose.0123456789abcdef.partial.yade.gz"
    foreign.write_text("a checkpoint made with other inputs")

    def made(name, shared_from, resumed):
        meta = json.loads((spec_dir / f"{name}.json").read_text())
        assert meta["stage_II_shared_from"] == shared_from
        assert [len(meta["resumed_at_step"][p]) for p in ("I-II", "III")] == resumed
        assert meta["steps"] == json.loads((reference / f"{name}.json").read_text())["steps"]
        assert (spec_dir / f"{name}.spherepack.txt").read_bytes() == (reference / f"{name}.spherepack.txt").read_bytes()

    first = ("dem", "specimen", "loose_50kPa", "--preset", PRESET)
    kill_once(tmp_path, first, lambda: any(spec_dir.glob("stage2/*.partial.yade.gz")))
    assert any(spec_dir.glob("stage2/*.partial.yade.gz")) and not any(spec_dir.glob("stage2/*[0-9a-f].yade.gz"))
    phasebench(tmp_path, *first)
    made("loose_50kPa", None, [1, 0])
    second = ("dem", "specimen", "loose", "--preset", PRESET)
    kill_once(tmp_path, second, lambda: any(p != foreign for p in spec_dir.glob("loose.*.partial.yade.gz")))
    assert not (spec_dir / "loose.json").exists()
    phasebench(tmp_path, *second)
    made("loose", "loose_50kPa", [1, 1])      # stage I-II's resume is that of the state it shares
    assert not list(spec_dir.rglob("*.partial.yade.gz"))


# ---------------------------------------------------------------- servo
@pytest.mark.parametrize("name", ["H_0-10_1", "H_0-10_5"])
def test_servo_holds_I1_and_lode(work, name):
    cols, meta = table(work, name)
    test = campaign(work).test(name)
    sel = after_ramp(cols, test)
    assert sel.sum() > 100
    i1_ok = np.abs(cols["I1"][sel] / test.I1 - 1.0) < 0.02
    lode_ok = np.abs(cols["alpha_sigma"][sel] - test.lode_deg) < 2.0
    assert i1_ok.mean() >= 0.95, f"I1 within 2% in {i1_ok.mean():.1%} of rows"
    assert lode_ok.mean() >= 0.95, f"Lode within 2 deg in {lode_ok.mean():.1%} of rows"
    scale = campaign(work).preset(PRESET).Je_end_scale
    assert cols["J_e"][-1] >= test.Je_end * scale * (1 - 1e-9)
    if name == "H_0-10_1":              # on past Je_end until steady, at most Je_max
        assert test.Je_max is not None and meta["stop_reason"] in ("steady", "Je_max")
        assert cols["J_e"][-1] <= test.Je_max * scale * (1 + 1e-3)
        assert (meta["stop_reason"] == "steady") == bool(meta["steady"])
    else:                               # H_0-10_5 ends at Je_end: past J_e 1 it localises (dem/README)
        assert test.Je_max is None and meta["stop_reason"] == "Je_end"
        assert cols["J_e"][-1] <= test.Je_end * scale * (1 + 1e-2)


def test_je_dot_follows_eq37_and_strains_follow_it(work):
    cols, _ = table(work, "H_0-10_1")
    test = campaign(work).test("H_0-10_1")
    prescribed = np.array([servo.heating_rate(t, test.Je_dot_f, test.accel) for t in cols["t"]])
    # the row's velGrad was set for the step after t: compare where the program is constant
    sel = cols["t"] > test.t1
    assert np.allclose(cols["Je_dot"][sel], prescribed[sel], rtol=1e-9)
    # ERRATA B10: the deviatoric log-strain increment between rows has the norm Je_dot dt (the
    # other reading of J would make it sqrt(3/2) or sqrt(2/3) times that); slightly below 1
    # only because the servo turns the rate direction within a row interval
    eps = np.stack([cols["eps_x"], cols["eps_y"], cols["eps_z"]], axis=1)
    dev = eps - eps.mean(axis=1, keepdims=True)
    step = np.linalg.norm(np.diff(dev, axis=0), axis=1)
    integral = np.diff(cols["t"]) * cols["Je_dot"][1:]
    ratio = step[sel[1:]] / integral[sel[1:]]
    assert 0.97 < np.median(ratio) <= 1.0 + 1e-9
    assert cols["J_e"][-1] <= integral.sum() * (1 + 1e-9)     # |sum| <= sum of |increments|


def test_constant_volume_keeps_the_volume(work):
    """Volume and J_e-dot only: the loose specimen liquefies at constant volume (I1 falls to
    about 1% of its start on tiny), so its Lode angle is noise, not a servo target."""
    cols, meta = table(work, "H_0-10_1_CV")
    assert np.abs(cols["eps_v"]).max() < 1e-6
    assert np.abs(np.diff(cols["e"])).max() < 1e-5
    assert campaign(work).test("H_0-10_1_CV").Je_max is None and meta["stop_reason"] == "Je_end"   # no Je_max
    assert 0.3 * (1 - 1e-9) <= cols["J_e"][-1] <= 0.3 * (1 + 1e-2)
    sel = cols["t"] > campaign(work).test("H_0-10_1_CV").t1
    assert np.allclose(cols["Je_dot"][sel], 10.0, rtol=1e-9)


# ---------------------------------------------------------------- definitions
def test_measurements_equal_direct_sums(work):
    table(work, "H_0-100_2")
    state = work / "work" / "dem" / PRESET / "runs" / "H_0-100_2" / "end.yade.gz"
    out = work / "selfcheck.json"
    p = subprocess.run(["yade", "-n", "-j1", "-x", str(SCRIPTS / "selfcheck.py"), str(state), str(out),
                        "2600", "0.001"], capture_output=True, text=True)
    assert p.returncode == 0, p.stdout[-2000:]
    res = json.loads(out.read_text())
    row, direct = res["row"], res["direct"]
    assert direct["velGrad_norm"] > 10.0          # a sheared state: the affine field matters
    for k, ax in enumerate("xyz"):
        assert row[f"sigc_{ax}"] == pytest.approx(direct["sigc"][k], rel=1e-6)
        assert row[f"sigk_{ax}"] == pytest.approx(direct["sigk"][k], rel=1e-6)
        assert row[f"sig_{ax}"] == pytest.approx(row[f"sigc_{ax}"] + row[f"sigk_{ax}"], rel=1e-12)
    assert row["T"] == pytest.approx(direct["T"], rel=1e-6)
    assert row["E_kf"] == pytest.approx(1.5 * 2600 * direct["T"] / (1 + direct["e"]), rel=1e-6)
    assert row["E_el"] == pytest.approx(direct["E_el"], rel=1e-6)
    assert direct["fabric_trace_yade"] == pytest.approx(1.0, abs=1e-12)
    for k, ax in enumerate("xy"):
        assert row[f"chi_{ax}{ax}"] == pytest.approx(direct["chi"][k], rel=1e-9)
    assert row["Z"] == pytest.approx(direct["Z"], rel=1e-12)
    assert row["sigk_x"] > 0                      # kinetic stress is compressive


def test_the_localisation_tool_reads_a_saved_state(work):
    """dem/tools/localisation.py on a sheared end state: the granular temperature it prints is the
    one selfcheck.py sums directly (the same u' = v - L x), with a profile line per plane family
    (pipeline.localisation.FAMILIES); a missing state is one line and a non-zero exit."""
    from pipeline.localisation import FAMILIES

    table(work, "H_0-100_2")
    state = work / "work" / "dem" / PRESET / "runs" / "H_0-100_2" / "end.yade.gz"
    tool = ROOT / "dem" / "tools" / "localisation.py"
    p = subprocess.run(["yade", "-n", "-j1", "-x", str(tool), str(state)], capture_output=True, text=True)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    head = next(line for line in p.stdout.splitlines() if line.startswith(str(state)))
    T = float(head.split(" T ")[1].split()[0])
    out = work / "selfcheck-localisation.json"
    q = subprocess.run(["yade", "-n", "-j1", "-x", str(SCRIPTS / "selfcheck.py"), str(state), str(out),
                        "2600", "0.001"], capture_output=True, text=True)
    assert q.returncode == 0, q.stdout[-2000:]
    assert T == pytest.approx(json.loads(out.read_text())["direct"]["T"], rel=1e-2)  # printed to 3 digits
    rows = [line.split()[0] for line in p.stdout.splitlines() if "max/min" in line]
    assert rows == list(FAMILIES)
    bad = subprocess.run(["yade", "-n", "-j1", "-x", str(tool), str(work / "nowhere.yade.gz")],
                         capture_output=True, text=True)
    assert bad.returncode != 0 and "no such state" in bad.stdout + bad.stderr


def test_the_bench_times_the_campaign_servo_under_yade_timers(work):
    """bench/bench_dem.py, one short round on the tiny specimen: the three setups run, the servo
    through the campaign's own triaxial.py under YADE's engine timers (bench/yade_timed.py), each
    controller gets a time of its own beside the law's, and the servo's recorded velGrad replays
    its path bit for bit. (A benchmark: no time is asserted.)"""
    table(work, "H_0-10_1")
    p = subprocess.run([sys.executable, str(ROOT / "bench" / "bench_dem.py"), "--campaign", str(work / "campaign.toml"),
                        "--preset", PRESET, "--steps", "300", "--rounds", "1"],
                       cwd=work, capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    bench = work / "work" / "dem" / PRESET / "bench"
    for path, controller in ((bench / "H_0-10_1" / "engines.json", "PyRunner"),
                             (bench / "peritriax.json", "PeriTriaxController")):
        engines = dict(json.loads(path.read_text())["engines"])
        assert list(engines) == ["ForceResetter", "InsertionSortCollider", "InteractionLoop", controller,
                                 "NewtonIntegrator"]
        assert engines[controller] > 0 and engines["InteractionLoop"] > 0
    timed = json.loads((bench / "H_0-10_1" / "engines.json").read_text())
    assert timed["same_path"]      # the servo acts through velGrad alone: its replay is the same path
    assert [n for n, _ in timed["replay_engines"]] == [n for n, _ in timed["engines"]]
    meta = json.loads((bench / "H_0-10_1" / "meta.json").read_text())["bench"]
    assert meta["steps"] == 300 and meta["servo_s"] > 0
    assert "over PeriTriaxController" in p.stdout


# ---------------------------------------------------------------- physics
def test_faster_shearing_is_more_agitated(work):
    slow, _ = table(work, "H_0-10_1")
    fast, _ = table(work, "H_0-100_2")

    def tail(c, q):
        sel = c["J_e"] >= 0.8 * c["J_e"][-1]
        return float(np.mean(c[q][sel]))

    assert tail(fast, "T") > 3 * tail(slow, "T")
    assert tail(fast, "Z") < tail(slow, "Z")
    ratio = lambda c: tail(c, "E_el") / tail(c, "E_kf")  # noqa: E731
    assert ratio(fast) < ratio(slow)


def test_cooling_ends_at_rest(work):
    """Eq. 38, then at rest with I1 and b held (dem/README "At rest"): on tiny the Lode angle
    stays within 2 deg of 0 in every rest row (-1.2 to 0.8 deg); under the other reading (J_e-dot = 0
    exactly, isotropic rate) it settled at -8.2 deg with no row within 2 deg. The servo's
    corrections at rest add a deviatoric strain of ~2e-5, the agitation still decays."""
    cols, meta = table(work, "C_100-0_7")
    test = campaign(work).test("C_100-0_7")
    assert meta["source_test"] == "H_0-100_2"
    rest = cols["t"] > test.Je_dot_0 / test.decel + 1e-3
    assert rest.sum() > 50
    assert np.mean(np.abs(cols["alpha_sigma"][rest] - test.lode_deg) <= 2.0) >= 0.95
    assert np.all(np.abs(cols["I1"][rest] / test.I1 - 1.0) < 0.02)
    assert abs(cols["J_e"][-1] - cols["J_e"][rest][0]) < 1e-4
    assert cols["T"][0] > 0 and cols["T"][-1] < 1e-3 * cols["T"].max()
    assert cols["E_kf"][-1] < 1e-2 * cols["E_el"][-1]
    # the test's own output interval (campaign.toml: 1e-5 s, in place of [dem]'s 2e-4 s) reaches
    # YADE: a row at least every output_dt (+ one step), ramp and rest
    assert test.output_dt == 1e-5 and meta["dem"]["output_dt"] == test.output_dt
    t = raw(work, "C_100-0_7")["t"]
    assert np.max(np.diff(t)) <= test.output_dt + 1.01 * meta["dt"]
    assert np.sum(t <= test.t1) >= 9


# ---------------------------------------------------------------- checkpoint / resume
def test_killed_run_resumes_to_the_same_table(work):
    name = "H_0-10_1"
    table(work, name)
    run_dir = work / "work" / "dem" / PRESET / "runs" / name
    reference = (run_dir / "raw.csv").read_bytes()
    ckpt = run_dir / "checkpoints" / "state.yade.gz"
    kill_once(work, ("dem", "stage", name, "--preset", PRESET, "--force"), ckpt.exists)
    assert ckpt.exists() and not (run_dir / "raw.csv").exists()
    phasebench(work, "dem", "stage", name, "--preset", PRESET)
    meta = json.loads((run_dir / "meta.json").read_text())
    assert meta["resumed"] is True
    assert (run_dir / "raw.csv").read_bytes() == reference


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize("args,needle", [
    (("dem", "run", "H_nope", "--preset", PRESET), "unknown test"),
    (("dem", "run", "H_0-10_1", "--preset", "huge"), "unknown preset"),
    (("dem", "stage", "H_0-10_3", "--preset", PRESET), "missing specimen"),
    (("dem", "stage", "C_10-0_9", "--preset", PRESET), "missing end state"),
])
def test_bad_input_one_line_no_output(tmp_path, args, needle):
    shutil.copy(ROOT / "campaign.toml", tmp_path / "campaign.toml")
    p = phasebench(tmp_path, *args, check=False)
    assert p.returncode == 2
    lines = [line for line in p.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("phasebench: error:") and needle in lines[0]
    assert not (tmp_path / "data").exists() and not (tmp_path / "work" / "dem" / PRESET / "runs").exists()


def test_out_of_range_value_is_refused(tmp_path):
    text = (ROOT / "campaign.toml").read_text().replace("Je_end_scale = 0.3", "Je_end_scale = 2.0")
    (tmp_path / "campaign.toml").write_text(text)
    p = phasebench(tmp_path, "dem", "run", "H_0-10_1", "--preset", PRESET, check=False)
    assert p.returncode == 2 and "Je_end_scale" in p.stderr and "out of range" in p.stderr
    assert not (tmp_path / "work").exists() and not (tmp_path / "data").exists()

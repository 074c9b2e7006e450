"""pipeline.calibrate: the staging machinery, uncertainty, report and bad input (analytic toy
model), and the identifiability of the real model on synthetic data (Table 3 tables as DEM)."""
import dataclasses
import math
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest

from constitutive import critical_state
from constitutive.params import Params, QuasiStatic
from pipeline import calibrate as cal
from pipeline.calibrate import cli as cal_cli
from pipeline.calibrate.spec import calibration_tests
from pipeline.campaign import load_campaign, started_at
from pipeline.cli import main as cli_main
from pipeline.errors import UserError
from pipeline.tables import ROOT

CAMPAIGN = load_campaign()
COMPRESSION, EXTENSION = cal.load_spec().calibration_tests


def toy_model(params: Params, test, refine):
    """An analytic stand-in for the driver (machinery tests only): J_s, e, chi_xx against J_e
    shaped like a loose heating test. G = E/(2(1 + nu)) is all that E and nu enter through, and
    c_ppsi, B_p enter nowhere: their profiles are flat by construction."""
    q, c, m = params.quasi_static, params.collisional, params.micro
    Je = np.linspace(0.0, test.Je_end, 600)
    ext = test.lode_deg / 60.0
    G = q.E / (2 * (1 + q.nu))
    A = 2e4 * (q.gamma - 2.0) * (1 - 0.2 * ext)
    Js = A * (1 - np.exp(-Je * G / 1e7)) * (1 + 0.3 * q.beta * np.exp(-Je * q.xi_psi / 0.3))
    e_c = critical_state.e_c(math.radians(test.lode_deg), c.e_cc, c.e_ce)
    e_inf = e_c - critical_state.Psi(0.0, 0.0, test.I1, critical_state.a(m.mu_p), m.E_p)  # Psi = 0 at the end
    e0 = test.specimen.e0
    e = e_inf + (e0 - e_inf) * np.exp(-Je * q.delta_1 * 2) + 0.01 * q.delta_2 * Je * np.exp(-Je * 8)
    th = q.theta_ce if ext else q.theta_cc
    chi = 1 / math.sqrt(3) + th * (1 - np.exp(-q.c_pc * Je)) * (1 + 0.5 * q.theta_psi * np.exp(-5 * Je))
    n = Je.size
    return {"J_e": Je, "J_s": Js, "e": e, "chi_xx": chi, "T": np.full(n, 1e-6), "I1": np.full(n, test.I1)}


def toy_reference(params=Params()) -> cal.Reference:
    tables = {t: toy_model(params, CAMPAIGN.test(t), None) for t in (COMPRESSION, EXTENSION)}
    return cal.Reference("toy", tables, {t: cal.steady_point(tb) for t, tb in tables.items()},
                         {t: "toy" for t in tables})


def toy_spec(**settings) -> dict:
    """The repo's stages (data/calibration/stages.toml) with `settings`, its critical states read
    as [critical] source "ends" and gamma fitted in the yield-function stage: the toy tables have
    no eta or Je_dot (so no steady states), and the machinery tests fit gamma as a strong parameter."""
    with open(cal.DEFAULT_SPEC, "rb") as fh:
        data = tomllib.load(fh)
    data["settings"].update(settings)
    data["critical"] = {"source": "ends"}
    stage = next(st for st in data["stages"] if st["name"] == "yield function")
    stage["params"] = ["gamma"] + stage["params"]
    return data


def test_standard_errors_are_the_gauss_newton_formula_and_inf_for_dependent_columns():
    rng = np.random.default_rng(0)
    J = rng.normal(size=(30, 3))
    r = rng.normal(size=30) * 0.1
    cov = np.linalg.inv(J.T @ J) * (r @ r) / (30 - 3)
    assert np.allclose(cal.standard_errors(J, r), np.sqrt(np.diag(cov)))
    # two parameters entering as one combination: neither has a finite standard error
    s2 = cal.standard_errors(np.column_stack([J[:, 0], 2 * J[:, 0], J[:, 2]]), r)
    assert math.isinf(s2[0]) and math.isinf(s2[1]) and math.isfinite(s2[2])
    assert math.isinf(cal.standard_errors(np.column_stack([J[:, 0], np.zeros(30)]), r)[1])


def test_profile_rise_reoptimises_the_others_within_their_bounds():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=40), rng.normal(size=40)
    wide, narrow = np.full(2, -0.5), np.full(2, 0.5)
    # independent columns: moving one by 5% raises the residual norm by 5% of its column
    J = np.column_stack([a, b - (a @ b) / (a @ a) * a])
    assert np.allclose(cal.profile_rise(J, 0.05, wide, narrow), 0.05 * np.linalg.norm(J, axis=0))
    # one combination (p1 + 2 p2): the other parameter compensates a 5% move exactly -> flat
    Jc = np.column_stack([a, 2 * a])
    assert np.allclose(cal.profile_rise(Jc, 0.05, wide, narrow), 0.0, atol=1e-12)
    # ... unless its bounds forbid the compensation (p1 needs p2 to move 2.5%, allowed 1%)
    def box(i):
        return np.where(np.arange(2) == i, -0.5, -0.01), np.where(np.arange(2) == i, 0.5, 0.01)

    assert cal.profile_rise(Jc, 0.05, *box(1))[1] == pytest.approx(np.linalg.norm(a) * (0.1 - 0.01), rel=1e-6)
    assert cal.profile_rise(Jc, 0.05, *box(0))[0] == pytest.approx(np.linalg.norm(a) * (0.05 - 0.02), rel=1e-6)


def test_critical_void_ratio_adds_the_pressure_term_of_eq22():
    m = CAMPAIGN.micro
    ec = cal.critical_void_ratio(0.69, 150e3, m)
    # Psi = e - e_c + 2 I1/(3 a E_p) = 0, a = 0.75 mu_p + 1.23 (Eq. 23)
    assert ec == pytest.approx(0.69 + 2 * 150e3 / (3 * (0.75 * 0.35 + 1.23) * 750e6), rel=1e-12)
    assert 5e-5 < ec - 0.69 < 1e-4


def test_staged_toy_recovers_identifiable_parameters_and_names_flat_ones():
    data = cal.perturbed_start(toy_spec(n_points=30), seed=3)
    spec = cal.spec_from_dict(data)
    ref = toy_reference()
    res = cal.calibrate(ref, spec, CAMPAIGN.micro, jobs=1, simulate=toy_model, progress=False)
    assert res.critical.e_cc == pytest.approx(0.69, abs=1e-4)  # derived from the steady state
    assert res.critical.e_ce == pytest.approx(0.705, abs=1e-4)
    ident = res.identifiability()
    flat = {n for n, (ok, _, _) in ident.items() if not ok}
    # by construction c_ppsi and B_p enter nowhere, and E and nu only through G: flat profiles
    assert {"c_ppsi", "B_p", "E", "nu"} <= flat
    assert {"gamma", "theta_cc", "theta_ce"} <= set(ident) - flat  # the strong ones are seen
    true = dataclasses.asdict(QuasiStatic())
    got = dataclasses.asdict(res.params.quasi_static)
    for n in set(cal.QS_NAMES) - flat:  # every parameter called identifiable is recovered
        assert got[n] == pytest.approx(true[n], rel=0.05), n
    assert max(res.fit.values()) < 0.01
    text = cal.report(res, dict(title="toy", command="test", code_version="v", created_utc="now",
                                host="h", spec="toy", final_refine="toy"))
    for n in flat:
        assert f"- {n}: flat profile" in text
    assert "| gamma |" in text and "Table 3" in text and "## Fit quality" in text
    assert text.count("### ") == len(spec.stages) + 1  # every stage and the joint refinement


def test_pool_of_two_gives_the_serial_residuals():
    spec = cal.spec_from_dict(toy_spec(n_points=12))
    ref = toy_reference()
    base = Params()
    xs = [np.array([0.14, 30.0]), np.array([0.15, 40.0])]
    curves = spec.stages[1].curves
    out = []
    for jobs in (1, 2):
        with cal.Pool(jobs) as pool:
            prob = cal.Problem(curves, ("theta_cc", "c_pc"), base, ref, spec, pool, toy_model, CAMPAIGN.path)
            out.append(prob.residuals(xs))
            assert pool.runs == 2
    assert all(np.array_equal(a, b) for a, b in zip(*out))


def test_spec_errors_are_one_clear_line():
    data = toy_spec()
    data["start"]["E"] = 1e12
    with pytest.raises(UserError, match=r"start.E = 1e\+12 lies outside bounds.E"):
        cal.spec_from_dict(data)
    data = toy_spec()
    data["stages"][0]["params"] = ["E", "zeta"]
    with pytest.raises(UserError, match="zeta"):
        cal.spec_from_dict(data)
    data = toy_spec()
    data["settings"]["speed"] = 1
    with pytest.raises(UserError, match="unknown key"):
        cal.spec_from_dict(data)
    data = toy_spec()
    data["bounds"]["gamma"] = [2.0, 8.0]  # gamma <= 3 is no valid parameter (Eq. 36)
    with pytest.raises(UserError, match="bounds.gamma"):
        cal.spec_from_dict(data)


def test_missing_dem_table_is_a_user_error(tmp_path):
    with pytest.raises(UserError, match="no DEM table for calibration test H_0-10_1"):
        cal.load_reference(tmp_path / "paper", ("H_0-10_1",))


def test_cli_bad_input_exits_2_with_one_line_and_writes_nothing(tmp_path, monkeypatch, capsys):
    import tomli_w
    bad = toy_spec()
    bad["bounds"]["c_pc"] = [40.0, 500.0]  # excludes the start 35
    spec = tmp_path / "bad.toml"
    spec.write_text(tomli_w.dumps(bad))
    out = tmp_path / "out" / "p.toml"
    assert cli_main(["calibrate", "--preset", "tiny", "--spec", str(spec), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "start.c_pc = 35 lies outside bounds.c_pc = [40, 500]" in err[0]
    # missing DEM data: a repository root without data/dem/<preset>
    monkeypatch.setattr("pipeline.calibrate.cli.ROOT", tmp_path)
    assert cli_main(["calibrate", "--preset", "tiny", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no DEM table for calibration test" in err[0]
    assert not out.parent.exists()


# --- the real model -----------------------------------------------------------------------------

def test_identifiability_fast_variant_on_the_real_model():
    """Synthetic data: the model with Table 3 stands in for the DEM. Three parameters of two
    stages (Section 4 steps 2 and 3, in the paper's order, on the first part of the compression
    test) start 25-40% off; every one the procedure calls identifiable must come back within 5%.
    Each stage is fitted with the later stages' parameters still at their start: the chi stage
    (gamma still 30% off) gives c_pc 4.8% low, the J_s stage then gamma within 0.1%. In the
    reverse order the J_s stage, with theta_cc and c_pc still off, stops at gamma +1.2% and
    only 10% of its start RMSE. The full variant (all 13, every stage, joint refinement) is
    bench/bench_identifiability.py."""
    data = toy_spec(n_points=16)
    data["settings"]["max_nfev"] = 10
    data["stages"] = [
        {"name": "kinematic hardening", "params": ["theta_cc", "c_pc"],
         "curves": [{"test": "H_0-10_1", "column": "chi_xx", "Je": [0.0, 0.3]}]},
        {"name": "yield function", "params": ["gamma"],
         "curves": [{"test": "H_0-10_1", "column": "J_s", "Je": [0.0, 0.4]}]},
    ]
    data["joint"]["enabled"] = False
    true = dataclasses.asdict(QuasiStatic())
    factors = {"gamma": 1.3, "theta_cc": 1.4, "c_pc": 0.75}
    data["start"].update({n: true[n] * f for n, f in factors.items()})
    spec = cal.spec_from_dict(data)
    truth = Params(micro=CAMPAIGN.micro)
    ref = cal.synthetic_reference(truth, (COMPRESSION, EXTENSION), refine=1.0)  # the driver default
    res = cal.calibrate(ref, spec, CAMPAIGN.micro, jobs=1, progress=False, final_refine=spec.refine)
    ident = res.identifiability()
    got = dataclasses.asdict(res.params.quasi_static)
    # e_cc from the synthetic steady state: the model at J_e = 1 is close to, not at, Psi = 0
    assert res.critical.e_cc == pytest.approx(truth.collisional.e_cc, abs=2e-3)
    assert {n for n, (ok, _, _) in ident.items() if ok} == set(factors)
    for n in factors:
        assert got[n] == pytest.approx(true[n], rel=0.05), (n, got[n], true[n])
    assert all(st.rmse < 0.1 * st.rmse_start for st in res.stages)


PAPER_DEM = ROOT / "data" / "dem" / "paper"
PAPER_CAL = ROOT / "data" / "calibration" / "paper.toml"
needs_paper = pytest.mark.skipif(
    not (PAPER_CAL.exists() and all((PAPER_DEM / f"{t}.csv").exists() for t in (COMPRESSION, EXTENSION))),
    reason="the committed paper-preset DEM data and calibration (data/dem/paper, data/calibration/paper.toml) "
           "are not there yet")


@needs_paper
def test_calibrated_model_fits_the_calibration_tests():
    from constitutive.params import load_params
    from pipeline.compare import nrmse
    from pipeline.tables import read_table
    params = load_params(PAPER_CAL)
    for t in (COMPRESSION, EXTENSION):
        dem, _ = read_table(PAPER_DEM / f"{t}.csv")
        test = started_at(CAMPAIGN.test(t), dem["e"][0])
        model = cal.model_table(params, test, 1.0)
        for column in ("J_s", "e"):  # over the test as defined: the DEM's H_0-10_1 goes on past Je_end
            assert nrmse(model, dem, column, hi=test.Je_end) < 0.10, (t, column)


@needs_paper
def test_calibrated_set_loads_and_runs_every_test(tmp_path):
    names = list(CAMPAIGN.tests)
    for name in names:
        out = tmp_path / f"{name}.csv"
        assert cli_main(["model", "run", name, "--params", str(PAPER_CAL), "--out", str(out)]) == 0, name
        assert out.exists()


def slow_toy(params, test, refine):
    """3 s of CPU time (a busy loop), then the toy."""
    import time
    t0 = time.process_time()
    while time.process_time() - t0 < 3.0:
        pass
    return toy_model(params, test, refine)


def waiting_toy(params, test, refine):
    """0.6 s of waiting (a loaded machine, as the run sees it), then the toy."""
    import time
    time.sleep(0.6)
    return toy_model(params, test, refine)


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_run_beyond_run_cpu_limit_counts_as_failed_with_the_penalty(jobs):
    """In process (jobs 1) and in a worker (jobs 2), a run past its CPU-time limit is the
    model's failure (a penalty), not an error of the calibration."""
    spec = cal.spec_from_dict(toy_spec(n_points=12, run_cpu_limit=0.2))
    with cal.Pool(jobs, spec.run_cpu_limit) as pool:
        prob = cal.Problem(spec.stages[1].curves, ("c_pc",), Params(), toy_reference(), spec, pool, slow_toy,
                           CAMPAIGN.path)
        r = prob.residuals([np.array([35.0])])[0]
        assert pool.failures == 1
    assert prob.curve_nrmse(r) == pytest.approx([cal.PENALTY])  # every point counts 100% of the range


def test_the_run_cpu_limit_does_not_count_time_spent_waiting():
    """The limit is CPU time, not wall time: a run that waits 0.6 s (as on a loaded machine)
    with a limit of 0.2 s runs to its end, and the curve is the toy's own."""
    spec = cal.spec_from_dict(toy_spec(n_points=12, run_cpu_limit=0.2))
    with cal.Pool(1, spec.run_cpu_limit) as pool:
        prob = cal.Problem(spec.stages[1].curves, ("c_pc",), Params(), toy_reference(), spec, pool, waiting_toy,
                           CAMPAIGN.path)
        r = prob.residuals([np.array([35.0])])[0]
        assert pool.failures == 0
    assert prob.curve_nrmse(r)[0] < 0.5 * cal.PENALTY


@pytest.mark.parametrize("value", [0.0, -1.0, "20", True])
def test_a_bad_run_cpu_limit_is_one_line_naming_the_key(value):
    with pytest.raises(UserError, match=r"^calibration spec settings.run_cpu_limit = .*: must be a number in "
                                        r"\[0.1, 3600.0\]$"):
        cal.spec_from_dict(toy_spec(run_cpu_limit=value))


def test_a_wall_time_limit_key_is_an_unknown_key():
    with pytest.raises(UserError, match=r"unknown key\(s\) run_timeout; allowed: .*run_cpu_limit"):
        cal.spec_from_dict(toy_spec(run_timeout=20.0))


STARTS = []


def recording_toy(params, test, refine):
    STARTS.append(test.specimen.e0)
    return toy_model(params, test, refine)


def test_model_runs_start_at_the_reference_initial_void_ratio():
    """The model starts where the DEM specimen did (its first row), not at the campaign's e0
    (the paper's 0.727; our loose specimen is at 0.718): under the other reading the e-J_e
    residual carries the initial gap all along the test."""
    ref = toy_reference()
    test = CAMPAIGN.test(COMPRESSION)
    ref.tables[COMPRESSION] = toy_model(Params(), started_at(test, test.specimen.e0 - 0.017), None)
    spec = cal.spec_from_dict(toy_spec(n_points=12))
    STARTS.clear()
    with cal.Pool(1) as pool:
        prob = cal.Problem(spec.stages[3].curves, ("B_p",), Params(), ref, spec, pool, recording_toy, CAMPAIGN.path)
        r = prob.residuals([np.array([Params().quasi_static.B_p])])[0]
    assert STARTS == [pytest.approx(test.specimen.e0 - 0.017)]
    # the toy's e curve is then reproduced up to the interpolation between J_e grids (2e-6);
    # started at the campaign's e0 it would be off by the 0.017 gap at the start
    assert prob.curve_nrmse(r)[0] < 1e-4
    with cal.Pool(1) as pool:
        gap = cal.Problem(spec.stages[3].curves, ("B_p",), Params(), ref, spec, pool,
                          lambda p, t, rf: toy_model(p, CAMPAIGN.test(t.name), rf), CAMPAIGN.path)
        assert gap.curve_nrmse(gap.residuals([np.array([Params().quasi_static.B_p])])[0])[0] > 0.05


def test_perturbed_start_is_20_to_50_percent_off_inside_the_bounds():
    data = cal.perturbed_start(toy_spec(), seed=3)
    for n, v in dataclasses.asdict(QuasiStatic()).items():
        lo, hi = data["bounds"][n]
        off = abs(data["start"][n] / v - 1)
        assert 0.2 <= off <= 0.5 and lo < data["start"][n] < hi, (n, data["start"][n], v)
    assert cal.perturbed_start(toy_spec(), seed=3) == data
    tight = toy_spec()
    tight["bounds"]["E"] = [0.99 * QuasiStatic().E, 1.01 * QuasiStatic().E]
    with pytest.raises(ValueError, match="no start value 20%-50% off E"):
        cal.perturbed_start(tight, seed=3)


def test_check_campaign_names_a_test_the_set_cannot_run():
    """The command's last step: every campaign test run with the calibrated set, each within
    the spec's run_cpu_limit; Table 3's set runs these, a 1 ms limit fails them with the reason."""
    names = ["H_0-10_1", "C_10-0_9"]
    ok = cal.check_campaign(Params(), CAMPAIGN.path, 1, 60.0, names)
    assert list(ok) == names and all(err is None for err, _ in ok.values())
    slow = cal.check_campaign(Params(), CAMPAIGN.path, 1, 1e-3, names)
    assert all(err == "more than 0.001 s of CPU time" for err, _ in slow.values())


def test_check_campaign_runs_from_the_dem_start_too():
    """The figures run the model from the DEM specimens' first-row e (measured_start), so the
    check runs those starts as well (they do not fail alike: a set can run C_100-0_7 from the
    campaign's e0 0.727 in 4 s and hang from the DEM's 0.710): a DEM start the set cannot run is named."""
    names = ["H_0-10_1", "C_10-0_9"]
    out = cal.check_campaign(Params(), CAMPAIGN.path, 1, 60.0, names, e0={"loose": 0.7102})
    assert list(out) == names + [n + cal.DEM_START for n in names]
    assert all(err is None for err, _ in out.values())
    dense_only = cal.check_campaign(Params(), CAMPAIGN.path, 1, 60.0, names, e0={"dense": 0.66})
    assert list(dense_only) == names  # neither test is on the dense specimen
    bad = cal.check_campaign(Params(), CAMPAIGN.path, 1, 60.0, ["H_0-10_1"], e0={"loose": 0.4})
    assert bad["H_0-10_1"][0] is None and bad["H_0-10_1" + cal.DEM_START][0]  # e0 below e_rcp: fails
    starts = cal.dem_starts(CAMPAIGN, PAPER_DEM)
    if (PAPER_DEM / "H_0-10_1.csv").exists():
        from pipeline.tables import read_table
        assert starts["loose"] == read_table(PAPER_DEM / "H_0-10_1.csv")[0]["e"][0]


def test_a_joint_refinement_that_fails_a_campaign_test_is_not_kept():
    """The refined set must run every campaign test like the calibrated set must (a
    refinement can move the flat delta_1 to 14.7, on which H_0-100_2 stalls): a refinement that
    lowers the RMSE but fails the check falls back to the staged set, which is checked in turn."""
    spec = cal.spec_from_dict(cal.perturbed_start(toy_spec(n_points=20), seed=3))
    seen = []

    def check(params):
        seen.append(dataclasses.asdict(params.quasi_static))
        return {"H_0-100_2": ("slower than 60 s" if len(seen) == 1 else None, 1.0), "H_0-10_1": (None, 1.0)}

    res = cal.calibrate(toy_reference(), spec, CAMPAIGN.micro, jobs=1, simulate=toy_model, progress=False,
                        check=check)
    assert res.joint.rmse < res.joint.rmse_start  # the refinement alone would have been kept
    assert len(seen) == 2 and not res.joint_kept
    assert seen[0] == dict(res.staged, **dict(zip(res.joint.names, res.joint.x)))  # first the refined set
    assert seen[1] == res.staged == dataclasses.asdict(res.params.quasi_static)    # then the staged one
    assert res.joint_checks["H_0-100_2"][0] and res.checks["H_0-100_2"][0] is None
    text = cal.report(res, dict(title="toy", command="test", code_version="v", created_utc="now",
                                host="h", spec="toy", final_refine="toy"))
    assert "not kept: it lowered the joint RMSE, but the refined set fails on H_0-100_2" in text
    assert "| H_0-100_2 | slower than 60 s | 1.0 |" in text and "all 2 run." in text


def test_cpu_limit_names_a_signal_that_fired_inside_a_compiled_kernel():
    """numba turns the signal handler's RunTimeout into SystemError when it fires inside a kernel
    (seen on H_0-100_2); cpu_limit raises it again as RunTimeout, other SystemErrors pass."""
    from pipeline.model_run import RunTimeout, cpu_limit

    def kernel_like():
        try:
            while True:
                pass
        except RunTimeout as exc:
            raise SystemError("returned a result with an exception set") from exc

    with pytest.raises(RunTimeout, match="exceeded 0.01 s of CPU time"):
        with cpu_limit(0.01):
            kernel_like()
    with pytest.raises(SystemError):
        with cpu_limit(10.0):
            raise SystemError("not the signal")


COMPILE_UNDER_LIMIT = (
    "import sys\n"
    "from constitutive import driver as dr\n"
    "from constitutive.params import Params\n"
    "from pipeline.model_run import RunTimeout, cpu_limit\n"
    "try:\n"
    "    with cpu_limit(0.05):\n"
    "        dr.run_heating(Params(), 0.727, 150e3, 0.0, 'drained', 10.0, 1e6, 1.0)\n"
    "    print('ran')\n"
    "except RunTimeout:\n"
    "    from constitutive import jit\n"
    "    print('timeout', len(jit.JITTED['step_loop.run_steps'].signatures))\n"
    "r = dr.run_heating(Params(), 0.727, 150e3, 0.0, 'drained', 10.0, 1e6, 0.02)\n"
    "print(repr(float(r.table['J_s'][-1])))\n"
)


def test_a_limit_expiring_while_numba_compiles_leaves_the_process_able_to_run():
    """On the JIT path the first run compiles the kernels (tens of s of CPU time). A limit that
    expires meanwhile waits for the compiler, then stops the run (whole, it takes 0.08 s of CPU
    time after the compile): the run loop is compiled when the RunTimeout comes, and the next run
    of the process gives the AOT value. Raised inside the compiler, the RunTimeout had aborted
    the compile (no signature), and in the calibration's campaign check it had left numba's
    library half-built: every later run failed ("no compiled object yet")."""
    import os
    import subprocess
    import sys

    from constitutive import driver as dr
    from constitutive.params import Params

    env = dict(os.environ, PHASEBENCH_JIT="1")
    p = subprocess.run([sys.executable, "-c", COMPILE_UNDER_LIMIT], capture_output=True, text=True, env=env,
                       cwd=Path(__file__).resolve().parent.parent)
    assert p.returncode == 0, p.stderr
    want = dr.run_heating(Params(), 0.727, 150e3, 0.0, "drained", 10.0, 1e6, 0.02).table["J_s"][-1]
    assert p.stdout.split() == ["timeout", "1", repr(float(want))]  # the run loop was compiled whole


def test_inputs_digest_follows_contents_not_times(tmp_path):
    """`make all` recalibrates when the inputs changed (--if-stale): by content, since a fresh
    clone gives every file its checkout time (with make's timestamps the DEM tables, checked out
    after data/calibration, looked newer than the calibration on every clone)."""
    import os
    dem = tmp_path / "dem"
    dem.mkdir()
    (dem / "H_0-10_1.csv").write_text("t,J_e\n0,0\n")
    digest = cal.inputs_digest(CAMPAIGN.path, cal.DEFAULT_SPEC, dem)
    os.utime(dem / "H_0-10_1.csv", (1e9, 1e9))
    assert cal.inputs_digest(CAMPAIGN.path, cal.DEFAULT_SPEC, dem) == digest
    (dem / "H_0-10_1.csv").write_text("t,J_e\n0,1\n")
    assert cal.inputs_digest(CAMPAIGN.path, cal.DEFAULT_SPEC, dem) != digest


def test_the_digest_covers_every_pipeline_module_a_calibration_imports():
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-c", "import sys, pipeline.calibrate, pipeline.model_run; "
                          "print(' '.join(m for m in sys.modules if m.startswith('pipeline.')))"],
                         cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    assert {m.split(".")[1] for m in out} <= set(cal.PIPELINE_CODE)


def test_if_stale_does_nothing_when_the_set_records_the_present_inputs(tmp_path, capsys, monkeypatch):
    root = tmp_path / "root"   # a checkout whose paper preset has its calibration tests' tables
    (root / "data" / "dem" / "paper").mkdir(parents=True)
    for t in calibration_tests():
        for ext in ("csv", "json"):
            shutil.copy(ROOT / "data" / "dem" / "paper-viscel" / f"{t}.{ext}", root / "data" / "dem" / "paper")
    monkeypatch.setattr(cal_cli, "ROOT", root)
    tmp_path = tmp_path / "out"
    tmp_path.mkdir()
    out = tmp_path / "paper.toml"
    digest = cal.inputs_digest(CAMPAIGN.path, cal.DEFAULT_SPEC, root / "data" / "dem" / "paper")
    text = cal.DEFAULT_SPEC.read_text()  # any content: not read
    out.write_text(f"# a calibrated set\n{cal.INPUTS_LINE}{digest}\n{text}")
    assert cal.recorded_digest(out) == digest
    before = out.read_bytes()
    assert cli_main(["calibrate", "--preset", "paper", "--out", str(out), "--if-stale"]) == 0
    assert "calibration up to date" in capsys.readouterr().err
    assert out.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["paper.toml"]
    out.write_text(f"# a calibrated set\n{cal.INPUTS_LINE}0000\n")
    assert cal.recorded_digest(out) == "0000"  # stale: main would calibrate (not run here: minutes)


def test_inputs_digest_is_the_same_in_every_checkout(tmp_path):
    """The digest labels its files (dem/NAME, spec, campaign, constitutive/NAME, ...), not by
    their folders: with a folder name in the digest a fresh clone (another folder) would look
    stale and recalibrate on every `make all`."""
    digests = []
    for where in ("main", "clone"):
        root = tmp_path / where
        (root / "dem").mkdir(parents=True)
        (root / "dem" / "H_0-10_1.csv").write_text("t,J_e\n0,0\n")
        (root / "campaign.toml").write_bytes(CAMPAIGN.path.read_bytes())
        (root / "stages.toml").write_bytes(cal.DEFAULT_SPEC.read_bytes())
        digests.append(cal.inputs_digest(root / "campaign.toml", root / "stages.toml", root / "dem"))
    assert digests[0] == digests[1]


def buggy_toy(params, test, refine):
    raise ValueError("a bug, not the model's non-convergence")


def diverging_toy(params, test, refine):
    raise RuntimeError(f"steps collapsed (refine {refine:g})")


@pytest.mark.parametrize("jobs", [1, 2])
def test_only_the_models_non_convergence_is_a_penalty_a_bug_stops_the_fit(jobs):
    """A RuntimeError (the driver's non-convergence, retried once at halved steps) counts the
    penalty; a ValueError is a bug: it stops the calibration, in a worker process too, instead
    of becoming a residual the optimiser fits around."""
    from pipeline.workers import JobError
    spec = cal.spec_from_dict(toy_spec(n_points=12))
    with cal.Pool(jobs) as pool:
        prob = cal.Problem(spec.stages[1].curves, ("c_pc",), Params(), toy_reference(), spec, pool, diverging_toy,
                           CAMPAIGN.path)
        assert prob.curve_nrmse(prob.residuals([np.array([35.0])])[0]) == pytest.approx([cal.PENALTY])
        assert pool.failures == 1
        bug = cal.Problem(spec.stages[1].curves, ("c_pc",), Params(), toy_reference(), spec, pool, buggy_toy,
                          CAMPAIGN.path)
        with pytest.raises(JobError if jobs > 1 else ValueError, match="a bug"):
            bug.residuals([np.array([35.0])])

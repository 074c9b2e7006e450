"""pipeline.sensitivity (issue 20, item 3): Morris screening of the calibration curves, its
elementary effects against SALib's, failed runs left out and counted, a real-model ranking, the
parameter box, and the command's bad input (one line, nothing written)."""

import math

import numpy as np
import pytest
from test_calibrate import CAMPAIGN, toy_model, toy_reference, toy_spec

from constitutive.params import Params
from pipeline import calibrate as cal
from pipeline import sensitivity as sa
from pipeline.calibrate.spec import calibration_tests
from pipeline.cli import main as cli_main
from pipeline.curveset import Box, CurveSet, base_params, calibration_curves, calibration_params
from pipeline.tables import ROOT

COMPRESSION, EXTENSION = calibration_tests()


#: the provenance a Markdown report of the toy needs
REPORT_META = dict(command="t", code_version="v", created_utc="now", inputs_digest="d", reference="toy",
                   refine=2.0, run_cpu_limit=20.0)


def toy_morris(r=4, seed=1, simulate=toy_model, spec=None, **budget):
    spec = spec or cal.spec_from_dict(toy_spec(n_points=12))
    names = calibration_params(spec)
    ref = toy_reference()
    with cal.Pool(1, spec.run_cpu_limit) as pool:
        cs = CurveSet(
            calibration_curves(spec),
            names,
            base_params(ref, spec, CAMPAIGN, spec.start),
            ref,
            spec,
            pool,
            simulate=simulate,
        )
        return sa.morris(cs, Box.from_spec(spec, names), r=r, seed=seed, progress=False, **budget), cs


def test_elementary_effects_are_salibs_and_the_toy_ranks_what_it_is_made_of():
    from SALib.analyze import morris as salib

    res, _ = toy_morris()
    k = len(res.names)
    problem = {"num_vars": k, "names": list(res.names), "bounds": [[0.0, 1.0]] * k, "groups": None}
    for c in range(len(res.curves)):
        si = salib.analyze(problem, res.U, res.Y["nrmse"][:, c], num_levels=4, seed=0)
        assert np.allclose(si["mu_star"], res.stats["nrmse"]["mu_star"][:, c], atol=1e-14)
        assert np.allclose(si["mu"], res.stats["nrmse"]["mu"][:, c], atol=1e-14)
        assert np.allclose(si["sigma"], res.stats["nrmse"]["sigma"][:, c], atol=1e-14, equal_nan=True)
    assert res.runs == 2 * len(res.U) == 2 * 4 * (k + 1) and res.failed_runs == 0
    # the toy (test_calibrate.toy_model) by construction: J_s depends on E, nu (through G), gamma,
    # beta, xi_psi; e on delta_1, delta_2; chi_xx on theta_cc (compression) or theta_ce
    # (extension), c_pc, theta_psi; c_ppsi and B_p enter nowhere. Morris sees exactly these.
    support = {
        "J_s": {"E", "nu", "gamma", "beta", "xi_psi"},
        "e": {"delta_1", "delta_2"},
        "chi_xx": {"theta_psi", "c_pc"},
    }
    for c, label in enumerate(res.curves):
        test, column = label.split()[:2]
        expected = (
            support[column]
            | ({"theta_cc"} if column == "chi_xx" and test == COMPRESSION else set())
            | ({"theta_ce"} if column == "chi_xx" and test == EXTENSION else set())
        )
        moved = {n for n, v in zip(res.names, res.stats["nrmse"]["mu_star"][:, c]) if v > 0}
        assert moved == expected, label
    # seeded: the same design and outputs again
    again, _ = toy_morris()
    assert np.array_equal(again.U, res.U) and np.array_equal(again.Y["nrmse"], res.Y["nrmse"])


def failing_toy(params, test, refine):
    if params.quasi_static.c_pc > 100.0:  # the top two of the 4 log levels of c_pc in [1, 500]
        raise RuntimeError(f"steps collapsed to dt = 2.6e-11 s at c_pc = {params.quasi_static.c_pc:g}")
    return toy_model(params, test, refine)


def test_failed_runs_are_nan_left_out_of_the_effects_and_counted():
    res, cs = toy_morris(simulate=failing_toy)
    names = list(res.names)
    bad = res.X[:, names.index("c_pc")] > 100.0
    assert bad.any() and not bad.all()
    assert res.failed_runs == 2 * int(bad.sum()) == cs.failed_runs  # both tests of each such set
    assert res.failed_sets == int(bad.sum())
    assert np.all(np.isnan(res.Y["nrmse"][bad])) and np.all(np.isfinite(res.Y["nrmse"][~bad]))
    # grouped by the error without its numbers
    assert cs.failure_causes == {"RuntimeError: steps collapsed to dt = # s at c_pc = #": 2 * int(bad.sum())}
    n_ee = res.stats["nrmse"]["n_ee"]
    assert np.all(n_ee <= res.r) and n_ee.min() < res.r  # some effects lost their end ...
    # ... and the statistics are those of the finite effects alone, nothing imputed
    k = len(names)
    ee = sa.elementary_effects(res.U, res.Y["nrmse"][:, 0], k)
    i = int(np.argmin(n_ee[:, 0]))
    finite = ee[i][np.isfinite(ee[i])]
    assert n_ee[i, 0] == finite.size
    if finite.size:
        assert res.stats["nrmse"]["mu_star"][i, 0] == pytest.approx(np.mean(np.abs(finite)))
    text = sa.markdown(
        res,
        REPORT_META,
        None,
    )
    assert f"Failed runs: **{res.failed_runs} of {res.runs}**" in text
    assert "RuntimeError: steps collapsed to dt = # s" in text


def test_a_wall_time_budget_keeps_whole_trajectories_a_prefix_of_the_design():
    full, _ = toy_morris(r=4)
    cut, cs = toy_morris(r=4, seconds=0.0)
    names = cs.names
    seen = []
    toy_morris(r=3, checkpoint=seen.append)
    # a checkpoint after each trajectory but the last, each the analysis of those done
    assert [(c.r, c.r_planned, c.stopped_by) for c in seen] == [(1, 3, "checkpoint"), (2, 3, "checkpoint")]
    assert np.array_equal(seen[0].Y["nrmse"], full.Y["nrmse"][: len(names) + 1])
    k = len(names)
    assert (cut.r, cut.r_planned, cut.stopped_by) == (1, 4, "wall-time budget")  # the first one always runs
    assert np.array_equal(cut.U, full.U[: k + 1]) and np.array_equal(cut.Y["nrmse"], full.Y["nrmse"][: k + 1])
    assert np.all(cut.stats["nrmse"]["n_ee"] <= 1)
    text = sa.markdown(
        cut,
        REPORT_META,
        None,
    )
    assert "(of 4 planned: stopped by the wall-time budget)" in text
    assert (full.r, full.stopped_by) == (4, "trajectories")


def test_box_log_axes_round_trip_and_sub_box():
    spec = cal.spec_from_dict(toy_spec())
    box = Box.from_spec(spec, cal.QS_NAMES)
    assert {n for n in cal.QS_NAMES if box.scale_label(n) == "log"} == {
        "E",
        "c_pc",
        "B_p",
    }  # c_ppsi's range starts at 0
    x = np.array([spec.start[n] for n in cal.QS_NAMES])
    assert np.allclose(box.from_unit(box.to_unit(x)), x, rtol=1e-12)
    assert np.array_equal(box.from_unit(np.zeros(13)), box.lo) and np.array_equal(box.from_unit(np.ones(13)), box.hi)
    i = cal.QS_NAMES.index("B_p")  # log axis: the middle of the unit axis is the geometric mean
    assert box.from_unit(np.full(13, 0.5))[i] == pytest.approx(math.sqrt(1e-5 * 0.05))
    sub = box.around(x, 0.2)
    u_lo, u_hi = box.to_unit(sub.lo), box.to_unit(sub.hi)
    assert np.allclose(u_hi - u_lo, 0.2) and np.all(u_lo >= -1e-12) and np.all(u_hi <= 1 + 1e-12)
    assert np.all((sub.lo <= x) & (x <= sub.hi))
    assert box.around(x, 1.0) is box


@pytest.fixture(scope="module")
def synthetic():
    """The model with Table 3 standing in for the DEM, at the spec's step factor (2)."""
    return cal.synthetic_reference(Params(micro=CAMPAIGN.micro), (COMPRESSION, EXTENSION), refine=2.0)


def test_morris_on_the_real_model_ranks_E_above_theta_ce_on_the_elastic_start(synthetic):
    """H_0-10_1's J_s on J_e [0, 0.004] (the elasticity stage's curve) on the real model: the
    elastic rise is 2 G J_e, so E moves it; theta_ce enters only through the Lode interpolation
    of Eq. 30/33, which at alpha = 0 is theta_cc exactly: its effect is round-off."""
    data = toy_spec(n_points=16)
    data["stages"] = [
        {
            "name": "elastic start",
            "params": ["E", "theta_ce", "gamma"],
            "curves": [{"test": "H_0-10_1", "column": "J_s", "Je": [0.0, 0.004]}],
        }
    ]
    data["joint"]["enabled"] = False
    spec = cal.spec_from_dict(data)
    names = calibration_params(spec)
    assert names == ("E", "gamma", "theta_ce")
    with cal.Pool(1, spec.run_cpu_limit) as pool:
        cs = CurveSet(
            calibration_curves(spec), names, base_params(synthetic, spec, CAMPAIGN, spec.start), synthetic, spec, pool
        )
        res = sa.morris(cs, Box.from_spec(spec, names), r=4, seed=1, progress=False)
    assert res.failed_runs == 0
    mu = dict(zip(names, res.stats["nrmse"]["mu_star"][:, 0]))
    assert mu["E"] > 0.01 and mu["theta_ce"] < 1e-6 * mu["E"], mu
    assert [n for n, _ in res.ranking(0)][-1] == "theta_ce"


def test_the_command_rejects_bad_input_in_one_line_and_writes_nothing(tmp_path, capsys):
    import tomli_w

    out = tmp_path / "out"
    viscel = str(ROOT / "data" / "dem" / "paper-viscel")
    unknown = toy_spec()
    unknown["settings"]["speed"] = 1
    (tmp_path / "unknown.toml").write_text(tomli_w.dumps(unknown))
    physical = toy_spec()
    physical["bounds"]["nu"] = [0.0, 0.6]  # nu < 0.5
    (tmp_path / "physical.toml").write_text(tomli_w.dumps(physical))
    (tmp_path / "empty").mkdir()
    cases = [
        (["--preset", "nonesuch"], "unknown preset 'nonesuch'"),
        (["--preset", "paper", "--data", str(tmp_path / "empty")], "no DEM table for calibration test"),
        (["--preset", "paper", "--data", str(tmp_path / "missing")], "no such DEM data folder"),
        (["--preset", "paper", "--data", viscel, "--trajectories", "0"], "--trajectories = 0: must be a positive"),
        (["--preset", "paper", "--data", viscel, "--levels", "3"], "--levels = 3"),
        (["--preset", "paper", "--data", viscel, "--box", "1.5"], "--box = 1.5"),
        (["--preset", "paper", "--data", viscel, "--spec", str(tmp_path / "unknown.toml")], "unknown key(s) speed"),
        (["--preset", "paper", "--data", viscel, "--spec", str(tmp_path / "physical.toml")], "bounds.nu"),
    ]
    for argv, message in cases:
        assert cli_main(["sensitivity", *argv, "--out", str(out)]) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0] and err[0].startswith("phasebench: error: "), (argv, err)
        assert not out.exists(), argv

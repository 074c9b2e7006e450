"""The YADE scripts keep stdlib copies of shared formulas (another interpreter runs them): each
equals its home in constitutive.tensors, and triaxial.steady() (which stops a stop_when_steady
run) gives the verdict of pipeline.postprocess.detect_steady. No YADE needed: the functions
are read from the script files (ast) and run in a namespace of their own globals."""
from __future__ import annotations

import ast
import dataclasses
import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from constitutive import tensors
from pipeline.campaign import load_campaign
from pipeline.dem_run import steady_criterion
from pipeline.postprocess import detect_steady
from pipeline.tables import read_table

ROOT = Path(__file__).resolve().parent.parent
SCRIPTS = ROOT / "dem" / "yade_scripts"
VISCEL = ROOT / "data" / "dem" / "paper-viscel"
MICRO = load_campaign().micro


def script_functions(name: str, functions, namespace: dict) -> dict:
    """The named top-level functions of dem/yade_scripts/NAME.py, compiled from the file's own
    source into `namespace` (its module globals stand-ins), without running the module."""
    tree = ast.parse((SCRIPTS / f"{name}.py").read_text())
    nodes = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name in functions]
    assert sorted(n.name for n in nodes) == sorted(functions)
    exec(compile(ast.Module(body=nodes, type_ignores=[]), str(SCRIPTS / f"{name}.py"), "exec"), namespace)
    return namespace


MEASURE = script_functions("measure", ("dev_norm", "stress_ratio", "lode_deg"), {"math": math, "np": np})
_spec = importlib.util.spec_from_file_location("servo", SCRIPTS / "servo.py")
servo = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(servo)


def stresses(n=200, seed=0):
    """Random compression-positive diagonal stresses [Pa], any principal order."""
    rng = np.random.default_rng(seed)
    return [np.diag(rng.uniform(1e3, 3e5, 3)) for _ in range(n)]


def test_measure_invariants_equal_the_tensors_ones():
    for sig in stresses():
        sx, sy, sz = np.diag(sig)
        assert MEASURE["lode_deg"](sig) == math.degrees(tensors.lode_angle_principal(sx, sy, sz))
        assert MEASURE["dev_norm"](sig) == pytest.approx(tensors.J_norm(sig), rel=1e-15)
        assert MEASURE["stress_ratio"](sig) == pytest.approx(tensors.eta(sig), rel=1e-15)
    sx, sy, sz = np.array([np.diag(s) for s in stresses()]).T
    np.testing.assert_allclose(tensors.lode_angle_deg(sx, sy, sz),
                               [MEASURE["lode_deg"](s) for s in stresses()], rtol=0, atol=1e-12)


@pytest.mark.parametrize("lode_deg", [0.0, 12.5, 30.0, 47.0, 60.0])
def test_servo_b_equals_the_tensors_b(lode_deg):
    assert servo.b_from_lode(lode_deg) == pytest.approx(tensors.b_from_alpha(math.radians(lode_deg)), rel=1e-14,
                                                        abs=1e-15)


@pytest.mark.parametrize("name", ["H_0-10_1", "H_0-10_5", "C_100-0_7"])
def test_a_committed_tables_eta_lode_and_inertial_number_follow_from_its_columns(name):
    """measure.row wrote eta, alpha_sigma and I from the stress, J_s, I1 and J_e-dot it measured;
    constitutive.tensors gives the same doubles from the table's columns (q/p factor, Lode
    angle, inertial number: one formula each)."""
    c, _ = read_table(VISCEL / f"{name}.csv")
    assert np.array_equal(tensors.ETA_FACTOR * c["J_s"] / c["I1"], c["eta"])
    assert np.array_equal(tensors.inertial_number(c["Je_dot"], MICRO.d, MICRO.rho_p, c["I1"]), c["I"])
    lode = [math.degrees(tensors.lode_angle_principal(*s)) for s in c[["sig_x", "sig_y", "sig_z"]].to_numpy()]
    assert np.array_equal(lode, c["alpha_sigma"])


TRIAXIAL = script_functions("triaxial", ("steady",), {"np": np, "SPEC": {"steady": steady_criterion()}})


def replay_steady(rows: np.ndarray) -> bool:
    """triaxial.steady() on the history `rows` of (J_e, J_s, e, T), as the run would call it."""
    TRIAXIAL["S"] = {"hist": rows.tolist()}
    return TRIAXIAL["steady"]()


@pytest.mark.parametrize("name", ["S_30_150kPa", "S_3_150kPa", "H_0-10_1"])
def test_triaxial_steady_and_detect_steady_agree_on_every_prefix_of_a_committed_table(name):
    """Row by row, as the run grew: the run's stop criterion and the post-processing's agree
    (S_*: stop_when_steady tests, stopped at their first steady row; H_0-10_1 never steady)."""
    c, meta = read_table(VISCEL / f"{name}.csv")
    hist = c[["J_e", "J_s", "e", "T"]].to_numpy()
    verdicts = []
    for n in range(3, len(c) + 1):
        run, post = replay_steady(hist[:n]), detect_steady(c.iloc[:n]).steady
        assert run == post, f"{name}: rows 0-{n - 1}: triaxial.steady {run}, detect_steady {post}"
        verdicts.append(post)
    assert verdicts[-1] == (meta.get("stop_reason") == "steady")
    if verdicts[-1]:
        assert not any(verdicts[:-1])  # the run stopped at its first steady row


def test_the_criterion_the_run_gets_is_the_post_processings():
    from pipeline.postprocess import SteadyCriterion
    assert steady_criterion() == dataclasses.asdict(SteadyCriterion())

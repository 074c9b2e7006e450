"""Appendix A.2: true triaxial servo and the loading programs (heating, cooling, constant volume).

    yade -n -j1 -x triaxial.py SPEC.json

SPEC (written by pipeline/dem_run.py):
  test, preset, kind ("heating" | "cooling"), micro (Table 1), dem (campaign [dem]),
  program: heating {lode_deg, control, I1, Je_dot_f, accel, Je_end, Je_max, stop_when_steady}
           cooling {lode_deg, control, I1, Je_dot_0, decel, rest_time}
  start: the specimen state (heating) or the heating test's end state (cooling),
  steady: pipeline.postprocess.SteadyCriterion's values (for stop_when_steady),
  out: raw (CSV), meta (JSON), end (YADE state), checkpoints (a folder, not an output:
       the checkpoint state and the rows written so far; raw.csv appears only at the end).

Servo (Appendix A.2), a PyRunner every step, on the TOTAL stress (contact + kinetic),
compression positive (measure.py), principal axes x major, y intermediate, z minor. The stress
is measured every dem.servo_sample_every steps and held in between (getStress costs about 30%
of a step at 5000 spheres; a stress wave needs about 100 steps to cross the cell):
  eps_dot_y <- eps_dot_y + g (sig_y_req - sig_y),  eps_dot_z <- eps_dot_z + g (sig_z_req - sig_z)
  sig_y_req = b sig_x + (1-b)/(2-b) [I1 - sig_x (1+b)],  sig_z_req = [I1 - sig_x (1+b)]/(2-b)
  eps_dot_x = (eps_dot_y + eps_dot_z)/2 + sqrt(3)/2 sqrt(2 Je_dot^2 - (eps_dot_y - eps_dot_z)^2)
The last line is Appendix A.2's formula (its minus sign is YADE's tension-positive major
compression) and is exact for Je_dot = sqrt(e_dot:e_dot) of the deviatoric rate (ERRATA B10):
3 Je_dot^2 = (x-y)^2 + (x-z)^2 + (y-z)^2 solved for x. While the program shears (Je_dot > 0) and
(eps_dot_y - eps_dot_z)^2 exceeds 2 Je_dot^2, the difference is clipped to sqrt(2) Je_dot about
its mean, so the prescribed Je_dot holds. At rest (Je_dot = 0, Eq. 38 past t1) A.2 cannot hold
both Je_dot = 0 and b: b is held (servo.difference_limit, dem/README "At rest"), with
eps_dot_x = (eps_dot_y + eps_dot_z)/2 and an applied Je_dot of |eps_dot_y - eps_dot_z|/sqrt(2).
Constant volume: tr(eps_dot) = 0, the y-z difference servoed on b, the mean fixed by Je_dot.
Programs: Eq. 37 (heating ramp), Eq. 38 (cooling ramp, then at rest for rest_time).

Affine field: Newton adds (velGrad - prevVelGrad) pos to the velocities whenever velGrad
changes, so each servo update (and the Eq. 37/38 ramps, which are jumps at 1e6 s^-2) is a
homogeneous acceleration that leaves the fluctuating velocities u' = vel - velGrad pos
unchanged; engines rebuilt after a load keep the loaded integrator's prevVelGrad.

Checkpoints every dem.checkpoint_every steps: the state (servo variables in O.tags) is saved and
immediately loaded again, in an uninterrupted run as in a resumed one, so both follow the same
path and give identical tables (-j1). A run finding its checkpoint resumes from it.
"""
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(sys.argv[0])))  # yade sets __file__ to itself

import numpy as np  # noqa: E402

from yade import *  # noqa: F401,F403,E402
from yade.minieigenHP import Matrix3  # noqa: E402
from yade import utils  # noqa: E402

import common  # noqa: E402
import measure  # noqa: E402
import servo  # noqa: E402

SPEC = common.load_spec()
MICRO, DEM, PROG, OUT = SPEC["micro"], SPEC["dem"], SPEC["program"], SPEC["out"]
TAG = "phasebench"
CLOCK = common.Clock()


# ---------------------------------------------------------------- program (Eqs. 37, 38)
def je_dot_program(t):
    """Prescribed deviatoric strain rate [1/s] at time t [s] since the test start."""
    if SPEC["kind"] == "heating":
        return servo.heating_rate(t, PROG["Je_dot_f"], PROG["accel"])
    return servo.cooling_rate(t, PROG["Je_dot_0"], PROG["decel"])


def program_end_time():
    """Cooling: end of the ramp plus the rest time [s]; heating ends on J_e instead."""
    return PROG["Je_dot_0"] / PROG["decel"] + PROG["rest_time"]


# ---------------------------------------------------------------- servo (Appendix A.2)
def servo_step():
    """PyRunner, every step: update velGrad; write a row when due; stop when the test ends."""
    t = O.time - S["t0"]
    jdot = je_dot_program(t)
    if (O.iter - S["step0"]) % DEM["servo_sample_every"] == 0:
        S["sig"] = measure.principal_total_stress()
    sig = S["sig"]
    if PROG["control"] == "drained":
        rates, (S["ey"], S["ez"]) = servo.drained_rates(sig, S["ey"], S["ez"], jdot, S["b"],
                                                         PROG["I1"], DEM["gain"], DEM["gain_p"])
    else:
        rates, (S["ey"], S["ez"]) = servo.constant_volume_rates(sig, S["ey"], S["ez"], jdot, S["b"],
                                                                 DEM["gain"], DEM["gain_p"])
    O.cell.velGrad = measure.velgrad_from_rates(rates)
    S["Je_int"] += jdot * O.dt
    if S["Je_int"] - S["last_Je"] >= DEM["output_dJe"] or t - S["last_t"] >= DEM["output_dt"]:
        write_row(t)
        if finished(t):
            S["done"] = True
            O.pause()


def write_row(t):
    t_start = time.perf_counter()
    r = measure.row(SPECIMEN, t)
    S["last_Je"], S["last_t"] = S["Je_int"], t
    S["rows"] += 1
    S["hist"].append([r["J_e"], r["J_s"], r["e"], r["T"]])
    S["last_row"] = {k: r[k] for k in ("J_e", "I1", "e", "T", "Z")}
    with open(ROWS, "a") as f:
        f.write(",".join(repr(float(r[c])) for c in measure.COLUMNS) + "\n")
    if CLOCK.elapsed() - S.get("_last_progress", -1e9) > 2.0 or S["rows"] == 1:
        S["_last_progress"] = CLOCK.elapsed()
        common.progress(kind="test", test=SPEC["test"], step=O.iter - S["step0"], J_e=r["J_e"],
                        t=t, frac=fraction_done(r, t), wall=S["wall_before"] + CLOCK.elapsed(),
                        I1=r["I1"], e=r["e"], T=r["T"])
    TIMES["rows"] += time.perf_counter() - t_start


def fraction_done(r, t):
    if SPEC["kind"] == "heating":
        return min(1.0, r["J_e"] / (PROG.get("Je_max") or PROG["Je_end"]))
    return min(1.0, t / program_end_time())


def finished(t):
    """Heating: J_e reached Je_end, and then, if Je_max is set, steady or Je_max reached; or
    steady (stop_when_steady, before Je_end too). Cooling: ramp + rest over."""
    if SPEC["kind"] == "cooling":
        return t >= program_end_time()
    je = S["hist"][-1][0]
    if PROG.get("stop_when_steady") and steady():
        S["stop_reason"] = "steady"
        return True
    if je < PROG["Je_end"]:
        return False
    if PROG.get("Je_max") is None:
        S["stop_reason"] = "Je_end"
        return True
    if steady():
        S["stop_reason"] = "steady"
        return True
    if je >= PROG["Je_max"]:
        S["stop_reason"] = "Je_max"
        return True
    return False


def steady():
    """The steady-state test of pipeline.postprocess.detect_steady on the last window.

    SPEC["steady"] carries that criterion's values (window_Je, min_rows, trend_q, scatter_q):
    over the last window_Je of J_e, each q of J_s, e, T fitted linearly in J_e must have
    |slope| window <= trend_q scale and residual std <= scatter_q scale (scale |mean q| for
    J_s and T, 1 for e). So a run stopped here is found steady by the post-processing.
    """
    crit = SPEC["steady"]
    w = crit["window_Je"]
    h = np.array(S["hist"])
    je = h[:, 0]
    if je[-1] - je[0] < w:
        return False
    sel = je >= je[-1] - w - 1e-12
    if sel.sum() < max(crit["min_rows"], 3):
        return False
    for col, q in ((1, "J_s"), (2, "e"), (3, "T")):
        y = h[sel, col]
        b, a = np.polyfit(je[sel], y, 1)
        scale = abs(float(np.mean(y))) if q != "e" else 1.0
        if scale <= 0:
            return False
        if abs(b) * w > crit["trend_" + q] * scale:
            return False
        if float(np.std(y - (a + b * je[sel]))) > crit["scatter_" + q] * scale:
            return False
    S["steady"] = {"J_e": float(je[-1]), "window_Je": w,
                   "means": {q: float(np.mean(h[sel, c])) for c, q in ((1, "J_s"), (2, "e"), (3, "T"))}}
    return True


# ---------------------------------------------------------------- state, checkpoints
def save_state(path):
    O.tags[TAG] = json.dumps({k: v for k, v in S.items() if not k.startswith("_")})
    tmp = path + ".tmp.yade.gz"
    O.save(tmp)
    os.replace(tmp, path)


def load_state(path):
    global S
    O.load(path)
    S = json.loads(O.tags[TAG])


def truncate_rows(n_rows):
    """Keep the header and the first n_rows rows (rows after a checkpoint are redone)."""
    with open(ROWS) as f:
        lines = f.readlines()
    tmp = ROWS + ".tmp"
    with open(tmp, "w") as f:
        f.writelines(lines[:1 + n_rows])
    os.replace(tmp, ROWS)


def fresh_start():
    """Load the start state and set the servo variables for this test."""
    global S
    O.load(SPEC["start"])
    try:
        prev = json.loads(O.tags[TAG])
    except KeyError:
        prev = None
    common.build_engines(0.0, [PyRunner(command="servo_step()", iterPeriod=1, label="servo")])
    S = {
        "test": SPEC["test"], "t0": O.time, "step0": O.iter, "b": servo.b_from_lode(PROG["lode_deg"]),
        # a cooling test starts from its heating test's servo rates and strain reference
        "ey": prev["ey"] if prev else 0.0, "ez": prev["ez"] if prev else 0.0,
        "f0": prev["f0"] if prev else [O.cell.trsf[i, j] for i in range(3) for j in range(3)],
        "sig": None, "Je_int": 0.0, "last_Je": 0.0, "last_t": 0.0, "rows": 0, "hist": [], "done": False,
        "stop_reason": "program_end", "wall_before": 0.0, "checkpoints": 0,
        "source": prev["test"] if prev else None,
    }
    with open(ROWS, "w") as f:
        f.write(",".join(measure.COLUMNS) + "\n")


def specimen_constants():
    f0 = Matrix3(*S["f0"])
    return measure.Specimen(MICRO["rho_p"], MICRO["d"], f0)


# ---------------------------------------------------------------- main
def main():
    """Run (or resume) the test; write raw.csv, meta.json and the end state."""
    global CHECKPOINT, ROWS, SPECIMEN, CLOCK
    for key in ("raw", "meta", "end"):
        os.makedirs(os.path.dirname(os.path.abspath(OUT[key])), exist_ok=True)
    os.makedirs(OUT["checkpoints"], exist_ok=True)
    CHECKPOINT = os.path.join(OUT["checkpoints"], "state.yade.gz")
    ROWS = os.path.join(OUT["checkpoints"], "rows.csv")   # raw.csv appears only when the test is done
    resumed = os.path.exists(CHECKPOINT) and os.path.exists(ROWS)
    if resumed:
        load_state(CHECKPOINT)
        truncate_rows(S["rows"])
    else:
        fresh_start()
    SPECIMEN = specimen_constants()
    if S["rows"] == 0:
        write_row(0.0)
    every = DEM["checkpoint_every"]
    while not S["done"]:
        done_steps = O.iter - S["step0"]
        O.run(every - done_steps % every, True)
        if S["done"]:
            break
        S["wall_before"] += CLOCK.elapsed()
        CLOCK = common.Clock()
        S["checkpoints"] += 1
        save_state(CHECKPOINT)
        load_state(CHECKPOINT)
        SPECIMEN = specimen_constants()

    S["wall_before"] += CLOCK.elapsed()
    save_state(OUT["end"])
    meta = {
        "test": SPEC["test"], "preset": SPEC["preset"], "kind": SPEC["kind"],
        "n_particles": len(O.bodies), "seed": SPEC.get("seed"), "specimen": SPEC.get("specimen"),
        "source_test": S["source"], "program": PROG, "b": S["b"],
        "dt": O.dt, "gain": DEM["gain"], "gain_p": DEM["gain_p"],
        "servo_sample_every": DEM["servo_sample_every"], "steps": O.iter - S["step0"], "rows": S["rows"],
        "wall_time": S["wall_before"], "checkpoints": S["checkpoints"], "resumed": resumed,
        "stop_reason": S["stop_reason"], "steady": S.get("steady"),
        "steady_criterion": SPEC["steady"] if PROG.get("stop_when_steady") or PROG.get("Je_max") else None,
        "contact": common.contact_record(MICRO, DEM),
        "dem": DEM, "rotations_free": DEM["rotations"],
        "conventions": {"stress": "total = contact + kinetic, compression positive",
                        "Z": "2 Nc/Np with rattlers (A.3 (4)); Z_nr without rattlers",
                        "strain": "log strain from the specimen's state (cooling continues its "
                                  "heating test's strains); t from this test's start",
                        "fabric": "chi = F/|F|, F = fabricTensor (trace 1)",
                        "E_el": "sum |Fn|^2/(2kn) + |Fs|^2/(2ks) over contacts / V, elastic forces "
                                "(Fn without the dashpot's part)",
                        "T": "sum m|u'|^2/(3 sum m), u' = vel - velGrad pos"},
        "yade_version": common.yade_version(), "script_version": common.SCRIPT_VERSION,
    }
    common.write_json(OUT["meta"], meta)
    os.replace(ROWS, OUT["raw"] + ".tmp")
    os.replace(OUT["raw"] + ".tmp", OUT["raw"])
    if os.path.exists(CHECKPOINT):
        os.remove(CHECKPOINT)
    common.progress(kind="test", test=SPEC["test"], stage="done", frac=1.0, wall=meta["wall_time"],
                    steps=meta["steps"])


def bench():
    """SPEC["bench"] = {steps}: run `steps` steps of this test from its start state, as a stage
    does (servo every step, rows at the output interval), timing the Python parts inside.

    Writes meta only: wall time, time in the servo (rows excluded) and in the rows, and the
    overhead = Python time / (wall - Python time), i.e. relative to YADE's own loop.
    """
    global CHECKPOINT, ROWS, SPECIMEN
    os.makedirs(OUT["checkpoints"], exist_ok=True)
    CHECKPOINT = os.path.join(OUT["checkpoints"], "bench.yade.gz")
    ROWS = os.path.join(OUT["checkpoints"], "bench_rows.csv")
    fresh_start()
    SPECIMEN = specimen_constants()
    O.engines = [e for e in O.engines if not isinstance(e, PyRunner)]
    O.engines = O.engines[:-1] + [PyRunner(command="timed_servo_step()", iterPeriod=1)] + O.engines[-1:]
    steps = SPEC["bench"]["steps"]
    clock = common.Clock()
    O.run(steps, True)
    wall = clock.elapsed()
    py = TIMES["servo"] + TIMES["rows"]
    common.write_json(OUT["meta"], {"bench": {
        "steps": steps, "wall": wall, "steps_per_s": steps / wall, "servo_s": TIMES["servo"],
        "rows_s": TIMES["rows"], "rows": S["rows"], "overhead": py / (wall - py),
        "steps_per_s_without_python": steps / (wall - py), "n_particles": len(O.bodies),
        "Z_end": utils.avgNumInteractions(), "J_e_end": S["last_row"]["J_e"]}})


TIMES = {"servo": 0.0, "rows": 0.0}


def timed_servo_step():
    """servo_step with its time (rows apart, through write_row) added to TIMES."""
    t0 = time.perf_counter()
    rows0 = TIMES["rows"]
    servo_step()
    TIMES["servo"] += time.perf_counter() - t0 - (TIMES["rows"] - rows0)


if "bench" in SPEC:
    bench()
else:
    main()

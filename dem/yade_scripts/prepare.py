"""Appendix A.1: preparation of one isotropic specimen in a periodic cube.

    yade -n -j1 -x prepare.py SPEC.json

SPEC (written by pipeline/dem_run.py): name, preset, n_particles, seed, micro (Table 1),
dem (campaign [dem]), specimen (campaign [specimens.NAME]), stage2 (the shared stage I-II
state), out (state, spherepack, meta).

Protocol (Appendix A.1; tuning recorded in the metadata):
  I.   N equal spheres placed at random, without contact, at solid fraction dem.prep_nu0.
  II.  with the preparation friction (0.3 loose, 0.1 dense): a fast damped compression at
       dem.prep_fast_rate up to solid fraction dem.prep_nu_switch (still a gas), then isotropic
       compression at the constant rate specimen.prep_rate until the contact stress reaches
       I1 = dem.prep_I1 (15 kPa), then that stress is held (a proportional servo at
       most specimen.prep_hold_rate) until the unbalanced force ratio is below
       dem.unbalanced_tol. The packing first reaches 15 kPa carried dynamically and creeps
       under the holding servo until static: prep_hold_rate sets how hard the servo pushes
       it meanwhile, the tuning knob for e0 with prep_rate (dem/README.md).
  III. friction mu_p (0.35) on every contact, isotropic compression at dem.prep_strain_rate
       to the specimen's I1, then the stress held at I1/3 delta_ij, shear components included
       (iso_servo, at most specimen.prep_hold_rate) until isotropic within 1e-3 and unbalanced < tol,
       then velGrad = 0 and a last wait at rest, so that the saved state has no affine velocity
       field (YADE_NOTES). The metadata records the stress ratio eta0 the tests start from.
Cundall damping specimen.prep_damping during preparation only (quasi-static device; the
more damped, the looser).
Stages I-II depend on the stage I-II inputs only (not on the final I1): their end state is
saved under SPEC["stage2"] (a path named by the hash of those inputs) and shared by every
specimen with the same inputs (the loose ones at 15, 50, 150 and 500 kPa).
Checkpoints every dem.checkpoint_every steps (stages I-II and III-rest): a killed preparation
started again resumes where it was. As in triaxial.py, the state is saved and loaded again at
each checkpoint, so that a resumed specimen equals the uninterrupted one (-j1); the metadata
lists the steps where it was resumed.
"""
import fcntl
import glob
import hashlib
import json
import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(sys.argv[0])))  # yade sets __file__ to itself

import numpy as np  # noqa: E402

from yade import *  # noqa: F401,F403,E402
from yade.minieigenHP import Matrix3  # noqa: E402
from yade import pack, utils  # noqa: E402

import common  # noqa: E402
import measure  # noqa: E402

SPEC = common.load_spec()
MICRO, DEM, SPECIMEN, OUT = SPEC["micro"], SPEC["dem"], SPEC["specimen"], SPEC["out"]
CLOCK = common.Clock()
FLAGS = {"done": False}
V_SOLID = SPEC["n_particles"] * math.pi * MICRO["d"] ** 3 / 6.0  # [m^3], equal spheres


def report(stage):
    contact, kinetic, total = measure.stresses()
    common.progress(kind="specimen", stage=stage, step=O.iter, I1=float(total.trace()),
                    e=O.cell.volume / V_SOLID - 1.0, Z=utils.avgNumInteractions(),
                    unbalanced=utils.unbalancedForce(), wall=wall_time())


def run_until(stage, test, chunk, max_steps):
    """Run stage `stage` in chunks of `chunk` steps until test() holds; fail after max_steps.

    The stage's setup has been done by the caller, or comes with a checkpoint this run resumed
    (then the stage keeps its start step). A checkpoint is written every dem.checkpoint_every
    steps at a chunk's end and loaded again. Returns the stage's step count."""
    start = RESUME.pop("start") if RESUME.get("stage") == stage else O.iter
    RESUME.pop("stage", None)
    last = O.iter
    while not test():
        if O.iter - start > max_steps:
            report(stage)
            raise RuntimeError("specimen %s: stage %s did not converge in %d steps"
                               % (SPEC["name"], stage, max_steps))
        O.run(chunk, True)
        report(stage)
        if O.iter - last >= DEM["checkpoint_every"]:
            checkpoint(stage, start)
            last = O.iter
    return O.iter - start


# ---------------------------------------------------------------- checkpoints
# One checkpoint per phase: stages I-II (next to the shared stage-II state, under its lock) and
# stages III-rest (next to the specimen), named PREFIX.DIGEST.partial.yade.gz, DIGEST the hash of
# the YADE scripts and, for stages III-rest, of the spec (the stage-II prefix is already named by
# the hash of the stage I-II inputs): a checkpoint made with other inputs is never resumed (and is
# removed). It holds the YADE state and, in O.tags, the stage in progress, its start step, the
# step counts of the stages done, the holding servo's goal and the wall time so far.
CKPT_TAG = "phasebench_prep_checkpoint"
CKPT = {}      # phase, path, steps (of the stages done), resumed (steps where resumed)
RESUME = {}    # stage, start: the stage in progress when the loaded checkpoint was written
WALL = {"before": 0.0}   # [s] wall time of the earlier processes of a resumed run


def inputs_digest(phase):
    """sha256 (16 hex) of the YADE scripts and, but for phase I-II, of this specimen's spec."""
    h = hashlib.sha256(b"" if phase == "I-II" else json.dumps(SPEC, sort_keys=True).encode())
    here = os.path.dirname(os.path.abspath(sys.argv[0]))
    for name in sorted(os.listdir(here)):
        if name.endswith(".py"):
            with open(os.path.join(here, name), "rb") as f:
                h.update(name.encode() + f.read())
    return h.hexdigest()[:16]


def wall_time():
    return WALL["before"] + CLOCK.elapsed()


def checkpoint(stage, start):
    O.tags[CKPT_TAG] = json.dumps({"phase": CKPT["phase"], "stage": stage, "start": start,
                                   "steps": CKPT["steps"], "hold": HOLD, "done": FLAGS["done"],
                                   "resumed": CKPT["resumed"], "wall": wall_time()})
    tmp = CKPT["path"] + ".tmp.yade.gz"
    O.save(tmp)
    os.replace(tmp, CKPT["path"])
    O.load(CKPT["path"])   # as a resumed run does: the same path either way (-j1)


def open_phase(phase, prefix):
    """Start a phase; resume from its checkpoint if there is one made with these inputs."""
    path = "%s.%s.partial.yade.gz" % (prefix, inputs_digest(phase))
    for old in glob.glob(glob.escape(prefix) + ".*.partial.yade.gz"):
        if old != path:
            os.remove(old)
    CKPT.update(phase=phase, path=path, steps={}, resumed=[])
    RESUME.clear()
    if not os.path.exists(path):
        return
    O.load(path)
    saved = json.loads(O.tags[CKPT_TAG])
    CKPT.update(steps=saved["steps"], resumed=saved["resumed"] + [O.iter])
    HOLD.update(saved["hold"])
    FLAGS["done"] = saved["done"]
    RESUME.update(stage=saved["stage"], start=saved["start"])
    WALL["before"] = saved["wall"] - CLOCK.elapsed()
    common.progress(kind="specimen", stage=saved["stage"], step=O.iter, resumed=path,
                    wall=wall_time())


def close_phase():
    if os.path.exists(CKPT["path"]):
        os.remove(CKPT["path"])


def resuming(stage):
    """True when the loaded checkpoint was written during `stage`: its setup is in the state."""
    return RESUME.get("stage") == stage


def iso_servo():
    """Isotropic stress servo (PyRunner, every step) on the whole total stress tensor.

    Each component holds sig_ij = (I1_goal/3) delta_ij: the compression-positive strain rate
    rate_ij = HOLD["rate"] * clamp((I1_goal/3 delta_ij - sig_ij)/(I1_goal/3), -1, 1), a
    proportional law, so each rate vanishes at the goal. The off-diagonal rates shear the cell a
    little, so that the packing's shear stresses relax too: holding the three axis stresses alone
    (or I1 with a common rate) leaves the specimen the deviator its fabric carries (eta ~ 0.06 at
    500 and 5000 spheres), and the tests must start isotropic. FLAGS["done"] once every
    |sig_ij - I1_goal/3 delta_ij| < 1e-3 I1_goal/3 and the unbalanced force ratio is below the
    tolerance.
    """
    goal = HOLD["goal"] / 3.0
    err = (goal * np.eye(3) - measure.stresses()[2]) / goal
    O.cell.velGrad = measure.velgrad_from_tensor(HOLD["rate"] * np.clip(err, -1.0, 1.0))
    if O.iter % 100 == 0 and np.abs(err).max() < 1e-3 and utils.unbalancedForce() < DEM["unbalanced_tol"]:
        FLAGS["done"] = True


def hold(goal_I1, rate):
    """Engines holding I1 = goal_I1 [Pa] with rates up to `rate` [1/s]."""
    HOLD["goal"], HOLD["rate"] = goal_I1, rate
    FLAGS["done"] = False
    common.build_engines(SPECIMEN["prep_damping"], [PyRunner(command="iso_servo()", iterPeriod=1)])


HOLD = {}


def solid_fraction():
    return V_SOLID / O.cell.volume


def stage(name, setup, test, chunk, max_steps):
    """Stage `name` of the open phase: skipped if the resumed checkpoint had finished it,
    continued if it was in progress, else set up by setup() and run (run_until)."""
    if name in CKPT["steps"]:
        return
    if not resuming(name):
        setup()
    CKPT["steps"][name] = run_until(name, test, chunk, max_steps)


def compress(rate):
    """Isotropic compression at `rate` [1/s] (compression positive)."""
    O.cell.velGrad = Matrix3(-rate, 0, 0, 0, -rate, 0, 0, 0, -rate)


def stage_I():
    """Stage I: N equal spheres at random, without contact, in a periodic cube."""
    n, d = SPEC["n_particles"], MICRO["d"]
    side = (n * math.pi * d ** 3 / 6.0 / DEM["prep_nu0"]) ** (1.0 / 3.0)
    O.periodic = True
    O.cell.setBox(side, side, side)
    mat = O.materials.append(common.make_material(MICRO, DEM, SPECIMEN["prep_friction"]))
    sp = pack.SpherePack()
    placed = sp.makeCloud((0, 0, 0), (side, side, side), rMean=0.5 * d, rRelFuzz=0.0, num=n,
                          periodic=True, seed=SPEC["seed"])
    if placed != n:
        raise RuntimeError("makeCloud placed %d of %d spheres" % (placed, n))
    sp.toSimulation(material=mat)
    common.set_rotations(DEM["rotations"])
    common.build_engines(SPECIMEN["prep_damping"], [])
    common.set_time_step(DEM)


def stages_I_II():
    """Stages I and II, resuming their checkpoint if there is one; returns their step counts
    by stage, the void ratio after II and the steps where the phase was resumed."""
    open_phase("I-II", SPEC["stage2"][:-len(".yade.gz")])
    if not CKPT["steps"] and not RESUME:
        stage_I()
    # ---- stage II a: fast damped compression of the gas (no stress yet)
    stage("IIa", lambda: compress(DEM["prep_fast_rate"]),
          lambda: solid_fraction() >= DEM["prep_nu_switch"], 500,
          int(10.0 / DEM["prep_fast_rate"] / O.dt))
    # ---- stage II b: constant-rate isotropic compression with the preparation friction until
    # the contact stress reaches I1 = 15 kPa, then (c) held there until static (unbalanced < tol)
    stage("IIb", lambda: compress(SPECIMEN["prep_rate"]),
          lambda: -utils.getStress().trace() >= DEM["prep_I1"], 200,
          int(10.0 / SPECIMEN["prep_rate"] / O.dt))
    stage("IIc", lambda: hold(DEM["prep_I1"], SPECIMEN["prep_hold_rate"]),
          lambda: FLAGS["done"], 2000, 20_000_000)
    close_phase()
    return CKPT["steps"], O.cell.volume / V_SOLID - 1.0, CKPT["resumed"]


def shared_stage_II(path):
    """Stages I-II, or their saved end state at `path` if a specimen with the same stage I-II
    inputs made it (SPEC["stage2"]: the path is named by the hash of those inputs, so loading
    it is the same as recomputing it, -j1). The state is saved and loaded again by its maker
    too, so that every specimen continues from a loaded state (the same path, as triaxial.py's
    checkpoints). A lock makes a second process wait for the first (and guards the phase's
    checkpoint)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path + ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if os.path.exists(path):
            O.load(path)
            saved = json.loads(O.tags[STAGE2_TAG])
            common.progress(kind="specimen", stage="II (shared)", step=O.iter, e=saved["e_II"],
                            source=saved["made_by"], wall=wall_time())
            return saved["steps"], saved["e_II"], saved["made_by"], saved["resumed"]
        steps, e_II, resumed = stages_I_II()
        O.tags[STAGE2_TAG] = json.dumps({"steps": steps, "e_II": e_II, "made_by": SPEC["name"],
                                         "resumed": resumed})
        tmp = path + ".tmp.yade.gz"
        O.save(tmp)
        os.replace(tmp, path)
        O.load(path)
        return steps, e_II, None, resumed


def stage_III_setup():
    common.set_friction(MICRO["mu_p"])
    common.build_engines(SPECIMEN["prep_damping"], [])
    compress(DEM["prep_strain_rate"])


def rest_setup():
    common.build_engines(SPECIMEN["prep_damping"], [])
    O.cell.velGrad = Matrix3.Zero


STAGE2_TAG = "phasebench_stage2"
steps_II, e_II, stage2_source, resumed_II = shared_stage_II(SPEC["stage2"])

# ---- stage III: mu_p on every contact, compression at the low rate (A.1: 1e-2/s) to the
# specimen's I1, then held there until static; at rest: no affine field left, unbalanced
# force below the tolerance again
open_phase("III", OUT["state"][:-len(".yade.gz")])
stage("III", stage_III_setup, lambda: measure.stresses()[2].trace() >= SPECIMEN["I1"], 500,
      int(10.0 / DEM["prep_strain_rate"] / O.dt))
stage("IIIb", lambda: hold(SPECIMEN["I1"], SPECIMEN["prep_hold_rate"]), lambda: FLAGS["done"], 2000,
      20_000_000)
stage("rest", rest_setup, lambda: utils.unbalancedForce() < DEM["unbalanced_tol"], 1000,
      5_000_000)
steps = dict(steps_II, **CKPT["steps"])
dt = O.dt
n = len(O.bodies)

# ---- save: state, packing text, metadata
contact, kinetic, total = measure.stresses()
e0 = O.cell.volume / V_SOLID - 1.0
common.build_engines(0.0, [])
for path in (OUT["state"], OUT["spherepack"], OUT["meta"]):
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
tmp_state = OUT["state"] + ".tmp.yade.gz"
O.save(tmp_state)
os.replace(tmp_state, OUT["state"])
sp = pack.SpherePack()
sp.fromSimulation()
tmp_sp = OUT["spherepack"] + ".tmp"
sp.save(tmp_sp)
os.replace(tmp_sp, OUT["spherepack"])
meta = {
    "name": SPEC["name"], "preset": SPEC["preset"], "n_particles": n, "seed": SPEC["seed"],
    "e0": e0, "e0_target": SPECIMEN["e0"], "e_after_stage_II": e_II,
    "I1": float(total.trace()), "I1_contact": float(contact.trace()),
    "I1_target": SPECIMEN["I1"], "Z": utils.avgNumInteractions(),
    "Z_nr": utils.avgNumInteractions(skipFree=True), "unbalanced": utils.unbalancedForce(),
    "cell_side": O.cell.hSize[0, 0], "dt": dt, "steps": steps, "wall_time": wall_time(),
    "stage_II_shared_from": stage2_source,
    "resumed_at_step": {"I-II": resumed_II, "III": CKPT["resumed"]},
    "contact": common.contact_record(MICRO, DEM),
    "eta0": measure.stress_ratio(total), "J_s0": measure.dev_norm(total),
    "protocol": dict({k: DEM[k] for k in ("prep_nu0", "prep_fast_rate", "prep_nu_switch",
                                           "prep_I1", "prep_strain_rate",
                                           "unbalanced_tol", "rotations",
                                           "dt_fraction", "kt_kn")},
                     prep_rate=SPECIMEN["prep_rate"], prep_hold_rate=SPECIMEN["prep_hold_rate"],
                     prep_damping=SPECIMEN["prep_damping"]),
    "prep_friction": SPECIMEN["prep_friction"], "mu_p": MICRO["mu_p"],
    "yade_version": common.yade_version(), "script_version": common.SCRIPT_VERSION,
}
common.write_json(OUT["meta"], meta)
close_phase()
common.progress(kind="specimen", stage="saved", e0=e0, I1=meta["I1"], wall=wall_time())

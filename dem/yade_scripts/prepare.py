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
       to the specimen's I1, wait again until unbalanced < tol, then velGrad = 0 and a last
       wait at rest, so that the saved state has no affine velocity field (YADE_NOTES).
Cundall damping specimen.prep_damping during preparation only (quasi-static device; the
more damped, the looser).
Stages I-II depend on the stage I-II inputs only (not on the final I1): their end state is
saved under SPEC["stage2"] (a path named by the hash of those inputs) and shared by every
specimen with the same inputs (the loose ones at 15, 50, 150 and 500 kPa).
"""
import fcntl
import json
import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(sys.argv[0])))  # yade sets __file__ to itself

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
                    unbalanced=utils.unbalancedForce(), wall=CLOCK.elapsed())


def run_until(stage, test, chunk, max_steps):
    """Run in chunks of `chunk` steps until test() holds; fail after max_steps."""
    start = O.iter
    while not test():
        if O.iter - start > max_steps:
            report(stage)
            raise RuntimeError("specimen %s: stage %s did not converge in %d steps"
                               % (SPEC["name"], stage, max_steps))
        O.run(chunk, True)
        report(stage)
    return O.iter - start


def iso_servo():
    """Isotropic stress servo (PyRunner, every step) on the total stress.

    Compression-positive rate = HOLD["rate"] * clamp((I1_goal - I1)/I1_goal, -1, 1): a
    proportional law, so the rate vanishes at the goal; FLAGS["done"] once |I1 - goal| <
    1e-3 goal and the unbalanced force ratio is below the tolerance.
    """
    i1 = sum(measure.principal_total_stress())
    err = (HOLD["goal"] - i1) / HOLD["goal"]
    rate = HOLD["rate"] * max(-1.0, min(1.0, err))
    O.cell.velGrad = measure.velgrad_from_rates((rate, rate, rate))
    if O.iter % 100 == 0 and abs(err) < 1e-3 and utils.unbalancedForce() < DEM["unbalanced_tol"]:
        FLAGS["done"] = True


def hold(goal_I1, rate):
    """Engines holding I1 = goal_I1 [Pa] with rates up to `rate` [1/s]."""
    HOLD["goal"], HOLD["rate"] = goal_I1, rate
    FLAGS["done"] = False
    common.build_engines(SPECIMEN["prep_damping"], [PyRunner(command="iso_servo()", iterPeriod=1)])


HOLD = {}


def solid_fraction():
    return V_SOLID / O.cell.volume


def stages_I_II():
    """Stages I and II; returns their step counts by stage and the void ratio after II."""
    n, d = SPEC["n_particles"], MICRO["d"]
    # ---- stage I: a random cloud in a periodic cube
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
    dt = common.set_time_step(DEM)
    steps = {}

    # ---- stage II a: fast damped compression of the gas (no stress yet)
    rate = DEM["prep_fast_rate"]
    O.cell.velGrad = Matrix3(-rate, 0, 0, 0, -rate, 0, 0, 0, -rate)
    steps["IIa"] = run_until("IIa", lambda: solid_fraction() >= DEM["prep_nu_switch"], 500,
                             int(10.0 / rate / dt))

    # ---- stage II b: constant-rate isotropic compression with the preparation friction until
    # the contact stress reaches I1 = 15 kPa, then (c) held there until static (unbalanced < tol)
    rate = SPECIMEN["prep_rate"]
    O.cell.velGrad = Matrix3(-rate, 0, 0, 0, -rate, 0, 0, 0, -rate)
    steps["IIb"] = run_until("IIb", lambda: -utils.getStress().trace() >= DEM["prep_I1"], 200,
                             int(10.0 / rate / dt))
    hold(DEM["prep_I1"], SPECIMEN["prep_hold_rate"])
    steps["IIc"] = run_until("IIc", lambda: FLAGS["done"], 2000, 20_000_000)
    return steps, O.cell.volume / V_SOLID - 1.0


def shared_stage_II(path):
    """Stages I-II, or their saved end state at `path` if a specimen with the same stage I-II
    inputs made it (SPEC["stage2"]: the path is named by the hash of those inputs, so loading
    it is the same as recomputing it, -j1). The state is saved and loaded again by its maker
    too, so that every specimen continues from a loaded state (the same path, as triaxial.py's
    checkpoints). A lock makes a second process wait for the first."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path + ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if os.path.exists(path):
            O.load(path)
            saved = json.loads(O.tags[STAGE2_TAG])
            common.progress(kind="specimen", stage="II (shared)", step=O.iter, e=saved["e_II"],
                            source=saved["made_by"], wall=CLOCK.elapsed())
            return saved["steps"], saved["e_II"], saved["made_by"]
        steps, e_II = stages_I_II()
        O.tags[STAGE2_TAG] = json.dumps({"steps": steps, "e_II": e_II, "made_by": SPEC["name"]})
        tmp = path + ".tmp.yade.gz"
        O.save(tmp)
        os.replace(tmp, path)
        O.load(path)
        return steps, e_II, None


STAGE2_TAG = "phasebench_stage2"
steps, e_II, stage2_source = shared_stage_II(SPEC["stage2"])
dt = O.dt
n = len(O.bodies)

# ---- stage III: mu_p on every contact, compression at the low rate (A.1: 1e-2/s) to the
# specimen's I1, then held there until static
common.set_friction(MICRO["mu_p"])
common.build_engines(SPECIMEN["prep_damping"], [])
rate = DEM["prep_strain_rate"]
O.cell.velGrad = Matrix3(-rate, 0, 0, 0, -rate, 0, 0, 0, -rate)
steps["III"] = run_until("III", lambda: measure.stresses()[2].trace() >= SPECIMEN["I1"], 500,
                         int(10.0 / rate / dt))
hold(SPECIMEN["I1"], DEM["prep_strain_rate"])
steps["IIIb"] = run_until("IIIb", lambda: FLAGS["done"], 2000, 20_000_000)

# ---- at rest: no affine field left, unbalanced force below the tolerance again
common.build_engines(SPECIMEN["prep_damping"], [])
O.cell.velGrad = Matrix3.Zero
steps["rest"] = run_until("rest", lambda: utils.unbalancedForce() < DEM["unbalanced_tol"],
                          1000, 5_000_000)

# ---- save: state, packing text, metadata
contact, kinetic, total = measure.stresses()
e0 = O.cell.volume / V_SOLID - 1.0
phys = next(iter(O.interactions)).phys
kn, ks, _ = common.contact_constants(MICRO, DEM)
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
    "cell_side": O.cell.hSize[0, 0], "dt": dt, "steps": steps, "wall_time": CLOCK.elapsed(),
    "stage_II_shared_from": stage2_source,
    "contact": {"law": "ViscElMat/Law2_ScGeom_ViscElPhys_Basic", "kn": phys.kn, "ks": phys.ks,
                "cn": phys.cn, "cs": phys.cs, "kn_expected": kn, "ks_expected": ks,
                "note": "ERRATA A5: kn = E_p*R per contact (YADE: 2 E R per sphere in series); "
                        "kinetic theory's E = kn/d; ERRATA A4: ks = kt_kn*kn"},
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
common.progress(kind="specimen", stage="saved", e0=e0, I1=meta["I1"], wall=CLOCK.elapsed())

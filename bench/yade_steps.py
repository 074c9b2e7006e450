"""Steps/s of the contact law alone and under YADE's PeriTriaxController (bench only).

    yade -n -j1 -x bench/yade_steps.py SPEC.json

SPEC: micro, dem (campaign tables), state (a saved specimen), mode, steps, out (JSON), and
  mode "convert": the specimen's spheres with the project's material and engines
      (dem/yade_scripts/common.py), contacts detected again, saved to out_state: a timing
      stand-in when the preset has no specimen made with the project's law yet;
  mode "bare": the project's engines and the cell at rest (velGrad = 0), no Python in the loop: the
      law on the whole contact network (a fixed shearing velGrad without a servo liquefies the loose
      specimen, which then gets cheap);
  mode "peritriax": the same with PeriTriaxController (x strain-controlled at rate_x, y and z at
      I1/3 in stress), which measures the contact stress in C++ every step.
Writes {mode, steps, wall, steps_per_s, n_particles, Z_end, engines, interactions, real} to
out (peritriax also stress_end); engines: each engine's time per step [ms] from YADE's own
timers (O.timingEnabled), over the timed steps; interactions (real ones) at the end.
"""
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(sys.argv[0])), "..", "dem", "yade_scripts"))

import common  # noqa: E402
from yade import *  # noqa: F401,F403,E402
from yade import utils  # noqa: E402
from yade.minieigenHP import Matrix3, Vector3  # noqa: E402

with open(sys.argv[1]) as f:
    SPEC = json.load(f)
MICRO, DEM = SPEC["micro"], SPEC["dem"]
O.load(SPEC["state"])

if SPEC["mode"] == "convert":
    mat = O.materials.append(common.make_material(MICRO, DEM, MICRO["mu_p"]))
    for b in O.bodies:
        b.material = O.materials[mat]
    O.interactions.clear()
    common.build_engines(0.0, [])
    O.cell.velGrad = Matrix3.Zero
    O.run(10, True)
    O.save(SPEC["out_state"])
    result = {"mode": "convert", "Z_end": utils.avgNumInteractions(), "n_particles": len(O.bodies)}
else:
    extra = []
    if SPEC["mode"] == "peritriax":
        rate, sig = SPEC["rate_x"], SPEC["I1"] / 3.0
        extra = [PeriTriaxController(goal=Vector3(-10.0, -sig, -sig), stressMask=0b110, dynCell=False,
                                     maxStrainRate=Vector3(rate, 10.0 * rate, 10.0 * rate), globUpdate=1,
                                     maxUnbalanced=10.0, doneHook="pass", label="triax")]
    elif SPEC["mode"] != "bare":
        raise SystemExit("mode must be convert, bare or peritriax, not %r" % SPEC["mode"])
    common.build_engines(0.0, extra)
    O.cell.velGrad = Matrix3.Zero
    O.run(200, True)                   # warm-up: the collider's first sort, the caches
    O.timingEnabled = True
    for e in O.engines:
        e.execTime = 0
    t0 = time.time()
    O.run(SPEC["steps"], True)
    wall = time.time() - t0
    result = {"mode": SPEC["mode"], "steps": SPEC["steps"], "wall": wall, "steps_per_s": SPEC["steps"] / wall,
              "n_particles": len(O.bodies), "Z_end": utils.avgNumInteractions(),
              "engines": [[type(e).__name__, e.execTime / 1e6 / SPEC["steps"]] for e in O.engines],
              "interactions": len(O.interactions), "real": sum(1 for i in O.interactions if i.isReal)}
    if SPEC["mode"] == "peritriax":   # what the controller reached: tension positive [Pa], as YADE gives it
        result["stress_end"] = [triax.stress[i] for i in range(3)]
common.write_json(SPEC["out"], result)

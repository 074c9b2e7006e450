"""Checks of the contact law on two spheres (tests only): periodic invariance and restitution.

    yade -n -j1 -x lawcheck.py SPEC.json OUT.json

SPEC: micro (Table 1), dem (campaign [dem]), law: "project" (common.make_material and
common.build_engines, what every run uses) or "ViscElMat" (YADE's ViscElMat law, the control
that must fail the invariance check; dem/README "Contact law").
  invariance: two touching spheres move with the affine field of velGrad = diag(-20, 10, 10)
    1/s for 3 steps, once inside the cell and once with the second sphere one period away
    (x - L): the normal and shear forces of the two contacts, and their relative mismatch.
  collision: two spheres meet head on at 0.1 m/s each in a cell at rest, inside and across the
    boundary, with the campaign's time step: the restitution -(v2 - v1)_after / (v2 - v1)_before.
Writes OUT.json: {"law", "contact" (common.contact_record after the first step in contact),
"invariance": {inside, across, mismatch}, "collision": {inside, across}}.
"""
import json
import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(sys.argv[0])))  # yade sets __file__ to itself

from yade import *  # noqa: F401,F403,E402
from yade.minieigenHP import Matrix3, Vector3  # noqa: E402
from yade import utils  # noqa: E402

import common  # noqa: E402

SPEC = common.load_spec()
MICRO, DEM = SPEC["micro"], SPEC["dem"]
OUT = sys.argv[2]
SIDE = 0.01          # [m] cell side
R = 0.5 * MICRO["d"]


def setup(law):
    """Material and engines of `law` in a fresh periodic cell."""
    O.reset()
    O.periodic = True
    O.cell.hSize = Matrix3(SIDE, 0, 0, 0, SIDE, 0, 0, 0, SIDE)
    if law == "project":
        mat = O.materials.append(common.make_material(MICRO, DEM, MICRO["mu_p"]))
        common.build_engines(0.0, [])
    elif law == "ViscElMat":
        mat = O.materials.append(ViscElMat(young=MICRO["E_p"], poisson=DEM["kt_kn"], en=MICRO["eps_n"],
                                           frictionAngle=math.atan(MICRO["mu_p"]), density=MICRO["rho_p"]))
        O.engines = [ForceResetter(), InsertionSortCollider([Bo1_Sphere_Aabb()]),
                     InteractionLoop([Ig2_Sphere_Sphere_ScGeom()], [Ip2_ViscElMat_ViscElMat_ViscElPhys()],
                                     [Law2_ScGeom_ViscElPhys_Basic()]),
                     NewtonIntegrator(damping=0.0)]
    else:
        raise SystemExit("law must be 'project' or 'ViscElMat', not %r" % law)
    return mat


def contact():
    real = [i for i in O.interactions if i.isReal]
    return real[0] if real else None


def pair(law, xb):
    """Two touching spheres in the affine field, 3 steps: (normal force, shear force) lists."""
    mat = setup(law)
    a = O.bodies.append(utils.sphere((0.5 * SIDE, 0.5 * SIDE, 0.5 * SIDE), R, material=mat))
    b = O.bodies.append(utils.sphere((xb, 0.5 * SIDE + 0.6 * R, 0.5 * SIDE), R, material=mat))
    O.cell.velGrad = Matrix3(-20, 0, 0, 0, 10, 0, 0, 0, 10)
    for i in (a, b):
        O.bodies[i].state.vel = O.cell.velGrad * O.bodies[i].state.pos
    O.dt = 1e-7
    for _ in range(3):
        O.step()
    i = contact()
    return [float(x) for x in i.phys.normalForce], [float(x) for x in i.phys.shearForce]


def collision(law, across):
    """Head-on impact at 0.1 m/s each along x: restitution and the contact record."""
    mat = setup(law)
    x2 = 0.5 * SIDE + 2.0 * R + 0.05 * R - (SIDE if across else 0.0)
    a = O.bodies.append(utils.sphere((0.5 * SIDE, 0.5 * SIDE, 0.5 * SIDE), R, material=mat))
    b = O.bodies.append(utils.sphere((x2, 0.5 * SIDE, 0.5 * SIDE), R, material=mat))
    O.bodies[a].state.vel, O.bodies[b].state.vel = Vector3(0.1, 0, 0), Vector3(-0.1, 0, 0)
    O.dt = DEM["dt_fraction"] * utils.PWaveTimeStep()
    record, touched = None, False
    for _ in range(200000):
        O.step()
        i = contact()
        if i is not None and record is None:
            record = common.contact_record(MICRO, DEM)
        touched = touched or i is not None
        if touched and i is None:
            break
    else:
        raise RuntimeError("the spheres did not separate")
    v1, v2 = O.bodies[a].state.vel[0], O.bodies[b].state.vel[0]
    return (v2 - v1) / 0.2, record


law = SPEC["law"]
x_touch = 0.5 * SIDE + 1.8 * R       # centres 1.90 R apart: in contact
inside, across = pair(law, x_touch), pair(law, x_touch - SIDE)


def rel(u, v):
    du = math.sqrt(sum((x - y) ** 2 for x, y in zip(u, v)))
    return du / max(math.sqrt(sum(x * x for x in u)), 1e-30)


mismatch = max(rel(inside[0], across[0]), rel(inside[1], across[1]))
e_in, record = collision(law, False)
e_across, _ = collision(law, True)
common.write_json(OUT, {"law": law, "contact": record,
                        "invariance": {"inside": inside, "across": across, "mismatch": mismatch},
                        "collision": {"inside": e_in, "across": e_across}})

"""Check measure.py's quantities against direct sums over bodies and contacts (tests only).

    yade -n -j1 -x selfcheck.py STATE.yade.gz OUT.json RHO_P D

Loads a saved state, runs one step (overlaps are not saved), computes one measure.row() and, independently, with plain loops:
the contact stress sum(f (x) l)/V (compression positive: the force on body 2 along the branch
vector 1 -> 2), the kinetic stress sum(m u' (x) u')/V and T with u' = vel - velGrad pos,
E_el = sum(kn delta^2/2 + |Fs|^2/(2 ks))/V from the overlaps, the fabric sum(n (x) n)/Nc and
Z = 2 Nc/Np. Writes both to OUT.json.
"""
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(sys.argv[0])))  # yade sets __file__ to itself

import numpy as np  # noqa: E402

from yade import *  # noqa: F401,F403,E402
from yade.minieigenHP import Vector3  # noqa: E402

import measure  # noqa: E402

state, out, rho_p, d = sys.argv[1], sys.argv[2], float(sys.argv[3]), float(sys.argv[4])
O.load(state)
# one step without the test's PyRunners: overlaps (geom.penetrationDepth) are not saved
O.engines = [e for e in O.engines if not isinstance(e, PyRunner)]
O.run(1, True)
spec = measure.Specimen(rho_p, d, O.cell.trsf)
r = measure.row(spec, 0.0)
volume = O.cell.volume
vg = measure.np3(O.cell.velGrad)

contact = np.zeros((3, 3))
fabric = np.zeros((3, 3))
e_el, n_contacts = 0.0, 0
for i in O.interactions:
    if not i.isReal:
        continue
    b1, b2 = O.bodies[i.id1], O.bodies[i.id2]
    shift = O.cell.hSize * Vector3(*i.cellDist)
    branch = np.array(b2.state.pos + shift - b1.state.pos)
    force = np.array(i.phys.normalForce + i.phys.shearForce)
    contact += np.outer(force, branch)
    n = np.array(i.geom.normal)
    fabric += np.outer(n, n)
    fs = np.array(i.phys.shearForce)
    e_el += 0.5 * i.phys.kn * i.geom.penetrationDepth ** 2 + 0.5 * fs.dot(fs) / i.phys.ks
    n_contacts += 1
contact /= volume

kinetic = np.zeros((3, 3))
sum_m, sum_mu2 = 0.0, 0.0
for b in O.bodies:
    u = np.array(b.state.vel) - vg @ np.array(b.state.pos)
    kinetic += b.state.mass * np.outer(u, u)
    sum_m += b.state.mass
    sum_mu2 += b.state.mass * u.dot(u)
kinetic /= volume

direct = {
    "sigc": [contact[k, k] for k in range(3)], "sigc_offdiag_max": float(np.abs(contact - np.diag(np.diag(contact))).max()),
    "sigk": [kinetic[k, k] for k in range(3)],
    "T": sum_mu2 / (3.0 * sum_m), "E_el": e_el / volume,
    "fabric_trace_yade": float(np.trace(measure.np3(utils.fabricTensor()[0]))),
    "chi": list(np.diag(fabric / np.linalg.norm(fabric))) if n_contacts else None,
    "Z": 2.0 * n_contacts / len(O.bodies), "e": volume / spec.v_solid - 1.0,
    "velGrad_norm": float(np.linalg.norm(vg)),
}
with open(out, "w") as f:
    json.dump({"row": r, "direct": direct}, f, indent=1)

"""Profiles of the fluctuating kinetic energy across the cell of saved YADE states
(pipeline/localisation.py): `yade -n -j1 -x dem/tools/localisation.py STATE.yade.gz ...`.

Prints, per state, the cell's velocity gradient, the granular temperature T = mean |v'|^2 / 3
and, per family of lattice planes, max/min of the profile and the profile (10 slabs, each slab's
mean |v'|^2 over the whole mean). dem/README.md, "Localisation", says how to read it.
"""
import os
import sys

import numpy as np
from yade import O

ROOT = os.path.join(os.path.dirname(os.path.abspath(sys.argv[0])), "..", "..")  # yade sets __file__ to itself
sys.path.insert(0, ROOT)
from pipeline.localisation import contrast, fluctuating_energy, fluctuation_profiles  # noqa: E402

if len(sys.argv) < 2:
    sys.exit("usage: yade -n -j1 -x dem/tools/localisation.py STATE.yade.gz ...")
for path in sys.argv[1:]:
    if not os.path.isfile(path):
        sys.exit(f"localisation: no such state {path}")
    O.load(path)
    pos = np.array([list(b.state.pos) for b in O.bodies])
    vel = np.array([list(b.state.vel) for b in O.bodies])
    L, H = np.array(O.cell.velGrad), np.array(O.cell.hSize)
    prof = fluctuation_profiles(pos, vel, L, H)
    e2 = fluctuating_energy(pos, vel, L)
    fam, c = contrast(prof)
    print(f"{path}: {len(pos)} spheres, velGrad diag {np.round(np.diag(L), 3).tolist()} 1/s, "
          f"T {e2.mean() / 3:.3g} m^2/s^2; largest contrast {fam}: {c:.2f}")
    for name, p in prof.items():
        print(f"  {name:>4}  max/min {p.max() / p.min():5.2f}  " + " ".join(f"{v:.2f}" for v in p))
sys.exit(0)

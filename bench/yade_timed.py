"""A campaign YADE script, unchanged, under YADE's engine timers, and its path replayed (bench only).

    yade -n -j1 -x bench/yade_timed.py SCRIPT SPEC.json OUT.json

Runs SCRIPT (dem/yade_scripts/triaxial.py with SPEC["bench"] set: its own timed bench run) in
this __main__, where its PyRunner commands find their functions, with O.timingEnabled. The
servo acts on YADE only through O.cell.velGrad = measure.velgrad_from_rates(...): each value is
recorded, and the run is then replayed from the same start state with a PyRunner that only sets
the recorded velGrad, so the contact law is timed on the same path without the servo's Python.
Writes to OUT.json: engines and replay_engines ([[name, ms per step], ...] over
SPEC["bench"]["steps"] steps), same_path (the replay ended in the same cell and positions) and
the interactions (real ones) at the end.
The script's bytes (and so the campaign's inputs_hash) stay as the campaign ran them.
"""
import json
import os
import sys

from yade import O, PyRunner

script, spec_path, out = sys.argv[1:4]
with open(spec_path) as f:
    spec = json.load(f)
steps = spec["bench"]["steps"]
sys.argv = [script, spec_path]
sys.path.insert(0, os.path.dirname(os.path.abspath(script)))
import common  # noqa: E402
import measure  # noqa: E402

PATH = []
_velgrad = measure.velgrad_from_rates


def _recorded(rates):
    PATH.append(_velgrad(rates))
    return PATH[-1]


def _replay():
    O.cell.velGrad = PATH[REPLAYED[0]]
    REPLAYED[0] += 1


def _timers():
    return [[type(e).__name__, e.execTime / 1e6 / steps] for e in O.engines]


def _end():
    return O.cell.hSize, [b.state.pos for b in O.bodies]


measure.velgrad_from_rates = _recorded
O.timingEnabled = True
namespace = vars(sys.modules["__main__"])
namespace["__file__"] = script
with open(script) as f:
    exec(compile(f.read(), script, "exec"), namespace)
engines, end = _timers(), _end()
if len(PATH) != steps:
    raise SystemExit(f"yade_timed: the servo set velGrad {len(PATH)} times in {steps} steps")
REPLAYED = [0]
O.load(spec["start"])
common.build_engines(0.0, [PyRunner(command="_replay()", iterPeriod=1)])
O.run(steps, True)
result = {"engines": engines, "replay_engines": _timers(), "same_path": _end() == end,
          "interactions": len(O.interactions), "real": sum(1 for i in O.interactions if i.isReal)}
tmp = out + ".tmp"
with open(tmp, "w") as f:
    json.dump(result, f)
os.replace(tmp, out)

"""DEM speed: steps/s of one heating test with and without the Python servo + measurements,
the overhead, and the projected wall time of a preset's campaign on 2 cores.

    .venv/bin/python bench/bench_dem.py [--preset paper] [--test H_0-10_1] [--steps 3000]

Run from the repository root (or any working directory with work/dem/P/specimens/): the
specimen of the test is prepared first if missing (`phasebench dem specimen`). Both runs start
from the same specimen and shear it for the same number of steps: the servo run exactly as a
campaign stage (servo every step, a row every output_dJe), the baseline with the same engines
and a fixed isochoric velGrad at the test's Je_dot_f, no Python in the loop.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pipeline import dem_run  # noqa: E402
from pipeline.campaign import Cooling, load_campaign  # noqa: E402


def timed(campaign, preset, test, steps, python, lay):
    spec = dem_run.stage_spec(campaign, preset, test, lay)
    run = lay.work / "bench" / ("servo" if python else "baseline")
    spec["out"] = {"raw": str(run / "raw.csv"), "meta": str(run / "meta.json"),
                   "end": str(run / "end.yade.gz"), "checkpoints": str(run / "checkpoints")}
    spec["bench"] = {"steps": steps, "python": python}
    dem_run.run_yade("triaxial.py", spec, lay.spec("bench", f"{test}_{python}"), f"bench {test} python={python}")
    return json.loads((run / "meta.json").read_text())["bench"]


def campaign_steps(campaign, dt):
    """Upper bound of the steps of every test (heating to Je_end, cooling ramp + rest)."""
    total = {}
    for name, t in campaign.tests.items():
        duration = t.t1 + t.rest_time if isinstance(t, Cooling) else t.t1 + t.Je_end / t.Je_dot_f
        total[name] = duration / dt
    return total


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--test", default="H_0-10_1")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--campaign", default=None)
    a = ap.parse_args(argv)
    campaign = load_campaign(a.campaign)
    lay = dem_run.Layout(a.preset)
    test = campaign.test(a.test)
    dem_run.make_specimen(campaign, a.preset, test.specimen.name, lay, False)
    base = timed(campaign, a.preset, a.test, a.steps, False, lay)
    serv = timed(campaign, a.preset, a.test, a.steps, True, lay)
    overhead = base["steps_per_s"] / serv["steps_per_s"] - 1.0
    spec_meta = json.loads(lay.specimen(test.specimen.name, "json").read_text())
    steps = campaign_steps(campaign, spec_meta["dt"])
    spec_steps = sum(spec_meta["steps"].values())
    n_specimens = len({t.specimen.name for t in campaign.tests.values()})
    total = sum(steps.values()) + n_specimens * spec_steps
    hours = total / serv["steps_per_s"] / 2 / 3600
    print(f"preset {a.preset}: {serv['n_particles']} spheres, test {a.test}, {a.steps} steps each")
    print(f"  baseline (no Python)      {base['steps_per_s']:8.1f} steps/s   (Z at end {base['Z_end']:.2f})")
    print(f"  servo every step + rows   {serv['steps_per_s']:8.1f} steps/s   ({serv['rows']} rows; Z {serv['Z_end']:.2f})")
    print(f"  overhead                  {100 * overhead:8.1f} %   (limit 15% at 5000 spheres)")
    print(f"  campaign: {len(steps)} tests, {sum(steps.values()):.3g} test steps (upper bound: heating to Je_end) "
          f"+ {n_specimens} specimens x {spec_steps:.3g} steps")
    print(f"  projected wall time on 2 cores: {hours:.1f} h (at the servo rate; perfect packing of jobs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

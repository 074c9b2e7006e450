"""DEM speed: steps/s of one heating test with and without the Python servo + measurements,
the overhead, and the projected wall time of a preset's campaign on 2 cores.

    .venv/bin/python bench/bench_dem.py [--preset paper] [--test H_0-10_1] [--steps 3000]

Run from the repository root (or any working directory with work/dem/P/specimens/): the
specimen of the test is taken from work/, else the committed one (data/dem/P/specimens/), else
prepared (`phasebench dem specimen`). One run of
`steps` steps from the specimen, exactly as a campaign stage (servo every step, a row every
output_dJe), with the time spent in Python (servo, rows) measured inside it: the rate
without Python is steps / (wall - Python time), on the same trajectory. (A separate run with a
fixed velGrad is no baseline: without the servo the loose specimen liquefies and gets cheap.)
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from constitutive.params import atomic_output  # noqa: E402
from pipeline import dem_run  # noqa: E402
from pipeline.campaign import Cooling, load_campaign  # noqa: E402
from pipeline.dem_engine import stage2_key  # noqa: E402


def timed(campaign, preset, test, steps, lay):
    spec = dem_run.stage_spec(campaign, preset, test, lay)
    run = lay.work / "bench" / test
    spec["out"] = {"raw": str(run / "raw.csv"), "meta": str(run / "meta.json"),
                   "end": str(run / "end.yade.gz"), "checkpoints": str(run / "checkpoints")}
    spec["bench"] = {"steps": steps}
    dem_run.run_yade("triaxial.py", spec, lay.spec("bench", test), f"bench {test}")
    return json.loads((run / "meta.json").read_text())["bench"]


def use_committed_specimen(lay, name):
    """On a fresh clone, time the committed specimen (data/dem/P/specimens/, the one the committed
    tables started from) instead of preparing one for an hour: copied into work/ as
    data/dem/P/specimens/README.md says, so `make dem` keeps it too."""
    committed = lay.root / "data" / "dem" / lay.preset / "specimens"
    if all(lay.specimen(name, x).exists() for x in dem_run.SPECIMEN_EXTS):
        return
    if not all((committed / f"{name}.{x}").exists() for x in dem_run.SPECIMEN_EXTS):
        return
    for x in dem_run.SPECIMEN_EXTS:
        with open(committed / f"{name}.{x}", "rb") as src:
            atomic_output(lay.specimen(name, x), lambda dst: shutil.copyfileobj(src, dst))
    print(f"specimen {name} ({lay.preset}): the committed one, copied from {committed}", file=sys.stderr)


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
    use_committed_specimen(lay, test.specimen.name)
    dem_run.make_specimen(campaign, a.preset, test.specimen.name, lay, False)
    b = timed(campaign, a.preset, a.test, a.steps, lay)
    spec_meta = json.loads(lay.specimen(test.specimen.name, "json").read_text())
    steps = campaign_steps(campaign, spec_meta["dt"])
    stage2_steps = sum(v for k, v in spec_meta["steps"].items() if k.startswith("II") and not k.startswith("III"))
    stage3_steps = sum(spec_meta["steps"].values()) - stage2_steps
    names = {t.specimen.name for t in campaign.tests.values() if not isinstance(t, Cooling)}
    n_specimens = len(names)
    n_stage2 = len({stage2_key(campaign, a.preset, n) for n in names})  # shared stages I-II
    total = sum(steps.values()) + n_stage2 * stage2_steps + n_specimens * stage3_steps
    hours = total / b["steps_per_s"] / 2 / 3600
    row_ms = 1e3 * b["rows_s"] / max(b["rows"], 1)
    print(f"preset {a.preset}: {b['n_particles']} spheres, test {a.test}, {a.steps} steps "
          f"(J_e {b['J_e_end']:.4f}, Z at end {b['Z_end']:.2f})")
    print(f"  without Python            {b['steps_per_s_without_python']:8.1f} steps/s")
    print(f"  servo every step + rows   {b['steps_per_s']:8.1f} steps/s")
    print(f"  overhead                  {100 * b['overhead']:8.1f} %  (servo {b['servo_s']:.2f} s, "
          f"{b['rows']} rows x {row_ms:.1f} ms; limit 15% at 5000 spheres)")
    print(f"  campaign: {len(steps)} tests, {sum(steps.values()):.3g} test steps (upper bound: heating to Je_end) "
          f"+ {n_specimens} specimens ({n_stage2} stage I-II of {stage2_steps:.3g} steps, shared; "
          f"stage III {stage3_steps:.3g} steps each)")
    print(f"  projected wall time on 2 cores: {hours:.1f} h (at the servo rate; perfect packing of jobs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

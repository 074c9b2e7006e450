"""DEM speed: steps/s of the contact law alone, under YADE's PeriTriaxController and in one
heating test with the Python servo + measurements; the overheads, and the projected wall time of
a preset's campaign on 2 cores.

    .venv/bin/python bench/bench_dem.py [--preset paper] [--test H_0-10_1] [--steps 3000] [--state FILE]

--state FILE: time that saved packing instead of the preset's specimen, its spheres given the
project's contact law (bench/yade_steps.py "convert"): a stand-in while the preset has no
specimen made with the present law.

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
import dataclasses
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH.parent))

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


def yade_steps(campaign, mode, state, steps, lay, **extra):
    """bench/yade_steps.py in `mode` on `state`; its JSON result."""
    run = lay.work / "bench"
    spec = dict(micro=dataclasses.asdict(campaign.micro), dem=dataclasses.asdict(campaign.dem), state=str(state),
                mode=mode, steps=steps, out=str(run / f"{mode}.json"), **extra)
    path = lay.spec("bench", mode)
    path.parent.mkdir(parents=True, exist_ok=True)
    run.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(spec))
    p = subprocess.run([dem_run.yade_executable(), "-n", "-j1", "-x", str(BENCH / "yade_steps.py"), str(path)],
                       capture_output=True, text=True, env=dict(os.environ, OMP_NUM_THREADS="1"))
    if p.returncode != 0:
        raise SystemExit(f"bench_dem: yade_steps.py {mode} failed: {(p.stderr or p.stdout).strip().splitlines()[-1]}")
    return json.loads((run / f"{mode}.json").read_text())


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
    ap.add_argument("--state", default=None, help="a saved packing to time instead of the preset's specimen")
    a = ap.parse_args(argv)
    campaign = load_campaign(a.campaign)
    lay = dem_run.Layout(a.preset)
    test = campaign.test(a.test)
    if a.state:   # a layout of its own under work/dem/P/bench/: never taken for the campaign's specimen
        state = Path(a.state).resolve()
        lay = dem_run.Layout(a.preset, root=lay.work / "bench" / "stand-in")
        name = test.specimen.name
        lay.specimen(name, "json").parent.mkdir(parents=True, exist_ok=True)
        for x in ("json", "spherepack.txt"):
            shutil.copyfile(state.with_name(state.name.replace("yade.gz", x)), lay.specimen(name, x))
        start = lay.specimen(name, "yade.gz")
        yade_steps(campaign, "convert", state, 0, lay, out_state=str(start.resolve()))
        spec_meta = json.loads(lay.specimen(name, "json").read_text())
    else:
        use_committed_specimen(lay, test.specimen.name)
        dem_run.make_specimen(campaign, a.preset, test.specimen.name, lay, False)
        start = lay.specimen(test.specimen.name, "yade.gz")
        spec_meta = json.loads(lay.specimen(test.specimen.name, "json").read_text())
    bare = yade_steps(campaign, "bare", start, a.steps, lay)
    triax = yade_steps(campaign, "peritriax", start, a.steps, lay, rate_x=test.Je_dot_f * (2.0 / 3.0) ** 0.5,
                       I1=test.I1)
    b = timed(campaign, a.preset, a.test, a.steps, lay)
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
    print(f"  the law alone (at rest)   {bare['steps_per_s']:8.1f} steps/s")
    print(f"  PeriTriaxController       {triax['steps_per_s']:8.1f} steps/s  (stress in C++ every step)")
    print(f"  without Python            {b['steps_per_s_without_python']:8.1f} steps/s  "
          "(this test, Python time taken out)")
    print(f"  servo every step + rows   {b['steps_per_s']:8.1f} steps/s")
    print(f"  overhead                  {100 * b['overhead']:8.1f} %  (servo {b['servo_s']:.2f} s, "
          f"{b['rows']} rows x {row_ms:.1f} ms)")
    print(f"  over PeriTriaxController  {100 * (triax['steps_per_s'] / b['steps_per_s'] - 1):8.1f} %  (target 5%)")
    print(f"  campaign: {len(steps)} tests, {sum(steps.values()):.3g} test steps (upper bound: heating to Je_end) "
          f"+ {n_specimens} specimens ({n_stage2} stage I-II of {stage2_steps:.3g} steps, shared; "
          f"stage III {stage3_steps:.3g} steps each)")
    print(f"  projected wall time on 2 cores: {hours:.1f} h (at the servo rate; perfect packing of jobs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

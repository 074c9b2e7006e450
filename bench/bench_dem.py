"""DEM speed: steps/s of the contact law alone, under YADE's PeriTriaxController and in one
heating test with the Python servo + measurements; the overheads, and the projected wall time of
a preset's campaign on 2 cores.

    .venv/bin/python bench/bench_dem.py [--preset paper] [--test H_0-10_1] [--steps 3000]
                                        [--rounds 3] [--state FILE]

--state FILE: time that saved packing instead of the preset's specimen, its spheres given the
project's contact law (bench/yade_steps.py "convert"): a stand-in while the preset has no
specimen made with the present law.

Run from the repository root (or any working directory with work/dem/P/specimens/): the
specimen of the test is taken from work/, else the committed one (data/dem/P/specimens/), else
prepared (`phasebench dem specimen`). The servo run is `steps` steps from the specimen, exactly
as a campaign stage (the campaign's triaxial.py, unchanged: servo every step, a row every
output_dJe).

Every run is timed by YADE's engine timers. The overhead of a setup is its controller's time
(PeriTriaxController, or the PyRunner that holds the servo and the rows) over the time of the
other engines (the contact law, collider, integrator) in the same run; "over
PeriTriaxController" compares (1 + overhead) of the two. The servo's path is then replayed
from the same start (its recorded velGrad, bit for bit the same path) without the servo: the
other engines' time there against the servo run's is what the servo's Python costs the contact
law indirectly (caches). On this machine the speed of one run
against the next drifts by up to +-30% (the same run, at rest, gave 144-197 steps/s), so
steps/s of separate runs cannot resolve 5%; a ratio inside one run can. The setups run in
`rounds` interleaved rounds; the figures are medians, with the range over the rounds.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parent
sys.path.insert(0, str(BENCH.parent))

from constitutive.params import atomic_output  # noqa: E402
from pipeline import dem_run  # noqa: E402
from pipeline.campaign import Cooling, load_campaign  # noqa: E402
from pipeline.dem_engine import stage2_key  # noqa: E402


def yade(what, *args):
    """yade -n -j1 -x ARGS (one core), its output captured; SystemExit with its last line on failure."""
    p = subprocess.run([dem_run.yade_executable(), "-n", "-j1", "-x", *map(str, args)],
                       capture_output=True, text=True, env=dict(os.environ, OMP_NUM_THREADS="1"))
    if p.returncode != 0:
        raise SystemExit(f"bench_dem: {what} failed: {(p.stderr or p.stdout).strip().splitlines()[-1]}")


def timed(campaign, preset, test, steps, lay):
    """The campaign's triaxial.py in its bench mode, under the engine timers, then its path
    replayed without the servo (bench/yade_timed.py): its meta's bench record, with `engines`
    and `replay_engines` [[name, ms per step], ...]."""
    spec = dem_run.stage_spec(campaign, preset, test, lay)
    run = lay.work / "bench" / test
    spec["out"] = {"raw": str(run / "raw.csv"), "meta": str(run / "meta.json"),
                   "end": str(run / "end.yade.gz"), "checkpoints": str(run / "checkpoints")}
    spec["bench"] = {"steps": steps}
    path = lay.spec("bench", test)
    path.parent.mkdir(parents=True, exist_ok=True)
    run.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(spec, indent=1, sort_keys=True) + "\n")
    yade(f"triaxial.py {test}", BENCH / "yade_timed.py", dem_run.SCRIPTS / "triaxial.py", path, run / "engines.json")
    b = json.loads((run / "meta.json").read_text())["bench"]
    b.update(json.loads((run / "engines.json").read_text()))
    if not b["same_path"]:
        raise SystemExit(f"bench_dem: the replay of {test}'s velGrad left its path: the servo acts on YADE "
                         "otherwise than through measure.velgrad_from_rates (bench/yade_timed.py)")
    return b


def yade_steps(campaign, mode, state, steps, lay, **extra):
    """bench/yade_steps.py in `mode` on `state`; its JSON result."""
    run = lay.work / "bench"
    spec = dict(micro=dataclasses.asdict(campaign.micro), dem=dataclasses.asdict(campaign.dem), state=str(state),
                mode=mode, steps=steps, out=str(run / f"{mode}.json"), **extra)
    path = lay.spec("bench", mode)
    path.parent.mkdir(parents=True, exist_ok=True)
    run.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(spec))
    yade(f"yade_steps.py {mode}", BENCH / "yade_steps.py", path)
    return json.loads((run / f"{mode}.json").read_text())


def split(engines, controller):
    """(controller, the other engines) [ms per step] of one run's engine timers."""
    own = sum(ms for name, ms in engines if name == controller)
    return own, sum(ms for name, ms in engines if name != controller)


def spread(values, fmt):
    """'median (min-max)' of one figure over the rounds."""
    v = sorted(values)
    return f"{fmt % statistics.median(v)} ({fmt % v[0]}-{fmt % v[-1]})"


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
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds of the three setups")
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
    if a.rounds < 1 or a.steps < 1:
        raise SystemExit("bench_dem: --rounds and --steps must be at least 1")
    runs = {"bare": [], "triax": [], "servo": []}
    for _ in range(a.rounds):
        runs["bare"].append(yade_steps(campaign, "bare", start, a.steps, lay))
        runs["triax"].append(yade_steps(campaign, "peritriax", start, a.steps, lay,
                                        rate_x=test.Je_dot_f * (2.0 / 3.0) ** 0.5, I1=test.I1))
        runs["servo"].append(timed(campaign, a.preset, a.test, a.steps, lay))
    triax = [split(r["engines"], "PeriTriaxController") for r in runs["triax"]]
    servo = [split(r["engines"], "PyRunner") for r in runs["servo"]]
    replay = [split(r["replay_engines"], "PyRunner") for r in runs["servo"]]
    slowdown = [100 * (s_[1] / r[1] - 1) for s_, r in zip(servo, replay)]
    over_triax = [(1 + s_c / s_l) / (1 + t_c / t_l) - 1 for (s_c, s_l), (t_c, t_l) in zip(servo, triax)]
    b = runs["servo"][-1]
    servo_rate = statistics.median(r["steps_per_s"] for r in runs["servo"])
    steps = campaign_steps(campaign, spec_meta["dt"])
    stage2_steps = sum(v for k, v in spec_meta["steps"].items() if k.startswith("II") and not k.startswith("III"))
    stage3_steps = sum(spec_meta["steps"].values()) - stage2_steps
    names = {t.specimen.name for t in campaign.tests.values() if not isinstance(t, Cooling)}
    n_specimens = len(names)
    n_stage2 = len({stage2_key(campaign, a.preset, n) for n in names})  # shared stages I-II
    total = sum(steps.values()) + n_stage2 * stage2_steps + n_specimens * stage3_steps
    hours = total / servo_rate / 2 / 3600
    row_ms = 1e3 * b["rows_s"] / max(b["rows"], 1)
    rate = {k: [r["steps_per_s"] for r in v] for k, v in runs.items()}
    print(f"preset {a.preset}: {b['n_particles']} spheres, test {a.test}, {a.steps} steps, {a.rounds} rounds "
          f"(J_e {b['J_e_end']:.4f}, Z at end {b['Z_end']:.2f}); median (min-max) over the rounds")
    print(f"  the law alone (at rest)   {spread(rate['bare'], '%.1f')} steps/s")
    print(f"  PeriTriaxController       {spread(rate['triax'], '%.1f')} steps/s; controller "
          f"{spread([c for c, _ in triax], '%.2f')} ms/step over the other engines' "
          f"{spread([o for _, o in triax], '%.2f')} ms/step: "
          f"{spread([100 * c / o for c, o in triax], '%.1f')} %")
    print(f"  servo every step + rows   {spread(rate['servo'], '%.1f')} steps/s; PyRunner "
          f"{spread([c for c, _ in servo], '%.2f')} ms/step over the other engines' "
          f"{spread([o for _, o in servo], '%.2f')} ms/step: "
          f"{spread([100 * c / o for c, o in servo], '%.1f')} %")
    print(f"  the same path, replayed   the other engines {spread([o for _, o in replay], '%.2f')} ms/step "
          f"(the recorded velGrad set by a PyRunner of {spread([c for c, _ in replay], '%.2f')} ms/step): "
          f"the servo's Python slows them by {spread(slowdown, '%.1f')} %")
    print(f"    of which, timed in Python: servo {1e3 * b['servo_s'] / a.steps:.2f} ms/step, "
          f"{b['rows']} rows x {row_ms:.1f} ms (last round)")
    t = runs["triax"][-1]
    sig = ", ".join("%.1f" % (-x / 1e3) for x in t["stress_end"])
    print(f"    paths (last round): PeriTriaxController ends at sigma {sig} kPa (goal: y, z at "
          f"{test.I1 / 3e3:.1f}), {t['interactions']} interactions ({t['real']} real); "
          f"the servo's run {b['interactions']} ({b['real']} real)")
    print(f"  over PeriTriaxController  {spread([100 * x for x in over_triax], '%.1f')} %  (target 5%; "
          "engine timers, each run against its own law)")
    print(f"    from steps/s of separate runs: "
          f"{spread([100 * (t / s_ - 1) for t, s_ in zip(rate['triax'], rate['servo'])], '%.1f')} % "
          "(the machine's drift between runs; not the figure to read)")
    print(f"  campaign: {len(steps)} tests, {sum(steps.values()):.3g} test steps (upper bound: heating to Je_end) "
          f"+ {n_specimens} specimens ({n_stage2} stage I-II of {stage2_steps:.3g} steps, shared; "
          f"stage III {stage3_steps:.3g} steps each)")
    print(f"  projected wall time on 2 cores: {hours:.1f} h (at the median servo rate; perfect packing of jobs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

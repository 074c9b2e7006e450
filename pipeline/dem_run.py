"""`phasebench dem run|specimen|stage`: YADE runs of Appendix A, driven from campaign.toml.

  phasebench dem specimen NAME --preset P   -> work/dem/P/specimens/NAME.{yade.gz,spherepack.txt,json}
  phasebench dem stage TEST --preset P      -> work/dem/P/runs/TEST/{raw.csv,meta.json,end.yade.gz}
                                               (checkpoints in work/dem/P/runs/TEST/checkpoints/)
  phasebench dem run TEST --preset P        -> what is missing of (specimen, source test, test),
                                               then data/dem/P/TEST.csv + .json

Paths are relative to the working directory. Each run writes a JSON spec (work/dem/P/specs/)
and calls `yade -n -j1 -x dem/yade_scripts/SCRIPT.py SPEC`; its PHASEBENCH progress lines
become a progress bar on a terminal, or pass through to the log otherwise.
"""
from __future__ import annotations

import collections
import dataclasses
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

from pipeline.campaign import Campaign, Cooling, Heating, load_campaign
from pipeline.dem_engine import (
    SPECIMEN_EXTS,
    committed_end_state,
    committed_specimen,
    inputs_hash,
    run_inputs,
    seed_stage2,
    stage2_key,
)
from pipeline.errors import UserError

ROOT = Path(__file__).resolve().parent.parent
SCRIPTS = ROOT / "dem" / "yade_scripts"
PROGRESS = "PHASEBENCH "


@dataclasses.dataclass(frozen=True)
class Layout:
    """Where the files of one preset live (relative to the working directory)."""

    preset: str
    root: Path = Path(".")

    @property
    def work(self) -> Path:
        return self.root / "work" / "dem" / self.preset

    def specimen(self, name: str, ext: str) -> Path:
        return self.work / "specimens" / f"{name}.{ext}"

    def run_dir(self, test: str) -> Path:
        return self.work / "runs" / test

    def spec(self, kind: str, name: str) -> Path:
        return self.work / "specs" / f"{kind}_{name}.json"

    @property
    def data(self) -> Path:
        return self.root / "data" / "dem" / self.preset

    def table(self, test: str) -> Path:
        return self.data / f"{test}.csv"


STAGE_OUTPUTS = ("raw.csv", "meta.json", "end.yade.gz")


# ---------------------------------------------------------------- specs
def steady_criterion() -> dict:
    """The post-processing's steady criterion, so that a run stops when it would be found steady."""
    from pipeline.postprocess import SteadyCriterion
    return dataclasses.asdict(SteadyCriterion())


def specimen_spec(campaign: Campaign, preset: str, name: str, lay: Layout) -> dict:
    if name not in campaign.specimens:
        raise UserError(f"unknown specimen {name!r} in {campaign.path}; known: {', '.join(campaign.specimens)}")
    p, s = campaign.preset(preset), campaign.specimens[name]
    return {
        "name": name, "preset": preset, "n_particles": p.n_particles, "seed": p.seed,
        "micro": dataclasses.asdict(campaign.micro), "dem": dataclasses.asdict(campaign.dem),
        "specimen": {k: v for k, v in dataclasses.asdict(s).items() if k != "name"},
        "stage2": str(lay.work / "specimens" / "stage2" / f"{stage2_key(campaign, preset, name)}.yade.gz"),
        "out": {"state": str(lay.specimen(name, "yade.gz")),
                "spherepack": str(lay.specimen(name, "spherepack.txt")),
                "meta": str(lay.specimen(name, "json"))},
    }


def program(test, preset) -> dict:
    """The loading program of a test (Eqs. 37, 38) as plain data for triaxial.py."""
    common = {"lode_deg": test.lode_deg, "control": test.control, "I1": test.I1}
    if isinstance(test, Heating):
        return dict(common, Je_dot_f=test.Je_dot_f, accel=test.accel,
                    Je_end=test.Je_end * preset.Je_end_scale, Je_end_scale=preset.Je_end_scale,
                    Je_max=None if test.Je_max is None else test.Je_max * preset.Je_end_scale,
                    stop_when_steady=test.stop_when_steady)
    return dict(common, Je_dot_0=test.Je_dot_0, decel=test.decel, rest_time=test.rest_time)


def cooling_start(campaign: Campaign, preset: str, test: Cooling, lay: Layout) -> Path:
    """The state a cooling test starts from: its heating test's committed end state
    (data/dem/P/end_states/, dem_engine.committed_end_state) if that was made with the present
    inputs, else the heating run's own end.yade.gz in work/."""
    src = test.source.name
    committed = committed_end_state(lay.data, src, inputs_hash(run_inputs(campaign, preset, test=src)))
    return committed if committed is not None else lay.run_dir(src) / "end.yade.gz"


def specimen_start(campaign: Campaign, preset: str, name: str, lay: Layout) -> Path:
    """The state a heating test starts from: specimen `name` committed in data/dem/P/specimens/
    (dem_engine.committed_specimen) if made with the present inputs, else the one in work/."""
    committed = committed_specimen(lay.data, name, inputs_hash(run_inputs(campaign, preset, specimen=name)))
    return committed["yade.gz"] if committed is not None else lay.specimen(name, "yade.gz")


def stage_spec(campaign: Campaign, preset: str, name: str, lay: Layout) -> dict:
    test = campaign.test(name)
    p = campaign.preset(preset)
    if isinstance(test, Cooling):
        start = cooling_start(campaign, preset, test, lay)
        if not start.exists():
            raise UserError(f"{start}: missing end state of {test.source.name} (the source of {name}); "
                            f"run `phasebench dem stage {test.source.name} --preset {preset}` first")
    else:
        start = specimen_start(campaign, preset, test.specimen.name, lay)
        if not start.exists():
            raise UserError(f"{start}: missing specimen {test.specimen.name!r}; run "
                            f"`phasebench dem specimen {test.specimen.name} --preset {preset}` first")
    run = lay.run_dir(name)
    return {
        "test": name, "preset": preset, "kind": test.kind, "seed": p.seed,
        "specimen": test.specimen.name, "micro": dataclasses.asdict(campaign.micro),
        "dem": dict(dataclasses.asdict(campaign.dem), **test.dem_overrides()), "program": program(test, p),
        "steady": steady_criterion(), "start": str(start),
        "out": {"raw": str(run / "raw.csv"), "meta": str(run / "meta.json"),
                "end": str(run / "end.yade.gz"), "checkpoints": str(run / "checkpoints")},
    }


# ---------------------------------------------------------------- running YADE
def yade_executable() -> str:
    exe = shutil.which("yade")
    if exe is None:
        raise UserError("yade: not found on PATH (Debian package `yade`; `make setup` installs it)")
    return exe


def run_yade(script: str, spec: dict, spec_path: Path, label: str) -> None:
    """Write the spec, run YADE on it (-j1), show progress; UserError with the last lines on failure."""
    spec_path.parent.mkdir(parents=True, exist_ok=True)
    spec_path.write_text(json.dumps(spec, indent=1, sort_keys=True) + "\n")
    cmd = [yade_executable(), "-n", "-j1", "-x", str(SCRIPTS / script), str(spec_path)]
    tail = collections.deque(maxlen=30)
    bar = _progress_bar(label)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            bufsize=1, env=dict(os.environ, OMP_NUM_THREADS="1"))
    try:
        for line in proc.stdout:
            if line.startswith(PROGRESS):
                _show(bar, json.loads(line[len(PROGRESS):]), line)
            else:
                tail.append(line.rstrip())
        rc = proc.wait()
    except BaseException:
        proc.kill()
        proc.wait()
        raise
    finally:
        if bar is not None:
            bar.close()
    if rc != 0:
        errors = [t for t in tail if t.strip()]
        sys.stderr.write("\n".join(errors[-15:]) + "\n")
        raise UserError(f"yade {script} {spec_path} failed (exit {rc}): {errors[-1] if errors else ''}")


def _progress_bar(label):
    if not sys.stderr.isatty():
        return None
    from tqdm import tqdm
    return tqdm(total=1.0, desc=label, file=sys.stderr, bar_format="{desc} {percentage:3.0f}%|{bar}| {postfix}")


def _show(bar, info: dict, line: str) -> None:
    """Progress: a bar on a terminal (fraction, steps, J_e, time left), the raw line in a log."""
    if bar is None:
        sys.stdout.write(line)
        sys.stdout.flush()
        return
    frac = info.get("frac")
    if frac is not None:
        bar.n = frac
        wall = info.get("wall", 0.0)
        left = wall * (1.0 - frac) / frac if frac > 0 else float("nan")
        bar.set_postfix_str(f"step {info.get('step', '')} J_e {info.get('J_e', 0.0):.3f} "
                            f"left {left / 60:.1f} min", refresh=True)
    else:
        bar.set_postfix_str(f"{info.get('stage', '')} step {info.get('step', '')} "
                            f"I1 {info.get('I1', 0.0) / 1e3:.1f} kPa e {info.get('e', 0.0):.3f}", refresh=True)


# ---------------------------------------------------------------- commands
def make_specimen(campaign: Campaign, preset: str, name: str, lay: Layout, force: bool) -> None:
    spec = specimen_spec(campaign, preset, name, lay)
    if not force and all(lay.specimen(name, x).exists() for x in SPECIMEN_EXTS):
        print(f"specimen {name} ({preset}): up to date", file=sys.stderr)
        return
    if not force and specimen_start(campaign, preset, name, lay) != lay.specimen(name, "yade.gz"):
        print(f"specimen {name} ({preset}): committed in {lay.data / 'specimens'}, current", file=sys.stderr)
        return
    for copied in seed_stage2(lay.data, lay.work / "specimens", stage2_key(campaign, preset, name)):
        print(f"specimen {name} ({preset}): starts from the committed {copied.name}", file=sys.stderr)
    for x in SPECIMEN_EXTS:
        lay.specimen(name, x).unlink(missing_ok=True)
    if force:   # stages III-rest from the start (the shared stage I-II state is kept)
        for ckpt in lay.specimen(name, "yade.gz").parent.glob(f"{name}.*.partial.yade.gz"):
            ckpt.unlink()
    run_yade("prepare.py", spec, lay.spec("specimen", name), f"specimen {name} ({preset})")


def run_stage(campaign: Campaign, preset: str, name: str, lay: Layout, force: bool) -> None:
    spec = stage_spec(campaign, preset, name, lay)
    run = lay.run_dir(name)
    if not force and all((run / x).exists() for x in STAGE_OUTPUTS):
        print(f"test {name} ({preset}): up to date", file=sys.stderr)
        return
    for x in STAGE_OUTPUTS:
        (run / x).unlink(missing_ok=True)
    if force:
        shutil.rmtree(run / "checkpoints", ignore_errors=True)
    run_yade("triaxial.py", spec, lay.spec("test", name), f"{name} ({preset})")


def run_all(campaign: Campaign, preset: str, name: str, lay: Layout, force: bool) -> Path:
    """Specimen, source test and test, each only if missing (the test itself again if force)."""
    test = campaign.test(name)
    campaign.preset(preset)
    chain = [test.source, test] if isinstance(test, Cooling) else [test]
    make_specimen(campaign, preset, chain[0].specimen.name, lay, False)
    for t in chain:
        run_stage(campaign, preset, t.name, lay, force and t is test)
    from pipeline.postprocess import finalize
    out = lay.table(name)
    finalize(lay.run_dir(name), out, test=name, preset=preset, campaign=campaign)
    print(f"wrote {out}", file=sys.stderr)
    return out


LAWCHECK_DIR = ROOT / "data" / "dem" / "lawcheck"
LAWS = ("project", "ViscElMat")


def lawcheck(campaign: Campaign, law: str, out: Path) -> dict:
    """dem/yade_scripts/lawcheck.py for `law` ("project": common's material and engines, or
    "ViscElMat", the control): two-sphere periodic invariance and binary restitution, written
    to out (JSON) and returned."""
    if law not in LAWS:
        raise UserError(f"lawcheck: unknown law {law!r}; allowed: {', '.join(LAWS)}")
    out.parent.mkdir(parents=True, exist_ok=True)
    spec = out.with_name(out.stem + ".spec.json")
    spec.write_text(json.dumps({"micro": dataclasses.asdict(campaign.micro), "dem": dataclasses.asdict(campaign.dem),
                                "law": law}, indent=1, sort_keys=True) + "\n")
    try:
        p = subprocess.run([yade_executable(), "-n", "-j1", "-x", str(SCRIPTS / "lawcheck.py"), str(spec), str(out)],
                           capture_output=True, text=True, timeout=600, env=dict(os.environ, OMP_NUM_THREADS="1"))
    finally:
        spec.unlink(missing_ok=True)
    if p.returncode != 0:
        last = (p.stderr or p.stdout).strip().splitlines()[-1:]
        raise UserError(f"lawcheck {law}: YADE failed ({p.returncode}): {last}")
    return json.loads(out.read_text())


def main(args) -> int:
    campaign = load_campaign(getattr(args, "campaign", None))
    if args.dem_command == "lawcheck":
        out = Path(args.out) if args.out else LAWCHECK_DIR
        for law in LAWS:
            r = lawcheck(campaign, law, out / f"{law}.json")
            print(f"{law}: mismatch {r['invariance']['mismatch']:.2e}, restitution inside "
                  f"{r['collision']['inside']:.4f}, across {r['collision']['across']:.4f}", file=sys.stderr)
        return 0
    lay = Layout(args.preset)
    campaign.preset(args.preset)
    if args.dem_command == "specimen":
        make_specimen(campaign, args.preset, args.name, lay, args.force)
    elif args.dem_command == "stage":
        run_stage(campaign, args.preset, args.test, lay, args.force)
    elif args.dem_command == "run":
        run_all(campaign, args.preset, args.test, lay, args.force)
    else:
        raise UserError(f"dem: unknown command {args.dem_command!r}; allowed: run, specimen, stage, lawcheck")
    return 0

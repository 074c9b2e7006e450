"""The `phasebench` command: the front door. Parses, then dispatches to one module per command.

Bad input raises pipeline.errors.UserError (or a ValueError subclass from the parameter and
campaign parsers): printed as one line `phasebench: error: ...`, exit status 2.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys

# One BLAS thread, set before numpy loads: the work is single-threaded small-matrix code (and
# YADE runs beside it), so OpenBLAS's idle threads only spin: ~5% of a model run's CPU
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from constitutive.params import ParamsError  # noqa: E402
from pipeline.errors import UserError  # noqa: E402

# command -> module whose main(args) does the work (imported only when used)
_COMMANDS = {
    "campaign": "pipeline.campaign_cmd",
    "model": "pipeline.model_run",
    "dem": "pipeline.dem_run",
    "calibrate": "pipeline.calibrate.cli",
    "figures": "figures.report",
    "sensitivity": "figures.calibration_uq",  # issue 20 items 3, 4: computed in pipeline.sensitivity /
    "posterior": "figures.calibration_uq",    # pipeline.posterior, drawn there
    "protocols": "figures.protocols",         # issue 20 item 5: pipeline.protocols, metrics of figures.metrics
}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="phasebench", description=__doc__.splitlines()[0])
    p.add_argument("--campaign", default=None, help="campaign file (default: the repository's campaign.toml)")
    sub = p.add_subparsers(dest="command", required=True)

    camp = sub.add_parser("campaign", help="what the campaign holds").add_subparsers(dest="campaign_command",
                                                                                    required=True)
    cl = camp.add_parser("list", help="list the tests (and what a preset would run)")
    cl.add_argument("--preset", default=None)

    model = sub.add_parser("model", help="the continuum model").add_subparsers(dest="model_command", required=True)
    mr = model.add_parser("run", help="run one test with the model")
    mr.add_argument("test")
    mr.add_argument("--params", default=None, help="parameter file (TOML); default: the paper's values")
    mr.add_argument("--out", default=None, help="output table (CSV, with a JSON beside it)")

    dem = sub.add_parser("dem", help="the YADE DEM").add_subparsers(dest="dem_command", required=True)
    dr = dem.add_parser("run", help="run one DEM test and what it needs")
    dr.add_argument("test")
    dr.add_argument("--preset", required=True)
    dr.add_argument("--force", action="store_true", help="rerun even if the output exists")
    ds = dem.add_parser("specimen", help="prepare one specimen (Appendix A.1)")
    ds.add_argument("name")
    ds.add_argument("--preset", required=True)
    ds.add_argument("--force", action="store_true")
    dl = dem.add_parser("lawcheck", help="the contact law on two spheres: periodic invariance, restitution")
    dl.add_argument("--out", default=None, help="folder of the JSON results (default: data/dem/lawcheck)")
    dt = dem.add_parser("stage", help="run one test whose inputs exist (for the Snakefile)")
    dt.add_argument("test")
    dt.add_argument("--preset", required=True)
    dt.add_argument("--force", action="store_true")

    cal = sub.add_parser("calibrate", help="staged calibration on the DEM (Section 4)")
    cal.add_argument("--preset", required=True)
    cal.add_argument("--out", default=None)
    cal.add_argument("--spec", default=None,
                     help="stages, start values and bounds (default: data/calibration/stages.toml)")
    cal.add_argument("--jobs", type=int, default=None, help="model runs in parallel (default: min(2, cores))")
    cal.add_argument("--if-stale", action="store_true",
                     help="do nothing when the calibrated set records the digest of the present inputs, "
                          "or when the DEM tables of the calibration tests are not there yet")

    pro = sub.add_parser("protocols", help="the paper's and the extended calibration protocol, validated on the "
                                           "tests each holds out")
    pro.add_argument("--preset", required=True)
    pro.add_argument("--data", default=None, help="DEM tables (default: data/dem/PRESET); outputs are named after "
                                                  "this folder")
    pro.add_argument("--out", default=None, help="output folder (default: data/calibration)")
    pro.add_argument("--spec", default=None, help="protocol (a) (default: data/calibration/stages.toml)")
    pro.add_argument("--extended-spec", default=None,
                     help="protocol (b) (default: data/calibration/stages_extended.toml)")
    pro.add_argument("--jobs", type=int, default=None, help="model runs in parallel (default: min(2, cores))")

    fig = sub.add_parser("figures", help="every figure and figures/REPORT.md")
    fig.add_argument("--preset", required=True)
    fig.add_argument("--out", default=None)
    fig.add_argument("--data", default=None, help="DEM tables of the preset (default: data/dem/PRESET)")
    fig.add_argument("--calibration", default=None,
                     help="calibrated parameters (default: data/calibration/PRESET.toml)")
    fig.add_argument("--quick", action="store_true", help="smaller model sweeps for Figs. 1 and 19 (tests)")
    fig.add_argument("--if-calibrated", action="store_true",
                     help="without a calibration, only the contact-law figure and a REPORT.md saying what is missing")

    from pipeline.uq_cli import add_parsers  # sensitivity, posterior (issue 20, items 3 and 4)
    add_parsers(sub)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        module = importlib.import_module(_COMMANDS[args.command])
        return int(module.main(args) or 0)
    except (UserError, ParamsError) as exc:
        print(f"phasebench: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("phasebench: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

"""The arguments of `phasebench sensitivity` and `phasebench posterior` (issue 20, items 3 and 4);
pipeline/cli.py adds them, figures/calibration_uq.py runs them."""

from __future__ import annotations


def add_parsers(sub) -> None:
    """Add the two subcommands to cli's subparsers `sub`."""

    def uq(name, help_text):
        c = sub.add_parser(name, help=help_text)
        c.add_argument("--preset", required=True)
        c.add_argument(
            "--data", default=None, help="DEM tables (default: data/dem/PRESET); outputs are named after this folder"
        )
        c.add_argument("--out", default=None, help="output folder (default: data/calibration)")
        c.add_argument(
            "--spec", default=None, help="stages, start values and bounds (default: data/calibration/stages.toml)"
        )
        c.add_argument(
            "--calibration", default=None, help="start set (default: OUT/<data folder>.toml, else the spec's start)"
        )
        c.add_argument("--seed", type=int, default=0)
        c.add_argument("--jobs", type=int, default=None, help="model runs in parallel (default 2)")
        return c

    sa = uq("sensitivity", "Morris global sensitivity of the calibration curves to the parameters")
    sa.add_argument("--trajectories", type=int, default=10, help="Morris trajectories r (r (k + 1) parameter sets)")
    sa.add_argument("--levels", type=int, default=4, help="Morris grid levels (even)")
    sa.add_argument(
        "--minutes",
        type=float,
        default=None,
        help="wall-time budget: no trajectory is started that would end past it (default: none)",
    )
    sa.add_argument(
        "--box",
        type=float,
        default=1.0,
        help="fraction of each (log-)range, centred on the start set (default 1: the spec's bounds)",
    )
    po = uq("posterior", "Bayesian calibration (emcee) beside the staged one")
    po.add_argument("--minutes", type=float, default=30.0, help="wall-time budget of the whole command")
    po.add_argument("--walkers", type=int, default=None, help="emcee walkers (default 2 x parameters + 2)")
    po.add_argument("--steps", type=int, default=None, help="at most this many steps (default: until the budget)")
    po.add_argument("--draws", type=int, default=50, help="posterior draws for the predictive bands")
    po.add_argument("--resume", action="store_true", help="continue the posterior file of the same inputs")

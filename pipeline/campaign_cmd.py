"""`phasebench campaign list [--preset P]`: the tests of campaign.toml, one line each."""
from __future__ import annotations

from pipeline.campaign import Cooling, load_campaign


def describe(test) -> str:
    """One line: name, kind, specimen or source, control, Lode angle, rates."""
    if isinstance(test, Cooling):
        return (f"{test.name:14s} cooling  from {test.source.name:12s} Je_dot {test.Je_dot_0:g} -> 0 /s "
                f"at {test.decel:g} /s^2, rest {test.rest_time:g} s")
    return (f"{test.name:14s} heating  {test.specimen.name:12s} {test.control:15s} alpha {test.lode_deg:4g} deg "
            f"I1 {test.I1 / 1e3:g} kPa, Je_dot 0 -> {test.Je_dot_f:g} /s to J_e {test.Je_end:g}")


def main(args) -> int:
    campaign = load_campaign(args.campaign)
    if args.preset is not None:
        p = campaign.preset(args.preset)
        print(f"preset {p.name}: {p.n_particles} spheres, seed {p.seed}")
    for test in campaign.tests.values():
        print(describe(test))
    return 0

"""The contact law's effect on the DEM's steady states (issue 19): steady q/p and e against the
inertial number for the ViscElMat campaign (data/dem/paper-viscel/, not periodic-invariant) and
for the campaign on FrictViscoMat (data/dem/<preset>/), and the two-sphere check's numbers.

Points come from each folder's steady table (pipeline.postprocess.preset_tables; drained
compression tests only, filled where steady by the criterion, hollow where not). The two-sphere
numbers are read from data/dem/lawcheck/ (`phasebench dem lawcheck`, dem/yade_scripts/lawcheck.py;
tests/test_dem_law.py checks that they are current).
"""
from __future__ import annotations

import json

import matplotlib.pyplot as plt

from figures import style
from figures.drawn import Drawn, num
from pipeline.dem_run import LAWCHECK_DIR
from pipeline.tables import ROOT, read_records

VISCEL_DIR = ROOT / "data" / "dem" / "paper-viscel"
STEADY_FILE = "steady.csv"
LAWS = (("ViscElMat", "#888888", "s"), ("FrictViscoMat", "#1f77b4", "o"))


def steady_points(dem_dir):
    """Drained compression rows of a steady table (a DataFrame: test, I, eta, e, steady), or None."""
    path = dem_dir / STEADY_FILE
    if not path.exists():
        return None
    rec = read_records(path)[0]
    return rec[(rec["control"] == "drained") & (rec["lode_deg"] == 0.0)].reset_index(drop=True)


def draw(dem_dir) -> Drawn:
    """Steady q/p and e against I for both laws (one panel each)."""
    data = {"ViscElMat": steady_points(VISCEL_DIR), "FrictViscoMat": steady_points(dem_dir)}
    fig, axes = plt.subplots(1, 2, figsize=(9.0, 3.6), constrained_layout=True)
    for law, colour, marker in LAWS:
        pts = data[law]
        if pts is None:
            continue
        for ax, q in zip(axes, ("eta", "e")):
            for ok, face in ((1.0, colour), (0.0, "none")):
                sel = (pts["steady"] == ok).to_numpy()
                ax.scatter(pts["I"].to_numpy()[sel], pts[q].to_numpy()[sel], marker=marker, facecolors=face,
                           edgecolors=colour,
                           label=f"{law}{'' if ok else ' (not steady)'}" if sel.any() else None)
    for ax, label in zip(axes, ("q/p", "e")):
        ax.set_xscale("log")
        ax.set_xlabel("inertial number I")
        ax.set_ylabel(f"steady {label}")
    axes[0].legend(fontsize=7)
    missing = [law for law, pts in data.items() if pts is None]
    for ax in axes:
        if missing and all(data[law] is None for law in data):
            style.no_data(ax, ", ".join(missing))
    facts = {law: None if pts is None else {
        "n": int(len(pts["I"])), "n_steady": int(pts["steady"].sum()),
        **{f"{q}_{t}": _at(pts, t, q) for t in BASE for q in ("eta", "e")}} for law, pts in data.items()}

    def at_base(q, fmt):
        return " against ".join(
            ", ".join(num(facts[law] and facts[law][f"{q}_{t}"], fmt) for t in BASE) + f" ({law})"
            for law, _, _ in LAWS)
    caption = ("Steady stress ratio q/p and void ratio e against the inertial number, drained compression at "
               "constant I1 (Fig. 1's sweep), for the campaign made with YADE's ViscElMat law (squares; "
               f"data/dem/paper-viscel/) and with FrictViscoMat (circles; data/dem/{dem_dir.name}/); hollow: "
               "not steady "
               "by the criterion. At 150 kPa and 10/s, loose (H_0-10_1) and dense (H_0-10_3): q/p "
               + at_base("eta", ".3f") + ", e " + at_base("e", ".4f") + ". "
               + two_sphere_sentence()
               + (f" No steady table yet for: {', '.join(missing)} (campaign running)." if missing else ""))
    return Drawn("fig00_contact_law", "The contact law (issue 19)", fig, caption, facts)


#: the paper's 10/s, 150 kPa tests of the loose and the dense specimen, named in the caption
BASE = ("H_0-10_1", "H_0-10_3")


def _at(pts, test, q):
    hit = pts.loc[pts["test"] == test, q]
    return float(hit.iloc[0]) if len(hit) else None


def two_sphere_sentence() -> str:
    """The two-sphere check in words, from data/dem/lawcheck/ (dem/README "Contact law")."""
    v, f = (json.loads((LAWCHECK_DIR / f"{law}.json").read_text()) for law in ("ViscElMat", "project"))
    return (f"Two touching spheres moving with velGrad = diag(-20, 10, 10) 1/s: with ViscElMat the forces of the "
            f"contact across the periodic boundary differ from those of the same contact inside the cell by "
            f"{v['invariance']['mismatch']:.3g} times their size (the shear force reversed), with FrictViscoMat by "
            f"{f['invariance']['mismatch']:.1e}; a head-on collision at 0.2 m/s restitutes "
            f"{f['collision']['inside']:.4f} inside the cell and {f['collision']['across']:.4f} across the boundary "
            f"with FrictViscoMat (eps_n = 0.9; ViscElMat {v['collision']['inside']:.4f}).")

"""The contact law's effect on the DEM's steady states (issue 19): steady q/p and e against the
inertial number for the ViscElMat campaign (data/dem/paper-viscel/, not periodic-invariant) and
for the campaign on FrictViscoMat (data/dem/<preset>/), each law's critical state beside the
paper's, and the two-sphere check's numbers.

Points come from each folder's steady table (pipeline.postprocess.preset_tables; drained
compression tests only, filled where steady by the criterion, hollow where not). The critical
state of each law is pipeline.critical_state_dem.from_steady of its whole steady table (M_cs(0)
and e_cc: intercepts at I = 0 of the steady points at I <= 0.01), drawn as a dashed line; the
paper's, dotted: M_cs(0) = 0.557 from Table 3's gamma = 3.185 (Eq. 36) and e_cc = 0.69, the
estimate of ERRATA A1 (its steady e at 150 kPa, e_cc less the pressure term of Eq. 22). The two-sphere
numbers are read from data/dem/lawcheck/ (`phasebench dem lawcheck`, dem/yade_scripts/lawcheck.py;
tests/test_dem_law.py checks that they are current).
"""
from __future__ import annotations

import json

import matplotlib.pyplot as plt

from constitutive import critical_state as cs
from constitutive.params import Collisional, QuasiStatic
from figures import style
from figures.drawn import Drawn, num
from pipeline import critical_state_dem as csd
from pipeline.campaign import load_campaign
from pipeline.dem_run import LAWCHECK_DIR
from pipeline.tables import ROOT, read_records

VISCEL_DIR = ROOT / "data" / "dem" / "paper-viscel"
STEADY_FILE = "steady.csv"
LAWS = (("ViscElMat", "#888888", "s"), ("FrictViscoMat", "#1f77b4", "o"))


def steady_points(dem_dir):
    """Drained compression rows of a steady table (a DataFrame: test, I, eta, e, steady), or None."""
    rec = steady_table(dem_dir)
    if rec is None:
        return None
    return rec[(rec["control"] == "drained") & (rec["lode_deg"] == 0.0)].reset_index(drop=True)


def steady_table(dem_dir):
    """The whole steady table of a DEM folder, or None."""
    path = dem_dir / STEADY_FILE
    return read_records(path)[0] if path.exists() else None


def paper_critical() -> tuple[float, float, float]:
    """(M_cs(0) [-], gamma [-], e_cc [-]) of the paper: Table 3's gamma by Eq. 36, ERRATA A1's e_cc."""
    gamma = QuasiStatic().gamma
    return cs.M_cs(0.0, gamma), gamma, Collisional().e_cc


def steady_e(e_c: float, I1: float = 150e3) -> float:
    """The steady void ratio at I1 [Pa] of a critical void ratio e_c: Eq. 22 at Psi = 0."""
    micro = load_campaign().micro
    return e_c - 2.0 * I1 / (3.0 * cs.a(micro.mu_p) * micro.E_p)


def draw(dem_dir) -> Drawn:
    """Steady q/p and e against I for both laws (one panel each)."""
    dirs = {"ViscElMat": VISCEL_DIR, "FrictViscoMat": dem_dir}
    data = {law: steady_points(d) for law, d in dirs.items()}
    tables = {law: steady_table(d) for law, d in dirs.items()}
    micro = load_campaign().micro
    crit = {law: None if rec is None else csd.from_steady(rec, micro) for law, rec in tables.items()}
    fig, axes = plt.subplots(1, 2, figsize=(9.0, 3.6), constrained_layout=True)
    M_paper, gamma_paper, ecc_paper = paper_critical()
    axes[0].axhline(M_paper, color="k", ls=":", lw=1.0, label=f"paper: M_cs(0) {M_paper:.3f} (gamma {gamma_paper:g})")
    axes[1].axhline(steady_e(ecc_paper), color="k", ls=":", lw=1.0, label=f"paper: e_cc {ecc_paper:g} (ERRATA A1)")
    for law, colour, marker in LAWS:
        pts, c = data[law], crit[law]
        if c is not None and c.M_cs0 is not None:
            axes[0].axhline(c.M_cs0, color=colour, ls="--", lw=1.0, label=f"{law}: M_cs(0) {c.M_cs0:.3f}")
            axes[1].axhline(steady_e(c.e_cc), color=colour, ls="--", lw=1.0, label=f"{law}: e_cc {c.e_cc:.4f}")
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
    for ax, where in zip(axes, ("center left", "upper left")):   # clear of the points of both campaigns
        ax.legend(fontsize=6, loc=where)
    missing = [law for law, pts in data.items() if pts is None]
    for ax in axes:
        if missing and all(data[law] is None for law in data):
            style.no_data(ax, ", ".join(missing))
    facts = {law: None if pts is None else {
        "n": int(len(pts["I"])), "n_steady": int(pts["steady"].sum()),
        **{f"{q}_{t}": _at(pts, t, q) for t in BASE for q in ("eta", "e")},
        **critical_facts(crit[law])} for law, pts in data.items()}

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
               + critical_sentence(facts) + " "
               + two_sphere_sentence()
               + (f" No steady table yet for: {', '.join(missing)} (campaign running)." if missing else ""))
    return Drawn("fig00_contact_law", "The contact law (issue 19)", fig, caption, facts)


#: the paper's 10/s, 150 kPa tests of the loose and the dense specimen, named in the caption
BASE = ("H_0-10_1", "H_0-10_3")


def _at(pts, test, q):
    hit = pts.loc[pts["test"] == test, q]
    return float(hit.iloc[0]) if len(hit) else None


def critical_facts(c) -> dict:
    """M_cs(0), gamma, e_cc, e_ce and the compression tests used, of a from_steady result (or None)."""
    if c is None:
        return {"M_cs0": None, "gamma": None, "e_cc": None, "e_ce": None, "used": []}
    return {"M_cs0": c.M_cs0, "gamma": c.gamma, "e_cc": c.e_cc, "e_ce": c.e_ce, "used": c.used.get("compression", [])}


def critical_sentence(facts: dict) -> str:
    """Each law's critical state against the paper's, in words (the DEM is not tuned toward them)."""
    M_paper, gamma_paper, ecc_paper = paper_critical()
    parts = []
    for law, _, _ in LAWS:
        f = facts[law]
        if not (f and f["M_cs0"] is not None):
            parts.append(f"{law}: no steady compression point at I <= {csd.I_QS:g} yet")
            continue
        parts.append(f"{law}: M_cs(0) {f['M_cs0']:.3f} (gamma {f['gamma']:.3f}), {f['M_cs0'] / M_paper - 1:+.0%} "
                     f"on the paper's, e_cc {f['e_cc']:.4f} ({f['e_cc'] - ecc_paper:+.4f}), from "
                     f"{len(f['used'])} point(s) ({', '.join(f['used'])})")
    return (f"Critical state, dashed (steady points at I <= {csd.I_QS:g}, intercepts at I = 0; "
            "pipeline/critical_state_dem.py): " + "; ".join(parts) + f". The paper's, dotted: M_cs(0) {M_paper:.3f} "
            f"(Table 3's gamma {gamma_paper:g}, Eq. 36) and e_cc {ecc_paper:g} (ERRATA A1's estimate, which must lie "
            "in (0.672, 0.727)); the contact law is not tuned toward them.")


def two_sphere_sentence() -> str:
    """The two-sphere check in words, from data/dem/lawcheck/ (dem/README "Contact law")."""
    v, f = (json.loads((LAWCHECK_DIR / f"{law}.json").read_text()) for law in ("ViscElMat", "project"))
    return (f"Two touching spheres moving with velGrad = diag(-20, 10, 10) 1/s: with ViscElMat the forces of the "
            f"contact across the periodic boundary differ from those of the same contact inside the cell by "
            f"{v['invariance']['mismatch']:.3g} times their size (the shear force reversed), with FrictViscoMat by "
            f"{f['invariance']['mismatch']:.1e}; a head-on collision at 0.2 m/s restitutes "
            f"{f['collision']['inside']:.4f} inside the cell and {f['collision']['across']:.4f} across the boundary "
            f"with FrictViscoMat (eps_n = 0.9; ViscElMat {v['collision']['inside']:.4f}).")

"""REPORT.md: captions, tables and a short text per section, every number from the data.

The words that judge ('follows', 'does not') come from stated thresholds (figures.metrics:
NRMSE_OK, JS_OK, E_OK) applied to the computed numbers, never from hand-written claims.
"""
from __future__ import annotations

import hashlib
import math
from pathlib import Path

from figures.metrics import E_OK, JS_OK, NRMSE_OK
from figures.panels import band_caption
from pipeline import protocols
from pipeline.calibrate.spec import calibration_tests
from pipeline.tables import rel

SECTIONS = (
    ("The contact law of the DEM", ("fig00_contact_law",)),
    ("Section 2: phase transitions in the DEM", ("fig01_steady_states", "fig02_phase_diagram")),
    ("Section 4: calibration", ("fig05_calibration",)),
    ("Section 5.1: heating tests", ("fig07_lode_angle", "fig08_void_ratio", "fig09_strain_rate", "fig10_fabric_rate",
                                    "fig11_stress_parts", "fig12_energies", "fig13_low_pressure",
                                    "fig14_constant_volume")),
    ("Section 5.2: cooling tests", ("fig15_cooling_100", "fig16_cooling_fabric", "fig17_arrest_time",
                                    "fig18_cooling_10")),
    ("Section 5.3: stress at rest after heating and cooling", ("fig19_rest_ratio",)),
)
LABEL = {"cal": "calibrated model", "paper": "model with the paper's parameters"}


def pct(v, signed=False) -> str:
    if v is None or not math.isfinite(v):
        return "n/a"
    return f"{v:+.1%}" if signed else f"{v:.1%}"


def fnum(v, fmt) -> str:
    return "n/a" if v is None or not math.isfinite(v) else format(v, fmt)


def ok_fit(m) -> bool:
    return all(math.isfinite(m.nrmse[c]) and m.nrmse[c] <= NRMSE_OK for c in ("J_s", "e"))


def ok_steady(m) -> bool:
    js, e = m.steady.get("J_s_rel", math.nan), m.steady.get("e_abs", math.nan)
    return math.isfinite(js) and abs(js) <= JS_OK and math.isfinite(e) and abs(e) <= E_OK


def names_or_none(ms) -> str:
    return ", ".join(m.name for m in ms) or "none"


def table(ms, kind: str) -> str:
    """Markdown table of the metrics `ms` of one kind (heating or cooling)."""
    if kind == "heating":
        head = ("| test | nRMSE J_s-J_e | nRMSE e-J_e | nRMSE chi_xx-J_e | steady J_s (rel.) | steady e (abs.) "
                "| steady T (rel.) | transition J_e, DEM | transition J_e, model |\n"
                "|---|---|---|---|---|---|---|---|---|\n")
        fmt_tr = lambda v: fnum(v, ".4f")  # noqa: E731
    else:
        head = ("| test | nRMSE J_s-ΔJ_e | nRMSE e-ΔJ_e | nRMSE chi_xx-ΔJ_e | J_s at rest (rel.) | e at rest (abs.) "
                "| T at rest (rel.) | resolidification, DEM [ms] | resolidification, model [ms] |\n"
                "|---|---|---|---|---|---|---|---|---|\n")
        fmt_tr = lambda v: fnum(None if v is None else 1e3 * v, ".3f")  # noqa: E731
    rows = []
    for m in ms:
        if m.kind != kind:
            continue
        rows.append(f"| {m.name} | {pct(m.nrmse['J_s'])} | {pct(m.nrmse['e'])} | {pct(m.nrmse['chi_xx'])} | "
                    f"{pct(m.steady.get('J_s_rel'), True)} | {fnum(m.steady.get('e_abs'), '+.4f')} | "
                    f"{pct(m.steady.get('T_rel'), True)} | {fmt_tr(m.transition_dem)} | {fmt_tr(m.transition_model)} |")
    return head + "\n".join(rows) + "\n" if rows else "(no test of this kind has DEM data)\n"


def section2(inp, facts) -> str:
    f1, f2 = facts["fig01_steady_states"], facts["fig02_phase_diagram"]
    st = inp.steady
    if st is None:
        return "No steady table (steady.csv) for this preset: Section 2 cannot be checked.\n"
    n = len(st)
    steady = st[st["steady"] > 0]
    steady_names = list(steady["test"])
    collisional = list(steady.loc[steady["E_el_over_E_kf"] < 1, "test"])
    zt = f2["Z_T"]
    out = [f"{len(steady_names)} of the {n} DEM heating tests in the steady table meet the steady criterion "
           "by their end."]
    if f1["d_eta"]:
        worst = max(abs(x) for x in f1["d_eta"])
        out.append(f"At the {f1['n_steady']} steady points of the Fig. 1 sweep the calibrated model's steady stress "
                   f"ratio is within {worst:.3f} of the DEM's and its void ratio within "
                   f"{max(abs(x) for x in f1['d_e']):.4f}.")
    out.append("Steady points on the collisional side of the phase diagram (E_el/E_kf < 1): "
               f"{', '.join(collisional) or 'none'}; "
               + (f"Z_T = {zt:.2f}." if zt is not None
                  else "the steady points do not bracket E_el/E_kf = 1, so Z_T is not defined here."))
    return " ".join(out) + "\n"


def section4(metrics) -> str:
    out, names = [], calibration_tests()
    for which in ("cal", "paper"):
        ms = [m for m in metrics[which] if m.name in names]
        if not ms:
            return "The calibration tests have no DEM data.\n"
        parts = ", ".join(f"{m.name}: J_s {pct(m.nrmse['J_s'])}, e {pct(m.nrmse['e'])}, chi_xx {pct(m.nrmse['chi_xx'])}"
                          for m in ms)
        verdict = ("within" if all(ok_fit(m) for m in ms) else "not all within")
        out.append(f"Normalised RMSE of the {LABEL[which]} on the calibration tests: {parts} ({verdict} the "
                   f"{NRMSE_OK:.0%} target on J_s-J_e and e-J_e).")
    return " ".join(out) + (" The calibration's own report (data/calibration/<preset>_report.md) gives the stages "
                            "and uncertainties.\n")


def section51(metrics, facts) -> str:
    out = []
    for which in ("cal", "paper"):
        ms = [m for m in metrics[which] if m.kind == "heating"]
        if not ms:
            return "No heating test has DEM data.\n"
        good = [m for m in ms if ok_fit(m)]
        bad = [m for m in ms if not ok_fit(m)]
        sgood = [m for m in ms if ok_steady(m)]
        out.append(f"The {LABEL[which]} follows the DEM (nRMSE <= {NRMSE_OK:.0%} on both J_s-J_e and e-J_e) in "
                   f"{len(good)} of {len(ms)} heating tests (not in: {names_or_none(bad)}); its steady J_s is within "
                   f"{JS_OK:.0%} and steady e within {E_OK:g} in {len(sgood)} of {len(ms)}.")
    cal = {m.name: m for m in metrics["cal"]}
    tr = [(n, cal[n].transition_dem, cal[n].transition_model) for n in cal if cal[n].kind == "heating"]
    both = [(n, d, m) for n, d, m in tr if d is not None and m is not None]
    if both:
        out.append("Energetic transition (E_kf reaching E_el), J_e in DEM vs calibrated model: "
                   + ", ".join(f"{n} {d:.4f} vs {m:.4f}" for n, d, m in both) + ".")
    only = [n for n, d, m in tr if (d is None) != (m is None)]
    if only:
        out.append(f"Only one of DEM and model reaches it in: {', '.join(only)}.")
    f11 = facts["fig11_stress_parts"]
    hi = f11.get("H_0-100_2")
    if hi:
        out.append(f"In the calibrated model at 100/s the quasi-static share of I1 ends at {hi['qs_share_end']:.1%} "
                   f"and r_c at {hi['rc_end_over_peak']:.2%} of its peak.")
    f13 = facts["fig13_low_pressure"]
    out.append(f"At 15 kPa and 10/s the model's final quasi-static share is closest to that of {f13['closest']}.")
    return " ".join(out) + "\n"


def section52(metrics) -> str:
    ms = [m for m in metrics["cal"] if m.kind == "cooling"]
    if not ms:
        return "No cooling test has DEM data.\n"
    good = [m for m in ms if ok_fit(m)]
    parts = ", ".join(f"{m.name} {pct(m.steady.get('J_s_rel'), True)}" for m in ms)
    return (f"The calibrated model follows the DEM (nRMSE <= {NRMSE_OK:.0%} on J_s and e against the strain since "
            f"cooling began) in {len(good)} of {len(ms)} cooling tests (not in: "
            f"{names_or_none([m for m in ms if not ok_fit(m)])}). Error of J_s at rest: {parts}.\n")


def section53(facts) -> str:
    f = facts["fig19_rest_ratio"]["ratio"]
    out = []
    f = {k: [x for x in v if math.isfinite(x)] for k, v in f.items()}
    f = {k: v for k, v in f.items() if v}
    if not f:
        return "No model run of the sweep succeeded.\n"
    for key, ratio in f.items():
        lode, rate = key.split("deg_")
        out.append(f"{lode} deg from {rate}/s: {min(ratio):.3f} to {max(ratio):.3f}")
    spreads = {k: max(v) - min(v) for k, v in f.items()}
    by_lode = {}
    for k, s in spreads.items():
        lode, rate = k.split("deg_")
        by_lode.setdefault(lode, []).append((float(rate), s))
    trend = []
    for lode, pairs in by_lode.items():
        pairs.sort()
        grows = all(b[1] >= a[1] for a, b in zip(pairs, pairs[1:]))
        trend.append(f"at {lode} deg the spread over arrest times {'grows' if grows else 'does not grow steadily'} "
                     f"with the initial strain rate ({pairs[0][1]:.3f} at {pairs[0][0]:g}/s, {pairs[-1][1]:.3f} at "
                     f"{pairs[-1][0]:g}/s)")
    return ("Calibrated model, eta/M_cs at rest over the arrest times of the sweep: " + "; ".join(out) + ". "
            + "; ".join(trend).capitalize() + ".\n")


def contact_law_section() -> str:
    """Why the DEM was rebuilt (issue 19), in one paragraph."""
    return (
        "The first DEM campaign (now `data/dem/paper-viscel/`) was made with YADE's `ViscElMat` law, which "
        "builds a contact's relative velocity across the periodic boundary with the wrong sign of the cell's "
        "shift velocity: while the cell deforms, every boundary contact (13% of them) slides spuriously, and "
        "the packing's steady q/p fell to 0.42, about what frictionless spheres give, where YADE's own "
        "`PeriTriaxController` with a correct linear law reaches about 0.70 on the same specimen. The "
        "reference data are now made with `FrictViscoMat` (a linear spring-dashpot of restitution 0.9 and a "
        "Coulomb slider; dem/README.md \"Contact law\"); the old campaign's report is kept in "
        "`figures/paper-viscel/`. The figure compares the steady states of both campaigns.\n")


def specimens_line(dem_dir) -> str:
    """The specimens committed in DEM_DIR/specimens/ (rule specimen), with e0 against its target
    and q/p at the start of shearing (eta0)."""
    import json
    from pathlib import Path

    done = []
    for side in sorted((Path(dem_dir) / "specimens").glob("*.inputs.json")):
        meta = json.loads(side.with_name(side.name.replace(".inputs.json", ".json")).read_text())
        done.append(f"{meta['name']} (e0 {meta['e0']:.4f}, target {meta['e0_target']:g}; eta0 {meta['eta0']:.4f})")
    return f"Specimens committed: {', '.join(done)}." if done else "Specimens committed: none yet."


def status_report(preset: str, dem_dir, calibration, present: list[str], tests: list[str], drawn, *, git: str) -> str:
    """REPORT.md while the preset has no calibration: which DEM tables are there, what the
    calibration waits for, and the contact-law section (the only figure that needs no model)."""
    missing = [t for t in tests if t not in present]
    waits = [t for t in calibration_tests() if t not in present]
    lines = [f"# Validation report, preset `{preset}`: waiting for the calibration", "",
             f"> **NO CALIBRATION YET.** `{_rel(calibration)}` does not exist"
             + (f": the calibration tests {', '.join(waits)} are not in `{_rel(dem_dir)}` yet (the DEM campaign "
                "is running: `make dem`)" if waits else ": run `make calibrate`")
             + ". The model-against-DEM figures are drawn once it is there (`make all`).", "",
             f"DEM tables present: {len(present)} of {len(tests)}"
             + (f" ({', '.join(present)})" if present else "") + "."
             + (f" Missing: {', '.join(missing)}." if missing else ""), "", specimens_line(dem_dir), ""]
    lines += [f"## {SECTIONS[0][0]}", "", contact_law_section()]
    for d in drawn:
        lines += [f"### {d.title}", "", f"![{d.title}]({d.stem}.png)", "", d.caption, ""]
    lines += ["---", "", f"Provenance: generated by `phasebench figures --preset {preset} --if-calibrated` "
              f"at git `{git}`.", ""]
    return "\n".join(lines)


def report(inp, drawn, metrics, *, code: str, git: str, n_runs: int) -> str:
    """The whole REPORT.md."""
    by = {d.stem: d for d in drawn}
    facts = {d.stem: d.facts for d in drawn}
    lines = [f"# Validation report: the model against the DEM, preset `{inp.preset}`", ""]
    fixture = inp.fixture_note()
    if fixture:
        lines += [f"> **FIXTURE, NOT DEM DATA.** The 'DEM' tables of this report say: {fixture}.", ""]
    if inp.quick:
        lines += ["> **QUICK RUN.** The model sweeps of Figs. 1 and 19 are reduced (`--quick`).", ""]
    if inp.missing:
        lines += [f"> **PARTIAL REPORT.** No DEM table for: {', '.join(inp.missing)}. Their DEM curves are missing "
                  "from the figures and their rows from the tables.", ""]
    lines += ["How to read the figures: DEM solid; calibrated model dashed "
              f"(`{_rel(inp.calibration)}`); model with the paper's Table 3 parameters (`constitutive.params` "
              "defaults) dotted; one colour per test; stresses in kPa, J_s and J_e the norms of the deviators "
              "(ERRATA B10). 'Follows' below means a normalised RMSE (RMS difference over the DEM curve's range, "
              f"pipeline.compare) of at most {NRMSE_OK:.0%}; steady values agree when J_s is within {JS_OK:.0%} "
              f"and e within {E_OK:g}.", "", inp.bands.note, ""]
    if inp.e0_measured:
        lines += ["Initial state: the model starts at the DEM specimen's void ratio (the first row of its heating "
                  "tests), not at the paper's e0 of `campaign.toml`: "
                  + ", ".join(f"{s} {dem:.4f} (paper {paper:g})" for s, (paper, dem) in sorted(inp.e0_measured.items()))
                  + ".", ""]
    texts = {
        SECTIONS[0][0]: contact_law_section(),
        SECTIONS[1][0]: section2(inp, facts),
        SECTIONS[2][0]: section4(metrics),
        SECTIONS[3][0]: section51(metrics, facts),
        SECTIONS[4][0]: section52(metrics),
        SECTIONS[5][0]: section53(facts),
    }
    for title, stems in SECTIONS:
        lines += [f"## {title}", "", texts[title]]
        for s in stems:
            d = by[s]
            lines += [f"### {d.title}", "", f"![{d.title}]({s}.png)", "",
                      d.caption + band_caption(d.fig, inp.bands.bands), ""]
    lines += [protocols_section(inp.calibration, inp.preset, inp.dem_dir)]
    lines += ["## Fit per test", "",
              "nRMSE: normalised RMSE, model against DEM, at common J_e (cooling: J_e since cooling began). Steady "
              "errors (model - DEM): J_s and T relative, e absolute, over the last tenth of the test (cooling: of "
              "the time since cooling began, i.e. at rest). Transition: J_e where E_kf first reaches E_el; for "
              "cooling, the time from the start of cooling until E_el is back above E_kf (n/a: never crosses).", ""]
    for which in ("cal", "paper"):
        lines += [f"### Heating tests, {LABEL[which]}", "", table(metrics[which], "heating"),
                  f"### Cooling tests, {LABEL[which]}", "", table(metrics[which], "cooling")]
    lines += ["## How to reproduce", "",
              "```", "make all                         # set-up, calibration if stale, figures (preset paper)",
              f"phasebench figures --preset {inp.preset}   # this report alone", "```", "",
              f"- Data version: `{inp.data_version()}` (SHA-256 of the DEM tables, their metadata, the steady and "
              f"phase tables, the calibration `{_rel(inp.calibration)}` and the posterior bands file when its "
              f"bands are drawn), DEM tables: {len(inp.dem_tables)} "
              f"of {len(inp.campaign.tests)} campaign tests.",
              f"- Code version: `{code}` (SHA-256 of constitutive/, pipeline/, figures/ and the campaign file).",
              f"- Model runs: {n_runs} (campaign tests with both parameter sets, the Fig. 1 curve, the Fig. 17 "
              "third arrest and the Fig. 19 sweep)."
              + (" Model-only runs that failed and are left out of their figure, and why:" if inp.failed else "")]
    lines += failed_runs(inp.failed)
    lines += ["", "---", "",
              f"Provenance: generated by `phasebench figures` at git `{git}`{_dem_dates(inp)}.", ""]
    return "\n".join(lines)


def protocols_section(calibration, preset: str, dem_dir) -> str:
    """The "Protocols" section (issue 20, item 5) from <stem>_protocols.json beside the calibrated
    set (pipeline.protocols, made by `phasebench protocols`); without it, or without the extended
    set <stem>_extended.toml, the section says so and how to make it."""
    calibration = Path(calibration)
    cal_dir, stem = calibration.parent, calibration.stem
    how = f"phasebench protocols --preset {preset} --data {rel(dem_dir)}"
    doc = protocols.read(protocols.doc_path(cal_dir, stem))
    if doc is None:
        return (f"## Protocols: the paper's calibration and an extended one\n\nNot computed for `{_rel(calibration)}`: "
                f"no `{stem}_protocols.json` beside it. Make it with `{how}` (calibrates both protocols, minutes of "
                "CPU time).\n")
    notes = []
    extended = protocols.set_path(cal_dir, stem, "b")
    if not extended.exists():
        notes.append(f"> The extended set `{_rel(extended)}` is missing (protocol (b) not run, or its set was not "
                     f"admissible or failed a campaign test: see its report); make it with `{how}`.")
    a = (doc.get("protocols") or {}).get("a") or {}
    sha = hashlib.sha256(calibration.read_bytes()).hexdigest()[:12] if calibration.exists() else None
    if a.get("set_sha256") != sha:
        notes.append(f"> These numbers are not those of `{_rel(calibration)}` (the protocols file records set sha256 "
                     f"{a.get('set_sha256')}, the file is {sha}): rerun `{how}`.")
    text = protocols.markdown(doc, how)
    head, _, rest = text.partition("\n\n")
    return head + "\n\n" + "".join(n + "\n\n" for n in notes) + rest


def failed_runs(failed: dict) -> list[str]:
    """One list item per failed model-only run, {(test, which): error}, sorted by test name."""
    order = sorted(failed.items(), key=lambda kv: (kv[0][0].name, kv[0][1]))
    return [f"  - {t.name} ({w}): {err}" for (t, w), err in order]


def _rel(path) -> str:
    from pipeline.tables import ROOT
    try:
        return str(path.resolve().relative_to(ROOT))
    except ValueError:
        return path.name


def _dem_dates(inp) -> str:
    """The span of the DEM tables' own creation times (from their metadata), if recorded."""
    stamps = sorted(str(m.get("provenance", {}).get("created_utc") or m.get("created_utc") or "")
                    for m in inp.dem_meta.values())
    stamps = [s for s in stamps if s]
    return f"; DEM tables created {stamps[0]} to {stamps[-1]} (their metadata)" if stamps else ""

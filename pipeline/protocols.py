"""Two calibration protocols side by side (issue 20, item 5), validated on the tests they hold out.

(a) the paper's (data/calibration/stages.toml): the two 10/s tests; (b) the extended one
(data/calibration/stages_extended.toml): (a) plus the Fig. 1 steady-state sweep and the 100/s
test. A protocol's calibration tests are read from its spec (Spec.tests, calibration_tests),
its held-out tests are the complement in the campaign (`held_out`). Each protocol's set is
compared with the DEM on its held-out tests (nRMSE per curve, computed by the command,
figures/protocols.py); a curve of a test both protocols hold out that the paper's set misses
(nRMSE above the threshold) is `classify`-ed as parametric (the extended set meets it) or
structural (no admissible set of either protocol meets it). Why it is built so, and what
'structural' can and cannot claim: pipeline/NOTES.md, "Protocols".

The numbers live in <stem>_protocols.json beside the sets; `markdown` renders them, for the
calibration report (<stem>_protocols.md, attached as a section) and for figures/REPORT.md.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from pipeline.calibrate.spec import Spec
from pipeline.campaign import Campaign, Cooling
from pipeline.compare import CURVES
from pipeline.tables import ROOT, atomic_write

EXTENDED_SPEC = ROOT / "data" / "calibration" / "stages_extended.toml"
#: protocol key -> (what it fits, the suffix of its set's file name after the data folder's name)
PROTOCOLS = {
    "a": ("the paper's: the two 10/s tests", ""),
    "b": ("extended: (a) plus the Fig. 1 steady-state sweep and the 100/s test", "_extended"),
}
MET, PARAMETRIC, STRUCTURAL, UNDECIDED = "met", "parametric", "structural", "undecided"


def set_path(cal_dir, stem: str, key: str) -> Path:
    """The calibrated set of protocol `key` for DEM data folder `stem`: <stem>.toml, <stem>_extended.toml."""
    return Path(cal_dir) / f"{stem}{PROTOCOLS[key][1]}.toml"


def doc_path(cal_dir, stem: str) -> Path:
    """<stem>_protocols.json: the numbers of both protocols."""
    return Path(cal_dir) / f"{stem}_protocols.json"


def fitted(spec: Spec) -> tuple[str, ...]:
    """The tests a protocol's fit uses: its calibration tests, its curves' and its critical states'."""
    return spec.reference_tests


def held_out(campaign: Campaign, spec: Spec) -> list[str]:
    """The campaign's tests the spec does not fit, in campaign order."""
    used = set(fitted(spec))
    return [n for n in campaign.tests if n not in used]


def describe(test) -> str:
    """A short label of a campaign test's conditions."""
    if isinstance(test, Cooling):
        return f"cooling from {test.source.name}, {test.decel:g} 1/s^2"
    control = "constant volume" if test.control == "constant_volume" else f"{test.I1 / 1e3:g} kPa"
    return f"{test.specimen.name}, {test.lode_deg:g} deg, {test.Je_dot_f:g}/s, {control}"


def _finite(v) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def protocol_entry(spec: Spec, spec_label: str, campaign: Campaign, outcome: dict, metrics: dict,
                   errors: dict) -> dict:
    """One protocol's record: its spec, fitted and held-out tests, the fate of its set (outcome:
    set, written, admissible, why, report, inputs_digest, set_sha256) and the nRMSE {test: {curve:
    value}} of its held-out tests (None: no number) with the errors of runs that failed."""
    held = held_out(campaign, spec)
    return dict(outcome, spec=spec_label, fitted=list(fitted(spec)), held_out=held,
                nrmse={t: {c: _finite(metrics.get(t, {}).get(c)) for c in CURVES} for t in held},
                errors={t: errors[t] for t in held if t in errors})


def document(campaign: Campaign, entries: dict, threshold: float, header: dict) -> dict:
    """The protocols file's content: header (command, code version, data, ...), the threshold,
    each test's conditions and the protocols' entries (`protocol_entry`)."""
    return dict(header, threshold=threshold, curves=list(CURVES),
                tests={n: describe(t) for n, t in campaign.tests.items()}, protocols=entries)


def write(doc: dict, json_path: Path, md_path: Path, how: str) -> None:
    """Write the protocols file and its Markdown section, each atomically."""
    atomic_write(json_path, json.dumps(doc, indent=1, sort_keys=True) + "\n")
    atomic_write(md_path, markdown(doc, how))


def read(json_path) -> dict | None:
    """The protocols file, or None if there is none or it does not parse."""
    try:
        return json.loads(Path(json_path).read_text())
    except (OSError, ValueError):
        return None


def classify(a: float | None, b: float | None, a_ok: bool, b_ok: bool, threshold: float) -> str:
    """The verdict on one curve of a test both protocols hold out, from the nRMSE of the paper's
    set (a) and the extended one (b) (None: the run failed) and whether each set is admissible:
    MET if (a)'s admissible set meets the threshold; PARAMETRIC if only (b)'s does (the extended
    protocol fixes the miss); STRUCTURAL if no admissible set of the two meets it (at least one
    protocol gave one); UNDECIDED if neither protocol gave an admissible set."""
    def meets(v, ok):
        return ok and v is not None and math.isfinite(v) and v <= threshold

    if meets(a, a_ok):
        return MET
    if meets(b, b_ok):
        return PARAMETRIC
    return STRUCTURAL if (a_ok or b_ok) else UNDECIDED


def comparison(doc: dict) -> list[tuple[str, str, float | None, float | None, str]]:
    """(test, curve, nRMSE (a), nRMSE (b), verdict) for every curve of the tests both protocols
    hold out; empty if protocol (b) is missing."""
    pa, pb = doc["protocols"].get("a"), doc["protocols"].get("b")
    if not pa or not pb:
        return []
    common = [t for t in pa["held_out"] if t in pb["held_out"]]
    return [(t, c, pa["nrmse"][t][c], pb["nrmse"][t][c],
             classify(pa["nrmse"][t][c], pb["nrmse"][t][c], pa["admissible"], pb["admissible"], doc["threshold"]))
            for t in common for c in doc["curves"]]


def _pct(v, threshold) -> str:
    if v is None:
        return "failed"
    s = f"{100 * v:.1f}%"
    return f"**{s}**" if v > threshold else s


def _status(p: dict) -> str:
    if p["written"]:
        return f"set `{p['set']}` (admissible, runs every campaign test)"
    return (f"**no set written** ({p['why']}); the numbers below are those of the fitted set, shown for what "
            "they say: they count for no verdict, only for the one with the admissibility condition waived"
            if not p["admissible"] else
            f"**no set written** ({p['why']}); the set is admissible and its numbers count")


def protocol_table(key: str, doc: dict) -> list[str]:
    """The held-out nRMSE table of protocol `key` (Markdown lines)."""
    p, thr = doc["protocols"][key], doc["threshold"]
    other = {t for k, q in doc["protocols"].items() if k != key and q for t in q["fitted"]}
    lines = [f"Spec `{p['spec']}`; fitted on {', '.join(p['fitted'])}; {_status(p)}; report `{p['report']}`.",
             "", "| held-out test | conditions | " + " | ".join(f"nRMSE {c}-J_e" for c in doc["curves"]) + " |",
             "|---|---|" + "---|" * len(doc["curves"])]
    for t in p["held_out"]:
        note = " (fitted by the other protocol)" if t in other else ""
        row = [_pct(p["nrmse"][t][c], thr) for c in doc["curves"]]
        lines.append(f"| {t}{note} | {doc['tests'].get(t, '')} | " + " | ".join(row) + " |")
    lines += [f"- {t}: {err}" for t, err in p["errors"].items()]
    return lines


def _counts(verdicts: list[str], n: int) -> str:
    return (f"{verdicts.count(MET)} of {n} met by (a), {verdicts.count(PARAMETRIC)} parametric, "
            f"{verdicts.count(STRUCTURAL)} structural, {verdicts.count(UNDECIDED)} undecided")


def _lists(rows, verdicts, thr, label: str) -> list[str]:
    """The parametric curves with their two numbers and the structural ones by test."""
    out = []
    par = [r for r, v in zip(rows, verdicts) if v == PARAMETRIC]
    if par:
        out += ["", f"Parametric{label} (the extended protocol brings them under the threshold): " + "; ".join(
            f"{t} {c}-J_e {_pct(a, thr).strip('*')} -> {_pct(b, thr).strip('*')}" for t, c, a, b, _ in par) + "."]
    by_test = {}
    for (t, c, *_), v in zip(rows, verdicts):
        if v == STRUCTURAL:
            by_test.setdefault(t, []).append(c)
    if by_test:
        out += ["", f"Structural{label} (neither set brings them under the threshold): "
                + "; ".join(f"{t} ({', '.join(cs)})" for t, cs in by_test.items()) + "."]
    return out


def markdown(doc: dict, how: str) -> str:
    """The "Protocols" section: one table per protocol, the side-by-side verdicts with their
    numbers, what the verdicts mean and their limits. `how`: the command that makes the file."""
    thr = doc["threshold"]
    L = ["## Protocols: the paper's calibration and an extended one", "",
         f"Produced by `{doc['command']}`, code version {doc['code_version']}, {doc['created_utc']}; DEM data "
         f"`{doc['data']}`. Each protocol calibrates the 13 quasi-static parameters with its spec (the paper's "
         "stages, then the joint refinement on the spec's curves) and is validated on the campaign tests it does "
         f"not fit: normalised RMSE of the model against the DEM (pipeline.compare.nrmse through "
         f"figures.metrics.test_metrics: against J_e, for cooling against the J_e since cooling began), every "
         f"run from the DEM specimen's initial void ratio. A curve misses when its nRMSE is above {thr:.0%} "
         "(figures.metrics.NRMSE_OK; misses in bold).", ""]
    for key, (what, _) in PROTOCOLS.items():
        L += [f"### Protocol ({key}), {what}", ""]
        p = doc["protocols"].get(key)
        L += protocol_table(key, doc) if p else [
            f"Not computed: no set of protocol ({key}). Make it with `{how}` (both protocols, minutes of CPU)."]
        L.append("")
    rows = comparison(doc)
    L += ["### Side by side: is each miss parametric or structural?", ""]
    if not rows:
        L += [f"Protocol (b) is missing, so no miss can be called parametric or structural yet: run `{how}`.", ""]
        return "\n".join(L) + "\n"
    pa, pb = doc["protocols"]["a"], doc["protocols"]["b"]
    waive = not (pa["admissible"] and pb["admissible"])
    loose = [classify(a, b, True, True, thr) for _, _, a, b, _ in rows]
    L += [f"The curves of the tests both protocols hold out ({', '.join(dict.fromkeys(r[0] for r in rows))}): "
          + _counts([r[4] for r in rows], len(rows)) + ".", ""]
    if waive:
        L += ["Not every protocol gave an admissible set, so the last column also gives the verdict the numbers "
              "would have if both sets counted (the admissibility condition waived): evidence on what the extended "
              "protocol changes, not a verdict on an admissible model: " + _counts(loose, len(rows)) + ".", ""]
    L += ["| test | curve | (a) | (b) | verdict |" + (" verdict, admissibility waived |" if waive else ""),
          "|---|---|---|---|---|" + ("---|" if waive else "")]
    L += [f"| {t} | {c}-J_e | {_pct(a, thr)} | {_pct(b, thr)} | {v} |" + (f" {w} |" if waive else "")
          for (t, c, a, b, v), w in zip(rows, loose)]
    L += _lists(rows, [r[4] for r in rows], thr, "")
    if waive:
        L += _lists(rows, loose, thr, ", admissibility waived")
    L += ["", "What the verdicts mean. Met: the paper's protocol (a) gives an admissible set whose curve is within "
          f"{thr:.0%}. Parametric: (a) misses (or gave no admissible set) and the extended protocol (b), fitted on "
          "more of the campaign, gives an admissible set that meets it: the model can follow that test, the paper's "
          "two tests do not pin the parameters that decide it. Structural: neither protocol's admissible set meets "
          "it. Undecided: neither protocol gave an admissible set "
          f"(here: (a) {'admissible' if pa['admissible'] else 'not admissible'}, "
          f"(b) {'admissible' if pb['admissible'] else 'not admissible'}).", "",
          "Limits of 'structural': it means that no admissible set found by these two fits meets the curve, not "
          "that none exists. Each fit is local (least squares from the paper's Table 3, staged, a joint refinement "
          "of limited evaluations), its residuals weigh the fitted curves only, and the extended protocol adds "
          "steady states and one rate, not the held-out conditions (density, Lode angle 30 deg, 15 kPa, constant "
          "volume, cooling); a set fitted to a held-out test itself could still meet it. A structural verdict "
          "is evidence against the model's form at that condition, strongest where both protocols miss by far.", ""]
    return "\n".join(L) + "\n"

"""The sensitivity and posterior sections of the calibration report (issue 20, items 3 and 4).

`phasebench sensitivity`, `phasebench posterior` and `phasebench protocols` (item 5) write their
sections as <stem>_sensitivity.md (<stem>_sensitivity-box<f>.md for a sub-box), <stem>_posterior.md and
<stem>_protocols.md beside the calibrated set <stem>.toml,
and put them into <stem>_report.md
(the calibration report) between markers (`attach`); `phasebench calibrate`, which rewrites
that report, puts them back (`sections`), with a line saying when a section was computed on
other inputs than the calibration (its recorded inputs digest differs).
"""

from __future__ import annotations

import json
from pathlib import Path

from constitutive.params import atomic_write


def _markers(kind: str) -> tuple[str, str]:
    return f"<!-- phasebench {kind}: begin -->", f"<!-- phasebench {kind}: end -->"


def block(kind: str, text: str, note: str = "") -> str:
    begin, end = _markers(kind)
    return f"{begin}\n{note}{text.rstrip()}\n{end}\n"


def attach(report: Path, kind: str, text: str) -> Path | None:
    """Put `text` into the report between kind's markers (replacing what was there, else at the
    end), atomically; None (nothing written) if there is no report."""
    report = Path(report)
    if not report.exists():
        return None
    old = report.read_text()
    begin, end = _markers(kind)
    new = block(kind, text)
    if begin in old and end in old:
        a, b = old.index(begin), old.index(end) + len(end)
        out = old[:a] + new.rstrip("\n") + old[b:]
    else:
        out = old.rstrip("\n") + "\n\n" + new
    atomic_write(report, out)
    return report


def sections(stem, digest: str | None = None) -> str:
    """The sections found beside the calibrated set `stem` (<stem>_<kind>.md, their headers in
    <stem>_<kind>.json), as marked blocks for the end of the report; a section whose inputs digest
    is not `digest` is marked as computed on other inputs."""
    out = []
    stem = Path(stem)
    found = sorted(stem.parent.glob(f"{stem.name}_sensitivity*.md")) + [Path(f"{stem}_{k}.md")
                                                                        for k in ("posterior", "protocols")]
    for md in found:
        kind = md.stem[len(stem.name) + 1 :]
        js = Path(f"{str(md)[: -len('.md')]}.json")  # not with_suffix: "-box0.2.md" has two dots
        if not md.exists():
            continue
        try:
            recorded = json.loads(js.read_text()).get("inputs_digest") if js.exists() else None
        except ValueError:
            recorded = None
        note = (
            ""
            if digest is None or recorded == digest
            else (
                f"**Computed on other inputs (inputs sha256 {recorded}; this calibration: {digest}): rerun "
                f"`phasebench {kind.split('-')[0]}`.**\n\n"
            )
        )
        out.append(block(kind, md.read_text(), note))
    return ("\n" + "\n".join(out)) if out else ""

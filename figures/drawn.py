"""A drawn figure: its file stem, title, the matplotlib figure and a caption built from numbers."""
from __future__ import annotations

from dataclasses import dataclass, field

from pipeline.compare import steady_values


@dataclass
class Drawn:
    """stem: file name without .png; title: the paper's figure it reproduces; caption: what
    it shows and what to look at (every number computed from the data); facts: the numbers."""

    stem: str
    title: str
    fig: object
    caption: str
    facts: dict = field(default_factory=dict)


def steady(table: dict | None) -> dict | None:
    """Steady (end) J_s, e, T of a table, as pipeline.compare reads them, or None."""
    return None if table is None else steady_values(table)


def kpa(v: float | None) -> str:
    """A stress in Pa as 'x.x kPa' (or 'n/a')."""
    return "n/a" if v is None else f"{v / 1e3:.1f} kPa"


def num(v: float | None, fmt: str = ".3f") -> str:
    """v formatted, or 'n/a' for None and NaN."""
    return "n/a" if v is None or v != v else format(v, fmt)


def order_word(values: list[float | None], decreasing: bool = True) -> str:
    """'yes' if the values are strictly decreasing (or increasing), 'no' otherwise, 'n/a' if any is missing."""
    if any(v is None for v in values):
        return "n/a"
    pairs = zip(values, values[1:])
    ok = all(a > b for a, b in pairs) if decreasing else all(a < b for a, b in pairs)
    return "yes" if ok else "no"

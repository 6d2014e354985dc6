"""The report's text helpers: how a value, a group's mean ± sd or a statement is written.

Rendering only; every number arrives computed (:mod:`of2tools.report.values`, the groups of
:func:`of2tools.paper.compare.group_index`) and is printed through
:func:`of2tools.paper.compare.fmt`.
"""

from __future__ import annotations

from typing import Callable

from of2tools.paper.compare import fmt
from of2tools.report.values import ratios


def yes(b: bool | None) -> str:
    """A computed statement's answer: yes, no, or — when it cannot be decided."""
    return "—" if b is None else ("yes" if b else "no")


def cell(g: dict | None, metric: str) -> str:
    """A group's mean ± sd of one metric as table text (``—`` when there is no such group)."""
    return fmt(None if g is None else g["metrics"].get(metric))


def mrad(g: dict | None, metric: str) -> str:
    """A group's mean ± sd of a metric in rad, printed in mrad (through fmt)."""
    agg = None if g is None else g["metrics"].get(metric)
    if agg is None or agg.get("mean") is None:
        return "—"
    return fmt({**agg, "mean": 1e3 * agg["mean"], "sd": None if agg.get("sd") is None else 1e3 * agg["sd"]}, 1)


def num(v: float | None, digits: int = 2) -> str:
    """A plain number with ``digits`` decimals (— for None)."""
    return "—" if v is None else f"{v:.{digits}f}"


def single(x: float | None, digits: int = 2) -> str:
    """One value (not a group's mean ± sd) through :func:`of2tools.paper.compare.fmt`."""
    return fmt(None if x is None else {"mean": float(x), "n": 1}, digits)


def group_rows(groups: dict, kind: str, cells: Callable[[dict, dict], list[str]]) -> list[str]:
    """One markdown table row per group of ``kind``: its controller, then ``cells(group, metrics)``."""
    return ["| " + " | ".join([g["controller"], *cells(g, g["metrics"])]) + " |"
            for g in groups.values() if g["kind"] == kind]


def ratio_range(pairs: list[tuple[float | None, float | None]]) -> str:
    """The range of :func:`of2tools.report.values.ratios` of ``pairs`` as text (``×lo to ×hi``)."""
    r = ratios(pairs)
    if not r:
        return "—"
    lo, hi = min(r), max(r)
    return f"×{lo:.2f}" if abs(hi - lo) < 0.005 else f"×{lo:.2f} to ×{hi:.2f}"

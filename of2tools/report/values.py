"""The report's numbers and computed statements, with no text layout.

The Table I values of a robot-model setting (:func:`table_values`), the paper's pattern as
statements about them (:func:`pattern`), the torque views, what makes up a cell's error,
ratios, and the recordings the report keeps while they are read (:class:`Kept`). The
rendering modules (:mod:`~of2tools.report.paper_sections`, :mod:`~of2tools.report.studies`,
:mod:`~of2tools.report.figures`) lay these out.
"""

from __future__ import annotations

import math

from of2.robot import JOINTS
from of2tools.paper import analyze, compare, experiments
from of2tools.paper.analyze import Recording
from of2tools.paper.run import PaperRun


def mean(g: dict | None, metric: str) -> float | None:
    """A group's mean of one metric (None without the group or the metric)."""
    if g is None:
        return None
    agg = g["metrics"].get(metric)
    return None if agg is None else agg["mean"]


def table_values(groups: dict, actuator: str, duration: float, pid: tuple = analyze.pid_key(),
                 variant: str = "") -> dict:
    """(ω, m) → {"of2"|"pid": {metric: mean}} for one robot-model setting; ``pid`` is the PID
    variant's :func:`analyze.controller_key` (groups are looked up by structure, not label);
    ``variant`` the :func:`analyze.variant_label` of a moved prior ("" = nominal)."""
    out = {}
    for (w, m) in experiments.TABLE_I_CONDITIONS:
        cond = analyze.tracking_condition(w, m, actuator, duration, variant)
        row = {}
        for key, ctl in (("of2", analyze.OF2_KEY), ("pid", pid)):
            g = groups.get((cond, ctl))
            row[key] = {metric: mean(g, metric) for metric in ("error_norm", "torque_controller", "torque_total")}
            row[key + "_group"] = g
        out[(w, m)] = row
    return out


def lt(a: float | None, b: float | None) -> bool | None:
    """a < b, or None when either is unknown."""
    return None if a is None or b is None else a < b


def pattern(values: dict, torque: str | None = "torque_controller") -> list[tuple[str, bool | None]]:
    """The paper's Table I pattern as computed statements about ``values`` ((ω, m) → of2/pid → metric).

    ``torque`` names the torque metric compared in the torque statement.
    """
    def v(w, m, c, metric="error_norm"):
        return values.get((w, m), {}).get(c, {}).get(metric)

    def all_of(items):
        items = list(items)
        return None if any(x is None for x in items) else all(items)

    out = [
        ("OF² error < PID error at ω = 2 rad/s without payload", lt(v(2.0, 0.0, "of2"), v(2.0, 0.0, "pid"))),
        ("OF² error < PID error at ω = 2 rad/s with 1 kg", lt(v(2.0, 1.0, "of2"), v(2.0, 1.0, "pid"))),
        ("OF² error < PID error at ω = 1 rad/s without payload", lt(v(1.0, 0.0, "of2"), v(1.0, 0.0, "pid"))),
        ("OF² error < PID error at ω = 1 rad/s with 1 kg", lt(v(1.0, 1.0, "of2"), v(1.0, 1.0, "pid"))),
        ("PID error grows more than OF²'s from ω = 1 to ω = 2 (both payloads)",
         all_of(None if None in (v(2.0, m, "pid"), v(1.0, m, "pid"), v(2.0, m, "of2"), v(1.0, m, "of2"))
                else (v(2.0, m, "pid") - v(1.0, m, "pid")) > (v(2.0, m, "of2") - v(1.0, m, "of2"))
                for m in (0.0, 1.0))),
    ]
    if torque is not None:
        view = {"torque_controller": "controller torque", "torque_total": "total torque"}[torque]
        out.append((f"OF² torque < PID torque in all four conditions ({view}; *paper*: its one torque)",
                    all_of(lt(v(w, m, "of2", torque), v(w, m, "pid", torque)) for (w, m) in experiments.TABLE_I_CONDITIONS)))
    return out


def paper_values() -> dict:
    """The paper's Table I in the shape :func:`pattern` reads (torque under both names)."""
    out = {}
    for key, row in experiments.PAPER_TABLE_I.items():
        out[key] = {c: {"error_norm": row["error_norm"][c], "torque_controller": row["torque"][c],
                        "torque_total": row["torque"][c]} for c in ("of2", "pid")}
    return out


class Kept:
    """Collects, while compare_files reads, the recordings the figures and gain table need."""

    def __init__(self, run: PaperRun):
        p = run.plan
        self.run = run
        self.recs: dict[str, Recording] = {}
        self.metrics: dict[str, dict] = {}
        self.trials: dict[str, dict] = {}
        self.want = {str(f) for f in run.files["table_i"] + run.files["disturbance"] + run.files["teach"]}
        self.want |= {str(f) for f in run.files["pick_place"][:1] + run.files["pick_place"][p.replays:p.replays + 1]}
        rigid = [f for f, name in run.sensitivity.items() if name.startswith("rigid")]
        self.want |= set(rigid[:1])  # for the rigid actuators' PID gains

    def __call__(self, rec: Recording | None, fr: compare.FileResult) -> None:
        key = str(fr.path)
        self.metrics[key] = fr.metrics
        if rec is not None:
            self.recs[key] = rec
            self.trials[key] = rec.data.trial

    def table_rec(self, controller: str, w: float, m: float) -> Recording | None:
        for f in self.run.files["table_i"]:
            r = self.recs.get(str(f))
            if r and r.spec.get("controller") == controller and r.spec["omega"] == w and r.spec["payload_kg"] == m:
                return r
        return None


def ratios(pairs: list[tuple[float | None, float | None]]) -> list[float]:
    """a / b of every pair where both are known and b is not 0."""
    return [a / b for a, b in pairs if a is not None and b]


def torque_views(tv: dict) -> tuple[list[dict], dict[str, dict[str, int]]]:
    """Which of our two Eq. (34) views (controller torque, total torque) each of the paper's
    torques is nearer, on a log scale, per Table I cell and controller (PID first).

    Returns:
        rows: ``{"omega", "payload", "controller" ("pid"|"of2"), "paper", "group", "near"}``, and
            ``ratio_controller``/``ratio_total`` (paper ÷ ours) where both of ours are known and
            non-zero (``near`` is None otherwise);
        count: controller → view → how many cells are nearer that view.
    """
    rows = []
    count = {"of2": {"controller": 0, "total": 0}, "pid": {"controller": 0, "total": 0}}
    for (om, m), row in tv.items():
        for c in ("pid", "of2"):
            p = experiments.PAPER_TABLE_I[(om, m)]["torque"][c]
            g = row[c + "_group"]
            tc, tt = mean(g, "torque_controller"), mean(g, "torque_total")
            out = {"omega": om, "payload": m, "controller": c, "paper": p, "group": g, "near": None}
            if tc and tt:
                rc, rt = p / tc, p / tt
                near = "controller" if abs(math.log(rc)) < abs(math.log(rt)) else "total"
                count[c][near] += 1
                out.update(ratio_controller=rc, ratio_total=rt, near=near)
            rows.append(out)
    return rows, count


def error_makeup(g: dict) -> dict:
    """What a group's Σ‖eᵢ‖₂ is made of: per joint flags in words (:func:`compare.joint_flags`),
    the share joints in a limit cycle carry (``share``, or None), whether that cycle is the main
    part (``dominant``: share ≥ 0.5), and then its two largest joints as (joint, ‖eⱼ‖₂ mean,
    cycle Hz) under ``top`` with the cell's Σ‖eᵢ‖₂ mean as ``total``."""
    flags = compare.joint_flags(g["metrics"])
    share = mean(g, "limit_cycle_error_norm_share")
    cyc = [j for j, f in enumerate(flags) if any(x.startswith("limit cycle") for x in f)]
    total = mean(g, "error_norm") or 0.0
    out = {"flags": flags, "share": share, "dominant": False, "top": [], "total": total}
    if share is not None and share >= 0.5 and cyc and total > 0.0:
        norms = {j: mean(g, f"error_norm_{JOINTS[j]}") or 0.0 for j in cyc}
        top = sorted(cyc, key=lambda j: -norms[j])[:2]
        out.update(dominant=True, top=[(j, norms[j], mean(g, f"cycle_hz_{JOINTS[j]}") or 0.0) for j in top])
    return out


def setting_agreement(tv: dict) -> tuple[list[tuple[str, bool | None]], dict, bool | None, bool | None]:
    """The Table I pattern of one robot-model setting against the paper's.

    Returns:
        (statements, the paper's answers by statement, whether every statement is answered
        as in the paper (None when one cannot be decided), the same for the statements
        without payload alone).
    """
    stm = pattern(tv, None)
    paper = dict(pattern(paper_values(), None))
    agree = all(v == paper[s] for s, v in stm)
    undefined = any(v is None for _s, v in stm)
    free = [(s, v) for s, v in stm if "without payload" in s]
    agree_free = None if any(v is None for _s, v in free) else all(v == paper[s] for s, v in free)
    return stm, paper, None if undefined else agree, agree_free

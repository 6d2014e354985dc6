"""The one table of ``of2 bench``'s figures: each key with its unit, where in a run's details
it is read from, and its target (with the floor it is judged against, measured in the same
run). :data:`KEYS`, the table ``of2 bench`` prints and the ``targets`` of ``--json`` all
come from here; what each figure means and how it is measured: docs/performance.md."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Figure:
    """One figure of a bench run.

    Attributes:
        key: its name in the flat figures (``--json``).
        unit: how it is printed: ``us`` (µs), ``x`` (a factor), ``ratio`` (a dimensionless
            ratio), ``share`` (a fraction printed as %), ``mb``, ``core%`` (% of one core),
            ``trials/h``, ``msg/s``, ``s``, ``count``, or ``""`` (printed as it is; not a row of
            the table when it is not a number).
        row: where in the run's details the figure is read (a path of keys, e.g.
            ``("lockstep", "loop_rtt_us", "p50")``); None for a figure computed from others
            (:func:`of2tools.bench.harness.derive`) or from the machine.
    """

    key: str
    unit: str
    row: tuple[str, ...] | None = None


def _per(key: str, unit: str, row: tuple[str, ...], names: tuple[str, ...]) -> tuple[Figure, ...]:
    """One figure per service: ``<key>_<name>``, read at ``row + (name,)``."""
    return tuple(Figure(f"{key}_{n}", unit, (*row, n)) for n in names)


SERVICES = ("sim", "controller", "recorder")

FIGURES: tuple[Figure, ...] = (
    Figure("zenoh_rtt_us_p50", "us", ("zenoh", "p50")),
    Figure("zenoh_rtt_us_p99", "us", ("zenoh", "p99")),
    Figure("loop_rtt_us_p50", "us", ("lockstep", "loop_rtt_us", "p50")),
    Figure("loop_rtt_us_p99", "us", ("lockstep", "loop_rtt_us", "p99")),
    Figure("lockstep_realtime_factor", "x", ("lockstep", "realtime_factor")),
    Figure("inprocess_realtime_factor", "x", ("inprocess", "realtime_factor")),
    Figure("realtime_deadline_miss_ratio", "share", ("realtime", "deadline_miss_ratio")),
    Figure("realtime_jitter_us_p50", "us", ("realtime", "jitter_us", "p50")),
    Figure("realtime_jitter_us_p99", "us", ("realtime", "jitter_us", "p99")),
    Figure("realtime_jitter_us_max", "us", ("realtime", "jitter_us", "max")),
    Figure("realtime_overruns", "count", ("realtime", "overruns")),
    Figure("realtime_floor_miss_ratio", "share", ("realtime_floor", "miss_ratio")),
    Figure("realtime_floor_jitter_us_p99", "us", ("realtime_floor", "jitter_us", "p99")),
    Figure("realtime_floor_jitter_us_max", "us", ("realtime_floor", "jitter_us", "max")),
    Figure("realtime_floor_rtt_us_p50", "us", ("realtime_floor_rtt", "p50")),
    Figure("realtime_floor_rtt_us_p99", "us", ("realtime_floor_rtt", "p99")),
    Figure("realtime_floor_rtt_miss_ratio", "share", ("realtime_floor_rtt", "miss_ratio")),
    Figure("realtime_rt_neighbours", "count"),
    Figure("of2_step_us", "us", ("steps", "of2_step_us")),
    Figure("pid_step_us", "us", ("steps", "pid_step_us")),
    Figure("recorder_msgs_per_s", "msg/s", ("recorder", "msgs_per_s")),
    Figure("recorder_lost", "count", ("recorder", "lost")),
    Figure("recorder_cpu_us_per_msg", "us", ("recorder", "cpu_us_per_msg")),
    *_per("cpu_us_per_step", "us", ("lockstep", "cpu_us_per_step"), SERVICES),
    Figure("cpu_us_per_step_total", "us"),
    Figure("loop_rtt_ratio", "ratio"),
    Figure("lockstep_floor_factor", "x"),
    Figure("lockstep_floor_ratio", "ratio"),
    Figure("inprocess_step_us", "us", ("inprocess", "step_us")),
    Figure("inprocess_cpu_us_per_step", "us", ("inprocess", "cpu_us_per_step")),
    Figure("inprocess_trials_per_hour_per_core", "trials/h", ("inprocess", "trials_per_hour_per_core")),
    *_per("rss_peak_mb", "mb", ("rss_peak_mb",), SERVICES),
    Figure("idle_cpu_percent", "core%"),
    Figure("scheduling", ""),
    Figure("scale", ""),
    Figure("cpu_count", ""),
    Figure("cpu_model", ""),
    Figure("machine", ""),
    # the realtime loop's round trip against the paced bare round trip of the same run
    Figure("realtime_loop_rtt_us_p50", "us", ("realtime", "loop_rtt_us", "p50")),
    # the recorder blast's offered rate as the sender achieved it (the recorder's ceiling in that run)
    Figure("recorder_offered_msgs_per_s", "msg/s", ("recorder", "publish_msgs_per_s")),
    # CPU seconds of one 20 s in-process trial (20,000 steps × the in-process CPU per step)
    Figure("inprocess_cpu_s_per_trial", "s"),
    # every target of TARGETS with its floor from the same run, the ratio and whether it is met
    Figure("targets", ""),
)
KEYS = tuple(f.key for f in FIGURES)
BY_KEY = {f.key: f for f in FIGURES}
# Figures that are not numbers (or describe the machine): neither medians nor table rows.
NOT_NUMERIC = frozenset(("scheduling", "scale", "cpu_count", "cpu_model", "machine", "targets"))


@dataclass(frozen=True)
class Target:
    """A target: ``key`` compared by ``op`` (``<=``, ``>=``) with ``bound``; with ``relative``
    the bound is a multiple of the floor ``floor`` measured in the same run (else ``floor``,
    when given, is only reported beside the figure, with the ratio to it)."""

    key: str
    op: str
    bound: float
    text: str
    floor: str | None = None
    relative: bool = False


# The targets (docs/performance.md; a 2-core machine, medians of --repeat 3), then the older ones still
# reported. The floors are this run's: the paced bare Zenoh round trip and the bare tick
# loop for the realtime figures, the in-process step (the same work without a bus) for the
# CPU per step, the bare back-to-back round trip for the loop, the blast's offered rate
# for the recorder.
TARGETS: tuple[Target, ...] = (
    Target("cpu_us_per_step_total", "<=", 350.0, "≤ 350 µs", floor="inprocess_cpu_us_per_step"),
    Target("realtime_deadline_miss_ratio", "<=", 2.0, "≤ 2 × paced floor", floor="realtime_floor_rtt_miss_ratio",
           relative=True),
    Target("realtime_loop_rtt_us_p50", "<=", 1.3, "≤ 1.3 × paced floor", floor="realtime_floor_rtt_us_p50",
           relative=True),
    Target("realtime_jitter_us_p99", "<=", 200.0, "≤ 200 µs", floor="realtime_floor_jitter_us_p99"),
    Target("inprocess_realtime_factor", ">=", 30.0, "≥ 30×"),
    Target("inprocess_cpu_s_per_trial", "<=", 0.7, "≤ 0.7 s a 20 s trial"),
    Target("recorder_msgs_per_s", ">=", 40000.0, "≥ 40,000 msg/s", floor="recorder_offered_msgs_per_s"),
    Target("recorder_lost", "<=", 0, "0"),
    Target("idle_cpu_percent", "<=", 1.0, "≤ 1 % of a core"),
    Target("loop_rtt_us_p50", "<=", 1.3, "≤ 1.3 × bare Zenoh", floor="zenoh_rtt_us_p50", relative=True),
    Target("lockstep_floor_ratio", ">=", 0.7, "≥ 0.7 × floor"),
    Target("of2_step_us", "<=", 10.0, "≤ 10 µs"),
)


def target_rows(fig: dict[str, Any]) -> list[dict[str, Any]]:
    """Per target: ``figure``, ``value``, ``floor_key``, ``floor`` (this run's), ``ratio``
    (value / floor), ``target`` (its text), ``met`` (None when a number it needs is missing)."""
    rows = []
    for t in TARGETS:
        v = fig.get(t.key)
        base = fig.get(t.floor) if t.floor else None
        ratio = v / base if isinstance(v, (int, float)) and isinstance(base, (int, float)) and base else None
        if v is None or (t.relative and base is None):
            met = None
        elif t.relative:
            # a floor of 0 (no paced round trip over the deadline): the figure itself must be 0
            met = (v <= t.bound * base) if t.op == "<=" else (v >= t.bound * base)
        else:
            met = v <= t.bound if t.op == "<=" else v >= t.bound
        rows.append({"figure": t.key, "value": v, "floor_key": t.floor, "floor": base, "ratio": ratio,
                     "target": t.text, "met": met})
    return rows


def check_targets(fig: dict[str, Any]) -> list[tuple[str, str, bool | None]]:
    """``(key, target text, met)`` per target of :data:`TARGETS`; met is None when not measured."""
    return [(r["figure"], r["target"], r["met"]) for r in target_rows(fig)]


_FORMATS = {
    "share": lambda v: f"{100 * v:.3f} %",
    "x": lambda v: f"{v:.1f}×",
    "ratio": lambda v: f"{v:.2f}×",
    "mb": lambda v: f"{v:.0f} MB",
    "core%": lambda v: f"{v:.2f} % of a core",
    "trials/h": lambda v: f"{v:,.0f} trials/h",
    "msg/s": lambda v: f"{v:,.0f} msg/s",
    "s": lambda v: f"{v:.2f} s",
    "us": lambda v: f"{v:.1f} µs" if v >= 10 else f"{v:.2f} µs",
}
# Units of figures outside FIGURES (the ROS section's), by how their names end.
_NAME_UNITS = (("miss_ratio", "share"), ("_factor", "x"), ("_ratio", "ratio"), ("_us", "us"))


def fmt(key: str, v: Any) -> str:
    """A figure with its unit (from :data:`FIGURES`; keys outside it by their name's ending)."""
    if v is None:
        return "—"
    if key in BY_KEY:
        unit = BY_KEY[key].unit
    else:
        unit = next((u for end, u in _NAME_UNITS if key.endswith(end)), "us" if "_us_" in key else "")
    if not isinstance(v, (int, float)) or unit not in _FORMATS:
        return str(v)
    if unit == "us" and key.startswith("cpu_us_per_step"):
        return f"{v:.0f} µs"
    return _FORMATS[unit](v)


def read(det: dict[str, Any], row: tuple[str, ...]) -> Any:
    """The value at ``row`` in a run's details, or None where the part was not run."""
    v: Any = det
    for k in row:
        if not isinstance(v, dict) or k not in v:
            return None
        v = v[k]
    return v

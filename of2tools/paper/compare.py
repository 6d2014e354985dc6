"""Compare recordings: metrics per file, grouped by condition and controller, mean ± sd.

:func:`compare_files` is what ``of2 compare`` prints and what ``of2 paper`` builds its
report from, so every number in a report can be regenerated from the files it lists.
Standard deviations are sample standard deviations (ddof = 1) over the files of a group;
a group of one file has sd 0. A metric that is undefined (None) in any file of a group
has mean None there: e.g. a push the joint never returned from within the record.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from of2 import metrics as of2_metrics
from of2.errors import RecordingError
from of2.robot import JOINTS

from of2tools.paper import analyze

# Metrics shown per kind, in order, with their column headings (units).
COLUMNS: dict[str, tuple[tuple[str, str], ...]] = {
    "tracking": (("error_norm", "Eq33 rad"), ("error_norm_without_wrists", "Eq33 w/o wrists"),
                 ("limit_cycle_error_norm_share", "cycle share"),
                 ("torque_controller", "Eq34 ctrl N·m"), ("torque_total", "Eq34 total N·m")),
    "pick_place": (("error_norm", "Eq33 rad"), ("torque_controller", "Eq34 ctrl N·m"),
                   ("torque_total", "Eq34 total N·m"), ("contact_table_peak", "table peak N"),
                   ("contact_table_impulse", "table N·s"), ("contact_object_peak", "cube peak N"),
                   ("contact_object_impulse", "cube N·s"), ("placed", "placed")),
    "disturbance": (("error_at_push", "|e| at push rad"), ("peak_deviation", "peak dev rad"),
                    ("time_to_return", "return s"), ("push_impulse", "push N·s"),
                    ("s0_torque_peak_controller", "s0 peak ctrl N·m"), ("s0_torque_peak_total", "s0 peak total N·m"),
                    ("torque_controller", "Eq34 ctrl N·m"), ("torque_total", "Eq34 total N·m")),
    "teach": (("duration_s", "length s"), ("grasp_time", "grasp s"), ("release_time", "release s"),
              ("place_error_m", "place err m"), ("contact_table_peak", "table peak N"),
              ("contact_object_peak", "cube peak N"), ("operator_force_peak", "operator peak N")),
}
CONTROLLER_ORDER = ("OF²", "PID r=0.3", "PID r=1", "PID raw")


@dataclass
class FileResult:
    path: Path
    kind: str
    condition: str
    controller: str
    params: dict
    trial_id: str
    metrics: dict[str, float | None]
    condition_key: tuple = ()
    controller_key: tuple = ()

    def as_dict(self) -> dict:
        return {"path": str(self.path), "kind": self.kind, "condition": self.condition,
                "controller": self.controller, "params": self.params, "trial_id": self.trial_id,
                "metrics": self.metrics}


def aggregate(values: list[float | None]) -> dict[str, Any]:
    """``{"mean", "sd", "n"}`` of a metric over a group (None if any value is None)."""
    n = len(values)
    if n == 0 or any(v is None for v in values):
        return {"mean": None, "sd": None, "n": n}
    a = np.array(values, dtype=float)
    return {"mean": float(a.mean()), "sd": float(a.std(ddof=1)) if n > 1 else 0.0, "n": n}


def analyse_file(path: str | Path, keep: bool = False) -> tuple[FileResult, analyze.Recording | None]:
    """Read one recording and compute its metrics; return the recording too when ``keep``.

    A plain function of a path, so it can run in a worker process while trials go on.
    """
    rec = analyze.load(path)
    try:
        desc = analyze.describe(rec)
    except (KeyError, TypeError, ValueError) as exc:  # a spec of another version, or hand-made
        raise RecordingError(f"{rec.path}: its stored trial configuration lacks or garbles {exc} "
                             f"(kind {rec.kind!r}); was it written by this version of of2?") from None
    fr = FileResult(rec.path, desc["kind"], desc["condition"], desc["controller"], desc["params"],
                    str(rec.data.trial.get("trial_id", "")), analyze.file_metrics(rec),
                    desc["condition_key"], desc["controller_key"])
    return fr, (rec if keep else None)


class Prefetch:
    """Analyses recordings in a worker process as soon as they are written.

    ``of2 paper`` hands each new file to :meth:`submit` while the next trial runs (the
    lockstep loop leaves most of a core idle on a 2-core machine), so the report does not
    read 50 files at the end. The results are exactly :func:`analyse_file`'s.
    """

    def __init__(self, workers: int = 1):
        # here, not at the top: only a prefetching report starts worker processes
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        # spawn, not fork: the parent holds a Zenoh session and its threads
        self._pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
        self.futures: dict[str, Any] = {}

    def submit(self, path: str | Path, keep: bool = False) -> None:
        self.futures[str(path)] = self._pool.submit(analyse_file, str(path), keep)

    def get(self, path: str | Path) -> tuple[FileResult, analyze.Recording | None] | None:
        fut = self.futures.get(str(path))
        return None if fut is None else fut.result()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> "Prefetch":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def compare_files(paths: Iterable[str | Path],
                  on_loaded: Callable[[analyze.Recording | None, FileResult], None] | None = None, *,
                  keep: Iterable[str | Path] = (), prefetch: Prefetch | None = None) -> dict[str, Any]:
    """Metrics of every file and their groups.

    Args:
        paths: MCAP recordings of this project.
        on_loaded: called with each file's result in order, with its recording when the
            path is in ``keep`` (else None): the report keeps the arrays it plots, so no
            file is read twice.
        keep: paths whose recordings ``on_loaded`` receives.
        prefetch: results already computed (or under way) in a worker process.

    Returns:
        ``{"files": [FileResult.as_dict()...], "groups": [{"kind", "condition", "controller",
        "n", "files", "metrics": {name: {"mean", "sd", "n"}}}...]}``, groups ordered by kind,
        condition, then controller.

    Raises:
        RecordingError: a file is not a readable recording of this project.
    """
    keep = {str(k) for k in keep}
    files: list[FileResult] = []
    for p in paths:
        got = prefetch.get(p) if prefetch is not None else None
        if got is None or (got[1] is None and str(p) in keep):
            got = analyse_file(p, str(p) in keep)
        fr, rec = got
        files.append(fr)
        if on_loaded is not None:
            on_loaded(rec, fr)
    groups: dict[tuple[tuple, tuple], list[FileResult]] = {}
    for fr in files:
        groups.setdefault((fr.condition_key, fr.controller_key), []).append(fr)

    def order(key: tuple[tuple, tuple]) -> tuple:
        first = groups[key][0]
        ctl = first.controller
        rank = CONTROLLER_ORDER.index(ctl) if ctl in CONTROLLER_ORDER else len(CONTROLLER_ORDER)
        return analyze.KINDS.index(first.kind), first.condition, rank, ctl

    out_groups = []
    for key in sorted(groups, key=order):
        members = groups[key]
        first = members[0]
        names = sorted({m for fr in members for m in fr.metrics})
        out_groups.append({"kind": first.kind, "condition": first.condition, "controller": first.controller,
                           "condition_key": key[0], "controller_key": key[1], "n": len(members),
                           "files": [str(fr.path) for fr in members], "params": first.params,
                           "metrics": {m: aggregate([fr.metrics.get(m) for fr in members]) for m in names}})
    return {"files": [fr.as_dict() for fr in files], "groups": out_groups}


def fmt(agg: dict[str, Any] | None, digits: int = 2) -> str:
    """One aggregated metric as text: ``12.34`` for a single file, ``12.34 ± 0.56`` for more,
    ``—`` when undefined. The report and ``of2 compare`` print numbers only through this."""
    if agg is None or agg.get("mean") is None:
        return "—"
    m = agg["mean"]
    if not math.isfinite(m):
        return "—"
    text = f"{m:.{digits}f}"
    if agg.get("n", 1) > 1:
        text += f" ± {agg['sd']:.{digits}f}"
    return text


def group_index(result: dict[str, Any]) -> dict[tuple[tuple, tuple], dict]:
    """(condition key, controller key) → group, for looking values up by structure
    (:func:`analyze.tracking_condition`, :func:`analyze.controller_key`), never by label."""
    def deep(v: Any) -> Any:  # keys that went through JSON come back as lists
        return tuple(deep(x) for x in v) if isinstance(v, (list, tuple)) else v

    return {(deep(g["condition_key"]), deep(g["controller_key"])): g for g in result["groups"]}


def joint_flags(group_metrics: dict[str, dict]) -> list[list[str]]:
    """Words for what dominates each joint's numbers in a group, from the group's means.

    A joint is flagged "limit cycle f Hz" when its spectral peak above a few Hz carries, on
    the group mean, at least of2.metrics.LIMIT_CYCLE_DOMINANT_SHARE of its varying error's energy, and "saturated
    p %" when its controller torque sits at the effort limit at least
    SATURATION_DOMINANT_FRACTION of the time (see of2.metrics.joint_diagnostics). Returns
    (7,) lists, empty where nothing dominates or the metrics are absent.
    """
    out: list[list[str]] = []
    for name in JOINTS:
        words: list[str] = []
        share = (group_metrics.get(f"cycle_share_varying_{name}") or {}).get("mean")
        total = (group_metrics.get(f"cycle_share_{name}") or {}).get("mean")
        hz = (group_metrics.get(f"cycle_hz_{name}") or {}).get("mean")
        sat = (group_metrics.get(f"saturation_{name}") or {}).get("mean")
        if share is not None and hz is not None and share >= of2_metrics.LIMIT_CYCLE_DOMINANT_SHARE:
            words.append(f"limit cycle {hz:.0f} Hz ({100 * share:.0f} % of its varying error, "
                         f"{100 * (total or 0.0):.0f} % of Σe²)")
        if sat is not None and sat >= of2_metrics.SATURATION_DOMINANT_FRACTION:
            words.append(f"saturated {100 * sat:.0f} % of the time")
        out.append(words)
    return out


def flag_sentence(group: dict) -> str:
    """One sentence naming the joints whose limit cycle or saturation dominates a group's
    Eq. (33), and how much of Σ‖eᵢ‖₂ they carry; "" when none does."""
    flags = joint_flags(group["metrics"])
    parts = [f"{JOINTS[j]} {' and '.join(w)}" for j, w in enumerate(flags) if w]
    if not parts:
        return ""
    share = (group["metrics"].get("limit_cycle_error_norm_share") or {}).get("mean")
    tail = (f"; joints in a limit cycle carry {100 * share:.0f} % of Eq. (33)" if share else "")
    return "dominated by: " + "; ".join(parts) + tail

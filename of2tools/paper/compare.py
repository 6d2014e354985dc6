"""Compare recordings: metrics per file, grouped by condition and controller, mean ± sd.

:func:`compare_files` is what ``of2 compare`` prints and what ``of2 paper`` builds its
report from, so every number in a report can be regenerated from the files it lists.
Standard deviations are sample standard deviations (ddof = 1) over the files of a group;
a group of one file has sd 0. A metric that is undefined (None) in any file of a group
has mean None there: e.g. a push the joint never returned from within the record.

A group holds files of one condition, one controller and one number of steps N: Eq. (33)
sums ‖eᵢ‖₂ over the steps and grows like √N, so a trial cut short (a fragment rebuilt by
``of2 recover``, a trial stopped early) is never averaged with full-length ones; it is a
group of its own, marked. A group whose files were made with different physics versions
(:data:`of2.recording.PHYSICS_VERSIONS`) carries a warning naming them. Unreadable files
are skipped and named (``skipped``), unless ``strict``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from of2 import metrics as of2_metrics
from of2 import recording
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
    samples: int | None = None  # the steps Eq. (33) sums over; None for a demonstration (no reference)
    recovered: dict | None = None  # of2.recording.recovered_fragment: rebuilt from a file cut short
    physics: dict[str, str] = dataclasses.field(default_factory=dict)  # of2.recording.physics_versions

    def as_dict(self) -> dict:
        return {"path": str(self.path), "kind": self.kind, "condition": self.condition,
                "controller": self.controller, "params": self.params, "trial_id": self.trial_id,
                "samples": self.samples, "recovered": self.recovered is not None, "physics": self.physics,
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
    metrics = analyze.file_metrics(rec)
    samples = metrics.get("samples") if rec.kind != "teach" else None
    fr = FileResult(rec.path, desc["kind"], desc["condition"], desc["controller"], desc["params"],
                    str(rec.data.trial.get("trial_id", "")), metrics, desc["condition_key"], desc["controller_key"],
                    samples=None if samples is None else int(samples),
                    recovered=recording.recovered_fragment(rec.data.metadata),
                    physics=recording.physics_versions(rec.data.trial))
    return fr, (rec if keep else None)


class Prefetch:
    """Analyses recordings in a worker process as soon as they are written.

    ``of2 paper`` hands each new file to :meth:`submit` while the next trial runs (the
    lockstep loop leaves most of a core idle on a 2-core machine), so the report does not
    read 50 files at the end. The results are exactly :func:`analyse_file`'s.
    """

    def __init__(self, workers: int = 1):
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
                  keep: Iterable[str | Path] = (), prefetch: Prefetch | None = None,
                  strict: bool = False) -> dict[str, Any]:
    """Metrics of every file and their groups.

    Args:
        paths: MCAP recordings of this project.
        on_loaded: called with each file's result in order, with its recording when the
            path is in ``keep`` (else None): the report keeps the arrays it plots, so no
            file is read twice.
        keep: paths whose recordings ``on_loaded`` receives.
        prefetch: results already computed (or under way) in a worker process.
        strict: raise on the first unreadable file instead of skipping it.

    Returns:
        ``{"files": [FileResult.as_dict()...], "skipped": [{"path", "reason"}...], "groups":
        [{"kind", "condition", "controller", "samples", "n", "files", "recovered",
        "physics_versions", "warnings", "metrics": {name: {"mean", "sd", "n"}}}...]}``, groups
        ordered by kind, condition, controller, then N (the longest first). ``recovered``
        lists the group's fragments; ``physics_versions`` is ``{package: {version: files}}``
        for each package whose version differs within the group (at the top: among all files).

    Raises:
        RecordingError: no file is a readable recording of this project (or, with ``strict``,
            one is not).
    """
    keep = {str(k) for k in keep}

    def read(p: str | Path) -> FileResult:
        got = prefetch.get(p) if prefetch is not None else None
        if got is None or (got[1] is None and str(p) in keep):
            got = analyse_file(p, str(p) in keep)
        fr, rec = got
        if on_loaded is not None:
            on_loaded(rec, fr)
        return fr

    done, skipped = recording.read_each(list(paths), read, strict=strict)
    files = [fr for _p, fr in done]
    groups: dict[tuple[tuple, tuple, int | None], list[FileResult]] = {}
    for fr in files:
        groups.setdefault((fr.condition_key, fr.controller_key, fr.samples), []).append(fr)

    def order(key: tuple[tuple, tuple, int | None]) -> tuple:
        first = groups[key][0]
        ctl = first.controller
        rank = CONTROLLER_ORDER.index(ctl) if ctl in CONTROLLER_ORDER else len(CONTROLLER_ORDER)
        return analyze.KINDS.index(first.kind), first.condition, rank, ctl, -(key[2] or 0)

    out_groups = []
    for key in sorted(groups, key=order):
        members = groups[key]
        first = members[0]
        names = sorted({m for fr in members for m in fr.metrics})
        mixed = _mixed_versions(members)
        out_groups.append({"kind": first.kind, "condition": first.condition, "controller": first.controller,
                           "condition_key": key[0], "controller_key": key[1], "samples": key[2],
                           "n": len(members), "files": [str(fr.path) for fr in members], "params": first.params,
                           "recovered": [str(fr.path) for fr in members if fr.recovered is not None],
                           "physics_versions": mixed, "warnings": _group_warnings(first, members, mixed),
                           "metrics": {m: aggregate([fr.metrics.get(m) for fr in members]) for m in names}})
    _mark_lengths(out_groups)
    return {"files": [fr.as_dict() for fr in files], "skipped": [s.as_dict() for s in skipped],
            "physics_versions": _mixed_versions(files), "groups": out_groups}


def _mixed_versions(members: list[FileResult]) -> dict[str, dict[str, int]]:
    """``{package: {version: files}}`` of each physics package whose stated version differs
    between the files of a group."""
    out: dict[str, dict[str, int]] = {}
    for name in recording.PHYSICS_VERSIONS:
        seen: dict[str, int] = {}
        for fr in members:
            v = fr.physics.get(name, "not stated")
            seen[v] = seen.get(v, 0) + 1
        if len(seen) > 1:
            out[name] = seen
    return out


def _group_warnings(first: FileResult, members: list[FileResult], mixed: dict[str, dict[str, int]]) -> list[str]:
    words = []
    if mixed:
        what = "; ".join(f"{name} " + ", ".join(f"{v} ×{n}" for v, n in seen.items()) for name, seen in mixed.items())
        words.append(f"{first.controller}, {first.condition}: the {len(members)} files were made with different "
                     f"physics versions ({what}); lockstep results are bit-identical only on the same versions "
                     "(docs/reproducibility.md)")
    return words


def _mark_lengths(groups: list[dict]) -> None:
    """Give each group a ``label``: its controller, with its N and "recovered" when its condition
    holds groups of another N or the group holds fragments (so no two rows look alike)."""
    lengths: dict[tuple, set] = {}
    for g in groups:
        lengths.setdefault((g["condition_key"],), set()).add(g["samples"])
    for g in groups:
        marks = []
        if len(lengths[(g["condition_key"],)]) > 1 and g["samples"] is not None:
            marks.append(f"N={g['samples']}")
        if g["recovered"]:
            marks.append("recovered" if len(g["recovered"]) == g["n"] else f"{len(g['recovered'])} recovered")
        g["label"] = g["controller"] + (f" [{', '.join(marks)}]" if marks else "")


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

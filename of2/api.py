"""A small Python API over recordings, for notebooks and scripts: :func:`load`.

    >>> import of2
    >>> trial = of2.load("runs/tracking-of2-w1-m0-sea-….mcap")
    >>> trial.spec["controller"], trial.metrics()["error_norm"]      # Eq. (33), rad
    >>> trial.states.plot(x="t", y=["q_e1", "q_d_e1"])               # pandas DataFrame, one row per step
    >>> of2.load("runs/").table()                                     # one row per trial: parameters and metrics

Everything comes from the file, through the recording format's one reader
(:func:`of2.recording.read_trial`); the metrics are :func:`of2.analysis.trial_metrics`,
the numbers ``of2 compare`` prints for every kind of trial (tracking, pick and place, push,
teaching). The controller's telemetry (the OF²
signals e_f, r_f, p, τ̂_d, the sign term) is the largest stream and is decoded only when
:attr:`Trial.telemetry` is first asked for.

Column names: one column per joint, ``<signal>_<joint>`` with joints ``s0 s1 e0 e1 w0 w1
w2`` (e.g. ``q_e1``, rad); times ``t`` in simulated seconds since the trial started, ``seq``
the sim's step index. Units: rad, rad/s, N·m, N, m.

A trial loads lazily: :func:`load` checks only that the file exists; the file is read on
the first access to its data and kept. ``t_start``/``t_end`` cut every stream (and the
metrics) to a window of simulated time, and only the part of the file that holds the
window is decompressed and decoded (a 1 s window of a 20 s recording: 0.12 s of CPU
instead of 2.3 s, docs/python-api.md).
"""

from __future__ import annotations

import json
import math
import re
import warnings
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterable, Iterator

import numpy as np

from . import analysis, recording, wire
from .errors import RecordingError
from .recording import TrialData
from .robot import JOINTS, N_JOINTS

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["load", "Trial", "Trials", "flat_params", "column_name"]


def _pd():
    """pandas, imported on first use: ``import of2`` (every service does) must not cost its
    import time and memory; only a notebook asking for a table does."""
    import pandas

    return pandas

# Telemetry fields of seven values each (schemas/ControllerTelemetry.json); OF² sends all,
# the PID path only e and command.
TELEMETRY_SIGNALS = ("e", "e_f", "r_f", "p", "tau_d_hat", "sgn", "tau", "command")
# Spec values longer than this as JSON (a replay's sampled trajectory) stay out of the
# parameter columns: they are in the file's metadata.
MAX_PARAM_TEXT = 200


def load(path: str | Path | Iterable[str | Path], *, t_start: float | None = None,
         t_end: float | None = None, strict: bool = False) -> "Trial | Trials":
    """Open a recording (a :class:`Trial`) or a folder or list of them (:class:`Trials`).

    Args:
        path: an MCAP file written by of2; a folder (every ``*.mcap`` under it); or a list
            of files and folders.
        t_start, t_end: keep only the steps with ``t_start ≤ t ≤ t_end`` (simulated s);
            None = from the start / to the end.
        strict: for many recordings: raise on the first that is not readable, instead of
            leaving it out of :meth:`Trials.table` / :meth:`Trials.steps` with a warning.

    Raises:
        RecordingError: a path that does not exist, a folder without recordings; a file
            that is not a recording of this project raises when its data is first read.
        ValueError: a window that is not finite or ends before it starts.
    """
    if isinstance(path, (str, Path)) and not Path(path).is_dir():
        if not Path(path).exists():
            raise RecordingError(f"{path}: no such file or folder")
        return Trial(path, t_start=t_start, t_end=t_end)
    return Trials([Trial(f, t_start=t_start, t_end=t_end) for f in recording.find_recordings(path)], strict=strict)


def _check_window(t_start: float | None, t_end: float | None) -> None:
    for name, v in (("t_start", t_start), ("t_end", t_end)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)):
            raise ValueError(f"{name} must be a finite number of seconds or None, got {v!r}")
    if t_start is not None and t_end is not None and t_end < t_start:
        raise ValueError(f"t_end ({t_end} s) is before t_start ({t_start} s)")


def _joint_columns(name: str, a: np.ndarray) -> dict[str, np.ndarray]:
    """``{name_s0: a[:, 0], …}`` of an (N, 7) array."""
    return {f"{name}_{j}": a[:, i] for i, j in enumerate(JOINTS)}


def column_name(name: str) -> str:
    """A name as a table column of this project (docs/python-api.md, "Column names"): every
    run of characters other than letters, digits and ``_`` becomes one ``_``, none at the
    ends, so ``sea.spring_stiffness[w2]`` → ``sea_spring_stiffness_w2``."""
    return re.sub(r"[^0-9A-Za-z_]+", "_", name).strip("_")


def flat_params(spec: dict[str, Any] | None) -> dict[str, Any]:
    """A trial spec as flat columns: nested maps joined with ``_`` (``gains_k2``), lists of
    seven numbers one column per joint (``q0_e1``), other short lists as JSON text; values
    longer than :data:`MAX_PARAM_TEXT` characters as JSON (a sampled trajectory) are left out."""
    out: dict[str, Any] = {}

    def put(key: str, v: Any) -> None:
        if isinstance(v, dict):
            for k, x in v.items():
                put(f"{key}_{k}" if key else str(k), x)
        elif isinstance(v, (list, tuple)):
            if len(v) == N_JOINTS and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
                for j, x in zip(JOINTS, v):
                    out[f"{key}_{j}"] = float(x)
            else:
                text = json.dumps(v)
                if len(text) <= MAX_PARAM_TEXT:
                    out[key] = text
        elif isinstance(v, str):
            if len(v) <= MAX_PARAM_TEXT:
                out[key] = v
        else:
            out[key] = v

    put("", spec or {})
    return out


def _window(d: TrialData, t_start: float | None, t_end: float | None) -> TrialData:
    """``d`` cut to the steps with t in [t_start, t_end]; commands by step index, contacts
    and events (those with a simulated time) by t."""
    if t_start is None and t_end is None:
        return d
    lo = -math.inf if t_start is None else t_start
    hi = math.inf if t_end is None else t_end
    keep = (d.t >= lo) & (d.t <= hi)
    if not keep.any():
        raise RecordingError(f"{d.path}: no step between t = {lo:g} and {hi:g} s "
                             f"(the recording spans {d.t[0]:g}–{d.t[-1]:g} s)")
    seqs = d.seq[keep]
    cmd_keep = np.isin(d.commands["seq"], seqs)
    contacts = None
    if d.contacts is not None:
        ck = (d.contacts["t"] >= lo) & (d.contacts["t"] <= hi)
        contacts = {k: v[ck] for k, v in d.contacts.items()}
    return replace(
        d, seq=seqs, t=d.t[keep], q=d.q[keep], qdot=d.qdot[keep], effort=d.effort[keep],
        commanded_effort=d.commanded_effort[keep], gravity=d.gravity[keep], q_d=d.q_d[keep],
        holding=d.holding[keep], commands={k: v[cmd_keep] for k, v in d.commands.items()}, contacts=contacts,
        events=[e for e in d.events if isinstance(e.get("t"), (int, float)) and lo <= e["t"] <= hi])


class Trial:
    """One recording, read on first use. See the module docstring for names and units.

    Arrays (numpy, joint order [s0 … w2]): :attr:`t`, :attr:`seq` (N,); :attr:`q`,
    :attr:`qdot`, :attr:`q_d` (NaN where no reference answered the step), :attr:`tau`
    (the controller's own torque: OF²'s command, the PID's output), :attr:`tau_total`
    (measured joint torque, with the robot's gravity compensation), :attr:`gravity` (N, 7).

    DataFrames: :attr:`states` (one row per step: the above and e = q_d − q),
    :attr:`commands`, :attr:`telemetry`, :attr:`contacts`, :attr:`events`, and
    :meth:`steps` (everything per step, the parameters as columns, as ``of2 export`` writes).
    """

    def __init__(self, path: str | Path, *, t_start: float | None = None, t_end: float | None = None):
        _check_window(t_start, t_end)
        self.path = Path(path)
        self.t_start, self.t_end = t_start, t_end
        self._data: TrialData | None = None
        self._telemetry: pd.DataFrame | None = None

    def __repr__(self) -> str:
        window = "" if self.t_start is None and self.t_end is None else f", t_start={self.t_start}, t_end={self.t_end}"
        return f"Trial({str(self.path)!r}{window})"

    # --- the file --------------------------------------------------------------------------
    @property
    def data(self) -> TrialData:
        """The arrays of :func:`of2.recording.read_trial`, cut to the window (read once).

        Raises:
            RecordingError: not a recording of this project, damaged, or nothing in the window.
        """
        if self._data is None:
            raw = recording.read_trial(self.path, self.t_start, self.t_end)  # skips what lies outside
            self._data = _window(raw, self.t_start, self.t_end)  # and cuts the edges exactly
        return self._data

    @property
    def metadata(self) -> dict[str, dict[str, Any]]:
        """Every MCAP metadata record by name (``of2.trial``, ``of2.summary``…), values decoded."""
        return self.data.metadata

    @property
    def spec(self) -> dict[str, Any]:
        """The trial's configuration as stored at recording time (a TrialSpec as a map; {} if none)."""
        return self.data.spec or {}

    @property
    def trial_id(self) -> str:
        return str(self.data.trial.get("trial_id", ""))

    @property
    def params(self) -> dict[str, Any]:
        """:func:`flat_params` of :attr:`spec`: the columns a table of trials is grouped by."""
        return flat_params(self.spec)

    # --- arrays ------------------------------------------------------------------------------
    t = property(lambda self: self.data.t, doc="simulated time of each step, (N,) s")
    seq = property(lambda self: self.data.seq, doc="the sim's step index, (N,)")
    q = property(lambda self: self.data.q, doc="measured joint positions, (N, 7) rad")
    qdot = property(lambda self: self.data.qdot, doc="joint velocities (recorded, not read by OF²), (N, 7) rad/s")
    q_d = property(lambda self: self.data.q_d, doc="desired positions, (N, 7) rad; NaN rows without a reference")
    tau = property(lambda self: self.data.commanded_effort,
                   doc="the controller's own torque as the sim applied it in the step that produced each state "
                       "(the command answering the previous state), (N, 7) N·m")
    tau_total = property(lambda self: self.data.effort, doc="measured joint torque incl. gravity comp., (N, 7) N·m")
    gravity = property(lambda self: self.data.gravity, doc="the robot's gravity compensation, (N, 7) N·m")

    # --- DataFrames --------------------------------------------------------------------------
    @property
    def states(self) -> pd.DataFrame:
        """One row per step: ``seq``, ``t``, ``holding`` and per joint ``q``, ``q_d``, ``e`` (= q_d − q),
        ``qdot``, ``tau`` (controller), ``tau_total``, ``gravity``."""
        d = self.data
        cols: dict[str, Any] = {"seq": d.seq, "t": d.t, "holding": d.holding}
        for name, a in (("q", d.q), ("q_d", d.q_d), ("e", d.q_d - d.q), ("qdot", d.qdot),
                        ("tau", d.commanded_effort), ("tau_total", d.effort), ("gravity", d.gravity)):
            cols.update(_joint_columns(name, a))
        return _pd().DataFrame(cols)

    @property
    def commands(self) -> pd.DataFrame:
        """The JointCommands sent: ``seq``, ``mode`` (1 position, 3 torque, 4 raw position) and
        ``command_<joint>`` (N·m in torque mode, rad in the position modes)."""
        c = self.data.commands
        return _pd().DataFrame({"seq": c["seq"], "mode": c["mode"], **_joint_columns("command", c["command"])})

    @property
    def telemetry(self) -> pd.DataFrame:
        """The controller's signals per step (decoded from the file on first use): ``seq``, ``t``,
        ``controller``, ``mode`` and per joint each of e, e_f, r_f, p, tau_d_hat, sgn, tau,
        command that the controller sent (OF²: all; PID: e and command). Empty if none."""
        if self._telemetry is None:
            self._telemetry = self._read_telemetry()
        return self._telemetry

    def _read_telemetry(self) -> pd.DataFrame:
        lo = -math.inf if self.t_start is None else self.t_start
        hi = math.inf if self.t_end is None else self.t_end
        rows: dict[int, dict] = {}
        window = recording.log_time_window(self.path, self.t_start, self.t_end)
        try:
            for _suffix, _lt, msg in recording.iter_messages(self.path, (wire.TELEMETRY,), window):
                if lo <= msg["t"] <= hi:
                    rows[int(msg["seq"])] = msg
        except (KeyError, TypeError, ValueError) as exc:
            raise RecordingError(f"{self.path}: a telemetry message does not match its schema ({exc})") from None
        if not rows:
            return _pd().DataFrame({"seq": np.zeros(0, dtype=int), "t": np.zeros(0)})
        seq = sorted(rows)
        msgs = [rows[k] for k in seq]
        cols: dict[str, Any] = {"seq": np.array(seq), "t": np.array([m["t"] for m in msgs], dtype=float),
                                "controller": [m.get("controller") for m in msgs],
                                "mode": np.array([m.get("mode", 0) for m in msgs], dtype=int)}
        for name in TELEMETRY_SIGNALS:
            if all(name in m for m in msgs):
                cols.update(_joint_columns(name, np.array([m[name] for m in msgs], dtype=float).reshape(-1, N_JOINTS)))
        return _pd().DataFrame(cols)

    @property
    def contacts(self) -> pd.DataFrame | None:
        """Contact forces per step of a trial that published them (pick and place, pushes), else
        None: ``seq``, ``t``, ``arm_table``, ``object_table``, ``arm_object``, ``arm_floor`` (N),
        ``grasping``, ``gripper_{x,y,z}``, ``object_{x,y,z}`` (m), ``external_force_{x,y,z}`` (N)."""
        c = self.data.contacts
        if c is None:
            return None
        cols: dict[str, Any] = {"seq": c["seq"], "t": c["t"]}
        cols.update({name: c[name] for name in recording.CONTACT_FIELDS})
        cols["grasping"] = c["grasping"]
        for key, prefix in (("gripper_position", "gripper"), ("object_position", "object"),
                            ("external_force", "external_force")):
            if key in c:
                cols.update({f"{prefix}_{ax}": c[key][:, i] for i, ax in enumerate("xyz")})
        return _pd().DataFrame(cols)

    @property
    def events(self) -> pd.DataFrame:
        """Lifecycle, fault and rejection events: ``t`` (simulated s, NaN when the event has
        none), ``level``, ``source``, ``code``, ``text``, ``t_wall`` (epoch s), ``data`` (JSON text)."""
        ev = self.data.events
        return _pd().DataFrame({
            "t": np.array([e.get("t", np.nan) for e in ev], dtype=float),
            "level": [e.get("level") for e in ev], "source": [e.get("source") for e in ev],
            "code": [e.get("code") for e in ev], "text": [e.get("text") for e in ev],
            "t_wall": np.array([e.get("t_wall", np.nan) for e in ev], dtype=float),
            "data": [json.dumps(e["data"]) if "data" in e else None for e in ev]})

    def steps(self, telemetry: bool = True) -> pd.DataFrame:
        """One row per step: ``file``, ``trial_id``, the parameters (:attr:`params`), :attr:`states`
        and, with ``telemetry``, the controller's filter signals (``e_f_<j>``, ``r_f_<j>``, ``p_<j>``,
        ``tau_d_hat_<j>``, ``sgn_<j>``) joined on ``seq``. This is the table ``of2 export`` writes."""
        df = self.states
        if telemetry:
            tel = self.telemetry
            keep = ["seq"] + [c for c in tel.columns
                              if c.rsplit("_", 1)[0] in ("e_f", "r_f", "p", "tau_d_hat", "sgn")]
            if len(keep) > 1:
                df = df.merge(tel[keep], on="seq", how="left")
        front = {"file": str(self.path), "trial_id": self.trial_id, **self.params}
        front = {k: v for k, v in front.items() if k not in df.columns}
        return _pd().concat([_pd().DataFrame({k: [v] * len(df) for k, v in front.items()}, index=df.index), df], axis=1)

    # --- metrics -----------------------------------------------------------------------------
    @property
    def kind(self) -> str:
        """The kind of trial: ``tracking``, ``pick_place``, ``disturbance`` or ``teach``
        (:func:`of2.analysis.trial_kind`)."""
        return analysis.trial_kind(self.data)

    def metrics(self) -> dict[str, float | None]:
        """Every metric ``of2 compare`` prints for this file (in ``--json``: the file's
        ``metrics``), by the kind of trial (:func:`of2.analysis.trial_metrics`, the function
        ``of2 compare`` calls): Eq. (33)/(34) and the per-joint diagnostics of a controlled
        trial; contact peaks and impulses, grasped/placed and the place error of a pick and
        place; deviation, time to return and the torque used of a push; grasp/release times
        and the operator's force of a demonstration. Flat floats, None where undefined;
        names and units in docs/python-api.md. Within the window, if one is set.

        Raises:
            RecordingError: a controlled trial without a reference; a pick and place, push or
                demonstration without the stream or event its metrics need.
        """
        return analysis.trial_metrics(self.data)

    def tracking_metrics(self) -> dict[str, Any]:
        """Eq. (33) and Eq. (34) with per-joint lists and the nested diagnostics
        (:func:`of2.analysis.tracking_metrics`, what ``of2 trial`` prints) over the steps that
        have a reference.

        Raises:
            RecordingError: no step has a reference (a teaching demonstration).
        """
        return analysis.tracking_metrics(self.data)

    def metrics_per_joint(self) -> pd.DataFrame:
        """Per-joint metrics, one row per joint: ``error_norm`` (‖eᵢ‖₂, rad), ``torque_controller``
        and ``torque_total`` (|avg τᵢ|, N·m); per-joint diagnostics too where the metrics hold them."""
        m = self.tracking_metrics()
        cols = {name[: -len("_per_joint")]: m[name] for name in m if name.endswith("_per_joint")}
        diag = m.get("diagnostics")
        if isinstance(diag, dict):
            cols.update({k: v for k, v in diag.items() if isinstance(v, list) and len(v) == N_JOINTS
                         and all(isinstance(x, (int, float)) for x in v) and k not in cols})
        return _pd().DataFrame(cols, index=_pd().Index(JOINTS, name="joint"))

    def row(self) -> dict[str, Any]:
        """This trial as one row of a table: ``file``, ``trial_id``, ``kind``, the parameters,
        then every metric of :meth:`metrics` (NaN where undefined or where the file lacks what
        a metric needs; a damaged file raises)."""
        out: dict[str, Any] = {"file": str(self.path), "trial_id": self.trial_id,  # reads the file: damaged raises
                               "kind": self.spec.get("kind", "tracking"), **self.params}
        try:
            m = self.metrics()
        except RecordingError:  # e.g. a controlled trial without a reference
            m = {}
        for k, v in m.items():
            out[k] = np.nan if v is None else v
        return out


class Trials(Sequence):
    """Several recordings (a folder, a list): index or iterate for each :class:`Trial`;
    :meth:`table` is one row per trial, :meth:`steps` one row per step of all of them.

    A file that is not a readable recording (empty, damaged, not of2's) is left out of
    :meth:`table` and :meth:`steps` with a warning naming it, and listed in :attr:`skipped`
    (``[Skipped(path, reason)…]``, of the last table or steps); they raise
    :class:`~of2.errors.RecordingError` only when no file is readable, or with ``strict``."""

    def __init__(self, trials: list[Trial], *, strict: bool = False):
        self._trials = list(trials)
        self.strict = strict
        self.skipped: list[recording.Skipped] = []

    def __getitem__(self, i):  # type: ignore[override]
        return Trials(self._trials[i], strict=self.strict) if isinstance(i, slice) else self._trials[i]

    def __len__(self) -> int:
        return len(self._trials)

    def __iter__(self) -> Iterator[Trial]:
        return iter(self._trials)

    def __repr__(self) -> str:
        return f"Trials({len(self)} recordings)"

    def table(self) -> pd.DataFrame:
        """One row per trial (:meth:`Trial.row`): parameters and every metric side by side
        (a column missing from a kind of trial is NaN there), ready for
        ``groupby(["kind", "controller", "omega"])``."""
        return _pd().DataFrame(self._each(Trial.row))

    def steps(self, telemetry: bool = True) -> pd.DataFrame:
        """:meth:`Trial.steps` of every trial, stacked (columns that a trial lacks are NaN)."""
        return _pd().concat(self._each(lambda t: t.steps(telemetry)), ignore_index=True)

    def _each(self, read) -> list:
        done, self.skipped = recording.read_each(self._trials, read, strict=self.strict, path_of=lambda t: t.path)
        for s in self.skipped:
            warnings.warn(f"skipped {s.reason}", stacklevel=3)
        return [r for _t, r in done]

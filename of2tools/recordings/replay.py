"""Replay a recording onto the bus, and re-run its controller offline.

:func:`inspect` reads a whole recording and checks it before anything else
happens: MCAP, header library ``of2 …``, every channel one this project
writes (a bus key of :data:`of2.wire.STREAM_KEYS` or a Foxglove channel of
:mod:`services.recorder.foxglove`, all under one namespace, JSON with the
expected schema name) and every message valid against its schema (bus
messages with :func:`of2.codec.validate`, the same check live subscribers
make; Foxglove messages against Foxglove's JSON Schema). Only then does
:func:`replay` publish, so a bad file produces no traffic at all.

:func:`replay` republishes the bus channels (never the derived Foxglove
channels: a recorder derives those again) on their original key expressions,
msgpack-encoded as live, in the order the recorder received them, paced by the
recording's simulated timeline (log time − t0): ``speed`` 1 is true speed, 2
twice as fast, 0 as fast as possible. Optionally it asks a running recorder to
record the replay, with the original t0, so the new file's log times equal
the old ones.

:func:`rerun_controller` feeds the recorded joint states through the control
law the trial used (gains and trajectory from the ``of2.trial`` metadata) and
compares its output with the recorded commands, bit for bit.
"""

from __future__ import annotations

import functools
import json
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import fastjsonschema
import numpy as np
from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema

from of2 import codec, recording, robot, wire
from of2.errors import InvalidMessage, OF2Error, RecordingError

from services.recorder import foxglove as fx
from services.controller.of2_equations import OF2Gains, OF2Law
from services.controller.trajectories import from_spec


@dataclass
class RecordingInfo:
    """What :func:`inspect` learnt about a valid recording.

    ``counts`` maps every channel suffix (bus keys and ``viz/...``) to its message
    count; ``t0_ns`` is the trial's start (ns since the epoch); ``duration_s`` the
    simulated span of the bus messages (s).
    """

    path: Path
    namespace: str
    library: str
    trial: dict[str, Any]
    summary: dict[str, Any]
    counts: dict[str, int]
    t0_ns: int
    first_log_time: int
    last_log_time: int
    model_mjcf: str | None = None  # the arm model attachment, when the recording has one

    @property
    def duration_s(self) -> float:
        return max(0.0, (self.last_log_time - self.first_log_time) / 1e9)

    @property
    def trial_id(self) -> str:
        return str(self.trial.get("trial_id", ""))

    @property
    def bus_messages(self) -> int:
        return sum(n for s, n in self.counts.items() if s in wire.MESSAGE_TYPE)



@functools.lru_cache(maxsize=None)
def _foxglove_validator(schema_name: str) -> Callable[[Any], Any]:
    return fastjsonschema.compile(fx.json_schema(schema_name))




def _expected_schema(suffix: str) -> str:
    return wire.MESSAGE_TYPE.get(suffix) or fx.FOXGLOVE_TYPES[suffix]


def inspect(path: str | Path) -> RecordingInfo:
    """Read and validate a whole recording; nothing is published.

    Raises:
        RecordingError: the file is missing, not MCAP, not written by of2, truncated, or
            holds a channel or message this project would not write (the message says
            which, where).
    """
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such file")
    schemas: dict[int, Schema] = {}
    channels: dict[int, tuple[str, str]] = {}  # id → (suffix, schema name)
    namespace: str | None = None
    header: Header | None = None
    trial: dict = {}
    summary: dict = {}
    counts: dict[str, int] = {}
    first = last = None
    model: str | None = None
    n = 0
    try:
        for rec in recording.records(path):
            if header is None:
                header = recording.check_header(path, rec)
            elif isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                if rec.id in channels:
                    continue
                found = recording.suffix_of(rec.topic, wire.STREAM_KEYS + fx.VIZ_KEYS)
                if found is None:
                    raise RecordingError(f"{path}: channel {rec.topic!r} is not one this project writes")
                ns, suffix = found
                if namespace is None:
                    namespace = ns
                elif ns != namespace:
                    raise RecordingError(f"{path}: channels under two namespaces ({namespace!r}, {ns!r})")
                sch = schemas.get(rec.schema_id)
                want = _expected_schema(suffix)
                if sch is None or sch.name != want or sch.encoding != wire.MCAP_SCHEMA_ENCODING:
                    got = f"{sch.name!r} ({sch.encoding})" if sch else "no schema"
                    raise RecordingError(f"{path}: channel {rec.topic!r} has {got}, expected {want!r} "
                                         f"({wire.MCAP_SCHEMA_ENCODING})")
                if rec.message_encoding != wire.MCAP_MESSAGE_ENCODING:
                    raise RecordingError(f"{path}: channel {rec.topic!r} is {rec.message_encoding!r}, not json")
                channels[rec.id] = (suffix, want)
            elif isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is None:
                    raise RecordingError(f"{path}: message {n} is on unknown channel {rec.channel_id}")
                suffix, schema_name = ch
                try:
                    msg = json.loads(rec.data)
                except (ValueError, UnicodeDecodeError) as exc:
                    raise RecordingError(f"{path}: message {n} on {suffix} is not JSON ({exc})") from None
                if suffix in wire.MESSAGE_TYPE:
                    try:
                        codec.validate(schema_name, recording.current_shape(suffix, msg))
                    except InvalidMessage as exc:
                        raise RecordingError(f"{path}: message {n} on {suffix}: {exc}") from None
                    first = rec.log_time if first is None else min(first, rec.log_time)
                    last = rec.log_time if last is None else max(last, rec.log_time)
                else:
                    try:
                        _foxglove_validator(schema_name)(msg)
                    except fastjsonschema.JsonSchemaValueException as exc:
                        raise RecordingError(f"{path}: message {n} on {suffix} is not a valid {schema_name}: "
                                             f"{exc.message}") from None
                counts[suffix] = counts.get(suffix, 0) + 1
                n += 1
            elif isinstance(rec, Attachment) and rec.name == recording.ATTACHMENT_MODEL:
                model = bytes(rec.data).decode("utf-8", errors="replace")
            elif isinstance(rec, Metadata):
                if rec.name == recording.METADATA_TRIAL:
                    trial = recording.decode_metadata(rec)
                elif rec.name == recording.METADATA_SUMMARY:
                    summary = recording.decode_metadata(rec)
    except OSError as exc:
        raise RecordingError(f"{path}: cannot be read ({exc})") from None
    if header is None:
        raise RecordingError(f"{path}: empty file")
    if first is None:
        raise RecordingError(f"{path}: holds no bus messages")
    t0 = trial.get("t0_ns")
    if not isinstance(t0, int) or isinstance(t0, bool):
        t0 = first
    return RecordingInfo(path=path, namespace=namespace or wire.DEFAULT_NAMESPACE, library=header.library,
                         trial=trial, summary=summary, counts=counts, t0_ns=int(t0), first_log_time=first,
                         last_log_time=last, model_mjcf=model)


def parse_topics(topics: Iterable[str] | None, namespace: str) -> tuple[str, ...]:
    """Bus key suffixes from ``--topics`` values (suffixes or full topics, comma lists allowed).

    Raises:
        ValueError: a name that is not a bus stream of the recording.
    """
    if not topics:
        return wire.STREAM_KEYS
    out = []
    for item in topics:
        for name in str(item).split(","):
            name = name.strip().strip("/")
            if not name:
                continue
            if name.startswith(namespace + "/") and name[len(namespace) + 1:] in wire.MESSAGE_TYPE:
                name = name[len(namespace) + 1:]
            if name not in wire.MESSAGE_TYPE:
                raise ValueError(f"{name!r} is not a bus channel; choose from "
                                 + ", ".join(wire.STREAM_KEYS) + " (Foxglove viz/ channels are not replayed)")
            if name not in out:
                out.append(name)
    return tuple(out)


@dataclass
class ReplayResult:
    """Counts per suffix, wall time (s), simulated span (s) and loops of one replay."""

    published: dict[str, int] = field(default_factory=dict)
    wall_s: float = 0.0
    sim_s: float = 0.0
    loops: int = 0
    stopped: bool = False
    recorded: dict[str, Any] | None = None
    subscribers: bool = False  # some subscriber matched a replayed key before publishing began

    @property
    def messages(self) -> int:
        return sum(self.published.values())

    def as_dict(self) -> dict[str, Any]:
        return {"published": self.published, "messages": self.messages, "wall_s": self.wall_s,
                "sim_s": self.sim_s, "loops": self.loops, "stopped": self.stopped,
                "rate_msg_per_s": self.messages / self.wall_s if self.wall_s > 0 else None,
                "speed_achieved": self.sim_s * max(1, self.loops) / self.wall_s if self.wall_s > 0 else None,
                "subscribers": self.subscribers, "recorded": self.recorded}


def replay(info: RecordingInfo, bus, *, speed: float = 1.0, loop: bool = False,
           topics: Iterable[str] | None = None, record: str | None = None,
           progress: Callable[[float, float], None] | None = None,
           stop: threading.Event | None = None, wait_subscribers: float = 2.0) -> ReplayResult:
    """Publish a recording validated by :func:`inspect` on ``bus``.

    Args:
        info: from :func:`inspect`.
        bus: an :class:`of2.bus.Bus`; keys go under ``bus.namespace`` (use the
            recording's namespace, ``info.namespace``, for its original keys).
        speed: simulated seconds per wall second; 0 = as fast as possible.
        loop: start again at the end until ``stop`` is set.
        topics: bus key suffixes to publish (default all, see :func:`parse_topics`).
        record: ask the recorder service to record the replay to this file name
            (with the original t0 and metadata) and to close it when done.
        progress: ``progress(t_sim, duration)`` every few thousand messages.
        stop: set it to end the replay early.
        wait_subscribers: wait up to this long (s) for a subscriber to match one of the
            keys before publishing (Zenoh discovery takes a moment); publish anyway after.

    Raises:
        ValueError: bad speed, or ``record`` with ``loop``.
        of2.errors.ServiceUnavailable / ControlError: the recorder was asked and did not record.
    """
    if isinstance(speed, bool) or not isinstance(speed, (int, float)) or not math.isfinite(speed) or speed < 0:
        raise ValueError(f"speed must be a number >= 0 (0 = as fast as possible), not {speed!r}")
    if record and loop:
        raise ValueError("cannot record a looping replay: it has no end")
    suffixes = tuple(topics) if topics is not None else wire.STREAM_KEYS
    stop = stop or threading.Event()
    pubs = {s: bus.publisher(s, express=False) for s in suffixes}
    res = ReplayResult(published={s: 0 for s in suffixes}, sim_s=info.duration_s)
    wall0 = time.perf_counter()
    try:
        res.subscribers = _wait_matching(list(pubs.values()), wait_subscribers, stop)
        if record:
            meta = dict(info.trial)
            meta["replayed_from"] = str(info.path)
            res.recorded = bus.request("recorder", "open", {"name": record, "t0_ns": info.t0_ns,
                                                            "trial_id": info.trial_id, "metadata": meta,
                                                            **({"model": info.model_mjcf} if info.model_mjcf else {})})
        wall0 = time.perf_counter()
        while True:
            res.loops += 1
            start = time.perf_counter()
            lt_max = info.first_log_time
            i = 0
            for suffix, lt, msg in recording.iter_messages(info.path, suffixes):
                if stop.is_set():
                    res.stopped = True
                    break
                if lt > lt_max:
                    lt_max = lt
                if speed > 0:
                    due = start + (lt_max - info.first_log_time) / 1e9 / speed
                    wait = due - time.perf_counter()
                    if wait > 0.0005 and stop.wait(wait):
                        res.stopped = True
                        break
                pubs[suffix].put_bytes(codec.encode(msg))
                res.published[suffix] += 1
                i += 1
                if progress is not None and i % 2000 == 0:
                    progress((lt_max - info.first_log_time) / 1e9, info.duration_s)
            if progress is not None:
                progress(info.duration_s, info.duration_s)
            if not loop or res.stopped:
                break
    finally:
        res.wall_s = time.perf_counter() - wall0
        try:
            if record and res.recorded is not None:
                expected = {s: n for s, n in res.published.items() if s != wire.EVENTS}
                _wait_recorded(bus, expected, timeout=60.0)
                closed = bus.request("recorder", "close", {
                    "expected": expected, "wait_s": 2.0,
                    "extra": {"replay": {"source": str(info.path), "speed": speed,
                                         "published": res.published}}}, timeout=30.0)
                res.recorded = {**res.recorded, **closed}
        finally:
            for p in pubs.values():
                p.undeclare()
    return res


def _wait_recorded(bus, expected: dict[str, int], timeout: float) -> bool:
    """Poll the recorder's status until it holds ``expected`` messages per channel.

    Short status queries, rather than one long ``close`` wait: a query handler that
    blocks holds a Zenoh thread of the recorder, and the samples it waits for may be
    queued behind it on the same link (seen with a client routed through a peer).
    """
    deadline = time.monotonic() + timeout
    while True:
        try:
            chans = bus.request("recorder", "status", {}, timeout=5.0).get("channels", {})
        except OF2Error:
            chans = {}
        if all(chans.get(s, {}).get("count", 0) >= n for s, n in expected.items()):
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.05)


def _wait_matching(pubs: list, timeout: float, stop: threading.Event) -> bool:
    """True once any publisher has a matching subscriber; False after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        for p in pubs:
            status = getattr(getattr(p, "_pub", None), "matching_status", None)
            if status is None or status.matching:
                return True
        if time.monotonic() >= deadline or stop.wait(0.02):
            return False


# ================================================================ controller re-run

@dataclass
class RerunResult:
    """Offline re-run of a trial's control law over its recorded joint states.

    ``steps``: joint states fed to the law; ``compared``: of them, those with a
    recorded command; ``mismatched``: commands not bitwise equal; ``max_abs_diff``
    (N·m for OF², rad for the PID's position targets); ``missing_commands``: states the
    controller never answered in the recording.
    """

    controller: str
    steps: int
    compared: int
    mismatched: int
    max_abs_diff: float
    missing_commands: int
    first_mismatch_seq: int | None = None

    @property
    def exact(self) -> bool:
        return self.compared > 0 and self.mismatched == 0

    def as_dict(self) -> dict[str, Any]:
        return {"controller": self.controller, "steps": self.steps, "compared": self.compared,
                "mismatched": self.mismatched, "max_abs_diff": self.max_abs_diff,
                "missing_commands": self.missing_commands, "first_mismatch_seq": self.first_mismatch_seq,
                "exact": self.exact}


def rerun_controller(info: RecordingInfo, *, dt: float = 0.001) -> RerunResult:
    """Feed the recorded joint states, in sequence order, through the same law.

    OF²: ``OF2Law(OF2Gains.from_dict(gains), dt)`` stepped on each state's positions
    and ``trajectory.q_d(t)``, clipped to the effort limits, exactly as the controller
    service does. PID: the clipped position targets it streams.

    Raises:
        RecordingError: the metadata lacks ``spec``/``gains``/``trajectory``, or they are invalid.
    """

    meta = info.trial
    try:
        controller = meta["spec"]["controller"]
        traj = from_spec(meta["trajectory"])
        law = OF2Law(OF2Gains.from_dict(meta.get("gains") or {}), dt=dt) if controller == "of2" else None
    except (KeyError, TypeError, ValueError) as exc:
        raise RecordingError(f"{info.path}: metadata {recording.METADATA_TRIAL!r} does not describe the controller "
                             f"(spec/gains/trajectory): {exc}") from None
    states: dict[int, dict] = {}
    commands: dict[int, list[float]] = {}
    for suffix, _lt, msg in recording.iter_messages(info.path, (wire.JOINT_STATES, wire.JOINT_COMMAND)):
        if suffix == wire.JOINT_STATES:
            states[msg["seq"]] = msg
        else:
            commands[msg["seq"]] = msg["command"]
    res = RerunResult(controller=controller, steps=0, compared=0, mismatched=0, max_abs_diff=0.0,
                      missing_commands=0)
    for k in sorted(states):
        if k not in commands:
            # the controller never answered this state (not armed yet, or it was lost): it did not step
            res.missing_commands += 1
            continue
        st = states[k]
        q = np.asarray(st["position"], dtype=float)
        q_d = traj.q_d(st["t"])
        if law is not None:
            out = np.clip(law.step(q, q_d), -robot.EFFORT_LIMIT, robot.EFFORT_LIMIT)
        else:
            out = np.clip(q_d, robot.POSITION_LOWER, robot.POSITION_UPPER)
        res.steps += 1
        rec = np.asarray(commands[k], dtype=float)
        res.compared += 1
        if rec.shape != out.shape or not np.array_equal(out.view(np.uint64), rec.view(np.uint64)):
            res.mismatched += 1
            if res.first_mismatch_seq is None:
                res.first_mismatch_seq = k
            diff = float(np.max(np.abs(out - rec))) if rec.shape == out.shape else math.inf
            res.max_abs_diff = max(res.max_abs_diff, diff)
    return res

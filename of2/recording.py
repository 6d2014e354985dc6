"""The recording format: one home for its names and its one reader.

A trial's recording is an MCAP file written by :mod:`services.recorder.writer`:

* one channel per stream key, topic = the full key expression (``<ns>/<suffix>``, see
  :func:`topic`), schema encoding ``jsonschema``, message encoding ``json``;
* Foxglove channels derived from them under ``<ns>/viz/...``;
* metadata :data:`METADATA_TRIAL` (written at open: spec, gains, trajectory, ``t0_ns``…),
  :data:`METADATA_SUMMARY` (written at close: counts, gaps, the services' summaries) and,
  after ``of2 recover``, :data:`METADATA_RECOVERY`; each value is JSON text;
* the arm model the 3D view was drawn with, as attachment :data:`ATTACHMENT_MODEL` (MJCF);
* in :data:`METADATA_TRIAL` under :data:`TRIAL_SCENE`, the facts of the sim's scene an
  analysis needs (the table's height, where the pick object rests): :func:`scene_of` reads
  them, or for a file written before they were stored, takes them from the MJCF attachment.

Log times are nanoseconds since the epoch: ``t0_ns + round(t · 1e9)`` for a message of
simulated time ``t`` (s).

:func:`read_trial` is the one reader every analysis uses: it reads the file once, strictly
(CRCs checked, the footer required) and returns every stream as arrays with the metadata.
:func:`records` and :func:`iter_messages` are the streaming layer under it, for replay.
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np
from mcap.exceptions import EndOfFile, InvalidMagic
from mcap.records import Attachment, Channel, Chunk, DataEnd, Footer, Header, Message, Metadata
from mcap.stream_reader import StreamReader, breakup_chunk

from . import wire
from .errors import RecordingError
from .robot import N_JOINTS

LIBRARY_PREFIX = "of2"  # the MCAP header's library starts with it: "of2 <version>"
PROFILE = ""  # no ROS profile: plain JSON channels
METADATA_TRIAL = "of2.trial"
METADATA_SUMMARY = "of2.summary"
METADATA_RECOVERY = "of2.recovery"
ATTACHMENT_MODEL = "model.mjcf"
MODEL_MEDIA_TYPE = "application/xml"
VIZ_PREFIX = "viz/"  # Foxglove channels: <ns>/viz/...

TRIAL_SCENE = "scene"  # key in METADATA_TRIAL: Scene.to_dict() of the sim's scene (since issue 18)
TRIAL_SOFTWARE = "software"  # key in METADATA_TRIAL: {package or "machine": version} the trial ran with
# The TRIAL_SOFTWARE entries that change a lockstep trial's numbers (docs/reproducibility.md).
PHYSICS_VERSIONS = ("mujoco", "numpy", "numba", "machine")
CONTACT_FIELDS = ("arm_table", "object_table", "arm_object", "arm_floor")  # N, ContactState force fields
_RECOVER_HINT = "if the recorder was killed, run `of2 recover IN OUT` on it first"


def topic(namespace: str, suffix: str) -> str:
    """The MCAP topic of a stream: its full key expression."""
    return wire.key(namespace, suffix)


def suffix_of(topic_name: str, suffixes: Iterable[str] = wire.STREAM_KEYS) -> tuple[str, str] | None:
    """(namespace, suffix) of ``topic_name`` if it ends in one of ``suffixes``, else None."""
    for s in suffixes:
        if topic_name.endswith("/" + s) and len(topic_name) > len(s) + 1:
            return topic_name[: -len(s) - 1], s
    return None


def encode_metadata(values: dict[str, Any]) -> dict[str, str]:
    """A metadata map with every value as JSON text (what MCAP metadata holds)."""
    return {k: json.dumps(v) for k, v in values.items()}


def decode_metadata(rec: Metadata) -> dict[str, Any]:
    """An MCAP metadata record's map with each JSON value decoded (others kept as text)."""
    out: dict[str, Any] = {}
    for k, v in rec.metadata.items():
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def _first_bytes(path: Path) -> str:
    """`` (it begins with "…")``: the file's first bytes, when they are printable text."""
    try:
        with open(path, "rb") as f:
            text = f.read(16).decode("utf-8").split("\n")[0].strip()
    except (OSError, UnicodeDecodeError):
        return ""
    return f' (it begins with "{text}")' if text.isprintable() else ""


def records(path: str | Path, log_time_window: tuple[int, int] | None = None) -> Iterator[Any]:
    """Data-section records of a recording in file order (chunks opened, CRCs checked).

    The summary section is read (the footer must be there) but not yielded: it only
    repeats and indexes what the data section holds.

    Args:
        path: the MCAP file.
        log_time_window: ``(lo, hi)`` log times (ns since the epoch, inclusive): chunks whose
            messages all lie outside are skipped unopened (no decompression, no parsing), so
            a window of a long recording costs little more than reading its bytes. Chunks are
            opened until the first one that holds Channel records (our writer registers every
            channel there, before the first message); messages outside the window may still
            come from the chunks that straddle its ends.

    Raises:
        RecordingError: missing, empty, not MCAP, damaged or truncated (the message says
            to run ``of2 recover`` where that helps).
    """
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such file")
    try:
        f = open(path, "rb")
    except OSError as exc:
        raise RecordingError(f"{path}: cannot be read ({exc})") from None
    with f:
        seen_footer = started = in_summary = False
        channels_seen = False
        try:
            for rec in StreamReader(f, validate_crcs=True, emit_chunks=log_time_window is not None).records:
                started = True
                if isinstance(rec, Footer):
                    seen_footer = True
                elif isinstance(rec, DataEnd):
                    in_summary = True
                elif in_summary:
                    continue
                elif isinstance(rec, Chunk):
                    lo, hi = log_time_window  # type: ignore[misc]  (chunks are emitted only with a window)
                    if channels_seen and (rec.message_end_time < lo or rec.message_start_time > hi):
                        continue
                    for inner in breakup_chunk(rec, validate_crc=True):
                        channels_seen = channels_seen or isinstance(inner, Channel)
                        yield inner
                else:
                    yield rec
        except EndOfFile:
            if not started:
                raise RecordingError(f"{path}: not a readable MCAP file (empty or shorter than a header)") from None
            raise RecordingError(f"{path}: the file ends early (no footer); {_RECOVER_HINT}") from None
        except RecordingError:
            raise
        except InvalidMagic:
            raise RecordingError(f"{path}: not a readable MCAP file: it does not begin with MCAP's magic bytes"
                                 f"{_first_bytes(path)}") from None
        except Exception as exc:  # mcap, struct, zstd/lz4 and CRC errors all mean the same here
            if not started:
                raise RecordingError(f"{path}: not a readable MCAP file ({type(exc).__name__}: {exc})") from None
            raise RecordingError(f"{path}: damaged or truncated ({type(exc).__name__}: {exc}); "
                                 f"{_RECOVER_HINT}") from None
        if not seen_footer:
            raise RecordingError(f"{path}: the file has no footer; {_RECOVER_HINT}")


def log_time_window(path: str | Path, t_start: float | None, t_end: float | None) -> tuple[int, int] | None:
    """The log-time range (ns, inclusive) of simulated times [t_start, t_end] (s) of a recording,
    from its ``t0_ns`` (metadata :data:`METADATA_TRIAL`, written before the first chunk); None
    when both ends are open or the file does not say its t0 (then nothing can be skipped).
    Reads the file only up to that metadata record."""
    if t_start is None and t_end is None:
        return None
    t0 = None
    for rec in records(path, log_time_window=(0, 0)):  # (0, 0): open no chunk past the channels
        if isinstance(rec, Metadata) and rec.name == METADATA_TRIAL:
            t0 = decode_metadata(rec).get("t0_ns")
            break
        if isinstance(rec, Message):
            break
    if not isinstance(t0, int) or isinstance(t0, bool):
        return None
    lo = 0 if t_start is None else t0 + int(math.floor(t_start * 1e9)) - 1
    hi = 2**64 - 1 if t_end is None else t0 + int(math.ceil(t_end * 1e9)) + 1
    return max(lo, 0), hi


def check_header(path: Path, rec: Any) -> Header:
    """The first record, if it is an MCAP header written by this project."""
    if not isinstance(rec, Header):
        raise RecordingError(f"{path}: does not start with an MCAP header")
    if not rec.library.startswith(LIBRARY_PREFIX):
        raise RecordingError(f"{path}: written by {rec.library!r}, not by of2")
    return rec


def current_shape(suffix: str, msg: dict) -> dict:
    """``msg`` of stream ``suffix`` in the shape today's schema has. An older recording's
    Reference may hold ``qd_d: null`` for "not known"; the schema says that by leaving the
    field out (a null, Foxglove-compatible viewers cannot parse), so the null field goes."""
    if suffix == wire.REFERENCE and "qd_d" in msg and msg["qd_d"] is None:
        del msg["qd_d"]
    return msg


def iter_messages(path: str | Path, suffixes: Iterable[str] | None = None,
                  log_time_window: tuple[int, int] | None = None) -> Iterator[tuple[str, int, dict]]:
    """(suffix, log time ns, message) of the bus channels, in file (= receive) order, each message
    in today's shape (:func:`current_shape`); with
    ``log_time_window`` (ns, inclusive; see :func:`log_time_window`) only the messages logged in it."""
    want = tuple(suffixes) if suffixes is not None else wire.STREAM_KEYS
    lo, hi = log_time_window if log_time_window is not None else (0, 2**64 - 1)
    channels: dict[int, str] = {}
    for rec in records(path, log_time_window):
        if isinstance(rec, Channel):
            found = suffix_of(rec.topic, want)
            if found is not None:
                channels[rec.id] = found[1]
        elif isinstance(rec, Message):
            suffix = channels.get(rec.channel_id)
            if suffix is not None and lo <= rec.log_time <= hi:
                yield suffix, rec.log_time, current_shape(suffix, json.loads(rec.data))


def physics_versions(trial: dict[str, Any]) -> dict[str, str]:
    """The :data:`PHYSICS_VERSIONS` a recording states in its :data:`METADATA_TRIAL` map
    (``trial``; an entry it does not state is left out)."""
    sw = trial.get(TRIAL_SOFTWARE)
    sw = sw if isinstance(sw, dict) else {}
    return {k: str(sw[k]) for k in PHYSICS_VERSIONS if k in sw}


def recovered_fragment(metadata: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    """The :data:`METADATA_RECOVERY` record of a file ``of2 recover`` rebuilt from one cut short
    (its ``source_complete`` false), else None: a fragment, shorter than the trial its spec says."""
    rec = metadata.get(METADATA_RECOVERY)
    if isinstance(rec, dict) and not rec.get("source_complete", False):
        return rec
    return None


@dataclass
class TrialData:
    """Arrays of one trial, aligned on the sim's step index.

    Shapes: ``seq``, ``t`` (N,); every joint array (N, 7), joint order [s0 … w2]; ``q_d``
    rows are NaN where no Reference answered that step. ``commands``: ``seq`` (M,),
    ``mode`` (M,), ``command`` (M, 7). ``contacts``: see :func:`_contact_arrays`, or None
    when the trial published none. ``metadata``: every metadata record by name.
    """

    path: Path
    namespace: str
    seq: np.ndarray
    t: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    effort: np.ndarray
    commanded_effort: np.ndarray
    gravity: np.ndarray
    q_d: np.ndarray
    holding: np.ndarray
    trial: dict[str, Any] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)
    events: list[dict] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    commands: dict[str, np.ndarray] = field(default_factory=dict)
    contacts: dict[str, np.ndarray] | None = None
    metadata: dict[str, dict[str, Any]] = field(default_factory=dict)
    model_mjcf: str | None = None

    @property
    def spec(self) -> dict[str, Any] | None:
        """The TrialSpec stored at open (``of2.trial`` → ``spec``), or None."""
        spec = self.trial.get("spec")
        return spec if isinstance(spec, dict) else None


# The streams read_trial decodes; the others (telemetry, viz) are counted only.
_DECODED = (wire.JOINT_STATES, wire.REFERENCE, wire.JOINT_COMMAND, wire.EVENTS, wire.CONTACTS)


def read_trial(path: str | Path, t_start: float | None = None, t_end: float | None = None) -> TrialData:
    """Load a recording written by this project's recorder, in one pass.

    Args:
        path: the MCAP file.
        t_start, t_end: optional window of simulated time (s): only messages logged in it are
            decoded and the chunks wholly outside it are not even opened
            (:func:`records`' ``log_time_window``), so a second of a long trial reads fast.
            The window's edges are not cut exactly here (a message without a simulated
            time is logged at the latest one): cut the arrays by ``t`` afterwards, as
            :func:`of2.load` does. ``counts`` then counts the messages of the window.

    Raises:
        RecordingError: a file that is not MCAP, not ours, damaged, or holds no joint states.
    """
    path = Path(path)
    window = log_time_window(path, t_start, t_end)
    lo, hi = window if window is not None else (0, 2**64 - 1)
    by_suffix: dict[str, dict[int, dict]] = {s: {} for s in (wire.JOINT_STATES, wire.REFERENCE,
                                                               wire.JOINT_COMMAND, wire.CONTACTS)}
    events: list[dict] = []
    counts: dict[str, int] = {}
    metadata: dict[str, dict[str, Any]] = {}
    channels: dict[int, str | None] = {}
    namespace: str | None = None
    model: str | None = None
    header_seen = False
    try:
        for rec in records(path, window):
            if not header_seen:
                check_header(path, rec)
                header_seen = True
            elif isinstance(rec, Message):
                suffix = channels.get(rec.channel_id)
                if suffix is None:
                    if window is not None and rec.channel_id not in channels:
                        raise RecordingError(f"{path}: a message of channel {rec.channel_id} comes before its "
                                             "channel is defined; read this file without a time window")
                    continue
                if not lo <= rec.log_time <= hi:
                    continue
                counts[suffix] = counts.get(suffix, 0) + 1
                if suffix not in _DECODED:
                    continue  # counted only: telemetry is the biggest message and analysis needs none of it
                msg = json.loads(rec.data)
                if suffix == wire.EVENTS:
                    events.append(msg)
                else:
                    by_suffix[suffix][msg["seq"]] = msg
            elif isinstance(rec, Channel):
                found = suffix_of(rec.topic)
                channels[rec.id] = found[1] if found else None
                if found and namespace is None:
                    namespace = found[0]
            elif isinstance(rec, Metadata):
                metadata[rec.name] = decode_metadata(rec)
            elif isinstance(rec, Attachment) and rec.name == ATTACHMENT_MODEL:
                model = bytes(rec.data).decode("utf-8", errors="replace")
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise RecordingError(f"{path}: a message does not match this project's schema ({exc})") from None
    if not header_seen:
        raise RecordingError(f"{path}: empty file")
    states = by_suffix[wire.JOINT_STATES]
    if not states:
        where = "" if window is None else (f" between t = {'start' if t_start is None else f'{t_start:g} s'} and "
                                           f"{'end' if t_end is None else f'{t_end:g} s'}")
        raise RecordingError(f"{path}: holds no joint states{where}")
    seq = np.array(sorted(states))
    st = [states[k] for k in seq]
    try:
        def arr(name: str) -> np.ndarray:
            return np.array([s[name] for s in st], dtype=float)

        refs = by_suffix[wire.REFERENCE]
        q_d = np.full((len(seq), N_JOINTS), np.nan)
        for i, k in enumerate(seq):
            r = refs.get(int(k))
            if r is not None:
                q_d[i] = r["q_d"]
        cmds = by_suffix[wire.JOINT_COMMAND]
        cmd_seq = np.array(sorted(cmds), dtype=int)
        data = TrialData(
            path=path, namespace=namespace or wire.DEFAULT_NAMESPACE, seq=seq, t=arr("t"), q=arr("position"),
            qdot=arr("velocity"), effort=arr("effort"), commanded_effort=arr("commanded_effort"),
            gravity=arr("gravity_model_effort"), q_d=q_d, holding=np.array([s["holding"] for s in st]),
            trial=metadata.get(METADATA_TRIAL, {}), summary=metadata.get(METADATA_SUMMARY, {}), events=events,
            counts=counts,
            commands={"seq": cmd_seq,
                      "mode": np.array([cmds[k]["mode"] for k in cmd_seq], dtype=int),
                      "command": np.array([cmds[k]["command"] for k in cmd_seq], dtype=float).reshape(-1, N_JOINTS)},
            contacts=_contact_arrays(by_suffix[wire.CONTACTS]), metadata=metadata, model_mjcf=model)
    except (KeyError, TypeError, ValueError) as exc:
        raise RecordingError(f"{path}: a message does not match this project's schema ({exc})") from None
    return data


def _contact_arrays(rows: dict[int, dict]) -> dict[str, np.ndarray] | None:
    """ContactState messages as arrays: ``seq``, ``t`` (M,), one (M,) array per force field of
    :data:`CONTACT_FIELDS` (N), ``grasping`` (M,) bool, ``gripper_position``,
    ``external_force`` and, when every message has it, ``object_position`` (M, 3)."""
    if not rows:
        return None
    seq = sorted(rows)
    st = [rows[k] for k in seq]
    out: dict[str, np.ndarray] = {"seq": np.array(seq), "t": np.array([r["t"] for r in st], dtype=float),
                                  "grasping": np.array([r["grasping"] for r in st], dtype=bool)}
    for name in CONTACT_FIELDS:
        out[name] = np.array([r[name] for r in st], dtype=float)
    for name in ("gripper_position", "external_force"):
        out[name] = np.array([r[name] for r in st], dtype=float).reshape(-1, 3)
    if all("object_position" in r for r in st):
        out["object_position"] = np.array([r["object_position"] for r in st], dtype=float).reshape(-1, 3)
    return out


@dataclass(frozen=True)
class Scene:
    """Facts of the sim's scene that analysis needs (m, torso frame), as the recording states them.

    Attributes:
        table_top_z: height of the table's top face; None when the scene has no table.
        object_rest_position: centre of the pick object where it rests at the start, on the
            table, ``(x, y, z)``; None when the scene has no pick object.
        object_half_size: half the pick cube's edge; None without a pick object.
        source: where the facts came from: ``"metadata"`` (:data:`TRIAL_SCENE` in
            :data:`METADATA_TRIAL`), ``"model.mjcf"`` (the attachment, for recordings written
            before the facts were stored) or ``"none"`` (neither: nothing known).
    """

    table_top_z: float | None = None
    object_rest_position: tuple[float, float, float] | None = None
    object_half_size: float | None = None
    source: str = "none"

    @property
    def object_rest_z(self) -> float | None:
        """Height of the pick object's centre when it rests on the table (m), or None."""
        return None if self.object_rest_position is None else self.object_rest_position[2]

    def to_dict(self) -> dict[str, Any]:
        """The map stored under :data:`TRIAL_SCENE` (``source`` is not stored)."""
        return {"table_top_z": self.table_top_z,
                "object_rest_position": None if self.object_rest_position is None else list(self.object_rest_position),
                "object_half_size": self.object_half_size}

    @classmethod
    def from_dict(cls, d: Any, source: str = "metadata") -> "Scene":
        """A stored scene map, checked: every value a finite number (or null where absent).

        Raises:
            ValueError: not a map, an unknown key, or a value of the wrong shape.
        """
        if not isinstance(d, dict):
            raise ValueError(f"the scene must be a map, got {d!r}")
        unknown = set(d) - {"table_top_z", "object_rest_position", "object_half_size"}
        if unknown:
            raise ValueError(f"unknown scene key(s): {', '.join(sorted(unknown))}")

        def num(name: str) -> float | None:
            v = d.get(name)
            if v is None:
                return None
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"scene {name} must be a finite number of metres or null, got {v!r}")
            return float(v)

        pos = d.get("object_rest_position")
        if pos is not None:
            if (not isinstance(pos, list) or len(pos) != 3 or any(
                    isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) for x in pos)):
                raise ValueError(f"scene object_rest_position must be 3 finite numbers (m) or null, got {pos!r}")
            pos = tuple(float(x) for x in pos)
        return cls(num("table_top_z"), pos, num("object_half_size"), source)


def _mjcf_scene(mjcf: str) -> Scene:
    """The scene facts of the MJCF the recording attached (bodies ``table``/``table_top`` and
    ``pick_object``/``pick_object_geom`` as services/sim/model.py writes them); the object's
    body position is its resting centre at the start. Raises ValueError on text that is not
    such a model."""
    try:
        root = ET.fromstring(mjcf)
    except ET.ParseError as exc:
        raise ValueError(f"the {ATTACHMENT_MODEL} attachment is not XML ({exc})") from None

    def floats(text: str | None, n: int) -> list[float] | None:
        if text is None:
            return None
        vals = [float(x) for x in text.split()]
        if len(vals) != n or not all(math.isfinite(v) for v in vals):
            raise ValueError(f"{ATTACHMENT_MODEL}: expected {n} finite numbers, got {text!r}")
        return vals

    table_top = obj_pos = half = None
    table = root.find(".//body[@name='table']")
    top = root.find(".//geom[@name='table_top']")
    if table is not None and top is not None:
        pos, size = floats(table.get("pos"), 3), floats(top.get("size"), 3)
        if pos is not None and size is not None:
            table_top = pos[2] + size[2]
    body = root.find(".//body[@name='pick_object']")
    geom = root.find(".//geom[@name='pick_object_geom']")
    if body is not None:
        p = floats(body.get("pos"), 3)
        obj_pos = None if p is None else tuple(p)
        if geom is not None:
            size = floats(geom.get("size"), 3)
            half = None if size is None else size[0]
    return Scene(table_top, obj_pos, half, ATTACHMENT_MODEL)


def scene_of(data: TrialData) -> Scene:
    """The scene facts of a recording: from :data:`TRIAL_SCENE` in its :data:`METADATA_TRIAL`;
    for a file written before these were stored, from its :data:`ATTACHMENT_MODEL` (the same
    model builder the sim uses, so the same numbers); ``Scene()`` (source ``"none"``, every
    fact None) when it has neither.

    Raises:
        RecordingError: a stored scene or attached model that is malformed.
    """
    stored = data.trial.get(TRIAL_SCENE)
    try:
        if stored is not None:
            return Scene.from_dict(stored)
        if data.model_mjcf:
            return _mjcf_scene(data.model_mjcf)
    except ValueError as exc:
        raise RecordingError(f"{data.path}: {exc}") from None
    return Scene()


@dataclass(frozen=True)
class Skipped:
    """A file a command over many recordings left out, and why (the reader's message)."""

    path: Path
    reason: str

    def as_dict(self) -> dict[str, str]:
        return {"path": str(self.path), "reason": self.reason}


def read_each(items: Iterable[Any], read: Any, *, strict: bool = False,
              path_of: Any = Path) -> tuple[list[tuple[Any, Any]], list[Skipped]]:
    """``read(item)`` of every item (a path, or what ``path_of`` turns into one); an item whose
    read raises :class:`RecordingError` is skipped and named, unless ``strict``. Returns
    ``([(item, result)...], [Skipped...])``: what every command over many recordings
    (``of2 compare``, ``plot``, ``export``, :func:`of2.load` of a folder) does with a bad file.

    Raises:
        RecordingError: with ``strict``, the first unreadable file; otherwise when not one of
            them was readable (each named, with why).
    """
    done: list[tuple[Any, Any]] = []
    skipped: list[Skipped] = []
    for item in items:
        try:
            done.append((item, read(item)))
        except RecordingError as exc:
            if strict:
                raise
            skipped.append(Skipped(Path(path_of(item)), str(exc)))
    if skipped and not done:
        raise RecordingError(f"none of the {len(skipped)} file(s) is a readable recording:\n  "
                             + "\n  ".join(s.reason for s in skipped))
    return done, skipped


SUFFIX = ".mcap"  # the file name ending of a recording; folders are searched for it


def find_recordings(paths: str | Path | Iterable[str | Path]) -> list[Path]:
    """The recordings named by files and folders, in the order given.

    A file is taken as it is (whatever its name: the reader decides whether it is a
    recording); a folder stands for every ``*.mcap`` under it, sub-folders included,
    sorted by path, hidden files and folders skipped. A file named twice is listed once.

    Raises:
        RecordingError: a path that does not exist, or a folder with no ``*.mcap`` in it.
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    out: dict[Path, None] = {}
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(f for f in p.rglob("*" + SUFFIX)
                           if f.is_file() and not any(part.startswith(".") for part in f.relative_to(p).parts))
            if not found:
                raise RecordingError(f"{p}: a folder with no {SUFFIX} recordings in it")
            out.update(dict.fromkeys(found))
        elif p.exists():
            out[p] = None
        else:
            raise RecordingError(f"{p}: no such file or folder")
    return list(out)

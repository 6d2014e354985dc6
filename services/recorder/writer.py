"""One MCAP file per trial, written from decoded bus messages.

Channels: one per key expression that carries a message, registered with its
first message (no empty channels), topic = the full key (``of2/events``),
schema encoding ``jsonschema`` (the text of ``schemas/<Type>.json``), message
encoding ``json``. Timeline: ``log_time = t0_ns + round(t · 1e9)`` where ``t``
is the message's simulated time, so a lockstep trial plays back at true speed.
Messages without a simulated time (some events) take the latest one seen.

The writer flushes a chunk at least every ``flush_interval`` seconds of wall
time, so a killed recorder loses at most that much (plus one chunk's worth
at high rates): :mod:`of2tools.recordings.recover` reads back every complete
chunk.

Beside the bus channels, the writer derives Foxglove channels (``foxglove=True``,
the default): transforms, scene primitives and joint states at ``viz_rate_hz``
of simulated time, and a ``foxglove.Log`` per event (see
:mod:`services.recorder.viz`). They are named ``<namespace>/viz/...`` and are
counted apart from the bus channels (``viz_stats``, metadata ``of2.summary``
key ``foxglove``); a failure while deriving them disables them and never costs
a bus message. ``OF2_FOXGLOVE=0`` in the recorder's environment turns them off.
"""

from __future__ import annotations

import io
import logging
import os
import time
from dataclasses import dataclass, field
from typing import IO, Any


import of2
from of2 import codec, recording, wire

from . import foxglove as fx
from .lean_mcap import LeanWriter
from .viz import FoxgloveDeriver

log = logging.getLogger(__name__)

LIBRARY = f"{recording.LIBRARY_PREFIX} {of2.__version__}"
CHUNK_SIZE = 64 * 1024
# bus channels the Foxglove channels are derived from (ContactState places the pick object)
_DERIVED_FROM = frozenset(k for k in (wire.JOINT_STATES, wire.EVENTS, getattr(wire, "CONTACTS", None)) if k)


@dataclass
class ChannelStats:
    """Per-channel message count and sequence-gap accounting."""

    count: int = 0
    first_seq: int | None = None
    last_seq: int | None = None
    gaps: int = 0  # number of missing sequence numbers
    duplicates: int = 0  # repeated or backwards sequence numbers

    def see(self, seq: int | None) -> None:
        self.count += 1
        if seq is None:
            return
        if self.last_seq is None:
            self.first_seq = seq
        elif seq > self.last_seq + 1:
            self.gaps += seq - self.last_seq - 1
        elif seq <= self.last_seq:
            self.duplicates += 1
            return
        self.last_seq = seq

    def as_dict(self) -> dict:
        return {"count": self.count, "first_seq": self.first_seq, "last_seq": self.last_seq,
                "gaps": self.gaps, "duplicates": self.duplicates}


@dataclass
class TrialWriter:
    """Writes the messages of one trial to ``stream`` as MCAP.

    Use as a context manager: the file is finished (summary, index, footer)
    on exit, error or not.
    """

    stream: IO[bytes]
    namespace: str
    t0_ns: int
    trial_metadata: dict[str, Any] = field(default_factory=dict)
    flush_interval: float = 0.1
    chunk_size: int = CHUNK_SIZE
    foxglove: bool = field(default_factory=lambda: os.environ.get("OF2_FOXGLOVE", "1") != "0")
    viz_rate_hz: float = 50.0
    model_mjcf: str | None = None  # the arm's MJCF (from the open request): 3D channels, and kept as an attachment

    def __post_init__(self) -> None:
        # A raw (unbuffered) stream gets a buffer that this writer owns and flushes in
        # finish() (mcap's Writer, like LeanWriter, would wrap it in one of its own that
        # finish() never flushes). The file is what mcap's Writer writes, with chunks
        # compressed at zstd level 1: services/recorder/lean_mcap.py.
        self._out: IO[bytes] = io.BufferedWriter(self.stream) if isinstance(self.stream, io.RawIOBase) else self.stream
        self._w = LeanWriter(self._out, chunk_size=self.chunk_size)
        self._w.start(profile=recording.PROFILE, library=LIBRARY)
        self._channels: dict[str, int] = {}  # registered on a stream's first message
        self._schema_ids: dict[str, int] = {}
        self.stats: dict[str, ChannelStats] = {suffix: ChannelStats() for suffix in wire.STREAM_KEYS}
        self.viz_stats: dict[str, int] = {}
        self._viz = None
        self._viz_schemas: dict[str, bytes] = {}
        self._last_t = 0.0
        self._last_flush = time.monotonic()
        self._finished = False
        if self.foxglove:
            self._start_foxglove()
        if self.trial_metadata:
            self._w.add_metadata(recording.METADATA_TRIAL, recording.encode_metadata(self.trial_metadata))
        if self.model_mjcf:
            self._w.add_attachment(create_time=self.t0_ns, log_time=self.t0_ns, name=recording.ATTACHMENT_MODEL,
                                   media_type=recording.MODEL_MEDIA_TYPE, data=self.model_mjcf.encode())
        # The header, the trial metadata and the model reach the disk at once; a channel and its
        # schema go out in the chunk of the channel's first message, in front of it.
        self._w.flush()

    def _register(self, suffix: str, schema_name: str, schema_data: bytes) -> int:
        """The channel of stream ``suffix``, registered with its first message: a viewer lists
        every channel as a topic, and one that never gets a message is a blank topic (a
        tracking trial has no contact states, a sim no robot efforts)."""
        sid = self._schema_ids.get(schema_name)
        if sid is None:
            sid = self._schema_ids[schema_name] = self._w.register_schema(
                name=schema_name, encoding=wire.MCAP_SCHEMA_ENCODING, data=schema_data)
        cid = self._channels[suffix] = self._w.register_channel(
            topic=recording.topic(self.namespace, suffix), message_encoding=wire.MCAP_MESSAGE_ENCODING, schema_id=sid)
        return cid

    def _bus_channel(self, suffix: str) -> int:
        msg_type = wire.MESSAGE_TYPE[suffix]
        return self._register(suffix, msg_type, codec.schema_text(msg_type).encode())

    def _start_foxglove(self) -> None:
        try:
            self._viz_schemas = {name: fx.schema_text(name).encode() for name in set(fx.FOXGLOVE_TYPES.values())}
            self._viz = FoxgloveDeriver(self.trial_metadata, model_mjcf=self.model_mjcf, rate_hz=self.viz_rate_hz)
            self._viz.warm_up()
        except (fx.FoxgloveUnavailable, ValueError) as exc:
            log.warning("recording without Foxglove channels: %s", exc)
            self._viz = None
            return
        self.viz_stats = {suffix: 0 for suffix in fx.FOXGLOVE_TYPES}

    def log_time_ns(self, t: float | None) -> int:
        if t is not None:
            self._last_t = max(self._last_t, t) if t >= 0 else self._last_t
            return self.t0_ns + int(round(t * 1e9))
        return self.t0_ns + int(round(self._last_t * 1e9))

    def write(self, suffix: str, msg: dict, *, json_bytes: bytes | None = None) -> None:
        """Write one validated message of stream ``suffix``.

        The recorder's hot path (tens of thousands of calls a second): the arithmetic of
        :meth:`log_time_ns` and :meth:`maybe_flush` is written out here."""
        cid = self._channels.get(suffix) or self._bus_channel(suffix)
        t = msg.get("t")
        if t is None:
            lt = self.t0_ns + round(self._last_t * 1e9)
        else:
            if t > self._last_t:
                self._last_t = t
            lt = self.t0_ns + round(t * 1e9)
        seq = msg.get("seq")
        st = self.stats[suffix]
        st.see(seq)
        self._w.add_message(cid, lt, json_bytes if json_bytes is not None else codec.to_json(msg), lt,
                            (seq if isinstance(seq, int) else st.count) & 0xFFFFFFFF)
        viz = self._viz
        if viz is not None and suffix in _DERIVED_FROM and not (suffix == wire.JOINT_STATES and viz.quiet(msg)):
            self._derive(suffix, msg, lt)
        now = time.monotonic()
        if now - self._last_flush >= self.flush_interval:
            self._w.flush()
            self._last_flush = now

    def _derive(self, suffix: str, msg: dict, lt: int) -> None:
        try:
            derived = self._viz.derive(suffix, msg, lt)
        except Exception:  # a bug in the 3D view must not cost bus messages: stop deriving
            log.exception("deriving Foxglove channels failed; recording the bus channels only")
            self._viz = None
            return
        for vsuffix, data in derived:
            n = self.viz_stats[vsuffix] = self.viz_stats[vsuffix] + 1
            cid = self._channels.get(vsuffix)
            if cid is None:
                name = fx.FOXGLOVE_TYPES[vsuffix]
                cid = self._register(vsuffix, name, self._viz_schemas[name])
            self._w.add_message(channel_id=cid, log_time=lt, publish_time=lt,
                                data=data, sequence=n & 0xFFFFFFFF)

    def maybe_flush(self) -> None:
        now = time.monotonic()
        if now - self._last_flush >= self.flush_interval:
            self._w.flush()
            self._last_flush = now

    def summary(self) -> dict:
        return {suffix: st.as_dict() for suffix, st in self.stats.items()}

    def finish(self, extra: dict[str, Any] | None = None) -> dict:
        """Write per-channel counts and gaps as metadata, then the summary and footer."""
        if self._finished:
            return self.summary()
        self._finished = True
        summary = self.summary()
        meta: dict[str, Any] = {"channels": summary, "wire": wire.VERSION}
        if self.viz_stats:
            meta["foxglove"] = {"channels": dict(self.viz_stats), "rate_hz": self.viz_rate_hz,
                                "active": self._viz is not None}
        meta.update(extra or {})
        self._w.add_metadata(recording.METADATA_SUMMARY, recording.encode_metadata(meta))
        self._w.finish()
        self._out.flush()
        if self._out is not self.stream:
            self.stream.flush()
        return summary

    def __enter__(self) -> "TrialWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.finish({"finished_by": "exception" if exc[0] else "context"})

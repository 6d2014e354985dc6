"""One MCAP file per trial, written from decoded bus messages.

Channels: one per key expression, topic = the full key (``of2/events``),
schema encoding ``jsonschema`` (the text of ``schemas/<Type>.json``), message
encoding ``json``. Timeline: ``log_time = t0_ns + round(t · 1e9)`` where ``t``
is the message's simulated time, so a lockstep trial plays back at true speed.
Messages without a simulated time (some events) take the latest one seen.

The writer flushes a chunk at least every ``flush_interval`` seconds of wall
time, so a killed recorder loses at most that much (plus one chunk's worth
at high rates): :mod:`services.recorder.recover` reads back every complete
chunk.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from typing import IO, Any

from mcap.writer import CompressionType, Writer

import of2
from of2 import codec, wire

PROFILE = ""  # no ROS profile: plain JSON channels
LIBRARY = f"of2 {of2.__version__}"
METADATA_TRIAL = "of2.trial"
METADATA_SUMMARY = "of2.summary"
CHUNK_SIZE = 64 * 1024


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

    def __post_init__(self) -> None:
        self._w = Writer(self.stream, chunk_size=self.chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile=PROFILE, library=LIBRARY)
        self._channels: dict[str, int] = {}
        self.stats: dict[str, ChannelStats] = {}
        self._last_t = 0.0
        self._last_flush = time.monotonic()
        self._finished = False
        for suffix in wire.STREAM_KEYS:
            self._register(suffix, wire.MESSAGE_TYPE[suffix])
        if self.trial_metadata:
            self._w.add_metadata(METADATA_TRIAL, {k: json.dumps(v) for k, v in self.trial_metadata.items()})
        # Channels and schemas reach the disk at once, so even an early crash leaves a readable file.
        self._w.flush()

    def _register(self, suffix: str, msg_type: str, schema_encoding: str = wire.MCAP_SCHEMA_ENCODING,
                  schema_data: bytes | None = None) -> int:
        sid = self._w.register_schema(
            name=msg_type, encoding=schema_encoding,
            data=schema_data if schema_data is not None else codec.schema_text(msg_type).encode())
        cid = self._w.register_channel(topic=wire.key(self.namespace, suffix),
                                       message_encoding=wire.MCAP_MESSAGE_ENCODING, schema_id=sid)
        self._channels[suffix] = cid
        self.stats[suffix] = ChannelStats()
        return cid

    def log_time_ns(self, t: float | None) -> int:
        if t is not None:
            self._last_t = max(self._last_t, t) if t >= 0 else self._last_t
            return self.t0_ns + int(round(t * 1e9))
        return self.t0_ns + int(round(self._last_t * 1e9))

    def write(self, suffix: str, msg: dict, *, json_bytes: bytes | None = None) -> None:
        """Write one validated message of stream ``suffix``."""
        cid = self._channels[suffix]
        t = msg.get("t")
        lt = self.log_time_ns(t)
        seq = msg.get("seq")
        st = self.stats[suffix]
        st.see(seq)
        self._w.add_message(channel_id=cid, log_time=lt, publish_time=lt,
                            data=json_bytes if json_bytes is not None else codec.to_json(msg),
                            sequence=(seq if isinstance(seq, int) else st.count) & 0xFFFFFFFF)
        self.maybe_flush()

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
        meta = {"channels": summary}
        meta.update(extra or {})
        self._w.add_metadata(METADATA_SUMMARY, {k: json.dumps(v) for k, v in meta.items()})
        self._w.finish()
        self.stream.flush()
        return summary

    def __enter__(self) -> "TrialWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.finish({"finished_by": "exception" if exc[0] else "context"})

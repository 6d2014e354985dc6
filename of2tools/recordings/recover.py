"""Recover a recording that was cut short (recorder killed, disk full, power cut).

An MCAP file written by :class:`services.recorder.writer.TrialWriter` is a
sequence of records: header, metadata, then chunks (each holding schemas,
channels and messages, compressed), then summary and footer. A killed
recorder leaves a prefix of that sequence whose last record may be cut.
:func:`recover` reads records one by one, checking each record's declared
length against what is really there (and each chunk's CRC), keeps every
complete record and stops at the first incomplete or damaged one. It then
writes a new, finished and indexed MCAP with the same header, schemas,
channels, metadata and every message of every complete chunk, in their
original order and with their original log times, plus an ``of2.recovery``
metadata record saying what was kept.

The writer flushes at least every 100 ms (and whenever a 64 KiB chunk fills),
so what is lost is at most the last ~100 ms plus one chunk.
"""

from __future__ import annotations

import io
import json
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mcap.exceptions import McapError
from mcap.records import (Attachment, Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema)
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from of2 import recording, wire
from of2.errors import RecordingError

from services.recorder.writer import CHUNK_SIZE, ChannelStats

MAGIC = b"\x89MCAP0\r\n"
RECORD_LIMIT = 1 << 30  # a record claiming more than 1 GiB is damage, not data


@dataclass
class RecoveryReport:
    """What :func:`recover` found and kept.

    ``complete`` is True when the input had its data-end record (it was finished).
    ``kept_messages`` counts messages written to the output, ``channels`` per topic.
    ``stopped`` says why reading ended. ``bytes_used`` of ``bytes_total`` input
    bytes were complete records. Log times are ns since the epoch.
    """

    complete: bool = False
    kept_messages: int = 0
    channels: dict[str, int] = field(default_factory=dict)
    chunks: int = 0
    metadata: list[str] = field(default_factory=list)
    stopped: str = ""
    bytes_used: int = 0
    bytes_total: int | None = None
    first_log_time: int | None = None
    last_log_time: int | None = None
    dropped_messages: int = 0  # messages whose channel record was lost
    library: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def _read_exact(stream: IO[bytes], n: int) -> bytes:
    parts, left = [], n
    while left > 0:
        b = stream.read(left)
        if not b:
            break
        parts.append(b)
        left -= len(b)
    return b"".join(parts)


def _parse_record(head: bytes, body: bytes):
    """One complete record (9-byte opcode+length head, body) through mcap's own parsers."""
    reader = StreamReader(io.BytesIO(head + body), skip_magic=True, emit_chunks=True)
    return next(iter(reader.records), None)


def recover(src: IO[bytes], dst: IO[bytes], *, size: int | None = None) -> RecoveryReport:
    """Copy every complete record of the MCAP in ``src`` into a finished MCAP on ``dst``.

    Args:
        src: binary stream positioned at the file's start (need not be seekable).
        dst: binary stream for the recovered file (left open).
        size: the input's size in bytes, when known (for the report).

    Returns:
        A :class:`RecoveryReport`.

    Raises:
        RecordingError: ``src`` is not MCAP, or was not written by this project.
    """
    rep = RecoveryReport(bytes_total=size)
    if _read_exact(src, len(MAGIC)) != MAGIC:
        raise RecordingError("not an MCAP file (bad magic)")
    pos = len(MAGIC)
    header: Header | None = None
    writer: Writer | None = None
    schema_map: dict[int, int] = {}
    channel_map: dict[int, int] = {}
    channel_topic: dict[int, str] = {}
    pending_schemas: dict[int, Schema] = {}
    stats: dict[str, ChannelStats] = {}
    metadata: list[Metadata] = []

    def ensure_schema(sid: int) -> int:
        if sid == 0:
            return 0
        if sid not in schema_map and sid in pending_schemas:
            s = pending_schemas[sid]
            schema_map[sid] = writer.register_schema(name=s.name, encoding=s.encoding, data=s.data)
        return schema_map.get(sid, 0)

    def take(rec) -> None:
        if isinstance(rec, Schema):
            pending_schemas.setdefault(rec.id, rec)
        elif isinstance(rec, Channel):
            if rec.id not in channel_map:
                channel_map[rec.id] = writer.register_channel(
                    topic=rec.topic, message_encoding=rec.message_encoding,
                    schema_id=ensure_schema(rec.schema_id), metadata=dict(rec.metadata))
                channel_topic[rec.id] = rec.topic
        elif isinstance(rec, Message):
            cid = channel_map.get(rec.channel_id)
            if cid is None:
                rep.dropped_messages += 1
                return
            writer.add_message(channel_id=cid, log_time=rec.log_time, publish_time=rec.publish_time,
                               data=rec.data, sequence=rec.sequence)
            topic = channel_topic[rec.channel_id]
            rep.kept_messages += 1
            rep.channels[topic] = rep.channels.get(topic, 0) + 1
            rep.first_log_time = rec.log_time if rep.first_log_time is None else min(rep.first_log_time, rec.log_time)
            rep.last_log_time = rec.log_time if rep.last_log_time is None else max(rep.last_log_time, rec.log_time)
            _count(stats, topic, rec.data)
        elif isinstance(rec, Metadata):
            metadata.append(rec)
            writer.add_metadata(rec.name, dict(rec.metadata))
            rep.metadata.append(rec.name)
        elif isinstance(rec, Attachment):
            writer.add_attachment(create_time=rec.create_time, log_time=rec.log_time, name=rec.name,
                                  data=rec.data, media_type=rec.media_type)
        # indexes, statistics and summary records are rebuilt by the writer

    while True:
        head = _read_exact(src, 9)
        if len(head) == 0:
            rep.stopped = f"the file ends after {pos} bytes without its data-end record"
            break
        if len(head) < 9:
            rep.stopped = f"truncated record header at byte {pos}"
            break
        opcode, length = struct.unpack("<BQ", head)
        if length > RECORD_LIMIT:
            rep.stopped = f"record at byte {pos} claims {length} bytes: damaged"
            break
        body = _read_exact(src, length)
        if len(body) < length:
            rep.stopped = f"truncated record (opcode 0x{opcode:02x}) at byte {pos}: {len(body)} of {length} bytes"
            break
        try:
            rec = _parse_record(head, body)
            inner = breakup_chunk(rec, validate_crc=True) if isinstance(rec, Chunk) else None
        except (McapError, ValueError, struct.error, EOFError) as exc:
            rep.stopped = f"damaged record (opcode 0x{opcode:02x}) at byte {pos}: {exc}"
            break
        except Exception as exc:  # zstd/lz4 raise their own types on corrupt chunk data
            rep.stopped = f"damaged record (opcode 0x{opcode:02x}) at byte {pos}: {type(exc).__name__}: {exc}"
            break
        pos += 9 + length
        rep.bytes_used = pos
        if header is None:
            if not isinstance(rec, Header):
                raise RecordingError(f"the first record is {type(rec).__name__}, not a header")
            header = rec
            rep.library = rec.library
            if not rec.library.startswith("of2"):
                raise RecordingError(f"written by {rec.library!r}, not by of2; nothing to recover")
            writer = Writer(dst, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
            writer.start(profile=rec.profile, library=rec.library)
            continue
        if inner is not None:
            rep.chunks += 1
            for r in inner:
                take(r)
        elif isinstance(rec, (DataEnd, Footer)):
            rep.complete = True
            rep.stopped = "data-end record: the file was complete"
            break
        elif rec is not None:
            take(rec)
    if writer is None:
        raise RecordingError(f"no complete header record ({rep.stopped})")
    rec_meta = {"source_bytes_used": rep.bytes_used, "source_bytes_total": rep.bytes_total,
                "source_complete": rep.complete, "stopped": rep.stopped, "kept_messages": rep.kept_messages,
                "chunks": rep.chunks, "dropped_messages": rep.dropped_messages,
                "channels": {k: v.as_dict() for k, v in stats.items()}}
    writer.add_metadata(recording.METADATA_RECOVERY, recording.encode_metadata(rec_meta))
    writer.finish()
    dst.flush()
    return rep


def _count(stats: dict[str, ChannelStats], topic: str, data: bytes) -> None:
    """Sequence accounting for the bus channels (``seq`` inside the JSON)."""
    for suffix in wire.STREAM_KEYS:
        if topic.endswith("/" + suffix):
            break
    else:
        return
    st = stats.get(suffix)
    if st is None:
        st = stats[suffix] = ChannelStats()
    seq = None
    if suffix != wire.EVENTS:
        try:
            seq = json.loads(data).get("seq")
        except (ValueError, AttributeError):
            seq = None
    st.see(seq if isinstance(seq, int) else None)


def recover_file(src: str | Path, dst: str | Path, *, overwrite: bool = False) -> RecoveryReport:
    """:func:`recover` from one file to another; the output is written to a temporary
    name and renamed, so a failure leaves no half file.

    Raises:
        RecordingError: unreadable input, not ours, output exists (without ``overwrite``)
            or is the input.
    """
    src, dst = Path(src), Path(dst)
    if not src.is_file():
        raise RecordingError(f"{src}: no such file")
    if dst.exists() and src.resolve() == dst.resolve():
        raise RecordingError("the output must not be the input file")
    if dst.exists() and not overwrite:
        raise RecordingError(f"{dst} exists; choose another name or pass --force")
    tmp = dst.with_name(dst.name + ".partial")
    try:
        with open(src, "rb") as fin, open(tmp, "wb") as fout:
            rep = recover(fin, fout, size=os.fstat(fin.fileno()).st_size)
        os.replace(tmp, dst)
    except RecordingError as exc:
        tmp.unlink(missing_ok=True)
        raise RecordingError(f"{src}: {exc}") from None
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise RecordingError(f"{src} → {dst}: {exc}") from None
    return rep

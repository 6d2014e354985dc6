"""A chunked, indexed MCAP writer with a lean per-message path.

:class:`LeanWriter` writes the same file as ``mcap.writer.Writer`` with its default
options (chunked, every index, statistics, summary offsets, CRCs of each chunk and of
the summary, no data-section CRC): header, then chunks — each followed by its message
indexes — with schemas and channels in the first chunk, metadata and attachments between
chunks, then data end, the summary (schemas, channels, statistics, chunk, attachment and
metadata indexes, summary offsets) and the footer. Every record but two is written by
the mcap library's own record classes (:mod:`mcap.records`).

What differs is the per-message work, which is the recorder's hot path: the mcap
library builds a ``Message`` dataclass, updates its statistics and writes each record
field by field into a ``BytesIO`` (≈ 5 µs a message on a 2-core Xeon, beside ≈ 6 µs of
zstd at level 3 with a new context per chunk; docs/performance.md). Here a message
record is one ``struct`` pack of its 31-byte head plus the data, kept in a list until
the chunk is full; the chunk's time range, the statistics and the message index records
(one ``struct`` pack per channel) are computed once per chunk. The zstd compressor is
made once and reused (``zstandard.compress`` builds a new context for every chunk), at
``compression_level`` 1 by default: half the CPU time of level 3 on our JSON messages,
and, on them, no larger files. ``tests/test_lean_mcap.py`` checks that, at zstd level 3,
the file is byte for byte what ``mcap.writer.Writer`` writes for the same calls.

Like mcap's writer, a chunk with no message is not written: schemas and channels
registered before the first message reach the file with the first chunk.
"""

from __future__ import annotations

import io
import struct
import zlib
from itertools import chain
from operator import itemgetter
from typing import IO, Dict

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (Attachment, AttachmentIndex, Channel, Chunk, ChunkIndex, DataEnd, Footer, Header,
                          Metadata, MetadataIndex, Schema, Statistics, SummaryOffset)
from mcap.writer import MCAP0_MAGIC as MAGIC  # the file's leading and trailing bytes, as mcap writes them

__all__ = ["LeanWriter", "MAGIC"]

# opcode, record length, channel id, sequence, log time, publish time (MCAP Message record)
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
_MESSAGE_HEAD_SIZE = _MESSAGE_HEAD.size  # 31 bytes: 9 of record head, 22 of fixed fields
_MESSAGE_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, record length, channel id, entries' byte length
_FOOTER_CRC_PREFIX = struct.Struct("<BQQQ")  # what the footer CRC covers beyond the summary
_first = itemgetter(0)


class LeanWriter:
    """Writes one MCAP stream. The methods are those of ``mcap.writer.Writer`` that the
    recorder uses, with the same meaning (times in ns since the epoch, ids from 1).

    Args:
        stream: binary output, written sequentially (``tell()`` must work: a file or a
            buffered stream); it is flushed by :meth:`flush` and never closed.
        chunk_size: uncompressed bytes after which a chunk is finished (bytes, > 0).
        compression_level: zstd level of the chunks (1 fastest of the usual levels, 3
            the mcap library's).
    """

    def __init__(self, stream: IO[bytes], *, chunk_size: int = 1024 * 1024, compression_level: int = 1):
        if chunk_size <= 0:
            raise ValueError(f"chunk_size must be a positive number of bytes, not {chunk_size!r}")
        if isinstance(stream, io.RawIOBase):
            stream = io.BufferedWriter(stream)
        self._stream = stream
        self._chunk_size = chunk_size
        self._zstd = zstandard.ZstdCompressor(level=compression_level)
        self._schemas: Dict[int, Schema] = {}
        self._channels: Dict[int, Channel] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: Dict[int, int] = {}  # messages per channel id, in order of first message
        self._message_count = 0
        self._start_time = 0
        self._end_time = 0
        self._attachment_count = 0
        self._metadata_count = 0
        # the chunk being filled: its records' bytes, their total size, (log time, offset) per channel
        self._parts: list[bytes] = []
        self._size = 0
        self._index: Dict[int, list[tuple[int, int]]] = {}

    # --- records outside chunks ----------------------------------------------------
    def _write_record(self, record) -> int:
        """Write one record at the current position; returns its length in bytes."""
        b = RecordBuilder()
        record.write(b)
        data = b.end()
        self._stream.write(data)
        return len(data)

    def start(self, profile: str = "", library: str = "") -> None:
        self._stream.write(MAGIC)
        self._write_record(Header(profile=profile, library=library))

    def add_metadata(self, name: str, data: Dict[str, str]) -> None:
        offset = self._stream.tell()
        length = self._write_record(Metadata(name=name, metadata=data))
        self._metadata_count += 1
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str, data: bytes) -> None:
        offset = self._stream.tell()
        length = self._write_record(Attachment(create_time=create_time, log_time=log_time, name=name,
                                               media_type=media_type, data=data))
        self._attachment_count += 1
        self._attachment_indexes.append(AttachmentIndex(
            offset=offset, length=length, create_time=create_time, log_time=log_time,
            data_size=len(data), name=name, media_type=media_type))

    # --- records inside chunks -----------------------------------------------------
    def _chunk_record(self, record) -> None:
        b = RecordBuilder()
        record.write(b)
        data = b.end()
        self._parts.append(data)
        self._size += len(data)
        if self._size > self._chunk_size:
            self._finish_chunk()

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = len(self._schemas) + 1
        self._schemas[sid] = s = Schema(id=sid, data=data, encoding=encoding, name=name)
        self._chunk_record(s)
        return sid

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: Dict[str, str] | None = None) -> int:
        cid = len(self._channels) + 1
        self._channels[cid] = c = Channel(id=cid, topic=topic, message_encoding=message_encoding,
                                          schema_id=schema_id, metadata=dict(metadata or {}))
        self._chunk_record(c)
        return cid

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        """One message record (``sequence`` a uint32, times uint64 ns)."""
        idx = self._index.get(channel_id)
        if idx is None:
            idx = self._index[channel_id] = []
        idx.append((log_time, self._size))
        n = len(data)
        self._parts.append(_MESSAGE_HEAD.pack(Opcode.MESSAGE, 22 + n, channel_id, sequence, log_time, publish_time))
        self._parts.append(data)
        self._size += _MESSAGE_HEAD_SIZE + n
        if self._size > self._chunk_size:
            self._finish_chunk()

    def _finish_chunk(self) -> None:
        index = self._index
        if not index:  # no message yet: keep the schemas and channels for the first chunk
            return
        data = b"".join(self._parts)
        lo = min(min(map(_first, v)) for v in index.values())
        hi = max(max(map(_first, v)) for v in index.values())
        compressed = self._zstd.compress(data)
        chunk = Chunk(compression="zstd", data=compressed, message_start_time=lo, message_end_time=hi,
                      uncompressed_crc=zlib.crc32(data), uncompressed_size=len(data))
        stream = self._stream
        chunk_start = stream.tell()
        chunk_length = self._write_record(chunk)
        offsets: Dict[int, int] = {}
        pos = chunk_start + chunk_length
        records = []
        for cid, entries in index.items():
            n = 16 * len(entries)
            offsets[cid] = pos
            records.append(_MESSAGE_INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 6 + n, cid, n))
            records.append(struct.pack(f"<{2 * len(entries)}Q", *chain.from_iterable(entries)))
            pos += 15 + n
            self._counts[cid] = self._counts.get(cid, 0) + len(entries)
        stream.write(b"".join(records))
        first = self._message_count == 0
        self._message_count += sum(len(v) for v in index.values())
        self._start_time = lo if first else min(lo, self._start_time)
        self._end_time = max(hi, self._end_time)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=lo, message_end_time=hi, chunk_start_offset=chunk_start, chunk_length=chunk_length,
            message_index_offsets=offsets, message_index_length=pos - chunk_start - chunk_length,
            compression="zstd", compressed_size=len(compressed), uncompressed_size=len(data)))
        self._parts = []
        self._size = 0
        self._index = {}

    def flush(self) -> None:
        """Finish the chunk in progress (if it holds a message) and flush the stream."""
        self._finish_chunk()
        self._stream.flush()

    # --- the end -------------------------------------------------------------------
    def finish(self) -> None:
        """Write the last chunk, data end, summary and footer; the stream stays open."""
        self._finish_chunk()
        self._write_record(DataEnd(data_section_crc=0))
        summary_start = self._stream.tell()
        b = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: int, records) -> None:
            start = b.count
            for r in records:
                r.write(b)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                         group_length=b.count - start))

        stats = Statistics(attachment_count=self._attachment_count, channel_count=len(self._channels),
                           channel_message_counts=dict(self._counts), chunk_count=len(self._chunk_indexes),
                           message_count=self._message_count, metadata_count=self._metadata_count,
                           message_start_time=self._start_time, message_end_time=self._end_time,
                           schema_count=len(self._schemas))
        group(Opcode.SCHEMA, self._schemas.values())
        group(Opcode.CHANNEL, self._channels.values())
        group(Opcode.STATISTICS, (stats,))
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        offset_start = summary_start + b.count
        for o in offsets:
            o.write(b)
        summary = b.end()
        crc = zlib.crc32(_FOOTER_CRC_PREFIX.pack(Opcode.FOOTER, 20, summary_start, offset_start), zlib.crc32(summary))
        self._stream.write(summary)
        self._write_record(Footer(summary_start=summary_start, summary_offset_start=offset_start, summary_crc=crc))
        self._stream.write(MAGIC)

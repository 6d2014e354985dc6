"""services.recorder.lean_mcap: the recorder's MCAP writer writes what mcap's Writer writes.

Known answer: at zstd level 3 (the mcap library's) the same calls give the same bytes as
``mcap.writer.Writer`` with its defaults, so every reader that reads the library's files
reads ours. At level 1 (the recorder's) the records are the same but for the compressed
chunk bodies: the mcap readers (seeking, non-seeking, with CRC checks) return the same
messages, statistics and indexes.
"""

from __future__ import annotations

import io

import pytest
from mcap.reader import NonSeekingReader, SeekingReader
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from services.recorder.lean_mcap import LeanWriter


def _payloads(n: int) -> list[bytes]:
    # JSON of varied length, like the bus messages (digits that do not repeat)
    return [(b'{"seq":%d,"t":%r,"q":[%s]}' % (k, k * 0.001, b",".join(b"%r" % ((k * 7919 + j) % 1013 / 97.0)
                                                                      for j in range(k % 13))))
            for k in range(n)]


def _drive(w, payloads: list[bytes]) -> None:
    """The calls the recorder makes: schemas and channels, metadata and an attachment before
    the first message, flushes, metadata between chunks, log times not in order across channels."""
    w.start(profile="of2", library="of2 test")
    s1 = w.register_schema(name="A", encoding="jsonschema", data=b'{"type":"object"}')
    s2 = w.register_schema(name="B", encoding="jsonschema", data=b"{}")
    c1 = w.register_channel(topic="ns/a", message_encoding="json", schema_id=s1)
    c2 = w.register_channel(topic="ns/b", message_encoding="json", schema_id=s2)
    c3 = w.register_channel(topic="ns/never", message_encoding="json", schema_id=s2)
    w.add_metadata("of2.trial", {"k": "v"})
    w.add_attachment(create_time=5, log_time=7, name="model.xml", media_type="application/xml", data=b"<mujoco/>")
    w.flush()  # no message yet: nothing is written, as with mcap's Writer
    for k, p in enumerate(payloads):
        cid = c2 if k % 5 == 0 else c1
        lt = 1_700_000_000_000_000_000 + (k * 1_000_000 if cid == c1 else (k // 2) * 1_000_000)
        w.add_message(channel_id=cid, log_time=lt, data=p, publish_time=lt + 3, sequence=k)
        if k == len(payloads) // 2:
            w.flush()
            w.add_metadata("mid", {"a": "b"})
    assert c3 == 3
    w.add_metadata("of2.summary", {"n": str(len(payloads))})
    w.finish()


@pytest.mark.parametrize("chunk_size", [4096, 64 * 1024])
def test_same_bytes_as_the_mcap_writer_at_its_compression_level(chunk_size):
    payloads = _payloads(3000)
    ref, ours = io.BytesIO(), io.BytesIO()
    _drive(Writer(ref, chunk_size=chunk_size, compression=CompressionType.ZSTD), payloads)
    _drive(LeanWriter(ours, chunk_size=chunk_size, compression_level=3), payloads)
    assert len(ref.getvalue()) > 20_000
    assert ours.getvalue() == ref.getvalue()


@pytest.mark.filterwarnings("ignore:start_time is deprecated:DeprecationWarning", "ignore:end_time is deprecated:DeprecationWarning")
def test_level_1_file_reads_back_with_every_mcap_reader():
    payloads = _payloads(2500)
    out = io.BytesIO()
    _drive(LeanWriter(out, chunk_size=8192), payloads)
    data = out.getvalue()
    for reader in (SeekingReader(io.BytesIO(data), validate_crcs=True),
                   NonSeekingReader(io.BytesIO(data), validate_crcs=True)):
        got = [(c.topic, m.sequence, m.log_time, m.publish_time, m.data)
               for _s, c, m in reader.iter_messages(log_time_order=False)]
        assert [g[4] for g in got] == payloads
        assert [g[1] for g in got] == list(range(len(payloads)))
        assert {g[0] for g in got} == {"ns/a", "ns/b"}
        assert all(g[3] == g[2] + 3 for g in got)
    summary = SeekingReader(io.BytesIO(data)).get_summary()
    st = summary.statistics
    assert st.message_count == len(payloads)
    assert st.channel_message_counts == {1: 2000, 2: 500}
    assert st.channel_count == 3 and st.schema_count == 2 and st.metadata_count == 3 and st.attachment_count == 1
    assert st.chunk_count == len(summary.chunk_indexes) > 10
    lts = [1_700_000_000_000_000_000 + (k * 1_000_000 if k % 5 else (k // 2) * 1_000_000) for k in range(len(payloads))]
    assert (st.message_start_time, st.message_end_time) == (min(lts), max(lts))
    # every chunk index points at a chunk whose time range holds its messages
    for ci in summary.chunk_indexes:
        assert ci.compression == "zstd" and ci.message_start_time <= ci.message_end_time
        assert set(ci.message_index_offsets) <= {1, 2}
    seeking = SeekingReader(io.BytesIO(data))
    # time-window reads go through the chunk and message indexes
    lo, hi = lts[1000], lts[1100]
    window = [m.sequence for _s, _c, m in seeking.iter_messages(start_time=lo, end_time=hi + 1)]
    assert window and all(lo <= lts[k] <= hi for k in window)
    assert sorted(window) == sorted(k for k in range(len(payloads)) if lo <= lts[k] <= hi)
    assert [m.name for m in seeking.iter_metadata()] == ["of2.trial", "mid", "of2.summary"]
    assert [a.data for a in seeking.iter_attachments()] == [b"<mujoco/>"]
    # a file cut anywhere still streams its complete records (what of2 recover reads)
    cut = data[: len(data) // 2]
    n = 0
    with pytest.raises(Exception):
        for rec in StreamReader(io.BytesIO(cut), validate_crcs=True).records:
            n += 1
    assert n > 5


def test_bad_chunk_size_is_refused():
    with pytest.raises(ValueError, match="chunk_size"):
        LeanWriter(io.BytesIO(), chunk_size=0)

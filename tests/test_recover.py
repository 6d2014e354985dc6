"""Recovery of recordings cut short, the writer's flush bound, and a SIGKILLed recorder."""

from __future__ import annotations

import io
import json
import threading
import time

import pytest
from mcap.reader import make_reader
from mcap.writer import Writer
from typer.testing import CliRunner

from of2 import wire
from of2.bus import Bus, BusConfig
from of2tools.cli import app
from of2.errors import RecordingError
from of2tools.deploy.local import LocalServices
from of2tools.recordings import recover as rc
from services.recorder.writer import TrialWriter
from tests.recordings import event, read_messages, synthetic_stream
from tests.kit import unique_ns, wait_for

T0 = 1_700_000_000_000_000_000


def _recording(n_steps: int = 1500, namespace: str = "of2") -> bytes:
    buf = io.BytesIO()
    w = TrialWriter(buf, namespace, T0, {"spec": {"duration": n_steps / 1000}, "t0_ns": T0})
    w.write(wire.EVENTS, event("start"))
    for suffix, msg in synthetic_stream(n_steps):
        w.write(suffix, msg)
    w.finish({"closed_by": "test"})
    return buf.getvalue()


def _messages(data: bytes) -> list[tuple[str, int, bytes]]:
    with io.BytesIO(data) as f:
        return [(c.topic, m.log_time, bytes(m.data)) for _s, c, m in make_reader(f).iter_messages(log_time_order=False)]


@pytest.fixture(scope="module")
def original() -> bytes:
    return _recording()


def test_a_complete_file_is_copied_whole(original):
    out = io.BytesIO()
    rep = rc.recover(io.BytesIO(original), out, size=len(original))
    assert rep.complete and rep.kept_messages == len(_messages(original))
    assert _messages(out.getvalue()) == _messages(original)
    out.seek(0)
    reader = make_reader(out)
    meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert {"of2.trial", "of2.summary", "of2.recovery"} <= set(meta)
    assert json.loads(meta["of2.trial"]["t0_ns"]) == T0
    assert reader.get_header().library.startswith("of2")


@pytest.mark.parametrize("fraction", [0.05, 0.2, 0.37, 0.5, 0.81, 0.97, 0.999])
def test_a_cut_file_keeps_a_prefix_of_complete_chunks(original, fraction):
    cut = original[: int(len(original) * fraction)]
    with pytest.raises(Exception):
        make_reader(io.BytesIO(cut)).get_summary()  # the damage is real: no summary, no footer
    out = io.BytesIO()
    rep = rc.recover(io.BytesIO(cut), out, size=len(cut))
    assert rep.stopped
    if rep.complete:  # cut inside the summary section: every message is still there
        assert rep.kept_messages == len(_messages(original))
    out.seek(0)
    summary = make_reader(out).get_summary()  # the recovered file is finished and indexed
    assert summary is not None and summary.statistics.message_count == rep.kept_messages
    assert summary.chunk_indexes or rep.kept_messages == 0
    kept = _messages(out.getvalue())
    assert kept == _messages(original)[: len(kept)]  # a prefix, in the original order
    assert len(kept) == rep.kept_messages == sum(rep.channels.values())
    if fraction > 0.3:
        assert rep.kept_messages > 0
    # what is lost is at most the chunk that was being written
    lost_bytes = len(cut) - rep.bytes_used
    assert 0 <= lost_bytes <= rc.CHUNK_SIZE or rep.complete
    meta = {m.name: m.metadata for m in make_reader(io.BytesIO(out.getvalue())).iter_metadata()}
    recovery = {k: json.loads(v) for k, v in meta["of2.recovery"].items()}
    assert recovery["kept_messages"] == rep.kept_messages
    for suffix in (wire.JOINT_STATES, wire.JOINT_COMMAND):
        st = recovery["channels"].get(suffix)
        if st:
            assert st["gaps"] == 0 and st["first_seq"] == 0


def test_not_an_mcap_file_is_refused():
    with pytest.raises(RecordingError, match="not an MCAP"):
        rc.recover(io.BytesIO(b"hello, this is not a recording at all"), io.BytesIO())
    with pytest.raises(RecordingError, match="not an MCAP"):
        rc.recover(io.BytesIO(b""), io.BytesIO())


def test_a_file_from_another_writer_is_refused():
    buf = io.BytesIO()
    w = Writer(buf)
    w.start(profile="", library="someone-else 1.0")
    w.finish()
    with pytest.raises(RecordingError, match="not by of2"):
        rc.recover(io.BytesIO(buf.getvalue()), io.BytesIO())


def test_a_header_only_fragment_is_refused(original):
    with pytest.raises(RecordingError, match="header"):
        rc.recover(io.BytesIO(original[:12]), io.BytesIO())


def test_recover_command(original, tmp_path):
    src = tmp_path / "cut.mcap"
    src.write_bytes(original[: len(original) // 2])
    dst = tmp_path / "fixed.mcap"
    runner = CliRunner()
    res = runner.invoke(app, ["recover", str(src), str(dst)])
    assert res.exit_code == 0, res.output
    assert "kept" in res.output and "cut short" in res.output
    with open(dst, "rb") as f:
        n = make_reader(f).get_summary().statistics.message_count
    assert f"kept {n} messages" in " ".join(res.output.split())
    res = runner.invoke(app, ["recover", str(src), str(dst)])
    assert res.exit_code == 1 and "exists" in res.output
    res = runner.invoke(app, ["recover", str(src), str(dst), "--force", "--json"])
    assert res.exit_code == 0
    assert json.loads(res.stdout)["kept_messages"] == n
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"garbage" * 10)
    res = runner.invoke(app, ["recover", str(bad), str(tmp_path / "x.mcap")])
    assert res.exit_code == 1 and "not an MCAP" in res.output and "Traceback" not in res.output
    assert not (tmp_path / "x.mcap").exists() and not (tmp_path / "x.mcap.partial").exists()
    res = runner.invoke(app, ["recover", str(tmp_path / "missing.mcap"), str(dst)])
    assert res.exit_code == 2  # typer's exists=True


class _TimedSink(io.RawIOBase):
    """A raw stream that notes when bytes arrive (as the recorder's unbuffered file)."""

    def __init__(self):
        self.arrivals: list[float] = []
        self.data = bytearray()

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        if (offset, whence) not in ((0, io.SEEK_CUR), (len(self.data), io.SEEK_SET), (0, io.SEEK_END)):
            raise io.UnsupportedOperation("append only")
        return len(self.data)

    def tell(self) -> int:
        return len(self.data)

    def write(self, b) -> int:
        self.arrivals.append(time.monotonic())
        self.data += bytes(b)
        return len(b)


def test_writer_flushes_at_least_every_flush_interval_under_load(monkeypatch):
    """Messages arrive steadily (every 1.5 ms) but too slowly to fill a chunk in 100 ms: the
    time-based flush must still push data out every 100 ms. A fake clock makes it exact."""
    import types

    import services.recorder.writer as writer_mod

    clock = [1000.0]
    monkeypatch.setattr(writer_mod, "time", types.SimpleNamespace(monotonic=lambda: clock[0]))
    sink = _TimedSink()
    sink_clock = []
    original_write = sink.write

    def write(b):
        sink_clock.append(clock[0])
        return original_write(b)

    sink.write = write
    w = TrialWriter(sink, "of2", T0, {}, flush_interval=0.1)
    start = clock[0]
    n = 0
    for suffix, msg in synthetic_stream(4000):
        if suffix != wire.JOINT_STATES:
            continue
        w.write(suffix, msg)
        n += 1
        clock[0] += 0.0015
        if clock[0] - start > 0.8:
            break
    arrivals = [a for a in sink_clock if a > start]
    gaps = [b - a for a, b in zip([start] + arrivals, arrivals)]
    assert n > 500 and len(arrivals) >= 7, (n, arrivals)
    assert max(gaps) <= 0.1 + 0.0015 + 1e-9, gaps  # never more than one interval (+ one message) without a flush
    w.finish({})
    assert bytes(sink.data).endswith(rc.MAGIC)


@pytest.mark.integration
def test_sigkilled_recorder_file_recovers_to_a_contiguous_prefix(tmp_path):
    """The recorder as its own process, fed a 1 kHz four-stream trial over Zenoh,
    killed with SIGKILL mid-stream: the recovered file is a readable, contiguous prefix
    of every stream, not empty, and replay refuses the unrecovered file. (How much of the
    last moment is lost is the writer's flush bound, tested with a fake clock above.)"""
    ns = unique_ns("kill")
    sent_at: list[float] = []  # wall time at which step k was published
    stop = threading.Event()
    with LocalServices(namespace=ns, out_dir=tmp_path, services=("recorder",)) as local:
        with Bus(BusConfig(listen=(local.endpoint,), namespace=ns)) as bus:
            assert not bus.wait_alive(["recorder"], timeout=90.0), local.log_tail("recorder")
            opened = bus.request("recorder", "open", {"name": "killed.mcap", "t0_ns": T0, "trial_id": "kill",
                                                      "metadata": {"spec": {"duration": 60.0}, "t0_ns": T0}})
            pubs = {s: bus.publisher(s) for s in wire.STREAM_KEYS}

            def publish() -> None:
                stream = synthetic_stream(60_000, trial_id="kill")
                start = time.monotonic()
                k = 0
                while not stop.is_set():
                    due = start + k * 0.001
                    while time.monotonic() < due:
                        time.sleep(0.0002)
                    for _ in range(4):
                        suffix, msg = next(stream)
                        pubs[suffix].put(msg)
                    sent_at.append(time.monotonic())
                    k += 1

            th = threading.Thread(target=publish, daemon=True)
            th.start()
            try:
                time.sleep(1.0)
                # Kill once the recorder holds a good part of a second of the stream (how fast
                # it keeps up is of2 bench's recorder figure, not this test's).
                assert wait_for(lambda: bus.request("recorder", "status", {}, timeout=5.0)
                                ["channels"][wire.JOINT_STATES]["count"] >= 500, 60.0, 0.05), "recorder got nothing"
                t_kill = time.monotonic()
                local.kill("recorder")
            finally:
                stop.set()
                th.join(5.0)
    path = tmp_path / "killed.mcap"
    assert str(path.resolve()) == opened["path"]
    with pytest.raises(RecordingError):
        from of2tools.recordings.replay import inspect

        inspect(path)  # a killed recording is refused for replay until recovered
    rep = rc.recover_file(path, tmp_path / "recovered.mcap")
    assert not rep.complete
    with open(tmp_path / "recovered.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count == rep.kept_messages
    msgs = read_messages(tmp_path / "recovered.mcap")
    kept = {}
    for suffix in (wire.JOINT_STATES, wire.JOINT_COMMAND, wire.REFERENCE, wire.TELEMETRY):
        seqs = [json.loads(d)["seq"] for _lt, d in msgs.get(wire.key(ns, suffix), [])]
        assert seqs == list(range(len(seqs))), f"{suffix}: not a contiguous prefix"
        kept[suffix] = len(seqs)
    first_lost = min(kept.values())
    assert first_lost > 0
    sent_before_kill = sum(1 for t in sent_at if t <= t_kill)
    lost_s = t_kill - sent_at[first_lost] if first_lost < sent_before_kill else 0.0
    chunk_spans = [(c.message_end_time - c.message_start_time) / 1e9 for c in summary.chunk_indexes]
    # The loss bound (one flush interval + one chunk) is the writer's, proven exactly with a
    # fake clock in test_writer_flushes_at_least_every_flush_interval_under_load; here, on
    # wall time, it is only reported.
    print(f"\nkilled after {sent_before_kill} steps; kept {first_lost} ({rep.kept_messages} messages); "
          f"lost the last {lost_s * 1000:.0f} ms; chunks span ≤ {max(chunk_spans) * 1000:.0f} ms")

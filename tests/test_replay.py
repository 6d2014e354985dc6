"""Replay onto the bus, validation before any traffic, offline controller re-runs, and
re-running whole trials from their recordings."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest
from mcap.writer import Writer
from typer.testing import CliRunner

import of2
from of2 import codec, controllers, recording, wire
from of2.bus import Bus, BusConfig, free_tcp_port
from of2tools.cli import app
from of2.errors import RecordingError
from services.recorder import foxglove as fx
from of2tools.recordings import replay as rp
from of2tools.paper.compare import compare_files
from of2tools.recordings.rerun import rerun_controller
from of2tools.run.inprocess import run_inprocess
from of2tools.run.trial import TrialSpec, run_trial, trial_metadata
from services.recorder.writer import TrialWriter
from tests.kit import ARM_MJCF, event, read_messages, synthetic_stream, unique_ns

T0 = 1_700_000_000_000_000_000
runner = CliRunner()


def write_recording(path, n_steps=300, namespace="of2", mutate=None, events=2):
    """A recording as the recorder writes it; ``mutate(writer)`` may add damage at the end."""
    with open(path, "wb") as f:
        w = TrialWriter(f, namespace, T0, {"spec": {"duration": n_steps / 1000}, "t0_ns": T0, "trial_id": "syn"},
                        model_mjcf=ARM_MJCF)
        w.write(wire.EVENTS, event("start"))
        for i, (suffix, msg) in enumerate(synthetic_stream(n_steps)):
            w.write(suffix, msg)
            if events > 1 and i == 2 * n_steps:
                w.write(wire.EVENTS, event("half way", t=msg["t"]))
        if mutate is not None:
            mutate(w)
        w.finish({})
    return path


def _raw_message(w: TrialWriter, suffix: str, data: bytes) -> None:
    w._w.add_message(channel_id=w._channels[suffix], log_time=T0 + 10**9, publish_time=T0 + 10**9, data=data)


# ------------------------------------------------------------------ validation before traffic

def test_inspect_reads_a_recording(tmp_path):
    info = rp.inspect(write_recording(tmp_path / "ok.mcap", n_steps=500))
    assert info.namespace == "of2" and info.t0_ns == T0 and info.library.startswith("of2")
    assert info.counts[wire.JOINT_STATES] == 500 and info.counts[wire.EVENTS] == 2
    assert info.counts[fx.VIZ_TRANSFORMS] == 25
    assert info.bus_messages == 4 * 500 + 2
    assert info.duration_s == pytest.approx(0.499)


def _foreign_file(library: str, topic: str, schema: str | None):
    """A writer of an MCAP file with one message: ``library`` in the header, one channel on
    ``topic`` with the JSON schema ``schema`` (None: no schema)."""
    def write(path):
        with open(path, "wb") as f:
            w = Writer(f)
            w.start(library=library)
            sid = w.register_schema(schema, "jsonschema", codec.schema_text(schema).encode()) if schema else 0
            cid = w.register_channel(topic, "json", sid)
            w.add_message(cid, T0, codec.to_json(next(synthetic_stream(1))[1]) if schema else b"{}", T0)
            w.finish()
    return write


_other_library = _foreign_file("ros2 bag", "of2/baxter/right/joint_states", "JointState")
_unknown_channel = _foreign_file("of2 0.1.0", "of2/somewhere/else", None)
_wrong_schema = _foreign_file("of2 0.1.0", "of2/baxter/right/joint_states", "JointCommand")


def _bad_joint_state(w):
    msg = next(synthetic_stream(1))[1]
    msg["position"] = msg["position"][:6]
    _raw_message(w, wire.JOINT_STATES, json.dumps(msg).encode())


def _not_json(w):
    _raw_message(w, wire.JOINT_COMMAND, b"\x93\x01\x02\x03")


def _nan_in_telemetry(w):
    _raw_message(w, wire.TELEMETRY, b'{"seq":1,"t":0.1,"controller":"of2","e":[NaN,0,0,0,0,0,0],"mode":3,'
                                    b'"command":[0,0,0,0,0,0,0]}')


def _bad_foxglove(w):
    _raw_message(w, fx.VIZ_TRANSFORMS, b'{"transforms":[{"parent_frame_id":"world"}]}')


@pytest.mark.parametrize("damage, match", [
    (lambda p: p.write_bytes(b"not an mcap file at all, just text"), "not a readable MCAP"),
    (lambda p: p.write_bytes(b""), "MCAP"),
    (_other_library, "not by of2"),
    (_unknown_channel, "not one this project writes"),
    (_wrong_schema, "expected 'JointState'"),
    (lambda p: write_recording(p, mutate=_bad_joint_state), "invalid JointState"),
    (lambda p: write_recording(p, mutate=_not_json), "not JSON"),
    (lambda p: write_recording(p, mutate=_nan_in_telemetry), "not JSON|non-finite"),
    (lambda p: write_recording(p, mutate=_bad_foxglove), "not a valid foxglove.FrameTransforms"),
    (lambda p: p.write_bytes(write_recording(p).read_bytes()[:-5000]), "recover"),
], ids=["text", "empty", "other-library", "unknown-channel", "wrong-schema", "bad-message", "not-json", "nan",
        "bad-foxglove", "truncated"])
def test_inspect_refuses_files_this_project_did_not_write(tmp_path, damage, match):
    path = tmp_path / "bad.mcap"
    damage(path)
    with pytest.raises(RecordingError, match=match):
        rp.inspect(path)


def test_parse_topics():
    assert rp.parse_topics(None, "of2") == wire.STREAM_KEYS
    assert rp.parse_topics(["baxter/right/joint_states,events"], "of2") == (wire.JOINT_STATES, wire.EVENTS)
    assert rp.parse_topics(["of2/controller/right/telemetry", "/events"], "of2") == (wire.TELEMETRY, wire.EVENTS)
    with pytest.raises(ValueError, match="not a bus channel"):
        rp.parse_topics(["viz/transforms"], "of2")
    with pytest.raises(ValueError):
        rp.parse_topics(["baxter/left/joint_states"], "of2")


class Collector:
    """A subscriber on every key of a namespace, decoding as live services do."""

    def __init__(self, bus: Bus):
        self.got: dict[str, list[dict]] = {}
        self._lock = threading.Lock()
        self._sub = bus.subscribe("**", self._cb)
        self.prefix = bus.namespace + "/"

    def _cb(self, key: str, payload: bytes) -> None:
        suffix = key[len(self.prefix):]
        msg = codec.decode(wire.MESSAGE_TYPE[suffix], payload) if suffix in wire.MESSAGE_TYPE else payload
        with self._lock:
            self.got.setdefault(suffix, []).append(msg)

    def total(self) -> int:
        with self._lock:
            return sum(len(v) for v in self.got.values())

    def wait_for(self, n: int, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while self.total() < n:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.01)
        return True


def _listener(namespace: str):
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    return ep, Bus(BusConfig(listen=(ep,), namespace=namespace))


def test_a_bad_file_publishes_nothing(tmp_path):
    """The damage is in the last message: nothing at all may reach the bus."""
    path = write_recording(tmp_path / "late-damage.mcap", n_steps=300, mutate=_bad_joint_state)
    ns = unique_ns("bad")
    ep, bus = _listener(ns)
    with bus:
        col = Collector(bus)
        res = runner.invoke(app, ["replay", str(path), "--speed", "0", "--connect", ep, "--namespace", ns])
        assert res.exit_code == 1, res.output
        assert "invalid JointState" in " ".join(res.output.split()) and "Traceback" not in res.output
        time.sleep(0.5)  # a publisher that slipped through would have delivered by now
        assert col.total() == 0


def _replayed(path, tag: str) -> tuple[dict, "Collector"]:
    """``of2 replay --json`` of ``path`` at full speed onto a fresh namespace: its output, and
    a collector that received every published message."""
    ns = unique_ns(tag)
    ep, bus = _listener(ns)
    with bus:
        col = Collector(bus)
        res = runner.invoke(app, ["replay", str(path), "--speed", "0", "--connect", ep, "--namespace", ns, "--json"])
        assert res.exit_code == 0, res.output
        out = json.loads(res.stdout)
        assert col.wait_for(out["messages"], timeout=30), col.total()
    return out, col


def test_replay_publishes_the_recorded_stream_as_live(tmp_path):
    path = write_recording(tmp_path / "ok.mcap", n_steps=400)
    recorded = read_messages(path)
    out, col = _replayed(path, "rp")
    assert out["messages"] == 4 * 400 + 2 and out["subscribers"] is True
    for suffix in wire.STREAM_KEYS:
        want = [json.loads(d) for _lt, d in recorded.get(wire.key("of2", suffix), [])]
        assert col.got.get(suffix, []) == want, suffix  # same messages, same order, msgpack-decoded, validated
    assert not any(k.startswith("viz/") for k in col.got)  # derived channels are not replayed


def test_replay_only_selected_topics(tmp_path):
    path = write_recording(tmp_path / "ok.mcap", n_steps=200)
    ns = unique_ns("tp")
    ep, bus = _listener(ns)
    with bus:
        col = Collector(bus)
        res = runner.invoke(app, ["replay", str(path), "--speed", "0", "--connect", ep, "--namespace", ns,
                                  "--topics", "baxter/right/joint_states", "--json"])
        assert res.exit_code == 0, res.output
        assert json.loads(res.stdout)["published"] == {wire.JOINT_STATES: 200}
        assert col.wait_for(200, timeout=30)
        time.sleep(0.2)
        assert set(col.got) == {wire.JOINT_STATES}


def _older_recording(path, n_steps=300):
    """A recording as an earlier recorder wrote it: the Reference schema's ``qd_d`` a oneOf of
    null and an array, and every Reference with ``qd_d: null``."""
    old = json.loads(codec.schema_text("Reference"))  # a copy: codec.schema() is shared
    old["properties"]["qd_d"] = {"description": "desired joint velocities (rad/s), where known",
                                 "oneOf": [{"type": "null"}, {"type": "array", "items": {"type": "number"},
                                                              "minItems": 7, "maxItems": 7}]}
    with open(path, "wb") as f:
        meta = trial_metadata(TrialSpec(duration=n_steps / 1000), "old", T0)
        w = TrialWriter(f, "of2", T0, meta, model_mjcf=ARM_MJCF)
        w._register(wire.REFERENCE, "Reference", json.dumps(old).encode())
        for suffix, msg in synthetic_stream(n_steps):
            w.write(suffix, {**msg, "qd_d": None} if suffix == wire.REFERENCE else msg)
        w.finish({})
    return path


def test_an_older_recording_with_null_qd_d_reads_and_replays(tmp_path):
    """Readers give today's shape (no null: the field is left out) and replay publishes it,
    so today's strict subscribers take every message."""
    path = _older_recording(tmp_path / "old.mcap", n_steps=300)
    assert any(b'"qd_d":null' in d for _lt, d in read_messages(path)[wire.key("of2", wire.REFERENCE)])
    info = rp.inspect(path)
    assert info.counts[wire.REFERENCE] == 300
    refs = [m for _s, _lt, m in recording.iter_messages(path, [wire.REFERENCE])]
    assert len(refs) == 300 and not any("qd_d" in m for m in refs)
    data = recording.read_trial(path)
    assert data.q_d.shape == (300, 7) and not np.isnan(data.q_d).any()
    assert of2.load(path).states["q_d_e1"].notna().all()
    assert compare_files([path])["groups"][0]["n"] == 1
    out, col = _replayed(path, "old")
    assert out["messages"] == 4 * 300
    assert [m["q_d"] for m in col.got[wire.REFERENCE]] == [m["q_d"] for m in refs]
    assert not any("qd_d" in m for m in col.got[wire.REFERENCE])


class _FakeTime:
    """A clock that moves only when the replay waits: pacing is then exact and load-free."""

    def __init__(self):
        self.now = 0.0
        self.waits: list[float] = []

    def perf_counter(self) -> float:
        return self.now

    monotonic = perf_counter

    def sleep(self, dt: float) -> None:
        self.now += dt

    # the replay's stop event
    def is_set(self) -> bool:
        return False

    def wait(self, dt: float) -> bool:
        self.waits.append(dt)
        self.now += dt
        return False


@pytest.mark.parametrize("speed", [1.0, 2.0, 0.0])
def test_replay_is_paced_by_simulated_time(tmp_path, monkeypatch, speed):
    """On a fake clock: speed s takes (last − first log time) / s of waiting, never ahead of
    the timeline; speed 0 never waits. (How fast an unpaced replay is: of2 bench.)"""
    info = rp.inspect(write_recording(tmp_path / "one-and-a-half-seconds.mcap", n_steps=1500))
    span = info.duration_s
    assert span == pytest.approx(1.499, abs=1e-9)  # 1500 steps at 1 ms, first to last
    clock = _FakeTime()
    monkeypatch.setattr(rp, "time", clock)
    with Bus(BusConfig(namespace=unique_ns("pace"))) as bus:
        res = rp.replay(info, bus, speed=speed, wait_subscribers=0.0, stop=clock)
    assert res.messages == info.bus_messages
    if speed == 0.0:
        assert clock.waits == [] and res.wall_s == 0.0
    else:
        # each wait ends exactly at a message's due time; waits under 0.5 ms are skipped
        assert res.wall_s == pytest.approx(span / speed, abs=0.0005 + 1e-9)
        assert all(w > 0.0005 for w in clock.waits)


def test_replay_loops_until_stopped(tmp_path):
    info = rp.inspect(write_recording(tmp_path / "short.mcap", n_steps=50))
    stop = threading.Event()
    with Bus(BusConfig(namespace=unique_ns("loop"))) as bus:
        timer = threading.Timer(0.35, stop.set)
        timer.start()
        res = rp.replay(info, bus, speed=1.0, loop=True, stop=stop, wait_subscribers=0.0)
    assert res.stopped and res.loops >= 3
    with pytest.raises(ValueError):
        rp.replay(info, None, loop=True, record="x.mcap")
    with pytest.raises(ValueError):
        rp.replay(info, None, speed=-1)


def test_record_and_loop_together_is_a_usage_error(tmp_path):
    path = write_recording(tmp_path / "ok.mcap", n_steps=20)
    res = runner.invoke(app, ["replay", str(path), "--loop", "--record", "x.mcap"])
    assert res.exit_code == 2


def _rewrite(src, dst, change):
    """Copy a recording message by message through a TrialWriter, letting ``change`` edit messages."""
    info = rp.inspect(src)
    with open(dst, "wb") as f:
        w = TrialWriter(f, info.namespace, info.t0_ns, info.trial, foxglove=False)
        for suffix, _lt, msg in recording.iter_messages(src):
            w.write(suffix, change(suffix, msg))
        w.finish({})
    return dst


# ------------------------------------------------------------------ with the real services

# ------------------------------------------------------------------ the offline controller re-run

# every installed controller plug-in (the entry points are the registry): a new one is re-run too
BUILTIN_CONTROLLERS = tuple(controllers.names())


def test_every_builtin_controller_is_covered_by_the_rerun_tests():
    shipped = {"of2", "pid", "pd-gravity", "computed-torque", "rise", "nn", "excite"}
    assert shipped <= set(BUILTIN_CONTROLLERS), "a shipped controller is not registered"


def _assert_rerun_exact(path, control_dt):
    """The offline re-run of ``path`` answers every recorded state with its recorded command."""
    info = rp.inspect(path)
    res = rerun_controller(info)
    n = info.counts[wire.JOINT_STATES]
    assert res.exact and res.steps == res.compared == n and res.mismatched == 0, res.as_dict()
    assert res.max_abs_diff == 0.0 and res.missing_commands == 0 and res.control_dt == control_dt
    return res


@pytest.mark.parametrize("interface", ["ideal", "baxter-sdk"])
@pytest.mark.parametrize("controller", BUILTIN_CONTROLLERS)
def test_offline_rerun_of_an_inprocess_recording_gives_every_command(tmp_path, controller, interface):
    """Each built-in controller, each interface profile (the sdk's states at 100 Hz and a 10 ms
    control period), recorded by the in-process engine and re-run offline: bit for bit."""
    path = tmp_path / f"{controller}-{interface}.mcap"
    run_inprocess(TrialSpec(controller=controller, duration=0.15, interface=interface), record=path)
    _assert_rerun_exact(path, 0.001 if interface == "ideal" else 0.01)


def test_controller_only_rerun_command(tmp_path):
    path = tmp_path / "pd.mcap"
    run_inprocess(TrialSpec(controller="pd-gravity", duration=0.05, interface="baxter-sdk"), record=path)
    out = runner.invoke(app, ["rerun", str(path), "--controller-only", "--json"])
    assert out.exit_code == 0, out.output
    got = json.loads(out.stdout)
    assert got["exact"] is True and got["steps"] == 5 and got["controller"] == "pd-gravity"
    out = runner.invoke(app, ["rerun", str(path), "--controller-only"])
    assert out.exit_code == 0 and "5/5 commands identical" in " ".join(out.output.split())


# ------------------------------------------------------------------ with the real services

@pytest.fixture(scope="module")
def trials(stack):
    """Lockstep trials recorded by the real services (OF² and the PID on the ideal interface,
    the PD + gravity baseline on the baxter-sdk one); the services stay up."""
    local, bus, _events, out = stack
    paths = {}
    for name, spec in (("of2", TrialSpec(controller="of2", duration=1.0)),
                       ("pid", TrialSpec(controller="pid", duration=0.5)),
                       ("pd-gravity-sdk", TrialSpec(controller="pd-gravity", duration=0.3, interface="baxter-sdk"))):
        res = run_trial(spec, bus, out_dir=out, service_check=lambda: None)
        assert res.problems == []
        paths[name] = res.path
    return {"local": local, "bus": bus, "out": out, **paths}


@pytest.mark.integration
@pytest.mark.parametrize("trial", ["of2", "pid", "pd-gravity-sdk"])
def test_offline_controller_rerun_matches_recorded_commands_exactly(trials, trial):
    res = _assert_rerun_exact(trials[trial], 0.01 if trial.endswith("-sdk") else 0.001)
    out = runner.invoke(app, ["rerun", str(trials[trial]), "--controller-only", "--json"])
    assert out.exit_code == 0, out.output
    assert json.loads(out.stdout)["exact"] is True and json.loads(out.stdout)["steps"] == res.steps


@pytest.mark.integration
def test_offline_rerun_detects_a_one_ulp_change(trials, tmp_path):
    def nudge(suffix, msg):
        if suffix == wire.JOINT_COMMAND and msg["seq"] == 500:
            msg = {**msg, "command": list(msg["command"])}
            msg["command"][3] = float(np.nextafter(msg["command"][3], np.inf))
        return msg

    path = _rewrite(trials["of2"], tmp_path / "nudged.mcap", nudge)
    res = rerun_controller(rp.inspect(path))
    assert not res.exact and res.mismatched == 1 and res.first_mismatch_seq == 500
    assert 0 < res.max_abs_diff < 1e-12
    out = runner.invoke(app, ["rerun", str(path), "--controller-only"])
    assert out.exit_code == 1 and "does not reproduce" in " ".join(out.output.split())


@pytest.mark.integration
def test_recording_a_replay_gives_the_same_messages(trials):
    """Replay the OF² trial onto the services' namespace, have the recorder record it
    (with the original t0), and compare the two files channel by channel."""
    bus, src = trials["bus"], trials["of2"]
    info = rp.inspect(src)
    res = rp.replay(info, bus, speed=0.0, record="replayed.mcap")
    again = trials["out"] / "replayed.mcap"
    assert res.recorded and res.recorded["path"] == str(again.resolve())
    a, b = read_messages(src), read_messages(again)
    ns = info.namespace
    for suffix in tuple(k for k in wire.STREAM_KEYS if k != wire.EVENTS) + (
            fx.VIZ_TRANSFORMS, fx.VIZ_TRANSFORMS_STATIC, fx.VIZ_SCENE, fx.VIZ_JOINT_STATES):
        topic = wire.key(ns, suffix)
        assert b.get(topic) == a.get(topic), f"{suffix}: the replay's recording differs"
        assert topic in a or suffix not in (wire.JOINT_STATES, fx.VIZ_TRANSFORMS)
    # events: the original ones, plus the new recorder's own "recording …" notice
    old_events = [d for _lt, d in a[wire.key(ns, wire.EVENTS)]]
    new_events = [d for _lt, d in b[wire.key(ns, wire.EVENTS)]]
    assert all(e in new_events for e in old_events) and len(new_events) <= len(old_events) + 1
    meta = rp.inspect(again).trial
    assert meta["replayed_from"] == str(src) and meta["spec"] == info.trial["spec"]


@pytest.mark.integration
def test_replay_command_records_through_the_running_recorder(trials):
    local, src = trials["local"], trials["pid"]
    res = runner.invoke(app, ["replay", str(src), "--speed", "0", "--connect", local.endpoint,
                              "--record", "replayed-cli.mcap", "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["recorded"]["path"].endswith("replayed-cli.mcap")
    assert rp.inspect(out["recorded"]["path"]).counts[wire.JOINT_STATES] == 500


@pytest.mark.integration
def test_rerun_command_reproduces_a_lockstep_trial(trials, tmp_path):
    res = runner.invoke(app, ["rerun", str(trials["pid"]), "--out", str(tmp_path), "--spawn", "always",
                              "--namespace", unique_ns("rerun"), "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["identical"] is True and out["differences"] == {} and out["problems"] == []
    assert out["old"] == out["new"]

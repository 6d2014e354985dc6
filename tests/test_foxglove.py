"""Foxglove channels: schemas, message builders, forward kinematics against MuJoCo,
the recorder's derived channels, the layout file, and the live WebSocket view."""

from __future__ import annotations

import asyncio
import io
import json
import os
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import foxglove.messages as fm
import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from of2 import codec, robot, wire
from of2.bus import Bus, BusConfig, free_tcp_port
from services.recorder import foxglove as fx
from services.recorder.viz import FoxgloveDeriver
from services.sim.model import build_mjcf
from tests.kit import ARM_MJCF as ARM, EXAMPLES, event, joint_state, read_messages, synthetic_stream, unique_ns
from services.recorder.writer import TrialWriter

REPO = Path(__file__).resolve().parents[1]
TYPES = sorted(set(fx.FOXGLOVE_TYPES.values()))


# ------------------------------------------------------------------ SDK cross-check

def _sdk_object(type_name: str, value, messages, enums):
    """Build the foxglove-sdk object for a JSON message: the SDK rejects unknown fields
    and wrong types, an independent check of what we write."""
    if type_name in (".google.protobuf.Timestamp", ".google.protobuf.Duration"):
        cls = fm.Timestamp if type_name.endswith("Timestamp") else fm.Duration
        assert set(value) == {"sec", "nsec"}
        return cls(value["sec"], value["nsec"])
    kwargs = {}
    for f in messages[type_name]:
        if f.name not in value:
            continue
        v = value[f.name]

        def one(x):
            if f.type == 11:
                return _sdk_object(f.type_name, x, messages, enums)
            if f.type == 14:
                name = next(n for n, num in enums[f.type_name] if num == x)
                return getattr(getattr(fm, fx._title(f.type_name).split(".", 1)[1]), name.capitalize())
            return x

        kwargs[f.name] = [one(x) for x in v] if f.label == 3 else one(v)
    unknown = set(value) - {f.name for f in messages[type_name]}
    assert not unknown, f"{type_name} has no field(s) {unknown}"
    return getattr(fm, type_name.rsplit(".", 1)[1])(**kwargs)


def sdk_check(schema_name: str, msg: dict) -> bytes:
    """Construct the SDK message from ``msg`` and protobuf-encode it."""
    schema = getattr(fm, schema_name.split(".", 1)[1]).get_schema()
    messages, enums = fx._parse_descriptor_set(bytes(schema.data))
    return _sdk_object("." + schema_name, msg, messages, enums).encode()


def validate(schema_name: str, msg: dict) -> None:
    jsonschema.validate(msg, fx.json_schema(schema_name))
    sdk_check(schema_name, msg)


# ------------------------------------------------------------------ schemas and builders

@pytest.mark.parametrize("name", TYPES)
def test_derived_foxglove_schemas_are_json_schemas(name):
    schema = fx.json_schema(name)
    jsonschema.validators.validator_for(schema).check_schema(schema)
    assert schema["title"] == name and schema["type"] == "object"
    assert json.loads(fx.schema_text(name)) == schema


def test_derived_schemas_follow_foxglove_conventions():
    ft = fx.json_schema("foxglove.FrameTransforms")
    item = ft["properties"]["transforms"]["items"]
    assert ft["required"] == ["transforms"]
    assert item["title"] == "foxglove.FrameTransform"
    assert item["required"] == ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"]
    assert item["properties"]["timestamp"] == {
        "type": "object", "title": "time",
        "properties": {"sec": {"type": "integer", "minimum": 0},
                       "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}
    assert item["properties"]["rotation"]["required"] == ["x", "y", "z", "w"]
    js = fx.json_schema("foxglove.JointStates")["properties"]["joints"]["items"]
    assert js["required"] == ["name"]  # position, velocity, … are optional in Foxglove's definition
    lv = fx.json_schema("foxglove.Log")["properties"]["level"]
    assert lv["title"] == "foxglove.LogLevel"
    assert [o["const"] for o in lv["oneOf"]] == [0, 1, 2, 3, 4, 5]
    entity = fx.json_schema("foxglove.SceneUpdate")["properties"]["entities"]["items"]
    assert entity["properties"]["lifetime"]["title"] == "duration"


def test_unknown_schema_name_is_refused():
    with pytest.raises(fx.FoxgloveUnavailable):
        fx.json_schema("foxglove.NoSuchThing")
    with pytest.raises(fx.FoxgloveUnavailable):
        fx.json_schema("JointState")


def test_builders_give_valid_foxglove_messages():
    ns = 1_700_000_000_123_456_789
    assert fx.stamp(ns) == {"sec": 1_700_000_000, "nsec": 123_456_789}
    ft = fx.frame_transforms(ns, ["world", "a"], ["a", "b"], [[0, 0, 1], [0.1, 0.2, 0.3]],
                             [[1, 0, 0, 0], [0.5, 0.5, 0.5, 0.5]])
    validate("foxglove.FrameTransforms", ft)
    assert ft["transforms"][1]["rotation"] == {"x": 0.5, "y": 0.5, "z": 0.5, "w": 0.5}
    assert fx.frame_transforms_json(ns, ["world", "a"], ["a", "b"], [[0, 0, 1], [0.1, 0.2, 0.3]],
                                    [[1, 0, 0, 0], [0.5, 0.5, 0.5, 0.5]]) == fx.to_json(ft)
    rng = np.random.default_rng(0)
    pos, quat = rng.normal(size=(7, 3)), rng.normal(size=(7, 4))
    names = [f"link{i}" for i in range(7)]
    assert fx.frame_transforms_json(ns, names, names[1:] + ["x"], pos.tolist(), quat.tolist()) == \
        fx.to_json(fx.frame_transforms(ns, names, names[1:] + ["x"], pos.tolist(), quat.tolist()))
    with pytest.raises(ValueError):
        fx.frame_transforms_json(ns, ["a"], ["b"], [[0, float("nan"), 0]], [[1, 0, 0, 0]])
    prims = [fx.Primitive("a", "cube", (1, 2, 3), (0, 0, 0), (1, 0, 0, 0), (1, 0, 0, 1), "box"),
             fx.Primitive("a", "cylinder", (0.1, 0.1, 0.3), (0, 0, 0.1), (1, 0, 0, 0), (0, 1, 0, 1)),
             fx.Primitive("b", "sphere", (0.2, 0.2, 0.2), (0, 0, 0), (1, 0, 0, 0), (0, 0, 1, 0.5))]
    su = fx.scene_update(ns, prims)
    validate("foxglove.SceneUpdate", su)
    assert [e["frame_id"] for e in su["entities"]] == ["a", "b"]
    assert len(su["entities"][0]["cubes"]) == 1 and len(su["entities"][0]["cylinders"]) == 1
    with pytest.raises(ValueError):
        fx.scene_update(ns, [fx.Primitive("a", "cone", (1, 1, 1), (0, 0, 0), (1, 0, 0, 0), (1, 1, 1, 1))])
    st = joint_state(3, 0.003, "synthetic", moving=True)
    validate("foxglove.JointStates", fx.joint_states(ns, st["names"], st["position"], st["velocity"], st["effort"]))
    validate("foxglove.JointStates", fx.joint_states(ns, st["names"], st["position"]))
    for level, want in (("debug", 1), ("info", 2), ("warning", 3), ("error", 4), ("fatal", 5)):
        lg = fx.log(ns, event("hello", level=level, code="c1"))
        validate("foxglove.Log", lg)
        assert lg["level"] == want and lg["message"] == "[c1] hello" and lg["name"] == "test"


# ------------------------------------------------------------------ kinematics vs MuJoCo

def compose_world(transforms: list[dict]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """World poses (position, quaternion w x y z) of every child frame of a transform list."""
    from services.recorder.kinematics import quat_mul

    rel = {}
    for tr in transforms:
        t, r = tr["translation"], tr["rotation"]
        rel[tr["child_frame_id"]] = (tr["parent_frame_id"], np.array([t["x"], t["y"], t["z"]]),
                                     np.array([r["w"], r["x"], r["y"], r["z"]]))
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def world(name):
        if name == fx.WORLD_FRAME:
            return np.zeros(3), np.array([1.0, 0, 0, 0])
        if name not in out:
            parent, p, q = rel[name]
            pp, pq = world(parent)
            w, x, y, z = pq
            rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
            out[name] = (pp + rot @ p, quat_mul(pq, q))
        return out[name]

    for name in rel:
        world(name)
    return out


def assert_poses_match(ours: dict, mujoco_poses: dict, tol: float = 1e-9) -> None:
    for name, (p, q) in mujoco_poses.items():
        assert name in ours, f"no transform for {name}"
        op, oq = ours[name]
        assert np.max(np.abs(op - p)) < tol, (name, op, p)
        assert min(np.max(np.abs(oq - q)), np.max(np.abs(oq + q))) < tol, (name, oq, q)


def test_transforms_agree_with_mujoco_body_poses():
    """Drive the real sim (SEA actuators, so its MJCF has rotor bodies ours has not), derive
    the Foxglove transforms from its joint states, compose them to the world and compare
    with BaxterSim.body_poses() at several instants."""
    from services.sim.physics import BaxterSim, SimConfig

    sim = BaxterSim(SimConfig(encoder_resolution=0.0, payload_kg=0.5))
    sim.reset(robot.PAPER_Q0)
    deriver = FoxgloveDeriver({"spec": {"payload_kg": 0.5}}, model_mjcf=build_mjcf("rigid", payload_kg=0.5))
    static = None
    checked = 0
    for k in range(600):
        st = sim.state()
        msg = {"seq": k, "t": st.t, "trial_id": "fk", "names": list(robot.JOINT_NAMES),
               "position": st.position.tolist(), "velocity": st.velocity.tolist(), "effort": st.effort.tolist()}
        out = dict(deriver.derive(wire.JOINT_STATES, msg, 10**18 + k * 10**6))
        if fx.VIZ_TRANSFORMS_STATIC in out:
            static = json.loads(out[fx.VIZ_TRANSFORMS_STATIC])["transforms"]
        if fx.VIZ_TRANSFORMS in out and k % 100 == 0:
            moving = json.loads(out[fx.VIZ_TRANSFORMS])["transforms"]
            assert_poses_match(compose_world(static + moving), sim.body_poses())
            checked += 1
        tau = np.array([4.0, -15.0, 3.0, 6.0, 1.0, 1.5, -1.0]) * np.sin(0.01 * k)
        sim.step(wire.TORQUE_MODE, tau)
    assert checked == 6
    assert np.max(np.abs(sim.true_position() - robot.PAPER_Q0)) > 0.01  # the arm did move


def test_deriver_rates_follow_simulated_time():
    d = FoxgloveDeriver({}, model_mjcf=ARM, rate_hz=50.0, static_period_s=1.0)
    counts: dict[str, int] = {}
    for k in range(2000):
        for s, data in d.derive(wire.JOINT_STATES, joint_state(k, k * 0.001, "synthetic", moving=True), k):
            counts[s] = counts.get(s, 0) + 1
            validate(fx.FOXGLOVE_TYPES[s], json.loads(data))
    assert counts == {fx.VIZ_TRANSFORMS: 100, fx.VIZ_JOINT_STATES: 100, fx.VIZ_TRANSFORMS_STATIC: 2, fx.VIZ_SCENE: 2}
    # a new trial (time starts again) starts the 3D timeline again
    again = dict(d.derive(wire.JOINT_STATES, joint_state(0, 0.0, trial_id="next", moving=True), 0))
    assert fx.VIZ_SCENE in again and fx.VIZ_TRANSFORMS in again
    assert d.derive(wire.JOINT_COMMAND, {"seq": 0}, 0) == []


def test_quiet_says_exactly_when_derive_gives_nothing():
    """The recorder asks ``quiet`` before ``derive`` for each joint state: the two
    derivers (one asked first, one not) must emit the same bytes at the same messages,
    through a new trial, time going back within a trial, repeated and integer times."""
    times = ([k * 0.001 for k in range(130)] + [0.125] + [0.05, 0.05, 0.0501, 0.07]
             + [0.0702, 0.0702, 0.0705, 0.09, 2, 2])
    trials = ["a"] * 135 + ["b"] * 6  # b starts inside a's last frame: only its new id makes it due
    asked, plain = (FoxgloveDeriver({}, model_mjcf=ARM, rate_hz=50.0) for _ in range(2))
    emitted = quiet_seen = 0
    for k, (t, trial) in enumerate(zip(times, trials)):
        msg = joint_state(k, t, trial_id=trial, moving=True)
        want = plain.derive(wire.JOINT_STATES, msg, k)
        if asked.quiet(msg):
            quiet_seen += 1
            assert want == [], f"quiet at message {k} (t = {t}) but derive gives {[s for s, _ in want]}"
        else:
            assert asked.derive(wire.JOINT_STATES, msg, k) == want
            assert want, f"not quiet at message {k} (t = {t}) but derive gives nothing"
            emitted += 1
    # frames at 50 Hz: t = 0 … 0.12 (7); back to 0.125, a quiet time's past (1); back to 0.05 and
    # on to 0.07 (2); trial b at 0.0702, 0.09, 2 (3)
    assert emitted == 7 + 1 + 2 + 3 and quiet_seen == len(times) - emitted


def test_contact_states_place_the_pick_object():
    from services.recorder.viz import CONTACTS, OBJECT_FRAME

    d = FoxgloveDeriver({"spec": {"pick_object": True}}, model_mjcf=build_mjcf("rigid", pick_object=True))
    first = dict(d.derive(wire.JOINT_STATES, joint_state(0, 0.0, "synthetic", moving=True), 0))
    static = {t["child_frame_id"] for t in json.loads(first[fx.VIZ_TRANSFORMS_STATIC])["transforms"]}
    assert OBJECT_FRAME in static  # at rest on the table until told otherwise
    moved = []
    for k in range(1, 1200):
        d.derive(wire.JOINT_STATES, joint_state(k, k * 0.001, "synthetic", moving=True), k)
        out = d.derive(CONTACTS, {"seq": k, "t": k * 0.001, "object_position": [0.6, -0.3, -0.1 + k * 1e-4]}, k)
        for s, data in out:
            assert s == fx.VIZ_TRANSFORMS
            (tr,) = json.loads(data)["transforms"]
            validate("foxglove.FrameTransforms", json.loads(data))
            assert (tr["parent_frame_id"], tr["child_frame_id"]) == (fx.WORLD_FRAME, OBJECT_FRAME)
            moved.append(tr["translation"]["z"])
    assert 55 <= len(moved) <= 61 and moved == sorted(moved)  # 50 Hz of sim time
    later = dict(d.derive(wire.JOINT_STATES, joint_state(2000, 2.0, "synthetic", moving=True), 2000))
    static = {t["child_frame_id"] for t in json.loads(later[fx.VIZ_TRANSFORMS_STATIC])["transforms"]}
    assert OBJECT_FRAME not in static and "table" in static
    # without a pick object in the model, contact states add nothing
    assert FoxgloveDeriver({}, model_mjcf=ARM).derive(CONTACTS, {"seq": 0, "t": 0.0, "object_position": [0, 0, 0]}, 0) == []


# ------------------------------------------------------------------ the writer

def _write(stream, n=500, foxglove=True, namespace="of2", events=3):
    w = TrialWriter(stream, namespace, 1_700_000_000_000_000_000, {"spec": {"payload_kg": 0.0}}, foxglove=foxglove,
                    model_mjcf=ARM)
    for i, (suffix, msg) in enumerate(synthetic_stream(n)):
        w.write(suffix, msg)
        if i % (4 * n // events) == 0 and events:
            w.write(wire.EVENTS, event(f"event {i}", t=msg["t"]))
    w.finish({})
    return w


def test_writer_records_foxglove_channels_beside_the_bus_channels():
    buf = io.BytesIO()
    w = _write(buf, n=1000)
    buf.seek(0)
    reader = make_reader(buf)
    summary = reader.get_summary()
    by_topic = {c.topic: c for c in summary.channels.values()}
    for suffix, name in fx.FOXGLOVE_TYPES.items():
        ch = by_topic[wire.key("of2", suffix)]
        sch = summary.schemas[ch.schema_id]
        assert (sch.name, sch.encoding, ch.message_encoding) == (name, "jsonschema", "json")
        assert json.loads(sch.data) == fx.json_schema(name)
    counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
    assert counts[wire.key("of2", fx.VIZ_TRANSFORMS)] == 50  # 1 s at 50 Hz
    assert counts[wire.key("of2", fx.VIZ_LOG)] == counts[wire.key("of2", wire.EVENTS)] >= 3
    assert counts[wire.key("of2", wire.JOINT_STATES)] == 1000
    # bus-channel statistics are unchanged by the derived channels
    assert set(w.stats) == set(wire.STREAM_KEYS) and w.stats[wire.JOINT_STATES].count == 1000
    meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert json.loads(meta["of2.summary"]["foxglove"])["channels"][fx.VIZ_TRANSFORMS] == 50
    # every derived message has the log time of the joint state it was derived from
    states = {m.log_time for _s, c, m in reader.iter_messages(topics=[wire.key("of2", wire.JOINT_STATES)])}
    for _s, _c, m in reader.iter_messages(topics=[wire.key("of2", fx.VIZ_TRANSFORMS)]):
        assert m.log_time in states
        assert fx.stamp(m.log_time) == json.loads(m.data)["transforms"][0]["timestamp"]


def test_writer_without_foxglove_has_bus_channels_only():
    buf = io.BytesIO()
    _write(buf, n=100, foxglove=False)
    buf.seek(0)
    topics = {c.topic for c in make_reader(buf).get_summary().channels.values()}
    # the streams that got a message (no contact states or robot efforts here: no empty channels)
    assert topics == {wire.key("of2", s) for s in (wire.JOINT_STATES, wire.JOINT_COMMAND, wire.REFERENCE,
                                                   wire.TELEMETRY, wire.EVENTS)}


def test_writer_finishes_a_raw_unbuffered_file(tmp_path):
    """The recorder opens its file unbuffered; the footer must reach the disk before it closes it."""
    path = tmp_path / "raw.mcap"
    with open(path, "wb", buffering=0) as f:
        _write(f, n=200)
    assert path.read_bytes().endswith(b"\x89MCAP0\r\n")
    with open(path, "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count > 800


# ------------------------------------------------------------------ the layout file

def test_layout_file_refers_to_recorded_topics_and_fields():
    layout = json.loads((REPO / "docs" / "foxglove-layout.json").read_text())
    assert {"configById", "layout", "globalVariables", "userNodes", "playbackConfig"} <= set(layout)
    buf = io.BytesIO()
    _write(buf, n=200)
    buf.seek(0)
    reader = make_reader(buf)
    last: dict[str, dict] = {}
    for _s, ch, m in reader.iter_messages(log_time_order=False):
        last[ch.topic] = json.loads(m.data)
    panels = layout["configById"]
    paths = [p["value"] for cfg in panels.values() for p in cfg.get("paths", [])]
    assert len(paths) == 16  # e[i] and commanded_effort[i] for the 7 joints, q and q_d of e1
    for path in paths:
        topic, _, field = path.partition(".")
        assert topic in last, f"layout refers to {topic!r}, not in a recording"
        value = last[topic]
        for part in field.replace("]", "").split("."):
            name, _, idx = part.partition("[")
            value = value[name]
            if idx:
                value = value[int(idx)]
        assert isinstance(value, float)
    kinds = {pid.split("!")[0] for pid in panels}
    assert {"Plot", "3D"} <= kinds
    three_d = next(cfg for pid, cfg in panels.items() if pid.startswith("3D!"))
    assert set(three_d["topics"]) == {wire.key("of2", s) for s in (fx.VIZ_SCENE, fx.VIZ_TRANSFORMS,
                                                                     fx.VIZ_TRANSFORMS_STATIC)}
    assert all(t in last for t in three_d["topics"])
    log_panel = next(cfg for pid, cfg in panels.items() if pid.startswith("RosOut!"))
    assert log_panel["topicToRender"] in last


# ------------------------------------------------------------------ live view (WebSocket)

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


async def _advertised(ws, want: int) -> dict[str, dict]:
    chans: dict[str, dict] = {}
    while len(chans) < want:
        msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
        for c in msg.get("channels", []) if msg.get("op") == "advertise" else []:
            chans[c["topic"]] = c
    return chans


def test_live_view_serves_bus_traffic_over_foxglove_websocket():
    websockets = pytest.importorskip("websockets")
    from of2tools.recordings.live import LiveView

    ns = unique_ns("lv")
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    with Bus(BusConfig(listen=(ep,), namespace=ns)) as served, Bus(BusConfig(connect=(ep,), namespace=ns)) as pub_bus, \
            LiveView(served, port=0) as view:
        assert view.server.port > 0
        topics = {wire.key(ns, s) for s in wire.STREAM_KEYS + fx.VIZ_KEYS}
        assert set(view.topics) == topics

        async def client():
            async with websockets.connect(f"ws://127.0.0.1:{view.port}", subprotocols=SUBPROTOCOLS) as ws:
                chans = await _advertised(ws, len(topics))
                assert set(chans) == topics
                js = chans[wire.key(ns, wire.JOINT_STATES)]
                assert (js["encoding"], js["schemaName"]) == ("json", "JointState")
                assert chans[wire.key(ns, fx.VIZ_TRANSFORMS)]["schemaName"] == "foxglove.FrameTransforms"
                subs = {1: wire.key(ns, wire.JOINT_STATES), 2: wire.key(ns, fx.VIZ_TRANSFORMS),
                        3: wire.key(ns, fx.VIZ_LOG), 4: wire.key(ns, wire.REFERENCE), 5: wire.key(ns, wire.TELEMETRY)}
                await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                    {"id": i, "channelId": chans[t]["id"]} for i, t in subs.items()]}))
                pub = pub_bus.publisher(wire.JOINT_STATES)
                out_pub = pub_bus.publisher(wire.CONTROLLER_OUTPUT)  # reference and telemetry, batched
                batch = EXAMPLES["ControllerOutput"]
                got: dict[int, list] = {i: [] for i in subs}
                deadline = time.monotonic() + 20
                k = 0
                while time.monotonic() < deadline and (len(got[1]) < 50 or not all(got.values())):
                    if k < 200:  # keep publishing until the subscriptions are in place
                        for _ in range(20):
                            pub.put(joint_state(k, k * 0.001, "synthetic", moving=True))
                            k += 1
                        pub_bus.event("info", "live view test", code="lv")
                        out_pub.put(batch)
                    try:
                        data = await asyncio.wait_for(ws.recv(), 0.2)
                    except asyncio.TimeoutError:
                        continue
                    if isinstance(data, bytes) and data[0] == 1:
                        sub_id, log_time = struct.unpack_from("<IQ", data, 1)
                        got[sub_id].append((log_time, json.loads(data[13:])))
                return got

        got = asyncio.run(client())
    assert len(got[1]) >= 50
    codec.validate("JointState", got[1][0][1])
    seqs = [m["seq"] for _lt, m in got[1]]
    assert seqs == sorted(seqs)
    validate("foxglove.FrameTransforms", got[2][0][1])
    validate("foxglove.Log", got[3][0][1])
    assert got[3][0][1]["message"] == "[lv] live view test"
    # a ControllerOutput batch is served as its Reference and ControllerTelemetry messages, one per sample
    samples = EXAMPLES["ControllerOutput"]["samples"]
    for sub_id, msg_type in ((4, "Reference"), (5, "ControllerTelemetry")):
        first = [m for _lt, m in got[sub_id][:len(samples)]]
        assert [m["seq"] for m in first] == [s["seq"] for s in samples]
        assert all(codec.validate(msg_type, m)["trial_id"] == "t" for m in first)


def _listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


@pytest.mark.integration
def test_view_command_listens_on_loopback_and_advertises(tmp_path):
    websockets = pytest.importorskip("websockets")
    port = free_tcp_port()
    ns = unique_ns("view")
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    log = open(tmp_path / "view.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "of2tools.cli", "view", "--port", str(port), "--namespace", ns],
                            stdout=log, stderr=subprocess.STDOUT, env=env, cwd=REPO)
    try:
        deadline = time.monotonic() + 60
        while not _listening(port):
            assert proc.poll() is None, (tmp_path / "view.log").read_text()
            assert time.monotonic() < deadline, "of2 view did not listen within 60 s"
            time.sleep(0.1)
        out = subprocess.run(["ss", "-ltnH", f"sport = :{port}"], capture_output=True, text=True)
        if out.returncode == 0 and out.stdout.strip():
            local_addrs = {line.split()[3] for line in out.stdout.splitlines()}
            assert local_addrs == {f"127.0.0.1:{port}"}, out.stdout

        async def client():
            async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS) as ws:
                return await _advertised(ws, len(wire.STREAM_KEYS) + len(fx.VIZ_KEYS))

        chans = asyncio.run(client())
        assert wire.key(ns, wire.JOINT_STATES) in chans and wire.key(ns, fx.VIZ_SCENE) in chans
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            code = proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
        log.close()
    assert code == 0, (tmp_path / "view.log").read_text()


# ------------------------------------------------------------------ a real trial's recording

@pytest.fixture(scope="module")
def trial_recording(stack):
    from of2tools.run.trial import TrialSpec, run_trial

    _local, bus, _events, out = stack
    res = run_trial(TrialSpec(duration=1.0, omega=2.0), bus, out_dir=out, service_check=lambda: None)
    assert res.problems == []
    return res.path


@pytest.mark.integration
def test_every_recorded_message_validates_against_its_channel_schema(trial_recording):
    validators = {}
    seen = {}
    with open(trial_recording, "rb") as f:
        reader = make_reader(f)
        for sch, ch, m in reader.iter_messages(log_time_order=False):
            assert sch.encoding == "jsonschema" and ch.message_encoding == "json"
            if ch.id not in validators:
                schema = json.loads(sch.data)
                if sch.name.startswith("foxglove."):
                    assert schema == fx.json_schema(sch.name), "stored schema is not Foxglove's"
                else:
                    assert schema == codec.schema(sch.name)
                validators[ch.id] = jsonschema.validators.validator_for(schema)(schema)
            msg = json.loads(m.data)
            validators[ch.id].validate(msg)
            seen[ch.topic] = seen.get(ch.topic, 0) + 1
            if sch.name.startswith("foxglove.") and seen[ch.topic] <= 3:
                sdk_check(sch.name, msg)
    suffixes = {t.split("/", 1)[1] for t in seen}
    core = {wire.JOINT_STATES, wire.JOINT_COMMAND, wire.REFERENCE, wire.TELEMETRY, wire.EVENTS}
    assert core | set(fx.VIZ_KEYS) == suffixes  # a tracking trial has no contact states or robot efforts
    with open(trial_recording, "rb") as f:
        summary = make_reader(f).get_summary()
    assert len(summary.channels) == len(seen)  # every channel has messages
    ns = next(iter(seen)).split("/", 1)[0]
    assert seen[wire.key(ns, fx.VIZ_TRANSFORMS)] == 50  # 1 s of sim at 50 Hz
    assert seen[wire.key(ns, fx.VIZ_LOG)] == seen[wire.key(ns, wire.EVENTS)]


@pytest.mark.integration
def test_recorded_transforms_agree_with_mujoco_at_sampled_instants(trial_recording):
    from services.sim.physics import BaxterSim, SimConfig

    msgs = read_messages(trial_recording)
    ns = next(iter(msgs)).split("/", 1)[0]
    states = {lt: json.loads(d) for lt, d in msgs[wire.key(ns, wire.JOINT_STATES)]}
    static = json.loads(msgs[wire.key(ns, fx.VIZ_TRANSFORMS_STATIC)][0][1])["transforms"]
    frames = msgs[wire.key(ns, fx.VIZ_TRANSFORMS)]
    sim = BaxterSim(SimConfig())
    for lt, data in frames[:: max(1, len(frames) // 6)]:
        st = states[lt]  # each 3D frame carries the log time of its joint state
        sim.reset(np.array(st["position"]))  # the sim's own MJCF, posed at the recorded angles
        assert_poses_match(compose_world(static + json.loads(data)["transforms"]), sim.body_poses())

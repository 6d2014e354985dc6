"""Wire version 2: the controller sends each step's telemetry and reference in ControllerOutput
batches, and the recorder still writes one ControllerTelemetry and one Reference message per
step. Real service processes on loopback Zenoh; what travelled on the bus is caught by a
subscriber of the test's own and compared with what the MCAP holds."""

from __future__ import annotations

import json
import math
import threading
from pathlib import Path

import pytest

from of2 import codec, wire
from of2.errors import WireMismatch
from of2tools.run.trial import TrialSpec, check_wire, run_trial

from .kit import joint_state, read_recording, service_stack, wait_for

pytestmark = pytest.mark.integration

WATCHED = (wire.JOINT_COMMAND, wire.REFERENCE, wire.TELEMETRY, wire.CONTROLLER_OUTPUT)


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    with service_stack(tmp_path_factory.mktemp("wire"), "wire") as (services, bus, _events, out):
        yield services, bus, out


def _trial_and_bus_traffic(rig, spec: TrialSpec):
    """Run ``spec`` while a subscriber of ours keeps every payload on the WATCHED keys:
    (result, {suffix: [payload, ...]}, the recording's messages per suffix)."""
    services, bus, out = rig
    seen: dict[str, list[bytes]] = {s: [] for s in WATCHED}
    lock = threading.Lock()
    prefix = bus.namespace + "/"

    def keep(key: str, payload: bytes) -> None:
        suffix = key[len(prefix):]
        if suffix in seen:
            with lock:
                seen[suffix].append(bytes(payload))

    sub = bus.subscribe("**", keep)
    try:
        result = run_trial(spec, bus, out_dir=out)
        assert result.problems == [], result.problems
        # the recorder had every message the controller reported, so ours (same routes) had too
    finally:
        sub.undeclare()
    msgs, meta = read_recording(result.path, services.namespace)
    assert meta["of2.summary"]["wire"] == wire.VERSION
    return result, seen, msgs


def test_a_step_puts_no_reference_or_telemetry_and_the_recording_holds_each_step_once(rig):
    steps = 507  # not a multiple of the batch: the last 7 samples go out at stop
    _result, seen, msgs = _trial_and_bus_traffic(rig, TrialSpec(duration=steps * 0.001, label="wire"))
    assert len(seen[wire.JOINT_COMMAND]) == steps
    assert seen[wire.REFERENCE] == [] and seen[wire.TELEMETRY] == []  # no longer a message each a step
    batches = [codec.decode("ControllerOutput", p) for p in seen[wire.CONTROLLER_OUTPUT]]
    sizes = [len(b["samples"]) for b in batches]
    assert sizes == [wire.OUTPUT_BATCH] * (steps // wire.OUTPUT_BATCH) + [steps % wire.OUTPUT_BATCH]
    # the recording: one message per step on each channel, exactly what the batches carried
    carried = {wire.TELEMETRY: [], wire.REFERENCE: []}
    for b in batches:
        for suffix, msg in codec.split_output(b):
            carried[suffix].append(msg)
    for suffix in (wire.TELEMETRY, wire.REFERENCE):
        assert [m["seq"] for m in msgs[suffix]] == list(range(steps))
        assert msgs[suffix] == json.loads(json.dumps(carried[suffix]))
    # the recorded telemetry and reference have wire version 1's fields and order
    assert list(msgs[wire.REFERENCE][0])[:3] == ["seq", "t", "trial_id"]
    assert list(msgs[wire.TELEMETRY][0])[:4] == ["seq", "t", "trial_id", "controller"]
    assert "q_d" not in msgs[wire.TELEMETRY][0] and "e" not in msgs[wire.REFERENCE][0]
    cmds = {m["seq"]: m["command"] for m in msgs[wire.JOINT_COMMAND]}
    assert all(m["command"] == cmds[m["seq"]] for m in msgs[wire.TELEMETRY])


def test_a_slower_interface_sends_by_simulated_span_not_count(rig):
    # the SDK profile at 100 Hz answers every 10 ms: a batch waits at most OUTPUT_WINDOW_S of
    # simulated time, not 20 answers (200 ms of a live view's lag)
    spec = TrialSpec(duration=0.5, interface="baxter-sdk", state_rate_hz=100.0, label="wire-sdk")
    _result, seen, msgs = _trial_and_bus_traffic(rig, spec)
    batches = [codec.decode("ControllerOutput", p)["samples"] for p in seen[wire.CONTROLLER_OUTPUT]]
    answered = len(msgs[wire.JOINT_COMMAND])
    assert sum(len(b) for b in batches) == answered == len(msgs[wire.TELEMETRY]) == len(msgs[wire.REFERENCE])
    spans = [b[-1]["t"] - b[0]["t"] for b in batches]
    assert max(spans) <= wire.OUTPUT_WINDOW_S + 1e-9
    assert len(batches) >= math.ceil(answered / 3)  # 3 answers at 100 Hz span the 20 ms window


def test_every_service_states_its_wire_version_and_another_is_refused(rig):
    _services, bus, _out = rig
    for name in wire.SERVICES:
        assert check_wire(name, bus.request(name, "status", {}))["wire"] == wire.VERSION
    old = {"service": "controller", "counters": {}}  # a version-1 reply: no "wire"
    with pytest.raises(WireMismatch, match=r"controller speaks wire version 1.*one version of of2"):
        check_wire("controller", old)
    with pytest.raises(WireMismatch, match="version 3"):
        check_wire("recorder", {**old, "wire": 3})


def test_the_batch_schema_is_telemetry_and_reference_per_sample():
    """ControllerOutput's sample is ControllerTelemetry without trial_id plus Reference's q_d and
    qd_d, field for field: a field added to either must be added to the batch too."""
    tel, ref = codec.schema("ControllerTelemetry"), codec.schema("Reference")
    item = codec.schema("ControllerOutput")["properties"]["samples"]["items"]
    want = {k: v for k, v in tel["properties"].items() if k != "trial_id"}
    want.update({k: ref["properties"][k] for k in ("q_d", "qd_d")})
    assert item["properties"] == want
    assert set(item["required"]) == (set(tel["required"]) | set(ref["required"])) - {"trial_id"}
    assert codec.schema("ControllerOutput")["properties"]["samples"]["maxItems"] >= wire.OUTPUT_BATCH
    # a full batch of the largest samples fits the payload limit
    sample = {k: [1.0e300] * 7 if v.get("type") == "array" else 0 for k, v in item["properties"].items()}
    sample.update(controller="x" * 64, mode=3, t=1.0e300, seq=2**62)
    batch = {"trial_id": "x" * 128, "samples": [sample] * wire.OUTPUT_BATCH}
    assert len(codec.encode(codec.validate("ControllerOutput", batch))) < wire.MAX_PAYLOAD_BYTES


def test_the_batches_travel_without_a_shared_memory_pool(rig):
    """A ControllerOutput is over Zenoh's 3 KB shared-memory threshold; with the optimisation on,
    the controller maps a 16 MB pool for it (27 MB more resident, docs/performance.md). The
    bus turns it off: after the trials above, no service maps more than Zenoh's few pages of
    shared-memory bookkeeping (a pool would be 16 MB)."""
    services, _bus, _out = rig
    for name in wire.SERVICES:
        maps = Path(f"/proc/{services.procs[name].pid}/maps")
        if not maps.exists():
            pytest.skip("needs Linux /proc")
        mapped = 0
        for line in maps.read_text().splitlines():
            if "/dev/shm/" in line:
                lo, hi = (int(a, 16) for a in line.split()[0].split("-"))
                mapped += hi - lo
        assert mapped < 1 << 20, f"{name} maps {mapped / 2**20:.1f} MB of shared memory"


def test_samples_a_trial_never_stopped_left_go_out_under_its_own_trial_id(rig):
    """A controller configured for trial b while trial a's last samples are unsent sends them
    first, labelled a: a batch never carries one trial's steps under another's id."""
    _services, bus, _out = rig
    seen: list[dict] = []
    sub = bus.subscribe(wire.CONTROLLER_OUTPUT, lambda _k, p: seen.append(codec.decode("ControllerOutput", p)))
    states = bus.publisher(wire.JOINT_STATES)
    try:
        bus.request("controller", "configure", {"controller": "of2", "trial_id": "wire-a"})
        bus.request("controller", "start", {})
        for k in range(5):  # fewer than a batch, within its 20 ms
            states.put(joint_state(k, k * 0.001, "wire-a", moving=True))
        assert wait_for(lambda: bus.request("controller", "status", {})["published"] == 5, 20.0)
        assert seen == []
        bus.request("controller", "configure", {"controller": "of2", "trial_id": "wire-b"})
        assert wait_for(lambda: seen, 20.0)
        assert [(b["trial_id"], [s["seq"] for s in b["samples"]]) for b in seen] == [("wire-a", [0, 1, 2, 3, 4])]
    finally:
        bus.request("controller", "stop", {})
        sub.undeclare()


def test_a_recording_keeps_out_another_trials_messages(rig):
    """What a controller resumed after its trial failed still sends, labelled with that trial,
    must not land in the next trial's file (there its steps read as 300 out-of-order ones):
    the recorder writes only the open trial's messages, and counts the others."""
    _services, bus, out = rig
    pub = bus.publisher(wire.JOINT_STATES)
    try:
        bus.request("recorder", "open", {"name": "wire-mine.mcap", "t0_ns": 1_700_000_000_000_000_000,
                                         "trial_id": "wire-mine", "metadata": {}})
        for k in range(10):  # the earlier trial's steps come first, with higher seqs, then ours
            pub.put(joint_state(2000 + k, 2.0 + k * 0.001, "wire-earlier"))
        for k in range(10):
            pub.put(joint_state(k, k * 0.001, "wire-mine"))
        closed = bus.request("recorder", "close", {"expected": {wire.JOINT_STATES: 10}, "wait_s": 20.0}, timeout=30.0)
    finally:
        pub.undeclare()
    assert closed["channels"][wire.JOINT_STATES] == {**closed["channels"][wire.JOINT_STATES], "count": 10,
                                                     "duplicates": 0, "gaps": 0}
    msgs, meta = read_recording(out / "wire-mine.mcap", bus.namespace)
    assert [s["seq"] for s in msgs[wire.JOINT_STATES]] == list(range(10))
    assert meta["of2.summary"]["other_trial"] == 10

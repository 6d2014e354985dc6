"""Paths that users take and that nothing else exercised (audit finding 9): realtime
timing with the real controller, the trial CLI's flags reaching the sim (read back from
the recording and from what the sim did), ``--spawn auto`` (the README's main command),
the recorder's close when the expected counts never arrive, and ``of2 teach`` succeeding."""

from __future__ import annotations


import pytest
from typer.testing import CliRunner

from of2 import robot, wire
from of2tools.cli import app
from of2.errors import ControlError, ServiceUnavailable
from of2tools.run import trial as trial_mod
from of2tools.run.trial import TrialLifecycle, TrialPlan, TrialSpec, run_trial

from .independent import raw_messages
from .kit import read_recording, unique_ns, wait_for
from .messages import joint_state

pytestmark = pytest.mark.integration
runner = CliRunner()


def _cli(stack) -> list[str]:
    local, bus, _events, _out = stack
    return ["--connect", local.endpoint, "--namespace", bus.namespace]


def test_realtime_timing_with_the_real_controller_accounts_for_every_step(stack):
    """Whatever the load, the late/missed accounting must add up: every step is on time or
    missed, every on-time or late command is one the controller sent."""
    _local, bus, _events, out = stack
    res = run_trial(TrialSpec(controller="of2", timing="realtime", duration=1.0), bus, out_dir=out,
                    service_check=lambda: None)
    s = res.sim_summary
    n = 1000
    assert s["published"] == s["step"] == n
    on_time = s["loop_rtt_us"]["n"]
    assert on_time + s["missed"] == n
    assert s["deadline_miss_ratio"] == pytest.approx(s["missed"] / n)
    # overruns (ticks more than 1 ms late) restart the grid; each absorbed more than a period
    assert s["overruns"] >= 0 and s["overrun_s"] >= s["overruns"] * 0.001
    assert (s["overruns"] == 0) == (s["overrun_s"] == 0.0)
    sent = res.recorder["channels"][wire.JOINT_COMMAND]["count"]
    assert on_time + s["late"] <= sent <= n  # the controller answers each state once
    _msgs, meta = read_recording(res.path, bus.namespace)
    assert meta["of2.trial"]["spec"]["timing"] == "realtime"
    assert meta["of2.summary"]["extra"]["sim"]["missed"] == s["missed"]


def test_trial_cli_flags_reach_the_sim(stack):
    """--raw, --payload, --actuator, --speed-ratio, --timing: the sim reports them as applied
    (its own reply, recorded as sim_config) and behaves so (the mode of every state)."""
    _local, bus, _events, out = stack
    res = runner.invoke(app, ["trial", "tracking", "--controller", "pid", "--raw", "--payload", "1.5",
                              "--actuator", "rigid", "--speed-ratio", "0.55", "--timing", "lockstep",
                              "--duration", "0.3", "--out", str(out), *_cli(stack), "--json"])
    assert res.exit_code == 0, res.output
    [path] = [p for p in out.glob("*.mcap") if "pid" in p.name]
    _msgs, meta = read_recording(path, bus.namespace)
    sim_cfg = meta["of2.summary"]["extra"]["sim_config"]
    assert sim_cfg["actuator"] == "rigid" and sim_cfg["payload_kg"] == 1.5 and sim_cfg["speed_ratio"] == 0.55
    assert meta["of2.summary"]["extra"]["controller_config"]["pid_mode"] == "raw"
    states = raw_messages(path, wire.JOINT_STATES)
    assert len(states) == 300 and {s["mode"] for s in states[1:]} == {wire.RAW_POSITION_MODE}
    assert {c["mode"] for c in raw_messages(path, wire.JOINT_COMMAND)} == {wire.RAW_POSITION_MODE}


def test_recorder_close_when_expected_counts_never_arrive(stack):
    """close waits wait_s, then finishes anyway: the file is complete and says what it got
    against what was expected."""
    _local, bus, _events, out = stack
    trial_id = unique_ns("short")
    bus.request("recorder", "open", {"name": f"{trial_id}.mcap", "t0_ns": 1_700_000_000_000_000_000,
                                     "trial_id": trial_id, "metadata": {"spec": {"duration": 0.01}}})
    pub = bus.publisher(wire.JOINT_STATES)
    for k in range(5):
        pub.put(joint_state(k, k * 0.001, trial_id))
    closed = bus.request("recorder", "close", {"expected": {wire.JOINT_STATES: 50}, "wait_s": 1.0}, timeout=30.0)
    pub.undeclare()
    assert closed["channels"][wire.JOINT_STATES]["count"] <= 5
    msgs, meta = read_recording(out / f"{trial_id}.mcap", bus.namespace)
    assert meta["of2.summary"]["expected"] == {wire.JOINT_STATES: 50}
    assert meta["of2.summary"]["channels"][wire.JOINT_STATES]["count"] == len(msgs.get(wire.JOINT_STATES, []))


def test_spawn_auto_starts_its_own_services(tmp_path):
    """The README's main command: no services on the namespace, so `of2 trial` starts them,
    runs the trial, records it and stops them."""
    ns = unique_ns("auto")
    res = runner.invoke(app, ["trial", "tracking", "--duration", "0.2", "--spawn", "auto", "--namespace", ns,
                              "--out", str(tmp_path), "--json"])
    assert res.exit_code == 0, res.output
    files = list(tmp_path.glob("*.mcap"))
    assert len(files) == 1
    states = raw_messages(files[0], wire.JOINT_STATES)
    assert len(states) == 200 and states[0]["position"] == pytest.approx(robot.PAPER_Q0.tolist(), abs=1e-3)
    # Found by this test under load 50: right after spawning, the sim's first states could miss
    # the recorder (179 of 200 recorded). The lifecycle now waits for route probes of sim and
    # controller to reach the recorder before the trial starts; both are in the recording.
    probes = [e for e in raw_messages(files[0], wire.EVENTS) if e.get("code") == wire.ROUTE_PROBE]
    assert {e["data"]["service"] for e in probes} >= {"sim", "controller"}


def test_route_probes_reach_the_recorder_before_the_trial_starts(stack):
    """Every trial's recording holds a route probe of the sim and of the controller, with the
    same token, and the recorder lists them in its status while the file is open."""
    _local, bus, _events, out = stack
    res = run_trial(TrialSpec(controller="pid", duration=0.05), bus, out_dir=out, service_check=lambda: None)
    probes = [e for e in raw_messages(res.path, wire.EVENTS) if e.get("code") == wire.ROUTE_PROBE]
    tokens = {e["data"]["service"]: e["data"]["probe"] for e in probes}
    assert set(tokens) == {"sim", "controller"} and len(set(tokens.values())) == 1
    assert next(iter(tokens.values())).startswith(res.trial_id[:40])


def test_route_probe_refusals_and_the_timeout(stack, monkeypatch):
    """A probe token must be a short string; when the recorder does not hear a publisher (here:
    no recording open, so it notes no probe) the lifecycle gives up with a clear error."""
    _local, bus, events, _out = stack
    for bad in ("", "x" * (wire.MAX_PROBE_CHARS + 1), 7):
        with pytest.raises(ControlError, match="probe must be a string"):
            bus.request("sim", "status", {"probe": bad})
    bus.request("controller", "status", {"probe": "hello-probe"})
    # the stack's event log also holds the earlier trials' probes: wait for this token
    assert wait_for(lambda: any(e["data"]["probe"] == "hello-probe"
                                for e in events.with_code(wire.ROUTE_PROBE, "controller")), 5.0)
    assert bus.request("recorder", "status", {})["probes"] == {}
    monkeypatch.setattr(trial_mod, "ROUTE_TIMEOUT_S", 0.3)
    plan = TrialPlan(trial_id="no-recording-open", record_name="unused.mcap", t0_ns=0, metadata={},
                     model_mjcf=None, sim_reset={}, sim_start={"duration": 0.01}, controller=None)
    with pytest.raises(ServiceUnavailable, match="recorder does not receive the messages of sim"):
        TrialLifecycle(bus, plan)._await_routes()


@pytest.mark.slow
def test_teach_records_a_finished_demonstration(stack):
    _local, bus, _events, out = stack
    demo = out / "demo.mcap"
    res = runner.invoke(app, ["teach", "--out", str(demo), *_cli(stack), "--json"])
    assert res.exit_code == 0, res.output  # a demonstration that did not finish exits 1
    _msgs, meta = read_recording(demo, bus.namespace)
    sc = meta["of2.summary"]["extra"]["sim"]["scenario"]
    assert sc["grasps"] == 1 and sc["releases"] == 1 and sc.get("grasp_misses", 0) == 0, sc
    codes = [e.get("code") for e in raw_messages(demo, wire.EVENTS)]
    assert "grasp" in codes and "release" in codes and "grasp_missed" not in codes

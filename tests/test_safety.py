"""Robot-side safety of the sim, tested through the running service over real Zenoh.

The test process plays the controller (tests/kit.FakeController) where it needs
to send what a real controller never would: torques of 1e6 N·m, maximum torque until the
joints race, silence. The e-stop is tested on real trials with the real controller.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from typer.testing import CliRunner

from of2 import robot, wire
from of2tools.cli import app
from of2.errors import ControlError
from of2tools.run.trial import TrialLifecycle, TrialSpec, plan_trial, run_trial

from .kit import EventLog, FakeController, read_recording, start_sim_trial, unique_ns, wait_for, wait_sim_done

pytestmark = pytest.mark.integration

TORQUE, POSITION = wire.TORQUE_MODE, wire.POSITION_MODE
ZERO = [0.0] * 7


@pytest.fixture(scope="module")
def rig(stack):
    """The module's service stack (conftest.py), under the name these tests use."""
    return stack


def _events_of_trial(events: EventLog, code: str, trial_id: str) -> list[dict]:
    return [e for e in events.with_code(code) if e.get("trial_id") == trial_id]


def test_torque_of_1e6_is_clipped_to_baxters_effort_limits(rig):
    local, bus, events, _ = rig
    signs = np.array([1, -1, 1, -1, 1, -1, 1], dtype=float)
    fake = FakeController(bus, lambda st: (TORQUE, (1e6 * signs).tolist()))
    try:
        start_sim_trial(bus, "clip", 0.3, timing="lockstep")
        summ = wait_sim_done(bus, 30.0)
    finally:
        fake.close()
    assert summ["faults"] == [] and summ["missed"] == 0
    assert summ["commands_applied"] == 300  # applied, clipped: not refused
    states = [s for s in fake.snapshot() if s["trial_id"] == "clip" and s["seq"] >= 1]
    assert len(states) >= 299
    effort = np.array([s["commanded_effort"] for s in states])
    assert np.all(np.abs(effort) <= robot.EFFORT_LIMIT + 1e-9)
    np.testing.assert_allclose(effort, np.tile(signs * robot.EFFORT_LIMIT, (len(states), 1)))
    assert all(s["mode"] == TORQUE for s in states)


@pytest.mark.parametrize("guard", ["monitor", "damp"])
def test_joint_velocity_over_the_limit_is_counted_and_damped(rig, guard):
    """Full torque on e1 and w2: the firmware counts every step over VELOCITY_LIMIT and says
    so once per trial; with velocity_guard="damp" it also brakes those joints."""
    local, bus, events, _ = rig
    push = [0.0, 0.0, 0.0, 50.0, 0.0, 0.0, 15.0]
    fake = FakeController(bus, lambda st: (TORQUE, push))
    trial_id = f"overspeed-{guard}"
    try:
        start_sim_trial(bus, trial_id, 0.4, config={"velocity_guard": guard})
        summ = wait_sim_done(bus, 30.0)
    finally:
        fake.close()
    assert summ["faults"] == []
    assert summ["overspeed_steps"] > 0
    ev = wait_for(lambda: _events_of_trial(events, "velocity_limit", trial_id), 5.0)
    assert ev and len(ev) == 1, "one velocity_limit event per trial"
    assert "w2" in ev[0]["text"]  # the first joint past its limit is named
    vel = np.abs(np.array([s["velocity"] for s in fake.snapshot() if s["trial_id"] == trial_id]))
    peak = vel.max(axis=0) / robot.VELOCITY_LIMIT
    if guard == "monitor":
        assert peak[3] > 2.0 and peak[6] > 2.0  # nothing stops them
    else:
        assert peak[3] < 2.0 and peak[6] < 2.0, peak  # SEA: the brake acts through the spring, so not a hard clamp


def test_lockstep_waits_for_a_late_answer_and_changes_nothing(rig):
    """An answer that comes late (the answering side paused 0.5 s at step 200) is waited for:
    the sim does not step meanwhile, so nothing is missed, held or tripped."""
    local, bus, events, _ = rig
    pause_at = 200

    def policy(st):
        if st["seq"] == pause_at:
            time.sleep(0.5)  # the pause under test, in the answering thread
        return TORQUE, ZERO

    fake = FakeController(bus, policy)
    trial_id = unique_ns("lockstep-late")
    try:
        start_sim_trial(bus, trial_id, 0.4, health_limit=5.0)
        summ = wait_sim_done(bus, 30.0)
    finally:
        fake.close()
    assert summ["trial_id"] == trial_id and summ["step"] == 400
    assert summ["missed"] == 0 and summ["watchdog_trips"] == 0 and summ["holding_steps"] == 0
    assert summ["commands_applied"] == 400 and "failed" not in summ
    assert summ["rejected"] == {}
    states = [s for s in fake.snapshot() if s["trial_id"] == trial_id]
    assert [s["seq"] for s in states] == list(range(400))  # state 201 went out only after 200's answer
    assert not any(s["holding"] for s in states)


def test_lockstep_fails_the_trial_when_nothing_answers_within_the_health_limit(rig):
    """Silence from step 200 on: the sim waits (no hold-and-continue), and after the health
    limit it fails the trial, the arm held, saying which state went unanswered and for how
    long. (The stack's controller is alive but not running this trial, so nothing else can
    answer.)"""
    local, bus, events, _ = rig
    stop_at, limit = 200, 0.5

    def policy(st):
        return None if st["seq"] >= stop_at else (TORQUE, ZERO)

    fake = FakeController(bus, policy)
    trial_id = unique_ns("lockstep-silent")
    try:
        start_sim_trial(bus, trial_id, 1.5, health_limit=limit)
        summ = wait_sim_done(bus, 30.0)
    finally:
        fake.close()
    assert summ["trial_id"] == trial_id
    assert summ["step"] == stop_at, "the sim stepped without the command it waited for"
    assert summ["commands_applied"] == stop_at and summ["watchdog_trips"] == 0
    assert summ["holding"] and f"no command for state {stop_at}" in summ["failed"], summ.get("failed")
    assert "not running this trial" in summ["failed"]
    failed = wait_for(lambda: _events_of_trial(events, "trial_failed", trial_id), 5.0)
    assert failed and failed[0]["level"] == "error" and "arm holding" in failed[0]["text"]
    assert not _events_of_trial(events, "watchdog_hold", trial_id)
    states = [s for s in fake.snapshot() if s["trial_id"] == trial_id]
    assert states[-1]["seq"] == stop_at  # nothing published past the unanswered state


def test_realtime_watchdog_trips_after_the_command_timeout(rig):
    local, bus, events, _ = rig
    silent = threading.Event()
    last_answered = []

    def policy(st):
        if silent.is_set():
            return None
        last_answered.append(st["t"])
        return TORQUE, ZERO

    fake = FakeController(bus, policy)
    trial_id = "watchdog-realtime"
    timeout = 0.1
    try:
        start_sim_trial(bus, trial_id, 1.2, timing="realtime", command_timeout=timeout)
        wait_for(lambda: any(s["t"] > 0.3 for s in fake.snapshot()), 10.0)
        silent.set()
        t_silent = time.monotonic()
        hold = wait_for(lambda: _events_of_trial(events, "watchdog_hold", trial_id), 10.0)
        wait_sim_done(bus, 30.0)
    finally:
        fake.close()
    assert hold, "the realtime watchdog did not trip"
    holds = _events_of_trial(events, "watchdog_hold", trial_id)
    resumes = _events_of_trial(events, "watchdog_resume", trial_id)
    trip = holds[-1]
    # On a loaded machine the answers may already have been late by more than the timeout
    # before the test went silent: then the arm was already held and must have stayed so.
    assert all(r["t"] < trip["t"] for r in resumes), "the arm left its hold while no command came"
    # How soon after the silence the hold came is a wall-clock figure (the watchdog runs on
    # wall time), not asserted here: on a loaded machine the answers may already have been
    # late by more than the timeout before the test went silent. What holds whatever the
    # load: a hold after the last answer or still in force from before it, never released.
    wall = next(t for t, e in events.items if e is trip) - t_silent
    print(f"\nrealtime watchdog ({timeout} s): hold reported {wall * 1e3:.0f} ms (wall) after the commands stopped")
    after = [s for s in fake.snapshot() if s["trial_id"] == trial_id and s["t"] > max(trip["t"], last_answered[-1]) + 0.002]
    assert after and all(s["holding"] and s["mode"] == POSITION for s in after)


def _run_in_thread(fn):
    box: dict = {}

    def target():
        try:
            box["result"] = fn()
        except BaseException as exc:  # re-raised in the test thread
            box["error"] = exc

    th = threading.Thread(target=target, daemon=True)
    th.start()
    return th, box


def _sim_t(bus, label: str) -> float:
    """Sim time of the running trial whose id starts with ``label`` (0 before it starts)."""
    st = bus.request("sim", "status", {})
    if not st["running"] or not st["summary"].get("trial_id", "").startswith(label + "-"):
        return 0.0
    return st["summary"].get("t", 0.0)


@pytest.fixture
def released(rig):
    """Whatever a test does, it leaves the e-stop released."""
    yield
    rig[1].request("sim", "estop", {"release": True})


def _running(box, bus, label, t):
    if "error" in box:
        raise box["error"]
    return _sim_t(bus, label) >= t


def test_estop_holds_at_once_blocks_new_trials_and_is_reported(rig, released):
    local, bus, events, out = rig
    # No race with the trial's end: the e-stop goes out through the CLI (a new session) while the
    # lockstep sim runs faster than real time, so under load it landed anywhere from t = 0.8 s to
    # after the end of a short trial. A long trial, stopped once 1.2 s were held.
    spec = TrialSpec(duration=20.0, command_timeout=0.15, label="estop")
    th, box = _run_in_thread(lambda: run_trial(spec, bus, out_dir=out))
    assert wait_for(lambda: _running(box, bus, "estop", 0.8), 60.0, 0.02)
    runner = CliRunner()
    res = runner.invoke(app, ["estop", "--connect", local.endpoint, "--namespace", local.namespace])
    assert res.exit_code == 0, res.output
    assert "E-STOP engaged" in res.output
    t_engaged = _sim_t(bus, "estop")
    assert wait_for(lambda: _running(box, bus, "estop", t_engaged + 1.2), 60.0, 0.02)
    bus.request("sim", "stop", {})
    th.join(120)
    assert "error" not in box, box.get("error")
    result = box["result"]
    assert any("emergency stop" in p for p in result.problems), result.problems
    assert bus.request("sim", "status", {})["trial"]["command_timeout"] == 0.15  # TrialSpec → sim start

    msgs, meta = read_recording(result.path, local.namespace)
    ev = [e for e in msgs[wire.EVENTS] if e.get("code") == "estop"]
    assert ev, "the e-stop event is in the recording"
    t_e = ev[0]["t"]
    states = msgs[wire.JOINT_STATES]
    before = [s for s in states if 1 <= s["seq"] and s["t"] <= t_e - 0.002]  # seq 0: before any command
    after = [s for s in states if s["t"] >= t_e + 0.002]
    assert before and all(s["mode"] == TORQUE for s in before)
    assert len(after) > 1000 and all(s["holding"] and s["mode"] == POSITION for s in after)
    # the hold keeps the angles of the last state published before it began
    q_e = np.array([s for s in states if not s["holding"] and s["t"] < after[0]["t"]][-1]["position"])
    dev = np.array([np.abs(np.array(s["position"]) - q_e) for s in after])
    # shoulder and elbow stay put; the light SEA wrists, oscillating at several rad/s under
    # OF², overshoot while the hold brakes them, then settle on the held angles
    assert dev[:, :4].max() < 0.03 and dev.max() < 0.1, dev.max(axis=0)
    assert dev[300:].max() < 0.005, "the arm did not settle on the held angles"
    first_held = next(s for s in states if s["holding"])
    assert first_held["t"] - t_e <= 0.0025, "the hold began within two steps of the request"
    print(f"\nFIGURE e-stop: first held state {(first_held['t'] - t_e) * 1e3:.1f} ms after the request (sim time); "
          f"max deviation per joint (mrad) {np.round(dev.max(axis=0) * 1e3, 1).tolist()}")
    assert result.sim_summary["holding_steps"] >= len(after)

    # Still engaged after the trial: a reset does not clear it and no trial starts ...
    bus.request("sim", "reset", {"q0": list(robot.PAPER_Q0)})
    with pytest.raises(ControlError, match="emergency stop is engaged"):
        bus.request("sim", "start", {"trial_id": "refused", "duration": 0.1})
    # ... until it is released explicitly.
    res = runner.invoke(app, ["estop", "--release", "--connect", local.endpoint, "--namespace", local.namespace])
    assert res.exit_code == 0, res.output
    clean = run_trial(TrialSpec(duration=0.3, label="after-estop"), bus, out_dir=out)
    assert clean.problems == []


def test_a_trial_refused_by_the_estop_leaves_no_recording(rig, released):
    """Refused with the e-stop engaged beforehand (no file is opened), and engaged between the
    recording's open and the sim's start (the opened file is removed): nothing is left behind
    for a folder command to trip over."""
    local, bus, events, out = rig
    before = set(out.rglob("*.mcap"))
    assert bus.request("sim", "estop", {})["estop"] is True
    assert bus.request("sim", "status", {})["estop"] is True
    with pytest.raises(ControlError, match="emergency stop is engaged"):
        run_trial(TrialSpec(duration=0.2, label="refused"), bus, out_dir=out)
    assert set(out.rglob("*.mcap")) == before
    bus.request("sim", "estop", {"release": True})
    plan = plan_trial(TrialSpec(duration=0.2, label="refused-late"))
    with pytest.raises(ControlError, match="emergency stop is engaged"):
        with TrialLifecycle(bus, plan, out_dir=out) as life:
            assert set(out.rglob("*.mcap")) != before  # the recording is open
            bus.request("sim", "estop", {})
            life.run()
    assert set(out.rglob("*.mcap")) == before
    bus.request("sim", "estop", {"release": True})
    assert run_trial(TrialSpec(duration=0.2, label="after-refusal"), bus, out_dir=out).problems == []


def test_estop_release_mid_trial_lets_the_next_command_move_the_arm(rig, released):
    local, bus, events, out = rig
    spec = TrialSpec(duration=2.0, label="estop-release")
    th, box = _run_in_thread(lambda: run_trial(spec, bus, out_dir=out))
    assert wait_for(lambda: _running(box, bus, "estop-release", 0.5), 60.0, 0.02)
    assert bus.request("sim", "estop", {})["estop"] is True
    assert wait_for(lambda: _running(box, bus, "estop-release", 1.0), 60.0, 0.02)
    assert bus.request("sim", "estop", {"release": True})["estop"] is False
    th.join(120)
    assert "error" not in box, box.get("error")
    result = box["result"]
    msgs, _ = read_recording(result.path, local.namespace)
    codes = [(e.get("code"), e.get("t")) for e in msgs[wire.EVENTS]]
    resumed = [e for e in msgs[wire.EVENTS] if e.get("code") == "watchdog_resume"]
    assert resumed, codes
    t_r = resumed[0]["t"]
    tail = [s for s in msgs[wire.JOINT_STATES] if s["t"] > t_r + 0.002]
    assert tail and all(s["mode"] == TORQUE and not s["holding"] for s in tail)
    assert any("emergency stop" in p for p in result.problems)

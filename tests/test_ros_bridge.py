"""The Baxter bridge over real ROS 1: a roscore on 127.0.0.1 (a free port), the sim posing
as a Baxter on ROS, the bridge, controller and recorder as separate processes, over real
TCPROS and real Zenoh; outside ROS clients are Debian's own ``rostopic``.

Skips, saying why, only where ROS 1 is not installed (``scripts/install-ros.sh``; .ci/run
runs it). The tests share one stack, in file order; the last one kills roscore.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from of2 import robot, wire
from of2.bus import Bus
from of2.errors import ControlError
from of2 import recording
from of2tools.commands.ros import command_mode
from of2tools.deploy.ros_local import RosServices, ros_available, ros_env
from of2tools.run.trial import TrialSpec, run_trial

from . import kit

REASON = ros_available()
if REASON is None:
    import yaml  # ships with ROS 1 (Debian's PyYAML, linked into the venv by scripts/install-ros.sh)
pytestmark = [pytest.mark.integration, pytest.mark.slow,
              pytest.mark.skipif(REASON is not None, reason=f"ROS 1 not available: {REASON}")]

NS = "of2ros"
DURATION = 2.0
STATE_TIMEOUT = ("--state-timeout", "5.0")


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    out = tmp_path_factory.mktemp("ros-runs")
    # On this shared 2-core machine (load averages of 30-60 while six engineers work) the posing
    # sim is starved of CPU for up to ~1.5 s; the robot holds on its own after 0.2 s without
    # commands, so the test bridge waits 5 s before it calls the stream lost (the frozen-robot
    # test below checks that path; the bridge's default is 0.25 s).
    with RosServices(namespace=NS, out_dir=out, bridge_args=STATE_TIMEOUT) as local:
        with Bus(local.bus) as bus:
            missing = bus.wait_alive(wire.SERVICES + ("baxter_bridge",), timeout=90.0)
            if missing:
                pytest.fail(f"services did not come up: { {m: local.log_tail(m) for m in missing} }")
            yield local, bus, out


def ros_tool(local: RosServices, *args: str, timeout: float = 20.0) -> str:
    """Run a ROS command-line tool (Debian's, under /usr/bin/python3) against the stack's master."""
    env = {**os.environ, **ros_env(local.master_uri, local.log_dir)}
    msgs = _msgs_dir()
    if msgs is not None:  # where install-ros.sh put the generated baxter_core_msgs
        env["PYTHONPATH"] = str(msgs)
    env.pop("VIRTUAL_ENV", None)
    r = subprocess.run([shutil.which(args[0]), *args[1:]], capture_output=True, text=True, env=env, timeout=timeout)
    assert r.returncode == 0, f"{' '.join(args)} failed: {r.stderr[-2000:]}"
    return r.stdout


def _msgs_dir() -> Path | None:
    import baxter_core_msgs

    p = Path(baxter_core_msgs.__file__).resolve().parent.parent
    return p if p.is_dir() else None


def rostopic_hz(local, topic_name: str, reports: int, timeout: float = 90.0) -> list[float]:
    """The rates `rostopic hz` prints (one a second), once it has printed ``reports`` of them."""
    proc = subprocess.Popen([shutil.which("rostopic"), "hz", topic_name], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, **ros_env(local.master_uri, local.log_dir)})
    rates: list[float] = []
    timer = threading.Timer(timeout, proc.kill)
    timer.start()
    try:
        for line in proc.stdout:
            m = re.search(r"average rate: ([0-9.]+)", line)
            if m:
                rates.append(float(m.group(1)))
                if len(rates) >= reports:
                    break
    finally:
        timer.cancel()
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    assert len(rates) >= reports, f"rostopic hz printed {rates} within {timeout:g} s"
    return rates


def echo_one(local, topic_name: str) -> dict:
    return yaml.safe_load(ros_tool(local, "rostopic", "echo", "-n", "1", topic_name).split("\n---")[0])


def spec(controller: str, duration: float = DURATION, **kw) -> TrialSpec:
    return TrialSpec(kind="tracking", controller=controller, duration=duration, timing="realtime", **kw)


def run(bus, out, s: TrialSpec, *, confirm: bool = True):
    return run_trial(s, bus, out_dir=out, start_extra={"command_mode": command_mode(s), "confirm_torque": confirm})


def reset(bus) -> dict:
    """The bridge's reset: it moves the arm to q0 at the speed ratio first (as the orchestrator, wait 30 s)."""
    return bus.request("sim", "reset", {}, timeout=30.0)


def status(bus) -> dict:
    return bus.request("sim", "status", {})


def running_past(bus, t: float):
    """A condition: a trial is running (not the previous one's summary) and past ``t`` s."""
    def cond() -> bool:
        s = status(bus)["summary"]
        return not s.get("done", True) and s.get("t", 0.0) > t
    return cond


def wait_for(pred, timeout: float, what: str):
    """tests/kit.py's one polling helper, failing the test with ``what`` when it gives up."""
    v = kit.wait_for(pred, timeout, 0.05)
    if not v:
        pytest.fail(f"timed out waiting for {what}")
    return v


# --- the messages ----------------------------------------------------------------------------
def test_generated_messages_are_baxters():
    """The classes generated from ros/baxter_core_msgs have the MD5 sums of Rethink's
    baxter_core_msgs, so a real Baxter's TCPROS handshake accepts them."""
    from baxter_core_msgs.msg import AssemblyState, JointCommand, SEAJointState

    assert JointCommand._md5sum == "19bfec8434dd568ab3c633d187c36f2e"
    assert SEAJointState._md5sum == "d36406dcbb6d860b1b39c4e28f81352b"
    assert AssemblyState._md5sum == "356d9dd237ce73b2667da9235f541933"
    assert (JointCommand.POSITION_MODE, JointCommand.VELOCITY_MODE, JointCommand.TORQUE_MODE,
            JointCommand.RAW_POSITION_MODE) == (1, 2, 3, 4)


# --- trials through the bridge -----------------------------------------------------------------
@pytest.mark.parametrize("controller", ["pid", "of2"])
def test_trial_through_the_bridge(stack, controller):
    local, bus, out = stack
    res = run(bus, out, spec(controller))
    assert res.problems == [], res.problems
    s = res.sim_summary
    assert s["robot"] == "baxter_ros" and s["timing"] == "realtime" and not s["dry_run"]
    assert s["t"] >= DURATION - 0.01  # the trial lasts its duration in robot time
    assert s["commands_forwarded"] == s["received"] > 0.9 * s["published"]
    data = recording.read_trial(res.path)
    # Every state the bridge published is in the file, in order, with the robot's time.
    assert data.counts[wire.JOINT_STATES] == s["published"]
    assert np.all(np.diff(data.t) > 0) and data.t[-1] == pytest.approx(s["t"])
    # The robot's own efforts (SEAJointState) are recorded on their key.
    assert data.counts[wire.ROBOT_EFFORTS] == s["efforts_published"] > 0.9 * s["published"]
    q_d = data.q_d[:, 3]
    assert np.nanmax(q_d) - np.nanmin(q_d) > 0.45  # e1's sine swept sin(2)·π/6 ≈ 0.48 rad in 2 s at ω = 1
    mode = wire.TORQUE_MODE if controller == "of2" else wire.POSITION_MODE
    assert set(data.commands["mode"].tolist()) == {mode}
    if controller == "pid":
        # The arm followed the sine through ROS. Measured max |e1| here: 0.10-0.12 rad (speed-ratio
        # limited, 3-27 ms loop latency); an arm that got no commands would lag by the whole 0.48 rad.
        assert np.nanmax(np.abs(data.q_d[:, 3] - data.q[:, 3])) < 0.25
    else:
        # No tracking bound for OF² here: in realtime on this shared 2-core machine the loop's
        # latency (ms, not the paper's 1 ms cycle) destabilises the law's wrists, through the
        # bridge as on the direct realtime path (docs/real-robot.md, "Latency").
        # The robot applied the controller's torques: the commanded effort it reports
        # (SEAJointState, recorded) is, bit for bit, a torque the controller sent.
        sent = {tuple(c) for c in data.commands["command"].tolist()}
        reported = [tuple(m["commanded_effort"]) for m in _efforts(res.path)]
        after_first = reported[next(i for i, r in enumerate(reported) if r in sent):]
        assert len(after_first) > 0.8 * len(reported)
        assert sum(r in sent for r in after_first) > 0.9 * len(after_first)


def _efforts(path) -> list[dict]:
    import json

    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [json.loads(m.data) for _, ch, m in make_reader(f).iter_messages()
                if ch.topic.endswith(wire.ROBOT_EFFORTS)]


def test_outside_clients_see_baxter_topics(stack):
    local, bus, out = stack
    reset(bus)
    st = echo_one(local, "/robot/state")
    assert st["enabled"] is True and st["ready"] is True and st["estop_button"] == 0
    js = echo_one(local, "/robot/joint_states")
    assert set(robot.JOINT_NAMES) <= set(js["name"])
    assert len(js["position"]) == len(js["velocity"]) == len(js["effort"]) == len(js["name"])
    e0 = js["position"][js["name"].index("right_e0")]
    assert e0 == pytest.approx(robot.PAPER_Q0[2], abs=0.01)  # reset moved the arm to q0
    sea = echo_one(local, "/robot/limb/right/gravity_compensation_torques")
    assert sea["name"] == list(robot.JOINT_NAMES)
    # Gravity at q0 loads s1 most (the whole arm hangs off it): the model effort says so.
    g = np.abs(sea["gravity_model_effort"])
    assert g.argmax() == 1 and g[1] > 10.0
    # The SDK's default rate is 100 Hz; an outside client sets it, and sees it in the robot's clock:
    # consecutive header stamps 10 ms apart (exactly: the sim's clock is its physics').
    ros_tool(local, "rostopic", "pub", "-1", "/robot/joint_state_publish_rate", "std_msgs/UInt16", "data: 100")
    time.sleep(0.5)
    raw = ros_tool(local, "rostopic", "echo", "-n", "30", "/robot/joint_states/header/stamp")
    stamps = np.array([d["secs"] + 1e-9 * d["nsecs"] for d in yaml.safe_load_all(raw) if d])
    gaps = np.diff(stamps)
    assert len(gaps) >= 20 and np.median(gaps) == pytest.approx(0.010, abs=1e-6)
    assert np.allclose(gaps / 0.010, np.round(gaps / 0.010), atol=1e-3)  # a skipped message is a whole period
    # `rostopic hz` (wall clock, receipt times) sees a stream, never faster than the stated 100 Hz
    # (+10 %); on this shared machine it may see it slower, when the sim is starved of CPU.
    rates = rostopic_hz(local, "/robot/joint_states", reports=3)
    assert 0 < rates[-1] < 110.0, rates
    reset(bus)  # the bridge asks for its 1 kHz again


def test_joint_command_on_ros_during_a_torque_trial(stack):
    local, bus, out = stack
    got: dict = {}

    def echo():
        time.sleep(1.0)
        got["cmd"] = echo_one(local, "/robot/limb/right/joint_command")

    th = threading.Thread(target=echo)
    th.start()
    res = run(bus, out, spec("of2", duration=3.0))
    th.join(30)
    assert res.problems == [], res.problems
    cmd = got["cmd"]
    assert cmd["mode"] == 3 and cmd["names"] == list(robot.JOINT_NAMES) and len(cmd["command"]) == 7
    assert all(math.isfinite(x) and abs(x) <= lim for x, lim in zip(cmd["command"], robot.EFFORT_LIMIT))


# --- safety ----------------------------------------------------------------------------------------
def test_torque_mode_needs_confirmation_and_an_enabled_robot(stack):
    local, bus, out = stack
    reset(bus)
    start = {"trial_id": "refused", "duration": 1.0, "timing": "realtime", "command_mode": "torque"}
    with pytest.raises(ControlError, match="confirm-torque"):
        bus.request("sim", "start", start)
    with pytest.raises(ControlError, match="does not wait"):
        bus.request("sim", "start", {**start, "timing": "lockstep", "confirm_torque": True})
    ros_tool(local, "rostopic", "pub", "-1", "/robot/set_super_enable", "std_msgs/Bool", "data: false")
    wait_for(lambda: status(bus)["robot"]["enabled"] is False, 10, "the robot to report disabled")
    with pytest.raises(ControlError, match="disabled"):
        bus.request("sim", "start", {**start, "confirm_torque": True})
    with pytest.raises(ControlError, match="disabled"):  # position mode needs an enabled robot too
        bus.request("sim", "start", {**start, "command_mode": "position"})
    assert status(bus)["running"] is False
    reset(bus)  # auto-enables
    assert status(bus)["robot"]["enabled"] is True


def test_an_of2_torque_trial_on_an_unstable_link_is_warned_about(stack, tmp_path):
    """The bridge looks the link up in OF²'s stability map before an OF² torque trial: at the
    URDF's damping and a 5 ms loop the twin's OF² cycles, so the start warns (and still starts);
    with heavy damping measured (a robot-parameters file, as `of2 trial --robot ros
    --robot-params` sends it) and a short loop it does not, and says where the damping came from."""
    import json

    from of2.stability import load_map
    from of2tools.commands.ros import RobotKind, session_options
    from of2tools.deploy.ros_local import stability_start_params
    from of2tools.run import robot_params

    if load_map() is None:
        pytest.fail("docs/data/stability-map.json is missing: python -m of2tools.studies.stability run")
    local, bus, out = stack
    events = kit.EventLog(bus)
    try:
        reset(bus)
        start = {"trial_id": "of2-unstable", "duration": 0.5, "timing": "realtime", "command_mode": "torque",
                 "confirm_torque": True, "link_latency_s": 0.005, **stability_start_params(spec("of2"))}
        reply = bus.request("sim", "start", start)
        bus.request("sim", "stop", {})
        check = reply["stability"]
        assert check["stable"] is False and check["status"] == "limit_cycle", check
        assert "placeholder" in check["link_damping_from"]
        warned = events.wait_code("of2_unstable_link", 10)
        assert warned and "not stable" in warned[0]["text"]
        reset(bus)
        measured = tmp_path / "measured.json"
        measured.write_text(json.dumps({"format": robot_params.FORMAT, "version": robot_params.VERSION,
                                        "joints": {j: {"link_damping": 10.0} for j in robot.JOINTS}}))
        cli_extra = session_options(RobotKind.ros, None, True, False, None,
                                    known=robot_params.load(measured))["start_extra"]
        calm = {**start, "trial_id": "of2-damped", "link_latency_s": 0.001, **cli_extra(spec("of2"))}
        assert calm["robot_params"]["link_damping"] == [10.0] * 7
        reply = bus.request("sim", "start", calm)
        bus.request("sim", "stop", {})
        assert reply["stability"]["stable"] is True and reply["stability"]["warning"] is None
        assert str(measured) in reply["stability"]["link_damping_from"], reply["stability"]
        said = events.wait_code("of2_stability", 10)  # a stable link is said too, as an info event
        assert said and str(measured) in said[0]["data"]["link_damping_from"], said
        assert len(events.with_code("of2_unstable_link")) == 1
    finally:
        events.close()


def test_estop_through_the_bridge_holds_then_disables(stack):
    local, bus, out = stack
    result: dict = {}
    th = threading.Thread(target=lambda: result.update(r=run(bus, out, spec("pid", duration=4.0))))
    th.start()
    wait_for(running_past(bus, 1.0), 60, "the trial to reach t = 1 s")
    cli = subprocess.run([str(Path(os.sys.executable).parent / "of2"), "estop", "--connect", local.endpoint,
                          "--namespace", NS, "--json"], capture_output=True, text=True, timeout=60)
    assert cli.returncode == 0, cli.stderr
    th.join(60)
    res = result["r"]
    assert any("emergency stop" in p for p in res.problems), res.problems
    wait_for(lambda: echo_one(local, "/robot/state")["enabled"] is False, 10, "the robot to be disabled")
    rb = status(bus)["robot"]
    assert rb["holding"] and rb["estop"]
    q1 = np.array(status(bus)["robot"]["position"])
    time.sleep(0.5)
    q2 = np.array(status(bus)["robot"]["position"])
    assert np.max(np.abs(q2 - q1)) < 0.005  # held: encoder quanta, not motion
    with pytest.raises(ControlError, match="emergency stop"):
        reset(bus)
    bus.request("sim", "estop", {"release": True})
    reset(bus)
    assert status(bus)["robot"]["enabled"] is True


def test_dry_run_sends_nothing(stack, tmp_path):
    """A second bridge in dry-run mode on the same roscore: it subscribes, forwards the robot's
    state to its own controller and counts the commands it would send; no joint command of
    its reaches ROS and the arm stays where it is."""
    local, bus, out = stack
    reset(bus)
    dry_out = tmp_path / "dry"
    with RosServices(namespace=NS + "dry", out_dir=dry_out, master_uri=local.master_uri, dry_run=True,
                     bridge_args=STATE_TIMEOUT) as dry:
        with Bus(dry.bus) as dbus:
            assert not dbus.wait_alive(wire.SERVICES, timeout=90.0)
            info = ros_tool(local, "rostopic", "info", "/robot/limb/right/joint_command")
            assert "of2_baxter_bridge_" + NS + "dry" not in info.split("Subscribers:")[0]  # publishes nothing
            s = spec("of2")
            res = run_trial(s, dbus, out_dir=dry_out, start_extra={"command_mode": "torque"})  # no confirmation
            assert res.problems == [], res.problems
            summ = res.sim_summary
            assert summ["dry_run"] and summ["received"] > 0.9 * summ["published"]
            counters = dbus.request("sim", "status", {})["counters"]
            assert counters["dry_run_cmd"] >= summ["received"]
            data = recording.read_trial(res.path)
            assert np.nanmax(data.q_d[:, 3]) - np.nanmin(data.q_d[:, 3]) > 0.45
            assert np.max(np.abs(data.q - data.q[0])) < 0.005  # the arm did not move


def test_a_frozen_robot_state_stream_holds_the_arm_and_fails_the_trial(stack):
    """SIGSTOP the posing sim mid-trial: no more /robot/joint_states. The bridge holds and ends
    the trial with a fault; the sim, resumed, gets the hold."""
    local, bus, out = stack
    result: dict = {}
    th = threading.Thread(target=lambda: result.update(r=run(bus, out, spec("pid", duration=5.0))))
    th.start()
    wait_for(running_past(bus, 1.0), 60, "the trial to reach t = 1 s")
    sim = local.procs["ros_sim"]
    sim.send_signal(signal.SIGSTOP)
    try:
        wait_for(lambda: status(bus)["summary"].get("done"), 20, "the bridge to end the trial")
    finally:
        sim.send_signal(signal.SIGCONT)
    th.join(60)
    res = result["r"]
    assert any("no robot state" in p and "held" in p for p in res.problems), res.problems
    assert status(bus)["robot"]["holding"]
    wait_for(lambda: status(bus)["robot"]["state_age_s"] < 0.1, 10, "the robot's state to flow again")
    q1 = np.array(status(bus)["robot"]["position"])
    time.sleep(0.5)
    assert np.max(np.abs(np.array(status(bus)["robot"]["position"]) - q1)) < 0.005
    reset(bus)


def test_losing_roscore_mid_trial_holds_the_arm_and_fails_the_trial(stack):
    """Last: it kills the stack's roscore (SIGKILL to its process group)."""
    local, bus, out = stack
    result: dict = {}
    th = threading.Thread(target=lambda: result.update(r=run(bus, out, spec("of2", duration=5.0))))
    th.start()
    wait_for(running_past(bus, 1.0), 60, "the trial to reach t = 1 s")
    local.core.kill(signal.SIGKILL)
    th.join(60)
    res = result["r"]
    assert any("ROS master" in p and "held" in p for p in res.problems), res.problems
    assert res.sim_summary["t"] < 4.0  # it ended at the loss, not at its duration
    wait_for(lambda: (lambda r: r if r["holding"] and not r["master_ok"] else None)(status(bus)["robot"]),
             10, "the bridge to hold")
    # The robot's state still arrives over the TCPROS link that outlived the master, and it comes
    # to rest on the hold: two readings 0.5 s apart within 5 mrad. Not at once: OF²'s wrists
    # oscillate at several rad/s, and under load w2 still moved 0.13 rad in the first second.
    def still() -> bool:
        q1 = np.array(status(bus)["robot"]["position"])
        time.sleep(0.5)
        q2 = np.array(status(bus)["robot"]["position"])
        return bool(np.max(np.abs(q2 - q1)) < 0.005)

    wait_for(still, 10, "the held arm to come to rest")
    assert status(bus)["robot"]["state_age_s"] < 0.1
    with pytest.raises(ControlError, match="does not answer"):
        reset(bus)

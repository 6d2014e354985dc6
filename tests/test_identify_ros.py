"""``of2 identify --robot ros``: the identification through the Baxter bridge, over a real
roscore and real TCPROS, against the sim posing as a Baxter whose damping and friction were
set to known values (``python -m services.sim.ros_baxter --effects``).

The stack is tests/test_ros_bridge.py's (RosServices: roscore, the posing sim, bridge,
controller and recorder as separate processes); the trial runs in realtime as on a robot.
Skips, saying why, only where ROS 1 is not installed (``scripts/install-ros.sh``).
"""

from __future__ import annotations

import json

import pytest

from of2 import recording
from of2.bus import BusConfig
from of2tools.commands.ros import command_mode
from of2tools.studies.identify import NEUTRAL_POSE, fit_recording, identify_specs
from services.controller.laws.common import pd_gains
from of2tools.deploy.ros_local import RosServices, ros_available
from of2tools.run.trial import Session

REASON = ros_available()
pytestmark = [pytest.mark.integration, pytest.mark.slow,
              pytest.mark.skipif(REASON is not None, reason=f"ROS 1 not available: {REASON}")]

# The posing Baxter's w1: damping and friction unlike the twin's defaults (0.7, none).
W1_DAMPING, W1_COULOMB = 2.0, 0.2
EFFECTS = {"link_damping": [0.7] * 5 + [W1_DAMPING, 0.7], "coulomb": [0.0] * 5 + [W1_COULOMB, 0.0]}
# Allowed relative error through ROS in realtime. Measured here (four passing runs, load averages
# 10–35 on the shared 2-core machine): damping +4.4 … +11.8 %, friction −6 … +0.5 %; a fifth run,
# whose commands reached the robot up to 50 ms late, read +70 % and failed (docs/real-robot.md);
# the in-process twin reads w1's damping 7.6 % high too (tests/test_identify.py). Allowed: 30 % on
# both, 2.5× the worst passing damping error, because a realtime run's stalls differ from run to run.
TOL = 0.30
# The CLI run below reads the posing sim's defaults (0.7 N·m·s/rad, no dry friction). Measured here
# (load ≈ 3, a CI run beside it): damping 0.781 (+11.5 %, as the +4.4 … +11.8 % above), friction 0.000.
# Allowed: 50 % on the damping (4× that error: 0.7 is a small value to read), friction under 0.1 N·m.
DEFAULT_DAMPING_TOL = 0.5
DEFAULT_COULOMB_MAX = 0.1
# As tests/test_ros_bridge.py (the posing sim may be starved of CPU), and `of2 identify`'s rate (the SDK's 100 Hz).
BRIDGE_ARGS = ("--state-timeout", "5.0", "--state-rate", "100")


# The hold of the other joints at half the default bandwidth (ω_n = 5 rad/s, not `pd-gravity`'s 10): with the
# default gains the loop through ROS on this loaded 2-core machine (load averages ≈ 30, stalls of 100 ms and more)
# shook the held arm by up to 1 rad and ended the excitation; a robot's own workstation has milliseconds, not these.
_KP, _KD = pd_gains(5.0)
HOLD = {"hold_kp": list(_KP), "hold_kd": list(_KD)}


def test_identify_through_the_bridge_measures_the_posing_baxter(tmp_path):
    out = tmp_path / "ros-identify"

    def factory(namespace, folder):
        return RosServices(namespace, folder, bridge_args=BRIDGE_ARGS,
                           sim_args=("--effects", json.dumps(EFFECTS), "--q0", ",".join(map(str, NEUTRAL_POSE))))

    # The posing sim starts at the identification pose, so that the bridge's reset does not first move the arm
    # 3 rad at the speed ratio (tens of seconds of a starved realtime sim on a loaded machine). The other joints
    # are held with HOLD's softer gains: see its comment.
    spec = identify_specs(("w1",), gains=HOLD, base={"timing": "realtime"})[0]
    with Session(BusConfig(namespace="of2rosid"), out, spawn="always", local_factory=factory,
                 start_extra=lambda s: {"command_mode": command_mode(s), "confirm_torque": True}) as session:
        res = session.run(spec)
    assert res.problems == [], res.problems
    assert res.sim_summary["robot"] == "baxter_ros" and res.sim_summary["timing"] == "realtime"
    data = recording.read_trial(res.path)
    fit = fit_recording(data)
    print(f"\nthrough ROS: w1 damping {fit.damping:.3f} (posing robot {W1_DAMPING}), "
          f"Coulomb {fit.coulomb:.3f} (posing robot {W1_COULOMB}), RMS {fit.rms_rad * 1e3:.2f} mrad, "
          f"travel {fit.travel_rad:.3f} rad, stopped {fit.stopped_at}")
    assert fit.moved and fit.stopped_at is None
    assert abs(fit.damping - W1_DAMPING) <= TOL * W1_DAMPING
    assert abs(fit.coulomb - W1_COULOMB) <= TOL * W1_COULOMB


def test_of2_identify_through_the_bridge_writes_the_robot_parameters(tmp_path):
    """The command itself, as a user runs it without --ros-master: a private roscore and the sim
    posing as a Baxter (its defaults: the URDF's 0.7 N·m·s/rad, no dry friction), w1 only,
    started at the posing sim's own pose, the hold's gains from a --gains file (HOLD, above)."""
    from typer.testing import CliRunner

    from of2 import robot
    from of2tools.cli import app
    from of2tools.run import robot_params

    hold = tmp_path / "hold.json"
    hold.write_text(json.dumps(HOLD))
    out = tmp_path / "identify"
    res = CliRunner().invoke(app, [
        "identify", "--robot", "ros", "--confirm-torque", "--joints", "w1", "--no-plot",
        "--pose", ",".join(map(str, robot.PAPER_Q0)), "--gains", str(hold), "--out", str(out),
        "--namespace", "of2rosidcli", "--json"])
    assert res.exit_code == 0, res.output
    written = robot_params.load(out / "robot-params.json")
    w1 = written["joints"]["w1"]
    assert "posing sim" in written["source"]["robot"] and len(written["source"]["recordings"]) == 1
    print(f"\nof2 identify through ROS (posing defaults 0.7, 0): w1 {w1}")
    assert abs(w1["link_damping"] - 0.7) <= DEFAULT_DAMPING_TOL * 0.7, w1
    assert w1.get("coulomb", 0.0) <= DEFAULT_COULOMB_MAX, w1


def test_of2_trial_on_the_robot_takes_its_measured_damping_to_the_stability_check(tmp_path):
    """`of2 trial tracking --robot ros --robot-params FILE` (what `of2 identify` wrote): the file
    goes to the bridge's OF² stability check, not to the robot (the bridge refuses twin options),
    and the recording keeps the check, naming the file, whichever way it came out."""
    from typer.testing import CliRunner

    from of2 import robot
    from of2tools.cli import app
    from tests.kit import read_recording

    measured = tmp_path / "measured.json"
    measured.write_text(json.dumps({"format": "of2.robot-params", "version": 1,
                                    "joints": {j: {"link_damping": 10.0} for j in robot.JOINTS}}))
    res = CliRunner().invoke(app, ["trial", "tracking", "--robot", "ros", "--controller", "of2", "--confirm-torque",
                                   "--robot-params", str(measured), "--duration", "0.5", "--namespace", "of2rostrialrp",
                                   "--out", str(tmp_path / "out"), "--json"])
    assert res.exit_code == 0, res.output
    # the first lines say what runs: the bridge and the posing Baxter, not a sim of the twin's own
    assert "services: this trial's own Baxter bridge, controller and recorder, with a private roscore and the sim " \
           "posing as a Baxter" in " ".join(res.stderr.split()), res.stderr
    msgs, _meta = read_recording(json.loads(res.stdout)["path"], "of2rostrialrp")
    checks = [e for e in msgs["events"] if e.get("code") in ("of2_stability", "of2_unstable_link")]
    assert len(checks) == 1, checks
    assert checks[0]["data"]["link_damping"] == [10.0] * 7 and str(measured) in checks[0]["data"]["link_damping_from"]

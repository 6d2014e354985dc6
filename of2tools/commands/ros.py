"""A Baxter over ROS 1 from the command line: ``of2 trial tracking --robot ros``,
``of2 serve sim --ros`` (the sim posing as a Baxter) and ``of2 bridge`` (the Baxter bridge).

``of2 estop`` needs nothing here: the bridge serves the robot's control queryable, so the
e-stop reaches it as it reaches the sim (it holds, then disables the robot).
"""

from __future__ import annotations

import os
import sys
from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer

from of2tools.commands.options import DEFAULT_NS, ROS_PANEL, Connect, Listen, Mode, Namespace, Timing, ZConfig, fail


class RobotKind(str, Enum):
    """What the trial drives."""
    sim = "sim"
    ros = "ros"


RosMaster = Annotated[Optional[str], typer.Option(
    "--ros-master", envvar="OF2_ROS_MASTER", rich_help_panel=ROS_PANEL,
    help="ROS master URI of the robot, e.g. http://baxter.local:11311. Without it, --robot ros starts a private "
         "roscore on 127.0.0.1 and the sim posing as a Baxter.")]
ConfirmTorque = Annotated[bool, typer.Option(
    "--confirm-torque", rich_help_panel=ROS_PANEL,
    help="--robot ros: the operator confirms a torque-mode trial (OF²): workspace clear, e-stop in hand. "
         "Without it the bridge refuses torque mode.")]
DryRun = Annotated[bool, typer.Option(
    "--dry-run", rich_help_panel=ROS_PANEL, help="--robot ros: the bridge subscribes and logs what it would send, and sends nothing.")]


def check_timing(robot: RobotKind, timing: Timing) -> Timing:
    """The trial's timing: as asked in the sim; always realtime on a robot (a robot does not
    wait for the controller, so the sim's default lockstep does not apply there)."""
    return Timing("realtime") if robot == RobotKind.ros else timing


def command_mode(spec) -> str:
    """The JointCommand mode a trial's controller sends (the bridge checks it at start and
    refuses every command of another mode). Only the factory PID commands positions; every
    other law (OF² and the baselines) commands torques, so it needs --confirm-torque."""
    if spec.controller != "pid":
        return "torque"
    return "raw_position" if spec.pid_mode == "raw" else "position"


def check_robot_params(robot: RobotKind, robot_params: Optional[Path]) -> None:
    """``of2 identify --robot-params`` sets the twin being identified; a robot over ROS is what
    identify measures, so the two together are refused."""
    if robot_params is not None and robot == RobotKind.ros:
        raise typer.BadParameter("--robot-params sets the twin's parameters; a real robot has its own",
                                 param_hint="--robot-params")


def session_options(robot: RobotKind, ros_master: Optional[str], confirm_torque: bool, dry_run: bool,
                    connect: Optional[list[str]], bridge_args: tuple[str, ...] = (),
                    known: Optional[dict] = None) -> dict:
    """Session keywords for the robot: {} for the sim; for ROS the bridge's local services
    (unless --connect names running ones; ``bridge_args`` go to the bridge they start), the
    start request's extras, and ``spawn``. ``known``: the robot's parameters as measured (a
    checked robot-parameters file, ``--robot-params``): their link damping goes to the
    bridge's OF² stability check, never to the robot."""
    if robot == RobotKind.sim:
        if ros_master or confirm_torque or dry_run:
            raise typer.BadParameter("--ros-master, --confirm-torque and --dry-run need --robot ros")
        return {}
    # here, not at the top: `of2 --help` and the other commands stay quick
    from of2.robot import DAMPING
    from of2tools.deploy.ros_local import RosServices, stability_start_params
    from of2tools.run import robot_params

    # the robot's known link damping (--robot-params, from `of2 identify`), for OF²'s stability check
    damping = robot_params.known_link_damping(known, DAMPING)

    def factory(namespace: str, out: Path):
        return RosServices(namespace, out, master_uri=ros_master, dry_run=dry_run, bridge_args=bridge_args)

    def extra(spec) -> dict:
        return {"command_mode": command_mode(spec), "confirm_torque": bool(confirm_torque),
                **stability_start_params(spec, robot_params=damping)}

    label = (f"Baxter bridge (to the robot at {ros_master}), controller and recorder" if ros_master else
             "Baxter bridge, controller and recorder, with a private roscore and the sim posing as a Baxter")
    return {"local_factory": factory, "start_extra": extra, "local_label": label,
            "spawn": "auto" if connect else "always"}


def ros_sim_command(service: str, ros_master: Optional[str], log_level: str = "info") -> list[str]:
    """argv of ``of2 serve sim --ros``: the sim posing as a Baxter on ROS (``python -m services.sim.ros_baxter``)."""
    if service != "sim":
        raise typer.BadParameter("--ros and --ros-master apply to `of2 serve sim` only (the bridge is `of2 bridge` "
                                 "or `of2 serve baxter_bridge`)")
    # here, not at the top: `of2 --help` and the other commands stay quick
    from of2tools.deploy.ros_local import ros_available

    reason = ros_available()
    if reason:
        raise fail(f"cannot pose as a Baxter on ROS: {reason}")
    return [sys.executable, "-m", "services.sim.ros_baxter", "--log-level", log_level] + (
        ["--ros-master", ros_master] if ros_master else [])


def bridge_cmd(
    ros_master: RosMaster = None,
    mode: Mode = "peer", connect: Connect = None, listen: Listen = None, config: ZConfig = None,
    namespace: Namespace = DEFAULT_NS,
    state_rate: Annotated[int, typer.Option(min=1, max=1000, help="Joint-state rate asked of the robot (Hz); "
                                                                  "OF²'s filters assume the paper's 1000.")] = 1000,
    no_auto_enable: Annotated[bool, typer.Option("--no-auto-enable", help="Never enable the robot at reset; "
                                                                         "the operator does.")] = False,
    dry_run: DryRun = False,
) -> None:
    """Run the Baxter bridge in the foreground: the Zenoh contract onto a Baxter's ROS 1 SDK.

    To the controller, recorder, `of2 trial` and `of2 estop` it is the robot. Needs ROS 1
    (scripts/install-ros.sh) and a ROS master (--ros-master or ROS_MASTER_URI). See docs/real-robot.md.
    """
    argv = [sys.executable, "-m", "services.baxter_bridge", "--mode", mode, "--namespace", namespace,
            "--state-rate", str(state_rate)]
    argv += [f"--connect={e}" for e in connect or ()] + [f"--listen={e}" for e in listen or ()]
    if config:
        argv += ["--config", str(config)]
    if ros_master:
        argv += ["--ros-master", ros_master]
    if no_auto_enable:
        argv.append("--no-auto-enable")
    if dry_run:
        argv.append("--dry-run")
    os.execv(argv[0], argv)  # this process becomes the bridge, as `of2 serve` does


def register(app: typer.Typer) -> None:
    """Add ``bridge`` to the ``of2`` app."""
    app.command("bridge")(bridge_cmd)

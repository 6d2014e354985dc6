"""``of2 identify``: measure the robot's joint damping and friction instead of guessing them."""

from __future__ import annotations

import time
from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.progress import BarColumn, TextColumn, TimeElapsedColumn

import of2
from of2 import recording
from of2.errors import OF2Error
from of2.robot import EFFORT_LIMIT, JOINTS

from of2tools.commands.options import progress as make_progress  # a bar, or plain lines off a terminal
from of2tools.commands.options import (setup_logging, BUS_PANEL, DEFAULT_NS, OUTPUT_PANEL, ROS_PANEL, TWIN_PANEL, Actuator, Connect, GainsFile, Interface, Json, Mode, Namespace, RobotParamsFile,
                       Spawn, ZConfig, compact_table, console, fail, gains_for, print_json, robot_params_for,
                       trial_bus_config)
from of2tools.run import robot_params as robot_params_mod
from of2tools.commands import ros as ros_cmd
from of2tools.commands.ros import ConfirmTorque, DryRun, RobotKind, RosMaster
from of2tools.run.trial import Session


LATE_S = 0.01  # a command lag above this is worth a note (the model applies each command at once)


class Engine(str, Enum):
    """Where a twin's identification trials run."""
    services = "services"
    inprocess = "inprocess"


def _joints(value: str) -> tuple[str, ...]:
    names = tuple(v.strip() for v in value.split(",") if v.strip())
    if value.strip() == "all":
        return JOINTS
    bad = [n for n in names if n not in JOINTS]
    if not names or bad or len(set(names)) != len(names):
        raise typer.BadParameter(f"give distinct joints from {', '.join(JOINTS)} (comma-separated) or 'all', "
                                 f"not {value!r}")
    return names


def _pose(value: Optional[str]) -> Optional[tuple[float, ...]]:
    if value is None:
        return None
    try:
        q = tuple(float(v) for v in value.split(","))
    except ValueError:
        q = ()
    if len(q) != len(JOINTS):
        raise typer.BadParameter(f"give {len(JOINTS)} comma-separated angles in rad (s0 … w2), not {value!r}")
    return q


def identify_cmd(
    joints: Annotated[str, typer.Option("--joints", help="Joints to identify, comma-separated (s0,s1,e0,e1,w0,w1,w2) "
                                                          "or 'all'. One trial per joint.")] = "all",
    pose: Annotated[Optional[str], typer.Option(
        "--pose", help="Start angles, 7 comma-separated rad; every joint but the tested one is held there. "
                       "Default: Baxter's neutral pose 0,-0.55,0,0.75,0,1.26,0.")] = None,
    amplitude_scale: Annotated[float, typer.Option(
        "--amplitude-scale", min=0.1, max=4.0,
        help="Multiply the default torque steps (3, 3, 1.5, 1.5, 0.9, 0.5, 0.5 N·m, capped at 20 % of the effort "
             "limit). Raise it when a joint 'did not move' (its dry friction exceeds the step).")] = 1.0,
    segment: Annotated[float, typer.Option("--segment", min=0.2, max=10.0,
                                           help="Seconds of each step and each release.")] = 2.0,
    levels: Annotated[int, typer.Option("--levels", min=1, max=4, help="Step amplitude levels (A·i/levels).")] = 2,
    gains: GainsFile = None,
    out: Annotated[Path, typer.Option("--out", file_okay=False, rich_help_panel=OUTPUT_PANEL,
                                      help="Folder for the recordings, the fit's plot and the parameters.")] = Path("runs/identify"),
    params_out: Annotated[Optional[Path], typer.Option(
        "--params-out", dir_okay=False, rich_help_panel=OUTPUT_PANEL, help="Where to write the robot-parameters file (default OUT/robot-params.json).")] = None,
    plot: Annotated[bool, typer.Option("--plot/--no-plot", rich_help_panel=OUTPUT_PANEL, help="Write OUT/identify.png: measured vs fitted "
                                                                "response of every joint.")] = True,
    robot_params: RobotParamsFile = None,
    actuator: Annotated[Actuator, typer.Option(rich_help_panel=TWIN_PANEL,
                                               help="The twin's actuator model (sim only).")] = "sea",
    interface: Annotated[Interface, typer.Option(rich_help_panel=TWIN_PANEL,
                                                 help="The twin's robot interface (sim only).")] = "ideal",
    engine: Annotated[Engine, typer.Option(rich_help_panel=TWIN_PANEL, help="sim: run the trials through the services (default) or in this "
                                                "process (faster, the same loop, the same MCAP).")] = Engine.services,
    spawn: Annotated[Spawn, typer.Option(rich_help_panel=BUS_PANEL,
                                         help="Use running services or start local ones.")] = "auto",
    mode: Mode = "peer", connect: Connect = None, config: ZConfig = None, namespace: Namespace = DEFAULT_NS,
    robot: Annotated[RobotKind, typer.Option(rich_help_panel=ROS_PANEL, help="sim: the twin; ros: a Baxter over ROS 1 through the Baxter bridge "
                                                  "(docs/real-robot.md).")] = RobotKind.sim,
    ros_master: RosMaster = None, confirm_torque: ConfirmTorque = False, dry_run: DryRun = False,
    state_rate: Annotated[int, typer.Option(
        "--state-rate", min=10, max=1000, rich_help_panel=ROS_PANEL,
        help="--robot ros: the joint-state rate the bridge asks of the robot (Hz). The default is the SDK's own "
             "100 Hz: plenty for joint dynamics of a few Hz, and it keeps a busy workstation's loop on time.")] = 100,
    json_out: Json = False,
) -> None:
    """Measure each joint's viscous damping, Coulomb friction, effective inertia and spring; write a robot-parameters file.

    For every chosen joint one trial runs in Baxter's zero-G torque mode (torque commands on top of the robot's
    own gravity compensation): the joint gets a virtual spring (Rethink's joint-springs stiffness) and small torque
    steps, +A/2, 0, −A/2, 0, +A, 0, −A, 0, each held --segment seconds, while every other joint is held at the pose.
    Each step is a step response, each return to zero a free decay. The model J ẍ = u − k x − b ẋ − F_c sgn(ẋ) + d
    is fitted to the recorded angles (scipy least squares on the simulated response). The trials are recorded to
    MCAP in OUT like any trial.

    The file it writes (OUT/robot-params.json) goes to `of2 trial tracking`, `of2 sweep` and `of2 calibrate` as
    --robot-params: the twin then uses the measured damping and friction instead of its priors.

    On a real Baxter (--robot ros --ros-master URI) it needs --confirm-torque: workspace clear, e-stop in hand.
    The steps are at most 20 % of each joint's effort limit; a joint that moves more than 0.3 rad or faster than
    half its velocity limit ends its excitation and is held; `of2 estop` holds the arm at any time.
    On the twin, --robot-params FILE sets the twin's own damping and friction (to try the procedure on known values).
    --gains FILE sets any other parameter of the `excite` controller (`of2 controllers excite`: the virtual springs,
    the amplitudes, the hold's gains, the guards).
    """
    setup_logging()
    from of2tools.studies import identify as ident  # numba kernels and scipy: only this command needs them

    tested = _joints(joints)
    q0 = _pose(pose) or ident.NEUTRAL_POSE
    ros_cmd.check_robot_params(robot, robot_params)
    if robot == RobotKind.ros:
        if engine == Engine.inprocess:
            raise typer.BadParameter("--engine inprocess runs the twin only; a robot runs through the bridge")
        if not confirm_torque and not dry_run:
            raise typer.BadParameter("identification drives the robot in torque mode: clear the workspace, keep "
                                     "the e-stop in hand, and pass --confirm-torque", param_hint="--confirm-torque")
    rp = robot_params_for(robot_params)
    excite = {**(gains_for(gains, ident.CONTROLLER) or {}), "segment": segment, "levels": levels}
    if amplitude_scale != 1.0:
        excite["amplitude"] = [min(a * amplitude_scale, 0.2 * float(e))
                               for a, e in zip(ident.AMPLITUDE, EFFORT_LIMIT)]
    base = {"actuator": actuator.value, "interface": interface.value,
            **({"robot_params": rp} if rp is not None else {}),
            **({"timing": "realtime"} if robot == RobotKind.ros else {})}
    try:
        specs = ident.identify_specs(tested, pose=q0, gains=excite, base=base)
    except ident.IdentifyError as exc:
        raise typer.BadParameter(str(exc)) from None
    session_kw = ros_cmd.session_options(robot, ros_master, confirm_torque, dry_run, connect,
                                         bridge_args=("--state-rate", str(state_rate)))
    if session_kw:
        spawn = Spawn(session_kw.pop("spawn"))
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise fail(f"cannot create the output folder {out}: {exc.strerror or exc}")
    paths = _run(specs, engine if robot == RobotKind.sim else Engine.services, out,
                 trial_bus_config(mode, connect, config, namespace), spawn.value, session_kw)
    if dry_run:
        console.print(f"dry run: {len(paths)} trial(s) ran the whole data path and sent nothing to the robot; "
                      "nothing to fit. Recordings: " + ", ".join(map(str, paths)), markup=False)
        return
    fits = []
    try:
        for p in paths:
            fits.append(ident.fit_recording(recording.read_trial(p)))
    except (OF2Error, ident.IdentifyError) as exc:
        raise fail(str(exc))
    joints_out, source = ident.robot_params_from(fits, {
        "robot": "twin" if robot == RobotKind.sim else f"baxter over ROS at {ros_master or 'a private roscore (posing sim)'}",
        "of2": of2.__version__, "measured": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "pose": list(q0), "recordings": [str(p) for p in paths],
        **({"twin_robot_params": rp["path"]} if rp is not None else {})})
    target = params_out or out / "robot-params.json"
    written = None
    if joints_out:
        written = robot_params_mod.write(target, joints_out, source)
    fig = ident.plot_fits(fits, out / "identify.png") if plot else None
    if json_out:
        print_json({"joints": {f.joint: f.as_dict() for f in fits}, "robot_params": str(target) if written else None,
                    "plot": str(fig) if fig else None, "recordings": [str(p) for p in paths]})
    else:
        _table(fits)
        if written:
            console.print(f"robot parameters: [bold]{target}[/] (use with --robot-params)")
        if fig:
            console.print(f"plot: [bold]{fig}[/]")
    still = [f.joint for f in fits if not f.moved]
    stopped = [f.joint for f in fits if f.stopped_at is not None]
    if still:
        raise fail(f"joint(s) {', '.join(still)} did not move: their dry friction exceeds the steps; run again with "
                   "a larger --amplitude-scale (nothing was written for them)")
    late = [f"{f.joint} ({f.command_lag_s * 1e3:.0f} ms)" for f in fits
            if f.command_lag_s is not None and f.command_lag_s > LATE_S]
    if late:
        console.print(f"[yellow]note:[/] the robot applied the commands late on {', '.join(late)}: the model applies "
                      "them at once, so a lag of tens of ms biases damping and friction; run the bridge on a quiet, "
                      "wired workstation")
    bound = [f.joint for f in fits if f.inertia_at_bound]
    if bound:
        console.print(f"[yellow]note:[/] the inertia of {', '.join(bound)} sits on the fit's lower bound: the "
                      "response looked first-order, so its damping and friction may have traded off; look at the "
                      "plot, and run it again with a larger --amplitude-scale")
    if stopped:
        console.print(f"[yellow]note:[/] a guard ended the excitation early on {', '.join(stopped)} (too far or too "
                      "fast); the fit used the samples before it. A smaller --amplitude-scale avoids it.")


def _run(specs: list, engine: Engine, out: Path, cfg, spawn: str, session_kw: dict) -> list[Path]:
    """Run the identification trials with a progress bar; their recordings."""
    prog = make_progress(TextColumn("[bold]{task.description}"), BarColumn(),
                         TextColumn("{task.completed:.1f}/{task.total:.1f} s sim"), TimeElapsedColumn(), unit=" s sim")
    paths: list[Path] = []
    try:
        with prog:
            tasks = [prog.add_task(s.label, total=s.duration) for s in specs]
            if engine == Engine.inprocess:
                from of2tools.run.inprocess import run_inprocess  # compiles the sim's kernels: only for this engine

                for s, task in zip(specs, tasks):
                    r = run_inprocess(s, record=out / f"{s.label}-{int(time.time() * 1e3)}.mcap",
                                      progress=lambda t, d, task=task: prog.update(task, completed=t))
                    prog.update(task, completed=s.duration)
                    paths.append(r.path)
                return paths
            with Session(cfg, out, spawn=spawn, **session_kw) as session:
                for s, task in zip(specs, tasks):
                    r = session.run(s, progress=lambda t, d, task=task: prog.update(task, completed=t))
                    prog.update(task, completed=s.duration)
                    if r.problems:
                        raise fail(f"the identification trial of {s.label} is incomplete or suspect:\n  "
                                   + "\n  ".join(r.problems) + f"\nrecording kept at {r.path}")
                    paths.append(r.path)
    except OF2Error as exc:
        raise fail(str(exc))
    except ValueError as exc:
        raise fail(str(exc))
    return paths


def _table(fits: list) -> None:
    t = compact_table("Identified joint parameters (fitted to the recorded response)")
    for col in ("joint", "b\nN·m·s/rad", "F_c\nN·m", "J\nkg·m²", "k\nN·m/rad", "k − k_v\nN·m/rad", "RMS\nmrad",
                "travel\nrad"):
        t.add_column(col, justify="left" if col == "joint" else "right")
    for f in fits:
        t.add_row(f.joint + ("" if f.moved else " (did not move)"), f"{f.damping:.3f} ± {f.stderr['damping']:.2g}",
                  f"{f.coulomb:.3f} ± {f.stderr['coulomb']:.2g}", f"{f.inertia:.4g}", f"{f.spring:.3g}",
                  f"{f.residual_spring:+.3g}", f"{f.rms_rad * 1e3:.2f}", f"{f.travel_rad:.3f}")
    console.print(t)


def register(app: typer.Typer) -> None:
    app.command("identify")(identify_cmd)

"""``of2 trial``: run a trial through the services, record it to MCAP, print its metrics.

This module owns the ``trial`` sub-app and ``of2 trial tracking``; the paper's commands
add ``pick-place`` and ``disturbance`` to it (:mod:`of2tools.commands.paper`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from of2 import metrics as of2_metrics
from of2 import vocab
from of2.robot import JOINTS
from of2.bus import BusConfig
from of2.errors import OF2Error

from of2tools.commands.options import progress as make_progress  # a bar, or plain lines off a terminal
from of2tools.commands.options import (setup_logging, BUS_PANEL, DEFAULT_NS, OUTPUT_PANEL, ROS_PANEL, TWIN_PANEL, Actuator, Connect,
                       ControllerName, GainsFile, Interface, Json, Mode, Namespace, RobotParamsOrKnown, Spawn, Timing, VelocityGuard, ZConfig, compact_table, console, fail, gains_for,
                       OUT_HELP, announce, print_json, range_option, robot_params_for, switch_options, trial_bus_config)
from of2tools.run.trial import SIM_SWITCHES, Session, TrialSpec
from of2tools.commands import ros as ros_cmd  # --robot ros: the Baxter bridge
from of2tools.commands.ros import ConfirmTorque, DryRun, RobotKind, RosMaster

trial_app = typer.Typer(help="Run a trial through the services and record it to MCAP.", no_args_is_help=True)


def _progress() -> Progress:
    return make_progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.completed:.1f}/{task.total:.0f} s sim"),
                    TimeElapsedColumn(), TimeRemainingColumn(), unit=" s sim")


def metrics_table(results: list) -> Table:
    """Eq. (33)/(34) of each trial; fits 80 columns (headers on three lines, no side borders):
    names are never cut, numbers fold rather than lose digits."""
    t = compact_table("Trial metrics (computed from the MCAP files)")
    for col in ("controller", "actuator", "ω\nrad/s", "payload\nkg", "Eq. 33\nΣ‖eᵢ‖₂\nrad", "Eq. 34\nctrl\nN·m",
                "Eq. 34\ntotal\nN·m", "real-\ntime\n×"):
        left = col in ("controller", "actuator")
        t.add_column(col, justify="left" if left else "right", no_wrap=left, overflow="fold")
    for r in results:
        m, sp = r.metrics, r.spec
        ctrl = sp.controller if sp.controller != "pid" else (
            "pid raw" if sp.pid_mode == "raw" else f"pid r={sp.speed_ratio:g}")
        t.add_row(ctrl, sp.actuator, f"{sp.omega:g}", f"{sp.payload_kg:g}", f"{m['error_norm']:.2f}",
                  f"{m['torque_controller']:.2f}", f"{m['torque_total']:.2f}",
                  f"{r.spec.duration / r.wall_s:.1f}×" if r.wall_s else "-")
    return t


# Limit cycles are worth a line under the table when the joints in them carry this share of Eq. (33):
# the PID's 0.2 mrad ringing of e0 is flagged by the diagnostics but carries under 1 %.
NOTE_CYCLE_SHARE = 0.25


def diagnosis(metrics: dict, spec: TrialSpec) -> str | None:
    """One line on what dominates a trial's Eq. (33), from its diagnostics
    (of2.metrics.joint_diagnostics): the joints whose torque is saturated, and the joints in
    a limit cycle with the share of Eq. (33) they carry; None when neither matters. For OF²
    with the paper's gains it says that this is the expected behaviour of the twin."""
    d = metrics.get("diagnostics")
    if not d:
        return None
    sat = [(JOINTS[j], f) for j, f in enumerate(d["saturation"]) if f >= of2_metrics.SATURATION_DOMINANT_FRACTION]
    cyc = d["totals"].get("limit_cycle_joints", [])
    share = d["totals"].get("limit_cycle_error_norm_share", 0.0)
    parts = []
    if sat:
        parts.append("torque saturated in " + ", ".join(f"{n} {100 * f:.0f} %" for n, f in sat) + " of the steps")
    if cyc and share >= NOTE_CYCLE_SHARE:
        parts.append("a limit cycle in " + ", ".join(
            f"{JOINTS[j]} ({d['limit_cycle'][j]['error']['freq_hz']:.0f} Hz)" for j in cyc)
            + f" carries {100 * share:.0f} % of Eq. (33)")
    if not parts:
        return None
    why = (" With the paper's gains this is what the twin does (README, \"Your first trial\")."
           if spec.controller == "of2" and not spec.gains else "")
    return f"{spec.controller}: " + "; ".join(parts) + "." + why + " `--json` has every joint's diagnostics."


@trial_app.command("tracking")
@switch_options(SIM_SWITCHES)
def trial_tracking(
    controller: ControllerName = vocab.CONTROLLER.default,
    gains: GainsFile = None,
    speed: Annotated[float, range_option(vocab.OMEGA, "--speed")] = vocab.OMEGA.default,
    payload: Annotated[float, range_option(vocab.PAYLOAD, "--payload")] = vocab.PAYLOAD.default,
    duration: Annotated[float, range_option(vocab.DURATION, "--duration")] = vocab.DURATION.default,
    out: Annotated[Path, typer.Option(file_okay=False, rich_help_panel=OUTPUT_PANEL, help=OUT_HELP)] = Path("runs"),
    actuator: Annotated[Actuator, typer.Option(rich_help_panel=TWIN_PANEL, help=vocab.ACTUATOR.help)] = vocab.ACTUATOR.default,
    speed_ratio: Annotated[float, range_option(vocab.SPEED_RATIO, "--speed-ratio", rich_help_panel=TWIN_PANEL)] = vocab.SPEED_RATIO.default,
    raw: Annotated[bool, typer.Option("--raw", rich_help_panel=TWIN_PANEL, help="PID: raw position mode (4), bypassing the speed-ratio limiter.")] = False,
    timing: Annotated[Timing, typer.Option(help=vocab.TIMING.help)] = vocab.TIMING.default,
    seed: Annotated[int, range_option(vocab.SEED, "--seed")] = vocab.SEED.default,
    encoder_noise: Annotated[float, range_option(vocab.ENCODER_NOISE, "--encoder-noise", rich_help_panel=TWIN_PANEL)] = vocab.ENCODER_NOISE.default,
    command_timeout: Annotated[float, range_option(vocab.COMMAND_TIMEOUT, "--command-timeout", rich_help_panel=TWIN_PANEL)] = vocab.COMMAND_TIMEOUT.default,
    health_limit: Annotated[float, range_option(vocab.HEALTH_LIMIT, "--health-limit")] = vocab.HEALTH_LIMIT.default,
    velocity_guard: Annotated[VelocityGuard, typer.Option(rich_help_panel=TWIN_PANEL, help=vocab.VELOCITY_GUARD.help)] = vocab.VELOCITY_GUARD.default,
    interface: Annotated[Interface, typer.Option(rich_help_panel=TWIN_PANEL, help=vocab.INTERFACE.help)] = vocab.INTERFACE.default,
    state_rate: Annotated[float, range_option(vocab.STATE_RATE, "--state-rate", rich_help_panel=TWIN_PANEL)] = vocab.STATE_RATE.default,
    switches: dict | None = None,  # the sim's switches (SIM_SWITCHES), one option each: switch_options above
    wrist_stiffness: Annotated[float, range_option(vocab.WRIST_STIFFNESS, "--wrist-stiffness", rich_help_panel=TWIN_PANEL)] = vocab.WRIST_STIFFNESS.default,
    robot_params: RobotParamsOrKnown = None,
    spawn: Annotated[Spawn, typer.Option(help=vocab.SPAWN.help, rich_help_panel=BUS_PANEL)] = vocab.SPAWN.default,
    mode: Mode = "peer", connect: Connect = None, config: ZConfig = None, namespace: Namespace = DEFAULT_NS,
    robot: Annotated[RobotKind, typer.Option(rich_help_panel=ROS_PANEL, help="sim: the MuJoCo sim over Zenoh; ros: a Baxter over ROS 1 through "
                                                  "the Baxter bridge, always in realtime (docs/real-robot.md).")] = RobotKind.sim,
    ros_master: RosMaster = None, confirm_torque: ConfirmTorque = False, dry_run: DryRun = False,
    json_out: Json = False,
) -> None:
    """Track the paper's elbow sine (Experiments 1–2) with OF², the factory PID or another controller; report Eq. (33)/(34).

    --json adds per-joint diagnostics (metrics.diagnostics): Eq. (33)/(34) and RMS error per joint with N,
    the fraction of steps each joint's torque is saturated, each joint's limit cycle (dominant spectral
    peak above a few Hz: frequency, amplitude, share of the error energy), totals without the wrists.

    With --connect, or a router answering at tcp/127.0.0.1:7447 (`of2 up`, docker compose), it uses those
    services (waiting a few seconds for them and naming any that is missing); otherwise it starts sim,
    controller and recorder as separate processes on loopback and stops them after. Its first line says which.
    With --robot ros the trial goes through the Baxter bridge to the robot at --ros-master or, without it,
    to a private roscore and the sim posing as a Baxter on ROS.
    """
    setup_logging()
    # first, before the controller's module loads (most of a second of CPU) and services start
    announce(f"trial tracking: {controller}, {duration:g} s of simulated time, ω = {speed:g} rad/s, "
             f"payload {payload:g} kg")
    timing = ros_cmd.check_timing(robot, timing)
    measured = robot_params_for(robot_params)
    session_kw = ros_cmd.session_options(robot, ros_master, confirm_torque, dry_run, connect, known=measured)
    if robot == ros_cmd.RobotKind.ros:
        measured = None  # what is known of a robot is not applied to it: the bridge's check uses it
    if session_kw:
        spawn = Spawn(session_kw.pop("spawn"))
    try:
        spec = TrialSpec(kind="tracking", controller=controller, gains=gains_for(gains, controller), omega=speed,
                         payload_kg=payload,
                         duration=duration, actuator=actuator.value, speed_ratio=speed_ratio,
                         pid_mode="raw" if raw else "position", timing=timing.value, seed=seed,
                         encoder_noise_std=encoder_noise, command_timeout=command_timeout, health_limit=health_limit,
                         interface=interface.value, state_rate_hz=state_rate, **switches,
                         wrist_stiffness=wrist_stiffness, velocity_guard=velocity_guard.value, robot_params=measured)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    cfg = trial_bus_config(mode, connect, config, namespace)
    result = run_cli_trials([spec], cfg, out, spawn.value, json_out, **session_kw)[0]
    if result.problems:
        raise fail("the trial's data is incomplete or suspect:\n  " + "\n  ".join(result.problems)
                   + f"\nrecording kept at {result.path}")


def run_cli_trials(specs: list, cfg: BusConfig, out: Path, spawn: str, json_out: bool, **session_kw) -> list:
    """Run trials in one session with a progress bar; print table or JSON.

    ``session_kw`` goes to :class:`of2tools.run.trial.Session` (a robot over ROS: ``local_factory``,
    ``start_extra``; of2tools/commands/ros.py)."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise fail(f"cannot create the output folder {out}: {exc.strerror or exc}")
    results = []
    try:
        with Session(cfg, out, spawn=spawn, announce=announce, **session_kw) as session, _progress() as prog:
            for spec in specs:
                task = prog.add_task(spec.name(), total=spec.duration)
                results.append(session.run(spec, progress=lambda t, d, task=task: prog.update(task, completed=t)))
                prog.update(task, completed=spec.duration)
    except OF2Error as exc:
        if json_out:  # a script still gets an object: what failed, and the recording it left
            print_json({"error": str(exc), "path": getattr(exc, "path", None)})
        raise fail(str(exc))
    if json_out:
        print_json(results[0].as_dict() if len(results) == 1 else [r.as_dict() for r in results])
    else:
        console.print(metrics_table(results))
        for r in results:
            note = diagnosis(r.metrics, r.spec)
            if note:
                console.print(f"[yellow]note:[/] {escape(note)}")
        for r in results:
            console.print(f"recording: [bold]{r.path}[/]")
    return results

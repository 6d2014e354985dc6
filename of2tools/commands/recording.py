"""``of2 replay | rerun | recover | view``: working with recordings and live traffic.

* ``replay FILE`` republishes a recording on its original key expressions,
  paced by its simulated timeline.
* ``rerun FILE`` runs the whole trial again from the TrialSpec in the file and
  compares the metrics; ``rerun FILE --controller-only`` re-runs only the trial's
  controller, offline, over the recorded joint states and compares every command.
* ``recover IN OUT`` turns a recording cut short into a finished one.
* ``view`` serves live bus traffic to Foxglove over WebSocket.
"""

from __future__ import annotations

import signal
import threading
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from of2 import wire
from of2.recording import read_trial
from of2.bus import DEFAULT_ROUTER_ENDPOINT, Bus, BusConfig, endpoint_reachable
from of2.errors import OF2Error
from of2tools.commands.options import progress as make_progress  # a bar, or plain lines off a terminal
from of2tools.commands.options import (OUT_HELP, announce, setup_logging, Connect, Json, Listen, Spawn, Mode, ZConfig, bus_config, connected_mode, console, fail,
                       one_recording, print_json, trial_bus_config)
from of2 import analysis
from of2tools.run.trial import Session, TrialSpec

Recording = Annotated[Path, typer.Argument(exists=True, readable=True, callback=one_recording,
                                           help="An MCAP recording written by of2 (or a folder holding just one).")]
TargetNamespace = Annotated[Optional[str], typer.Option(
    "--namespace", envvar="OF2_NAMESPACE",
    help="Namespace to publish under; default: the recording's own, so keys are the original ones.")]


def _client_config(mode: str, connect: list[str] | None, listen: list[str] | None, config: Path | None,
                   namespace: str) -> BusConfig:
    """Bus flags → BusConfig; with no endpoint given, join a router at the default endpoint
    when one answers (as `of2 up` starts), like `of2 trial` finds running services."""
    if not connect and not listen and not config and endpoint_reachable(DEFAULT_ROUTER_ENDPOINT):
        return bus_config(connected_mode(mode, [DEFAULT_ROUTER_ENDPOINT]), [DEFAULT_ROUTER_ENDPOINT], None, None,
                          namespace)
    return bus_config(connected_mode(mode, connect), connect, listen, config, namespace)


def _sim_progress() -> Progress:
    return make_progress(TextColumn("[bold]{task.description}"), BarColumn(),
                    TextColumn("{task.completed:.1f}/{task.total:.1f} s sim"), TimeElapsedColumn(),
                    TimeRemainingColumn(), unit=" s sim")


def _stop_on_signals(stop: threading.Event) -> None:
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())


# ---------------------------------------------------------------------------- replay

def replay_cmd(
    recording: Recording,
    speed: Annotated[float, typer.Option(
        min=0.0, max=1000.0, help="Simulated seconds per wall second: 1 = true speed, 0 = as fast as possible.")] = 1.0,
    loop: Annotated[bool, typer.Option("--loop", help="Start again at the end, until Ctrl-C.")] = False,
    topics: Annotated[Optional[list[str]], typer.Option(
        "--topics", help="Bus channels to replay (repeatable or comma-separated), e.g. baxter/right/joint_states; "
                         "default all five.")] = None,
    record: Annotated[Optional[str], typer.Option(
        "--record", help="Ask the running recorder to record the replay to this file name (e.g. again.mcap).")] = None,
    mode: Mode = "peer", connect: Connect = None, listen: Listen = None, config: ZConfig = None,
    namespace: TargetNamespace = None, json_out: Json = False,
) -> None:
    """Republish a recording on its original key expressions (msgpack, as live), paced by its simulated time.

    The whole file is validated first (MCAP written by of2, known channels, every message valid against
    its schema); a bad file is refused before anything is published.

    Only the bus channels are replayed, not the derived Foxglove viz/ channels.

    Without --connect, a router at tcp/127.0.0.1:7447 (`of2 up`) is used if one answers.
    """
    from of2tools.recordings import replay as rp  # here, not at the top: `of2 --help` stays quick (numba kernels)

    setup_logging()
    try:
        info = rp.inspect(recording)
    except OF2Error as exc:
        raise fail(str(exc))
    if record and loop:
        raise typer.BadParameter("--record and --loop do not go together: a looping replay has no end")
    try:
        suffixes = rp.parse_topics(topics, info.namespace)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    cfg = _client_config(mode, connect, listen, config, namespace or info.namespace)
    stop = threading.Event()
    _stop_on_signals(stop)
    try:
        with Bus(cfg) as bus:
            if record and bus.wait_alive(["recorder"], timeout=5.0):
                raise fail(f"--record needs a running recorder on namespace {bus.namespace!r}; none answers "
                           "(start `of2 up`, or pass --connect)")
            if json_out:
                res = rp.replay(info, bus, speed=speed, loop=loop, topics=suffixes, record=record, stop=stop)
            else:
                with _sim_progress() as prog:
                    task = prog.add_task(f"replay {recording.name}", total=max(info.duration_s, 1e-3))
                    res = rp.replay(info, bus, speed=speed, loop=loop, topics=suffixes, record=record, stop=stop,
                                    progress=lambda t, d: prog.update(task, completed=t))
    except OF2Error as exc:
        raise fail(str(exc))
    out = {"path": str(recording), "namespace": cfg.namespace, "speed": speed, **res.as_dict()}
    if json_out:
        print_json(out)
        return
    if not res.subscribers:
        console.print(f"[yellow]warning:[/] nothing subscribed to namespace {cfg.namespace!r} "
                      f"({cfg.mode}{', ' + ', '.join(cfg.connect) if cfg.connect else ', no endpoint'}); "
                      "the messages went nowhere. Start `of2 up` or pass --connect.")
    rate = out["rate_msg_per_s"] or 0.0
    console.print(f"replayed {res.messages} messages ({', '.join(f'{k}: {v}' for k, v in res.published.items())}) "
                  f"on {cfg.namespace!r} in {res.wall_s:.2f} s: {rate:,.0f} msg/s, "
                  f"{(out['speed_achieved'] or 0):.2f}× simulated time" + (" (stopped)" if res.stopped else ""))
    if res.recorded:
        console.print(f"recorded: [bold]{res.recorded.get('path')}[/]")


# ---------------------------------------------------------------------------- rerun

def _rerun_controller(recording: Path, info, json_out: bool) -> None:
    """``of2 rerun FILE --controller-only``: the offline re-run of the trial's controller."""
    from of2tools.recordings.rerun import rerun_controller  # as in rerun_cmd: the law kernels load on use

    try:
        with make_progress(TextColumn("[bold]{task.description}"), BarColumn(), TimeElapsedColumn(),
                           unit=" states") as prog:
            task = prog.add_task(f"re-run {recording.name}", total=None)
            res = rerun_controller(info, progress=lambda done, total: prog.update(task, completed=done, total=total))
    except OF2Error as exc:
        raise fail(str(exc))
    if json_out:
        print_json({"path": str(recording), **res.as_dict()})
    else:
        console.print(f"{res.controller} re-run over {res.steps} recorded joint states "
                      f"(control period {res.control_dt * 1e3:g} ms): "
                      f"{res.compared - res.mismatched}/{res.compared} commands identical, "
                      f"max |Δ| = {res.max_abs_diff:.3g} {res.unit}"
                      + (f", {res.missing_commands} state(s) without a command" if res.missing_commands else ""))
    if not res.exact:
        raise fail(f"the re-run does not reproduce the recorded commands ({res.mismatched} of {res.compared} "
                   f"differ, first at seq {res.first_mismatch_seq}, max |Δ| {res.max_abs_diff:.3g} {res.unit})")


def rerun_cmd(
    recording: Recording,
    out: Annotated[Path, typer.Option(file_okay=False, help=OUT_HELP)] = Path("runs"),
    spawn: Annotated[Spawn, typer.Option(help="auto: use running services if found, else start our own; always; never.")] = Spawn.auto,
    mode: Mode = "peer", connect: Connect = None, config: ZConfig = None,
    namespace: Annotated[str, typer.Option("--namespace", envvar="OF2_NAMESPACE",
                                           help="Namespace of the services that run the trial again.")] = wire.DEFAULT_NAMESPACE,
    controller_only: Annotated[bool, typer.Option(
        "--controller-only", help="Re-run only the trial's controller, offline (no services): answer the recorded "
                                  "joint states again and compare every recorded command bit for bit.")] = False,
    json_out: Json = False,
) -> None:
    """Run a recorded trial again from the TrialSpec in its metadata and compare Eq. (33)/(34) metrics.

    A lockstep trial is deterministic: its metrics must be identical (exit 1 otherwise).

    A realtime trial's metrics differ by scheduling; the differences are reported.

    With --controller-only nothing runs but the controller: the recorded joint states are answered again
    by the trial's controller plug-in (its gains, trajectory and control period from the file) and every
    command must equal the recorded one bit for bit (exit 1 otherwise).
    """
    from of2tools.recordings import replay as rp  # here, not at the top: `of2 --help` stays quick (numba kernels)

    setup_logging()
    try:
        info = rp.inspect(recording)
    except OF2Error as exc:
        raise fail(str(exc))
    if controller_only:
        _rerun_controller(recording, info, json_out)
        return
    try:
        spec_d = info.trial.get("spec")
        if not isinstance(spec_d, dict):
            raise fail(f"{recording}: its metadata has no trial spec ('of2.trial' → spec); it cannot be re-run")
        try:
            spec = TrialSpec.from_dict(spec_d)
        except (TypeError, ValueError) as exc:
            raise fail(f"{recording}: the stored trial spec is not valid here: {exc}")
        old = analysis.tracking_metrics(read_trial(recording))
        out.mkdir(parents=True, exist_ok=True)
        cfg = trial_bus_config(mode, connect, config, namespace)
        with Session(cfg, out, spawn=spawn.value, announce=announce) as session, _sim_progress() as prog:
            task = prog.add_task(f"rerun {spec.name()}", total=spec.duration)
            new = session.run(spec, progress=lambda t, d: prog.update(task, completed=t))
    except OF2Error as exc:
        raise fail(str(exc))
    diffs = {k: {"old": old[k], "new": new.metrics.get(k)} for k in old if old[k] != new.metrics.get(k)}
    identical = not diffs
    result = {"path": str(recording), "new_path": str(new.path), "timing": spec.timing, "identical": identical,
              "differences": diffs, "old": old, "new": new.metrics, "problems": new.problems}
    if json_out:
        print_json(result)
    elif identical:
        console.print(f"[green]identical[/] metrics: Σ‖eᵢ‖₂ = {old['error_norm']:.6g} rad, "
                      f"Σ|avg τᵢ| = {old['torque_controller']:.6g} N·m (controller), {old['samples']} samples")
        console.print(f"new recording: [bold]{new.path}[/]")
    else:
        console.print(f"metrics differ in {len(diffs)} field(s): {', '.join(diffs)}")
        console.print(f"new recording: [bold]{new.path}[/]")
    if new.problems:
        raise fail("the re-run's data is incomplete or suspect:\n  " + "\n  ".join(new.problems))
    if not identical and spec.timing == "lockstep":
        raise fail("a lockstep trial should reproduce its metrics exactly; see the differences above")


# ---------------------------------------------------------------------------- recover

def recover_cmd(
    src: Annotated[Path, typer.Argument(exists=True, readable=True, callback=one_recording,
                                        help="The damaged recording (e.g. the recorder was killed), or a folder "
                                             "holding just that one.")],
    dst: Annotated[Path, typer.Argument(dir_okay=False, help="Where to write the recovered, indexed recording.")],
    force: Annotated[bool, typer.Option("--force", help="Overwrite DST if it exists.")] = False,
    json_out: Json = False,
) -> None:
    """Turn a recording cut short (recorder killed) into a complete, indexed MCAP.

    Keeps every message of every complete chunk, with schemas, channels and metadata, and says how many.
    """
    # here, not at the top: `of2 --help` and the other commands stay quick
    from of2tools.recordings.recover import recover_file

    try:
        rep = recover_file(src, dst, overwrite=force)
    except OF2Error as exc:
        raise fail(str(exc))
    if json_out:
        print_json({"path": str(dst), **rep.as_dict()})
        return
    span = ""
    if rep.first_log_time is not None and rep.last_log_time is not None:
        span = f", {(rep.last_log_time - rep.first_log_time) / 1e9:.3f} s of recording"
    state = "was complete" if rep.complete else f"was cut short ({rep.stopped})"
    console.print(f"{src} {state}")
    console.print(f"kept [bold]{rep.kept_messages}[/] messages in {rep.chunks} chunk(s){span} → [bold]{dst}[/]")
    for topic, n in sorted(rep.channels.items()):
        console.print(f"  {topic}: {n}")


# ---------------------------------------------------------------------------- view

def view_cmd(
    port: Annotated[int, typer.Option(min=0, max=65535, envvar="OF2_VIEW_PORT",
                                      help="TCP port of the Foxglove WebSocket server (0 = any free port).")] = 8765,
    host: Annotated[str, typer.Option(envvar="OF2_VIEW_HOST",
                                      help="Interface to bind; 127.0.0.1 keeps it on this machine.")] = "127.0.0.1",
    rate: Annotated[float, typer.Option(min=1.0, max=1000.0,
                                        help="3D transforms and joint states per simulated second (Hz).")] = 50.0,
    mode: Mode = "peer", connect: Connect = None, listen: Listen = None, config: ZConfig = None,
    namespace: Annotated[str, typer.Option("--namespace", envvar="OF2_NAMESPACE",
                                           help="Namespace whose traffic is served.")] = wire.DEFAULT_NAMESPACE,
) -> None:
    """Serve live bus traffic to Foxglove (WebSocket, foxglove-sdk) until Ctrl-C.

    In Foxglove: Open connection → Foxglove WebSocket → ws://127.0.0.1:8765, while a trial runs.

    The channels are those of a recording: the bus channels plus viz/ transforms, scene, joint states, log.

    Without --connect, a router at tcp/127.0.0.1:7447 (`of2 up`) is used if one answers.
    """
    # here, not at the top: `of2 --help` and the other commands stay quick
    from of2tools.recordings.live import LiveView

    setup_logging()
    cfg = _client_config(mode, connect, listen, config, namespace)
    stop = threading.Event()
    _stop_on_signals(stop)
    try:
        with Bus(cfg, source="view") as bus, LiveView(bus, host=host, port=port, rate_hz=rate) as view:
            console.print(f"[green]of2 view[/]: ws://{host}:{view.port} serving namespace {cfg.namespace!r} "
                          f"({len(view.topics)} channels; bus {cfg.mode}"
                          f"{' → ' + ', '.join(cfg.connect) if cfg.connect else ''}). Ctrl-C stops.")
            try:
                while not stop.wait(1.0):
                    pass
            except KeyboardInterrupt:
                pass
            console.print(f"stopped; {dict(view.counters)}")
    except RuntimeError as exc:
        raise fail(str(exc))
    except OF2Error as exc:
        raise fail(str(exc))


def register(app: typer.Typer) -> None:
    """Add replay, rerun, recover and view to the ``of2`` app."""
    app.command("replay")(replay_cmd)
    app.command("rerun")(rerun_cmd)
    app.command("recover")(recover_cmd)
    app.command("view")(view_cmd)

"""The ``of2`` command line: run services, trials, analyses.

Every command has ``--help``. Commands that talk to services accept the same
Zenoh flags (``--connect``, ``--listen``, ``--mode``, ``--config``,
``--namespace``; also as OF2_* environment variables, handy in compose).
"""

from __future__ import annotations

import os
import signal
import subprocess
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Annotated, Optional

import typer

import of2
from of2 import wire
from of2.bus import DEFAULT_ROUTER_ENDPOINT, Bus, endpoint_reachable
from of2.errors import OF2Error, ServiceUnavailable
from of2.service import setup_logging

from of2 import health
from of2tools.deploy.local import available_services, service_args, service_command
from of2tools.commands.options import DEFAULT_NS, Connect, Json, Listen, Mode, Namespace, ZConfig, bus_config, console, fail, print_json
from of2tools.deploy.router import run_router
from of2tools.commands import ros as ros_cmd  # the Baxter over ROS 1: serve sim --ros, of2 bridge
from of2tools.commands.ros import RosMaster

app = typer.Typer(
    name="of2",
    help="OF² tracking control of a simulated Baxter arm, as Zenoh services with MCAP recording.\n\n"
         "Quick start: `of2 trial tracking` runs a 20 s OF² trial (starting its own services on loopback) "
         "and prints Eq. (33)/(34) metrics and the MCAP path.",
    # add_completion: typer's own `--install-completion` / `--show-completion` (bash, zsh, fish, PowerShell)
    no_args_is_help=True, add_completion=True, pretty_exceptions_enable=False)


def _print_version(value: bool) -> None:
    if value:
        typer.echo(f"of2 {of2.__version__}")
        raise typer.Exit()


@app.callback()
def _root(version: Annotated[bool, typer.Option("--version", callback=_print_version, is_eager=True,
                                                help="Print the version of of2 and exit.")] = False) -> None:
    pass


def _service_name(value: str) -> str:
    names = available_services()
    if value not in names:
        raise typer.BadParameter(f"{value!r} is not a service here; choose one of {', '.join(names)}")
    return value


ServiceArg = Annotated[str, typer.Argument(help="Which service to run (a package under services/: sim, controller, "
                                                "recorder, ...).", callback=_service_name)]


LogLevel = Annotated[str, typer.Option("--log-level", envvar="OF2_LOG_LEVEL", help="debug, info, warning or error.")]


@app.command()
def serve(
    service: ServiceArg,
    mode: Mode = "peer", connect: Connect = None, listen: Listen = None, config: ZConfig = None,
    namespace: Namespace = DEFAULT_NS,
    out: Annotated[Optional[Path], typer.Option("--out", file_okay=False,
                                                help="Recorder only: folder the MCAP files go to "
                                                     "(default runs, or $OF2_OUT).")] = None,
    log_level: LogLevel = "info",
    ros: Annotated[bool, typer.Option("--ros", help="sim only: pose as a Baxter on ROS 1 (the Baxter SDK's topics, "
                                                    "no Zenoh); see docs/real-robot.md.")] = False,
    ros_master: RosMaster = None,
) -> None:
    """Run one service in the foreground until Ctrl-C / SIGTERM: the same as `python -m services.NAME`.

    This process becomes the service (exec), so signals and exit codes are the service's own.
    `of2 serve sim --ros` is `python -m services.sim.ros_baxter`; `of2 serve baxter_bridge` the bridge.
    """
    if ros or ros_master:
        argv = ros_cmd.ros_sim_command(service, ros_master, log_level)
        os.execv(argv[0], argv)
    cfg = bus_config(mode, connect, listen, config, namespace)
    argv = service_command(service, cfg, (["--out", str(out)] if out is not None else []) + ["--log-level", log_level])
    os.execv(argv[0], argv)


@app.command()
def router(
    listen: Listen = None, config: ZConfig = None, log_level: LogLevel = "info",
) -> None:
    """Run a Zenoh router (default tcp/127.0.0.1:7447) until Ctrl-C: for deployments across processes or machines."""
    setup_logging(log_level)
    cfg = bus_config("router", None, listen or ([DEFAULT_ROUTER_ENDPOINT] if not config else None), config, DEFAULT_NS)
    try:
        run_router(cfg)
    except OF2Error as exc:
        raise fail(str(exc))


@app.command()
def up(
    listen: Annotated[str, typer.Option("--listen", "-l", help="Where the local router listens.")] = DEFAULT_ROUTER_ENDPOINT,
    namespace: Namespace = DEFAULT_NS,
    out: Annotated[Path, typer.Option("--out", file_okay=False, help=(
        "The recorder's folder. A trial run with another --out finds its file moved there."))] = Path("runs"),
    config: ZConfig = None,
) -> None:
    """Run a local Zenoh router and the three services in the foreground until Ctrl-C.

    Then `of2 trial …` in another terminal uses them (it finds them at the router's endpoint).
    """
    setup_logging("info")
    stop = threading.Event()
    procs: list[subprocess.Popen] = []
    router_thread = None
    if endpoint_reachable(listen):
        console.print(f"a router already answers at {listen}: using it")
    else:
        ready = threading.Event()
        rcfg = bus_config("router", None, [listen], None, namespace)
        router_thread = threading.Thread(target=run_router, args=(rcfg, ready, stop), daemon=True)
        router_thread.start()
        if not ready.wait(10):
            raise fail(f"the router did not start on {listen}")
    svc_cfg = bus_config("client", [listen], None, config, namespace)
    for name in wire.SERVICES:
        procs.append(subprocess.Popen(service_command(name, svc_cfg, service_args(out).get(name, ()))))
    console.print(f"[green]of2 up[/]: router {listen}, services {', '.join(wire.SERVICES)}; recordings in {out}. "
                  "Ctrl-C stops everything.")
    # Both signals set the stop flag explicitly: a process started with SIGINT ignored (a
    # background job of a script, `of2 up &`) has no KeyboardInterrupt, and used to run on
    # after `kill -INT` with its services.
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        while not stop.is_set():
            for p in procs:
                if p.poll() is not None:
                    console.print(f"[red]a service exited with code {p.returncode}[/]")
                    stop.set()
            stop.wait(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        stop.set()
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        if router_thread is not None:
            router_thread.join(5)


@app.command()
def status(
    mode: Mode = "client", connect: Connect = None, config: ZConfig = None, namespace: Namespace = DEFAULT_NS,
    service: Annotated[Optional[str], typer.Option(
        "--service", help="Exit 0 only when this service's liveliness token is up (for health checks).")] = None,
    timeout: Annotated[float, typer.Option(min=0.1, max=60, help="Seconds to wait for answers.")] = 2.0,
    json_out: Json = False,
) -> None:
    """Show which services are alive on the bus (liveliness tokens) and whether each one answers.

    A service is healthy when its token is up AND it answers a status request within
    1 s: a process that is stopped or deadlocked keeps its token but stops answering
    ("alive, NOT answering"). With --service, exits 0 only when that service is healthy.
    """
    cfg = bus_config(mode, connect or [DEFAULT_ROUTER_ENDPOINT], None, config, namespace)
    ep = cfg.connect[0]
    if not endpoint_reachable(ep):
        if json_out:
            print_json({"reachable": False, "endpoint": ep, "alive": []})
        raise fail(f"nothing answers at {ep}; start `of2 up` or `docker compose up`, or pass --connect")
    try:
        with Bus(cfg) as bus:
            alive = sorted(bus.alive(timeout=timeout))
            with ThreadPoolExecutor(max_workers=max(1, len(alive))) as pool:
                answers = dict(zip(alive, pool.map(
                    lambda n: health.probe(bus, n, min(timeout, health.HEALTH_DEADLINE_S)), alive)))
    except ServiceUnavailable as exc:
        raise fail(str(exc))
    healthy = sorted(n for n, h in answers.items() if h.answered)
    if json_out:
        print_json({"reachable": True, "endpoint": ep, "alive": alive, "healthy": healthy,
                    "answers": {n: h.as_dict() for n, h in answers.items()}})
    else:
        for name in sorted(set(wire.SERVICES) | set(alive)):
            h = answers.get(name)
            if h is None:
                state = "[red]absent[/]"
            elif h.answered:
                state = f"[green]alive[/], answers in {h.rtt_ms:.0f} ms"
            else:
                state = (f"[red]alive, NOT answering[/] within {health.HEALTH_DEADLINE_S:g} s "
                         "(stopped, deadlocked or overloaded?)")
            console.print(f"{name:>10}: {state}")
    if service is not None and service not in healthy:
        raise typer.Exit(1)


from of2tools.commands.trial import trial_app  # noqa: E402  (trial tracking; paper adds pick-place and disturbance)
app.add_typer(trial_app, name="trial")
from of2tools.commands import recording as _recording  # noqa: E402  (replay, rerun, recover, view)
_recording.register(app)
from of2tools.commands import safety as _safety  # noqa: E402  (estop)
_safety.register(app)
from of2tools.commands import paper as _paper  # noqa: E402  (teach, trial pick-place/disturbance, compare, gains, paper)
_paper.register(app)
from of2tools.commands import bench as _bench  # noqa: E402  (bench)
_bench.register(app)
from of2tools.commands import sweep as _sweep  # noqa: E402  (sweep, calibrate)
_sweep.register(app)
from of2tools.commands import controllers as _controllers  # noqa: E402  (controllers)
_controllers.register(app)
from of2tools.commands import data as _data  # noqa: E402  (export, plot)
_data.register(app)
ros_cmd.register(app)  # bridge
from of2tools.commands import secure as _secure  # noqa: E402  (secure init)
_secure.register(app)
from of2tools.commands import helptext  # noqa: E402  (after every command: their help and usage errors)
helptext.apply(app)


def main() -> None:
    app()


if __name__ == "__main__":
    main()

"""``of2 estop``: the emergency stop, from any terminal that reaches the bus.

The sim holds the arm's current angles in position mode from its next step on,
whatever the controller sends, until released (``of2 estop --release``) or reset
for a new trial. See docs/safety.md.
"""

from __future__ import annotations

from typing import Annotated

import typer

from of2.bus import DEFAULT_ROUTER_ENDPOINT, Bus, BusConfig, endpoint_reachable
from of2.errors import ControlError, ServiceUnavailable
from of2tools.commands.options import DEFAULT_NS, Connect, Json, Mode, Namespace, ZConfig, bus_config, console, fail, print_json


def _target(mode: str, connect: list[str] | None, config, namespace: str) -> BusConfig:
    """The running services: --connect / --config, else a router at the default endpoint."""
    if not connect and not config:
        connect = [DEFAULT_ROUTER_ENDPOINT]
    if connect and mode == "peer":
        mode = "client"
    return bus_config(mode, connect, None, config, namespace)


def estop_cmd(
    release: Annotated[bool, typer.Option("--release", help="Release the e-stop: the next command that answers "
                                                            "the sim's state moves the arm again.")] = False,
    timeout: Annotated[float, typer.Option(min=0.1, max=60.0, help="Seconds to wait for the sim's answer.")] = 3.0,
    mode: Mode = "client", connect: Connect = None, config: ZConfig = None, namespace: Namespace = DEFAULT_NS,
    json_out: Json = False,
) -> None:
    """Emergency stop: the sim holds the arm's current angles in position mode at once.

    Exits 0 only when the sim confirmed it. Targets running services (a router at tcp/127.0.0.1:7447, or --connect / --config); a trial started by `of2 trial` with its own services is stopped with Ctrl-C instead.
    """
    cfg = _target(mode, connect, config, namespace)
    down = [ep for ep in cfg.connect if not endpoint_reachable(ep)]
    if down and len(down) == len(cfg.connect):
        raise fail(f"the e-stop was NOT confirmed: nothing answers at {', '.join(down)}")
    try:
        with Bus(cfg) as bus:
            reply = bus.request("sim", "estop", {"release": release}, timeout=timeout)
    except ServiceUnavailable as exc:
        raise fail(f"the e-stop was NOT confirmed: {exc}")
    except ControlError as exc:
        raise fail(f"the sim refused the e-stop request: {exc}")
    if json_out:
        print_json(reply)
    elif release:
        console.print("[yellow]e-stop released[/]: the sim leaves its hold at the next matching command")
    else:
        where = f" (trial {reply['trial_id']}, t = {reply['t']:.3f} s)" if reply.get("running") else " (no trial running)"
        console.print(f"[bold red]E-STOP engaged[/]{where}: the arm holds its angles. "
                      "`of2 estop --release` or a reset clears it.")


def register(app: typer.Typer) -> None:
    """Add ``estop`` to the ``of2`` app."""
    app.command("estop")(estop_cmd)

"""``of2 controllers``: the registered controllers, what each reads and needs, its parameters."""

from __future__ import annotations

from typing import Annotated, Optional

import typer
from rich.table import Table

from of2 import controllers

from of2tools.commands.options import Json, console, fail, print_json


def _param_text(p: controllers.Param) -> str:
    d = list(p.default) if isinstance(p.default, tuple) else p.default
    if isinstance(d, list):
        d = "[" + ", ".join(f"{v:g}" for v in d) + "]"
    elif isinstance(d, float):
        d = f"{d:g}"
    return f"{p.name}={d}" + (f" {p.unit}" if p.unit else "")


def controllers_cmd(
    name: Annotated[Optional[str], typer.Argument(help="Show one controller's parameters in full.")] = None,
    json_out: Json = False,
) -> None:
    """List the controllers `--controller NAME` accepts: built-in and installed plug-ins alike.

    For each: what it commands (torque or position), what it reads (joint positions only, or also a
    velocity estimated from them; never the JointState's velocity), whether it needs the nominal dynamics
    model, its parameters with their defaults (set them with `--gains FILE`), and the package it comes from.
    Plug-ins register under the Python entry-point group `of2.controllers` (docs/controllers.md).
    """
    try:
        infos = [controllers.describe(name)] if name else controllers.available()
    except controllers.UnknownController as exc:  # a name on the command line: a usage error
        raise fail(str(exc), code=2)
    if json_out:
        print_json([i.as_dict() for i in infos])
        return
    t = Table(title="Controllers (entry-point group of2.controllers)", title_justify="left")
    for col in ("name", "commands", "reads", "needs model", "parameters (defaults)", "from"):
        t.add_column(col, overflow="fold")
    for i in infos:
        if i.error:
            t.add_row(i.name, "-", f"[red]does not load: {i.error}[/]", "-", "-", i.distribution)
            continue
        cls = controllers.load(i.name)
        short = "positions + velocity estimated from them" if i.reads_velocity else "positions only"
        if i.commands == "position":
            short = f"{short}; sends setpoints, the robot's PID closes the loop"
        reads = (getattr(cls, "READS", None) or short) if name else short
        t.add_row(i.name, i.commands, reads, "yes (nominal MJCF)" if i.needs_model else "no",
                  "\n".join(_param_text(p) for p in i.params) if name else
                  ", ".join(p.name for p in i.params) or "-", i.distribution)
    console.print(t)
    if name:
        for p in infos[0].params:
            console.print(f"  [bold]{p.name}[/]: {p.doc}")


def register(app: typer.Typer) -> None:
    app.command("controllers")(controllers_cmd)

"""CLI options shared by every command that touches the bus (one helper, as
zenoh-python's examples do), and output helpers."""

from __future__ import annotations

import functools
import inspect
import json
import logging
import sys
import time
from enum import Enum
from pathlib import Path
from typing import Annotated, Any, Callable, Optional

import numpy as np
import typer
import zenoh
from rich import box
from rich.console import Console
from rich.markup import escape
from rich.progress import Progress, ProgressColumn, TaskID
from rich.table import Table

from of2 import controllers, recording, vocab, wire
from of2.bus import BusConfig, zenoh_message
from of2.errors import RecordingError

from of2tools.run import gains_file, robot_params

console = Console(stderr=True, soft_wrap=True)  # no hard wraps in messages; human output on stderr, so --json stdout stays machine-readable

# Help panels (typer's rich_help_panel): a command's own options stay under "Options".
BUS_PANEL = "Services and bus"
OUTPUT_PANEL = "Output"
TWIN_PANEL = "Twin and robot interface"
ROS_PANEL = "Real robot (ROS 1)"

Mode = Annotated[str, typer.Option("--mode", envvar="OF2_MODE", rich_help_panel=BUS_PANEL,
                                   help="Zenoh mode of this process: peer or client (router only for `of2 router`).")]
Connect = Annotated[Optional[list[str]], typer.Option(
    "--connect", "-e", envvar="OF2_CONNECT", rich_help_panel=BUS_PANEL,
    help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable). With it, running services are used.")]
Listen = Annotated[Optional[list[str]], typer.Option(
    "--listen", "-l", envvar="OF2_LISTEN", rich_help_panel=BUS_PANEL, help="Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable).")]
ZConfig = Annotated[Optional[Path], typer.Option(
    "--config", envvar="OF2_ZENOH_CONFIG", exists=True, dir_okay=False, readable=True, rich_help_panel=BUS_PANEL,
    help="Zenoh JSON5 configuration file (e.g. deploy/secure/client-operator.json5); the flags above apply on top.")]
Namespace = Annotated[str, typer.Option("--namespace", envvar="OF2_NAMESPACE", rich_help_panel=BUS_PANEL,
                                        help="Key-expression prefix shared by every service of one robot.")]
Json = Annotated[bool, typer.Option("--json", rich_help_panel=OUTPUT_PANEL, help="Print one JSON object on stdout instead of tables.")]


RecordingPaths = Annotated[list[Path], typer.Argument(
    exists=True, readable=True, help="MCAP recordings written by of2, or folders of them (every *.mcap under a folder).")]


FOLDER_COMMANDS = "`of2 compare`, `of2 export` and `of2 plot`"  # the commands that take folders of recordings


def one_recording(ctx: typer.Context, param: typer.CallbackParam, value: Path | None) -> Path | None:
    """Callback of a command that takes one recording (replay, rerun, recover, pick-place --demo).

    A file passes as it is. A folder that holds exactly one ``*.mcap`` (sub-folders included)
    stands for it, said on stderr; any other folder is refused (exit 2) with what it holds,
    the command line to run instead, and the commands that do take folders.
    """
    if value is None or not value.is_dir():
        return value
    try:
        found = recording.find_recordings(value)
    except RecordingError:
        found = []
    cmd = ctx.command_path
    flag = "" if param.param_type_name == "argument" else f"{param.opts[0]} "
    if len(found) == 1:
        console.print(f"{value} is a folder holding one recording: using {found[0]}")
        return found[0]
    if not found:
        raise typer.BadParameter(f"{value} is a folder with no {recording.SUFFIX} recordings in it; "
                                 f"`{cmd}` takes one recording file")
    shown = ", ".join(str(f) for f in found[:3]) + (f" and {len(found) - 3} more" if len(found) > 3 else "")
    raise typer.BadParameter(f"{value} is a folder of {len(found)} recordings ({shown}); `{cmd}` takes one file, "
                             f"e.g. `{cmd} {flag}{found[0]}`; {FOLDER_COMMANDS} take folders")


def recording_files(paths: list[Path]) -> list[Path]:
    """Files and folders from the command line → the recordings (:func:`of2.recording.find_recordings`);
    a folder without recordings is refused with exit code 2 (bad usage), naming it."""
    try:
        return recording.find_recordings(paths)
    except RecordingError as exc:
        raise typer.BadParameter(str(exc)) from None


OUT_HELP = ("Folder the MCAP file ends up in (created if needed). Beside running services (`of2 up`, --connect) "
            "their recorder writes into its own folder and the file is moved here; a recorder in a container "
            "needs this folder bind-mounted as its own (docker-compose.yml). Service logs go here too when "
            "the command starts its own services.")


# Off a terminal (a CI log, a notebook's pipe) rich draws no bar: a plain line this often instead.
PLAIN_PROGRESS_EVERY_S = 5.0


def progress(*columns: str | ProgressColumn, transient: bool = True, unit: str = "") -> Progress:
    """The progress display of a command: rich's bar on a terminal; elsewhere
    :class:`PlainProgress`'s lines (``unit`` follows the counts there, e.g. " s sim")."""
    if console.is_terminal:
        return Progress(*columns, console=console, transient=transient)
    return PlainProgress(unit=unit)


class PlainProgress(Progress):
    """rich's Progress without a live display: a plain line per task on stderr when it is
    added, every :data:`PLAIN_PROGRESS_EVERY_S` as it advances, and once when it finishes."""

    def __init__(self, unit: str = ""):
        super().__init__(console=console, disable=True)
        self.unit = unit
        self._said: dict[TaskID, tuple[float, bool]] = {}  # task → (when last said, said finished)

    def add_task(self, description: str, *args: Any, **kwargs: Any) -> TaskID:
        task_id = super().add_task(description, *args, **kwargs)
        self._say(task_id, force=True)
        return task_id

    def update(self, task_id: TaskID, *args: Any, **kwargs: Any) -> None:
        super().update(task_id, *args, **kwargs)
        self._say(task_id)

    def advance(self, task_id: TaskID, advance: float = 1) -> None:
        super().advance(task_id, advance)
        self._say(task_id)

    def _say(self, task_id: TaskID, force: bool = False) -> None:
        task = next((t for t in self.tasks if t.id == task_id), None)
        if task is None:
            return
        now = time.monotonic()
        finished = task.total is not None and task.completed >= task.total
        last, said_finished = self._said.get(task_id, (None, False))
        due = last is None or now - last >= PLAIN_PROGRESS_EVERY_S or (finished and not said_finished)
        if not (force or due) or (said_finished and not force):
            return
        self._said[task_id] = (now, finished)
        count = (f"{task.completed:g}/{task.total:g}{self.unit} ({100 * task.completed / task.total:.0f} %)"
                 if task.total else f"{task.completed:g}{self.unit}")
        extra = "".join(f", {v}" for v in task.fields.values() if v not in (None, ""))
        console.print(f"{task.description}: {count}{extra}, {task.elapsed or 0.0:.0f} s elapsed",
                      markup=False, highlight=False)


class CliLogFormat(logging.Formatter):
    """A log line as the CLI's own lines read: ``warning: <message>``, no logger name."""

    def format(self, record: logging.LogRecord) -> str:
        return f"{record.levelname.lower()}: {record.getMessage()}"


def setup_logging() -> None:
    """The CLI's logging: warnings and worse on stderr, in our words (``warning: …``)."""
    if not logging.root.handlers:
        handler = logging.StreamHandler()
        handler.setFormatter(CliLogFormat())
        logging.root.addHandler(handler)
    logging.root.setLevel(logging.WARNING)


def announce(text: str) -> None:
    """A line of plain text on stderr (what a command is about to use or do)."""
    console.print(text, markup=False, highlight=False)


Strict = Annotated[bool, typer.Option(
    "--strict", help="Stop at the first file that is not a readable recording (default: skip it, name it, go on).")]


def print_skipped(skipped: list[dict]) -> None:
    """Name each file a command over many recordings left out, and why."""
    for s in skipped:
        console.print(f"[yellow]skipped[/] {s['reason']}", highlight=False)


def compact_table(title: str, **kw: Any) -> Table:
    """A table for 80-column terminals: a rule under the header, no side borders, no edge
    padding, adjacent paddings collapsed (the trial table fits in 69 columns this way; in
    rich's default box it cut "controller" to "contro…" at 80). Give text columns
    ``overflow="fold"`` or ``no_wrap=True`` so that rich wraps rather than cuts to "…"."""
    return Table(title=title, box=box.SIMPLE_HEAD, show_edge=False, pad_edge=False, collapse_padding=True, **kw)


def bus_config(mode: str, connect: list[str] | None, listen: list[str] | None, config: Path | None,
               namespace: str) -> BusConfig:
    """BusConfig from CLI flags; bad values become a usage error naming the flag.

    With ``--config``, a file that says ``mode: "client"`` (the secure profile's client
    files) is not overridden by the default ``peer``: the file's mode is used unless
    ``--mode`` asks for client or router explicitly.
    """
    if config is not None:
        try:
            file_mode = json.loads(zenoh.Config.from_file(str(config)).get_json("mode"))
        except (zenoh.ZError, ValueError) as exc:
            raise typer.BadParameter(f"{config} is not a readable Zenoh configuration: {zenoh_message(exc)}",
                                     param_hint="--config") from None
        if mode == "peer" and file_mode in ("client", "router"):
            mode = file_mode
    try:
        return BusConfig(mode=mode, connect=tuple(connect or ()), listen=tuple(listen or ()),
                         config_file=config, namespace=namespace)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None


def connected_mode(mode: str, connect: list[str] | None) -> str:
    """The connect rule, in one place: with ``--connect``, the default ``peer`` becomes
    ``client`` (the command joins running services behind a router)."""
    return "client" if connect and mode == "peer" else mode


def trial_bus_config(mode: str, connect: list[str] | None, config: Path | None, namespace: str) -> BusConfig:
    """BusConfig of a command that runs trials (the connect rule applied)."""
    return bus_config(connected_mode(mode, connect), connect, None, config, namespace)


def print_json(obj: Any) -> None:
    sys.stdout.write(json.dumps(obj, indent=2, default=_default) + "\n")


def _default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")


def fail(message: str, code: int = 1) -> "typer.Exit":
    """Print an error that says what to do, and return the Exit to raise."""
    console.print(f"[bold red]error:[/] {escape(message)}")  # a message is text: "[NAME]" is not markup
    return typer.Exit(code)



# The CLI's choice enums, derived from the contract's vocabulary (of2/vocab.py).
Controller = vocab.CONTROLLER.enum
Actuator = vocab.ACTUATOR.enum
Timing = vocab.TIMING.enum
Spawn = vocab.SPAWN.enum
Interface = vocab.INTERFACE.enum
VelocityGuard = vocab.VELOCITY_GUARD.enum


def _check_controller(name: str | None) -> str | None:
    if name is None:
        return None
    if name not in controllers.names():
        raise typer.BadParameter(f"no controller named {name!r}; registered: {', '.join(controllers.names())} "
                                 "(`of2 controllers` lists them with what each reads and needs)")
    return name


ControllerName = Annotated[str, typer.Option(
    "--controller", callback=_check_controller, envvar="OF2_CONTROLLER",
    help="Which controller: of2 (the paper's law), pid (the factory position controller), a baseline "
         "(pd-gravity, computed-torque, rise, nn) or any installed plug-in; `of2 controllers` lists them.")]
GainsFile = Annotated[Optional[Path], typer.Option(
    "--gains", exists=True, dir_okay=False, readable=True,
    help="TOML (or .json) file with the controller's parameters: a flat map, or a [NAME] table per "
         "controller; validated, and stored in the recording's metadata. `of2 controllers` lists the parameters.")]


def gains_for(path: Path | None, controller: str) -> dict | None:
    """The parameters of ``controller`` from ``--gains FILE`` (None without a file); refusals name the flag."""
    if path is None:
        return None
    try:
        return gains_file.for_controller(gains_file.read(path), controller, path)
    except gains_file.GainsFileError as exc:
        raise typer.BadParameter(str(exc), param_hint="--gains") from None


def range_option(rng: vocab.Range, *flags: str, **extra: Any) -> Any:
    """A typer Option whose bounds and help come from a vocabulary range."""
    return typer.Option(*flags, min=rng.lo, max=rng.hi, help=rng.help, **extra)


def term_option(term: vocab.Term, panel: str) -> Any:
    """The typer annotation of a term's option (:func:`of2.vocab.option_name`) in the help panel
    ``panel``: a Range's bounds (typer refuses a value outside them, exit 2), a Choice's enum
    (``[a|b]``), a Flag as ``--name`` when it is off by default and ``--name/--no-name`` when on."""
    flag = vocab.option_name(term)
    if isinstance(term, vocab.Range):
        return Annotated[vocab.value_type(term), range_option(term, flag, rich_help_panel=panel)]
    if isinstance(term, vocab.Choice):
        return Annotated[term.enum, typer.Option(flag, rich_help_panel=panel, help=term.help)]
    decls = f"{flag}/--no-{flag[2:]}" if term.default else flag
    return Annotated[bool, typer.Option(decls, rich_help_panel=panel, help=term.help)]


def switch_options(switches: dict[str, vocab.Term], panel: str = TWIN_PANEL) -> Callable[[Callable], Callable]:
    """Decorator of a typer command (under ``@app.command``): one option per term of
    ``switches`` (field name → term, e.g. :data:`of2tools.run.trial.SIM_SWITCHES`), named,
    defaulted, bounded and explained by the term (:func:`term_option`), shown in ``--help``
    where the command's parameter ``switches`` stands. The command receives their values as
    ``switches``, a map field name → plain value (a Choice's string, not its enum), ready
    for ``TrialSpec(**switches)``. A switch added to the sim is an option of the command
    with no line of its own here."""

    def add(command: Callable) -> Callable:
        signature = inspect.signature(command)
        params = list(signature.parameters.values())
        at = next(i for i, p in enumerate(params) if p.name == "switches")
        options = [inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=term.default,
                                     annotation=term_option(term, panel)) for name, term in switches.items()]

        @functools.wraps(command)
        def run(*args: Any, **kwargs: Any) -> Any:
            chosen = {name: kwargs.pop(name) for name in switches}
            plain = {name: v.value if isinstance(v, Enum) else v for name, v in chosen.items()}
            return command(*args, switches=plain, **kwargs)

        keyword = [p.replace(kind=inspect.Parameter.KEYWORD_ONLY) for p in params]
        run.__signature__ = signature.replace(parameters=keyword[:at] + options + keyword[at + 1:])
        run.__annotations__ = {**command.__annotations__, **{p.name: p.annotation for p in options}}
        return run

    return add


DEFAULT_NS = wire.DEFAULT_NAMESPACE


ROBOT_PARAMS_HELP = ("A measured robot's parameters (JSON from `of2 identify`, or TOML): they replace the twin's "
                     "priors on the joints they name (link damping, Coulomb friction) and are stored in the "
                     "recording's metadata.")
RobotParamsFile = Annotated[Optional[Path], typer.Option(
    "--robot-params", exists=True, dir_okay=False, readable=True, rich_help_panel=TWIN_PANEL, help=ROBOT_PARAMS_HELP)]
# of2 trial's: on a robot over ROS the file is what is known of that robot
RobotParamsOrKnown = Annotated[Optional[Path], typer.Option(
    "--robot-params", exists=True, dir_okay=False, readable=True, rich_help_panel=TWIN_PANEL,
    help=ROBOT_PARAMS_HELP + " With --robot ros they are what is known of that robot: the Baxter bridge's OF² "
                             "stability check uses their link damping (joints they do not name: the URDF's 0.7).")]


def robot_params_for(path: Path | None) -> dict | None:
    """The checked content of ``--robot-params FILE`` (None without a file); refusals name the flag."""
    if path is None:
        return None
    try:
        return robot_params.load(path)
    except robot_params.RobotParamsError as exc:
        raise typer.BadParameter(str(exc), param_hint="--robot-params") from None

"""``of2 export | plot``: recordings out to other tools, and figures on demand.

* ``export FILES… --format parquet|csv`` writes one table per recording, one row per
  step with the trial's parameters as columns (:meth:`of2.api.Trial.steps`), so the data
  opens in pandas, polars, DuckDB or a spreadsheet without this package.
* ``plot FILES… [--joints s1,e1,w1] [--out fig.png]`` draws tracking and torque per joint
  with the report's figure code (:func:`of2tools.report.build.joint_figure`).

Both take folders wherever they take files (every ``*.mcap`` under a folder), and skip and name
files that are not readable recordings (``--strict``: stop at the first).
"""

from __future__ import annotations

import json
from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from of2 import api
from of2.errors import OF2Error
from of2.recording import METADATA_TRIAL, read_each
from of2.robot import JOINTS

from of2tools.commands.options import progress as make_progress  # a bar, or plain lines off a terminal
from of2tools.commands.options import (Json, RecordingPaths, Strict, console, fail, print_json, print_skipped,
                                       recording_files)
from of2tools.paper.analyze import controller_key, controller_label


class ExportFormat(str, Enum):
    parquet = "parquet"
    csv = "csv"


class YScale(str, Enum):
    shared = "shared"
    own = "own"


class PlotKind(str, Enum):
    both = "both"
    tracking = "tracking"
    torque = "torque"


TStart = Annotated[Optional[float], typer.Option("--t-start", help="Only steps from this simulated time on (s).")]
TEnd = Annotated[Optional[float], typer.Option("--t-end", help="Only steps up to this simulated time (s).")]


def _files_progress() -> Progress:
    return make_progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    TimeRemainingColumn(), unit=" files")


def _trial(path: Path, t_start: float | None, t_end: float | None) -> api.Trial:
    try:
        return api.Trial(path, t_start=t_start, t_end=t_end)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None


# ---------------------------------------------------------------------------- export

def write_table(trial: api.Trial, out: Path, fmt: ExportFormat, telemetry: bool = True) -> dict:
    """Write ``trial.steps()`` to ``out`` as Parquet (the trial's metadata ``of2.trial`` kept in
    the file's key-value metadata) or CSV; returns ``{"path", "rows", "columns"}``."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    df = trial.steps(telemetry=telemetry)
    if fmt is ExportFormat.parquet:
        table = pa.Table.from_pandas(df, preserve_index=False)
        meta = dict(table.schema.metadata or {})
        meta[METADATA_TRIAL.encode()] = json.dumps(trial.data.trial, default=str).encode()
        pq.write_table(table.replace_schema_metadata(meta), out)
    else:
        df.to_csv(out, index=False)
    return {"path": str(out), "rows": int(len(df)), "columns": int(df.shape[1])}


def export_cmd(
    files: RecordingPaths,
    fmt: Annotated[ExportFormat, typer.Option("--format", "-f", help="parquet (typed, compact) or csv.")]
        = ExportFormat.parquet,
    out: Annotated[Optional[Path], typer.Option(
        "--out", file_okay=False, help="Folder for the tables (created if needed); default: beside each recording.")]
        = None,
    telemetry: Annotated[bool, typer.Option(
        "--telemetry/--no-telemetry", help="Include the controller's filter signals e_f, r_f, p, τ̂_d, sgn "
                                           "(the largest stream; leaving it out is faster).")] = True,
    force: Annotated[bool, typer.Option("--force", help="Overwrite tables that exist already.")] = False,
    t_start: TStart = None, t_end: TEnd = None,
    strict: Strict = False,
    json_out: Json = False,
) -> None:
    """Write each recording as a table: one row per step (t, q, q_d, e, τ, … per joint), the trial's parameters
    as columns, so it opens in pandas, polars, DuckDB or a spreadsheet without of2.

    RUN.mcap becomes RUN.parquet (or RUN.csv) beside it, or in --out. Column names and units:
    docs/python-api.md. Unreadable files are skipped and named (exit 1 only when none is readable, or with --strict).
    """
    paths = recording_files(files)
    if out is not None:
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise fail(f"cannot create the output folder {out}: {exc.strerror or exc}")
    targets = [((out or p.parent) / (p.stem + "." + fmt.value)) for p in paths]
    clash = [t for t in targets if t.exists()]
    if clash and not force:
        raise fail(f"{clash[0]} exists already" + (f" (and {len(clash) - 1} more)" if len(clash) > 1 else "")
                   + "; pass --force to overwrite, or --out another folder")
    if len(set(targets)) < len(targets):
        raise fail("two recordings of the same name would be written to one table; export them into separate "
                   "folders (--out)")
    target_of = dict(zip(paths, targets))
    written: list[dict] = []
    try:
        with _files_progress() as prog:
            task = prog.add_task(f"export {fmt.value}", total=len(paths))

            def export_one(p: Path) -> dict:
                try:  # the table is built (the file read) before its target is opened
                    written.append(write_table(_trial(p, t_start, t_end), target_of[p], fmt, telemetry))
                    return written[-1]
                finally:
                    prog.advance(task)

            _done, skipped = read_each(paths, export_one, strict=strict)
    except OF2Error as exc:
        raise fail(str(exc) + (f" ({len(written)} table(s) written before it)" if written else ""))
    except OSError as exc:
        raise fail(f"cannot write {exc.filename or 'a table'}: {exc.strerror or exc}")
    if json_out:
        print_json({"format": fmt.value, "tables": written, "skipped": [s.as_dict() for s in skipped]})
        return
    for w in written:
        console.print(f"{w['rows']} rows × {w['columns']} columns: [bold]{w['path']}[/]")
    print_skipped([s.as_dict() for s in skipped])


# ---------------------------------------------------------------------------- plot

def parse_joints(text: str | None) -> list[int]:
    """``"s1,e1,w1"`` → ``[1, 3, 5]`` (names as in :data:`of2.robot.JOINTS`, or ``right_`` names);
    ``all`` → every joint; None → the paper's s1, e1, w1."""
    if text is None:
        from of2tools.report.build import FIG_JOINTS  # here, not at the top: `of2 --help` stays quick

        return list(FIG_JOINTS)
    if text.strip().lower() == "all":
        return list(range(len(JOINTS)))
    out = []
    for part in (p.strip() for p in text.split(",")):
        name = part.lower().removeprefix("right_")
        if name not in JOINTS:
            raise typer.BadParameter(f"{part!r} is not a joint; choose among {', '.join(JOINTS)} (or 'all')",
                                     param_hint="--joints")
        if JOINTS.index(name) not in out:
            out.append(JOINTS.index(name))
    if not out:
        raise typer.BadParameter("name at least one joint, e.g. --joints s1,e1,w1", param_hint="--joints")
    return out


def plot_cmd(
    files: RecordingPaths,
    joints: Annotated[Optional[str], typer.Option(
        "--joints", "-j", help="Joints to draw, comma-separated (s0 s1 e0 e1 w0 w1 w2) or 'all'; default s1,e1,w1 "
                               "as in the paper's figures.")] = None,
    out: Annotated[Optional[Path], typer.Option(
        "--out", "-o", dir_okay=False, help="The PNG to write; default: FILE.png beside the first recording.")] = None,
    kind: Annotated[PlotKind, typer.Option(
        "--kind", help="tracking (q_d against q), torque (controller and total) or both, per joint.")] = PlotKind.both,
    y_scale: Annotated[YScale, typer.Option(
        "--y-scale", help="shared: the recordings of a row share its y-axis, so their sizes compare at a glance; "
                          "own: each plot scaled to its own data.")] = YScale.shared,
    t_start: TStart = None, t_end: TEnd = None,
    strict: Strict = False,
    json_out: Json = False,
) -> None:
    """Tracking and torque of each joint over time for one or more recordings (one column each): a PNG to look at.

    The same drawing as the paper report's Figures 2–5 (of2 paper), from the files alone. The columns of a
    row share its y-axis (--y-scale own scales each plot to itself); legends sit right of the last column.
    Unreadable files are skipped and named (exit 1 only when none is readable, or with --strict).
    """
    from of2tools.report.build import joint_figure  # here: the figure code imports the engine (numba)
    paths = recording_files(files)
    idx = parse_joints(joints)
    if out is not None and out.parent and not out.parent.exists():
        raise fail(f"the folder of {out} does not exist", code=2)
    if len(paths) > 12:
        raise fail(f"{len(paths)} recordings in one figure would be unreadable; plot at most 12 at a time", code=2)
    kinds = {"both": ("q", "tau"), "tracking": ("q",), "torque": ("tau",)}[kind.value]
    names = ", ".join(JOINTS[j] for j in idx)
    title = f"{'tracking and torque' if kind is PlotKind.both else kind.value} of {names}"
    with _files_progress() as prog:
        task = prog.add_task("plot: reading", total=len(paths) + 1)  # the files, then the drawing

        def read(p: Path) -> api.Trial:
            tr = _trial(p, t_start, t_end)
            _ = tr.data  # read the file now, so that an unreadable one is skipped here
            prog.advance(task)
            return tr

        trials: dict[str, object] = {}
        try:
            done, skipped = read_each(paths, read, strict=strict)
            for p, tr in done:
                label = controller_label(controller_key(tr.spec)) if tr.spec.get("controller") else p.stem
                if label in trials:  # two recordings of one controller: tell them apart by file
                    label = f"{label} ({p.stem})"
                k = 2
                while label in trials:
                    label, k = f"{label} #{k}", k + 1
                trials[label] = tr.data
        except OF2Error as exc:
            raise fail(str(exc))
        target = out or done[0][0].with_suffix(".png")
        prog.update(task, description="plot: drawing", completed=len(paths))
        try:
            joint_figure(target, trials, title, joints=idx, kinds=kinds, share_y=y_scale is YScale.shared)
        except OSError as exc:
            raise fail(f"cannot write {target}: {exc.strerror or exc}")
        prog.advance(task)
    if json_out:
        print_json({"path": str(target), "recordings": [str(p) for p, _tr in done], "joints": [JOINTS[j] for j in idx],
                    "kind": kind.value, "skipped": [s.as_dict() for s in skipped]})
        return
    console.print(f"figure: [bold]{target}[/]")
    print_skipped([s.as_dict() for s in skipped])


def register(app: typer.Typer) -> None:
    """Add export and plot to ``app``."""
    app.command("export")(export_cmd)
    app.command("plot")(plot_cmd)

"""``of2 sweep`` and ``of2 calibrate``: batches of in-process trials on Ray."""

from __future__ import annotations

import json
from enum import Enum
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.markup import escape
from rich.table import Table

from of2tools.commands.options import progress as make_progress  # a bar, or plain lines off a terminal
from of2tools.commands.options import Json, compact_table, console, fail, print_json


class Record(str, Enum):
    none = "none"
    failed = "failed"
    all = "all"


Address = Annotated[Optional[str], typer.Option(
    "--address", envvar="RAY_ADDRESS",
    help="Join a running Ray cluster (the address `ray start --head` prints, e.g. 127.0.0.1:6379). "
         "Default: a local Ray on all cores of this machine.")]
Workers = Annotated[Optional[int], typer.Option(
    "--workers", min=0, max=4096,
    help="CPUs of the local Ray (default: all cores); 0 runs the trials one by one in this process, without Ray.")]


def _bar(title: str) -> Progress:
    return make_progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("{task.fields[failed]} failed"), TimeElapsedColumn(), TextColumn("ETA"),
                    TimeRemainingColumn(), transient=False, unit=" trials")


def sweep_cmd(
    spec_file: Annotated[Path, typer.Argument(metavar="SPEC.toml", exists=True, dir_okay=False, readable=True,
                                              help="The sweep: design, parameters, base trial (format: of2tools/studies/sweep.py, examples/).")],
    out: Annotated[Path, typer.Option("--out", file_okay=False, help="Parent folder; the rows go to OUT/<name>/rows/*.parquet.")] = Path("runs/sweeps"),
    address: Address = None,
    workers: Workers = None,
    record: Annotated[Optional[Record], typer.Option("--record", help="Write MCAPs: none, failed (re-run failed trials with the recorder on), all. Default: the spec's.")] = None,
    fresh: Annotated[bool, typer.Option("--fresh", help="Run every trial again, even those already in OUT (rows are appended; the newest per trial wins).")] = False,
    analyse: Annotated[bool, typer.Option("--sensitivity/--no-sensitivity", help="After a morris or saltelli design, compute the SALib indices (OUT/<name>/sensitivity.json).")] = True,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="List the trials and exit.")] = False,
    json_out: Json = False,
) -> None:
    """Run a sweep of in-process trials (grid, random, Sobol, Morris or Saltelli design) and write one Parquet row per trial.

    Resumable: trials already done in OUT are skipped. A failing trial becomes a row with status "failed" and its error;
    the exit code is 3 when any trial failed.
    """
    from of2tools.studies.sweep import SweepError, SweepSpec, load_rows, result_table, run_sweep

    try:
        spec = SweepSpec.load(spec_file)
        jobs = spec.trials()
    except SweepError as exc:  # the spec file is the command's input: a usage error
        raise fail(str(exc), code=2)
    folder = out / spec.name
    if dry_run:
        rows = [{"key": j.key, "sample": j.sample, **{k: v for k, v in j.values.items()}} for j in jobs]
        if json_out:
            print_json({"trials": rows})
        else:
            for r in rows:
                console.print(r)
            console.print(f"{len(rows)} trials")
        return
    with _bar(spec.name) as bar:
        task = bar.add_task(f"sweep {spec.name}", total=None, failed=0)

        def progress(done: int, total: int, failed: int) -> None:
            bar.update(task, completed=done, total=total, failed=failed)

        try:
            summary = run_sweep(spec, folder, address=address, workers=workers,
                                record=record.value if record else None, progress=progress, resume=not fresh)
        except SweepError as exc:
            raise fail(str(exc))
    sens = None
    if analyse and spec.design in ("morris", "saltelli") and summary.ran + summary.skipped:
        from of2tools.studies.global_sensitivity import analyse as run_analysis

        sens = run_analysis(spec, folder)
    d = summary.as_dict()
    by = list(spec.cross) or ["controller"]
    rows = {r["key"]: r for r in load_rows(folder)}
    result = result_table([rows[j.key] for j in jobs if j.key in rows], by)  # lines in the sweep file's order
    if json_out:
        print_json({**d, "result": result, "sensitivity": sens.to_dict() if sens else None})
    else:
        console.print(f"[bold]{summary.ran}[/] trials run, {summary.skipped} already done, "
                      f"[{'red' if summary.failed else 'green'}]{summary.failed} failed[/] → {folder / 'rows'}")
        if summary.ran:
            console.print(f"wall {summary.wall_s:.1f} s on {summary.backend} ({summary.workers} CPUs); "
                          f"Σ trial time / CPUs = {summary.ideal_s:.1f} s → ratio {summary.overhead_ratio:.2f}, "
                          f"overhead {summary.overhead_per_trial_s * 1e3:.0f} ms per trial (load {summary.load_avg})")
        if sens is not None:
            console.print(f"sensitivity ({sens.method}): {folder / 'sensitivity.json'}")
        _print_result(spec.name, by, result)
    if summary.failed:
        raise typer.Exit(3)


RESULT_LINES = 20  # the summary table's longest; the rows hold the rest


def _print_result(name: str, by: list[str], result: list[dict]) -> None:
    """The sweep's result per combination of its [cross] values (:func:`of2tools.studies.sweep.result_table`)."""
    def num(v: float | None, digits: int) -> str:
        return "—" if v is None else f"{v:.{digits}f}"

    t = compact_table(f"sweep {name}: Eq. (33) and Eq. (34) over the design, per {', '.join(by)}",
                      title_justify="left")
    for k in by:
        t.add_column(k, overflow="fold")
    for head in ("ok", "failed", "Eq33 rad median", "Eq33 min–max", "Eq34 ctrl N·m median"):
        t.add_column(head, justify="right", overflow="fold")
    for line in result[:RESULT_LINES]:
        t.add_row(*[escape(str(line[k])) for k in by], str(line["ok"]), str(line["failed"]),
                  num(line["error_norm_median"], 3),
                  "—" if line["error_norm_min"] is None else
                  f"{line['error_norm_min']:.3f}–{line['error_norm_max']:.3f}",
                  num(line["torque_controller_median"], 3))
    console.print(t)
    if len(result) > RESULT_LINES:
        console.print(f"  … and {len(result) - RESULT_LINES} more lines (of2 sweep --json, or the rows)")


def calibrate_cmd(
    plan_file: Annotated[Path, typer.Argument(metavar="PLAN.toml", exists=True, dir_okay=False, readable=True,
                                              help="The calibration plan, declared before the run (format: of2tools/studies/calibrate.py, examples/).")],
    out: Annotated[Path, typer.Option("--out", file_okay=False, help="Parent folder; results in OUT/<plan name>/ (calibration.json, figure).")] = Path("runs/calibrate"),
    address: Address = None,
    workers: Workers = None,
    json_out: Json = False,
) -> None:
    """Fit the twin's PID side to the paper's eight PID numbers, then predict OF²'s Table I rows as intervals.

    Every pre-declared criterion is reported passed or failed; nothing of OF² is tuned.
    """
    from of2tools.studies.calibrate import Plan, PlanError, calibrate, plot

    try:
        plan = Plan.load(plan_file)
    except PlanError as exc:  # the plan file is the command's input: a usage error
        raise fail(str(exc), code=2)
    folder = out / plan.name
    with _bar(plan.name) as bar:
        task = bar.add_task(f"calibrate {plan.name}", total=plan.trial_count(), failed=0)
        try:
            cal = calibrate(plan, folder, address=address, workers=workers,
                            progress=lambda d, t: bar.update(task, completed=d, total=t))
        except PlanError as exc:
            raise fail(str(exc))
    d = cal.to_dict()
    fig = plot(d, folder / "calibration.png")
    latest = out / "latest"
    try:
        if latest.is_symlink() or latest.exists():
            latest.unlink()
        latest.symlink_to(folder.resolve(), target_is_directory=True)
    except OSError:
        pass
    if json_out:
        print_json({k: v for k, v in d.items() if k != "predictions"} | {"figure": str(fig)})
        return
    t = Table(title=f"calibration {plan.name} (plan sha256 {plan.sha256[:12]}) — PID residuals, best fit")
    for col in ("row (ω, m)", "error twin", "error paper", "torque twin", "torque paper"):
        t.add_column(col)
    for row, v in cal.best["residuals"].items():
        t.add_row(row, f"{v['error_norm'][0]:.1f}", f"{v['error_norm'][1]:.1f}", f"{v['torque'][0]:.1f}",
                  f"{v['torque'][1]:.1f}")
    console.print(t)
    console.print(f"fitted: {json.dumps(cal.best['values'])}, T = {cal.best['trial_length_s']:.1f} s",
                  markup=False)  # parameter names hold [joints], which rich would read as markup
    for c in cal.criteria:
        console.print(f"criterion {c['id']} ({c['kind']} {c['metric']}): "
                      + ("[green]passed[/]" if c["passed"] else "[red]failed[/]"))
    console.print(f"{cal.trials} trials ({cal.failed} failed) in {cal.wall_s:.0f} s on {cal.backend}; figure {fig}")


def register(app: typer.Typer) -> None:
    app.command("sweep")(sweep_cmd)
    app.command("calibrate")(calibrate_cmd)

"""``of2 bench``: the loop's latency, throughput and timing figures on this machine.

What each figure means and how it is measured: :mod:`of2tools.bench.harness`; the targets and the
latest figures: docs/performance.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Optional

import typer
from rich.progress import BarColumn, TaskID, TextColumn, TimeElapsedColumn
from rich.table import Table

from of2tools.bench.figures import KEYS, NOT_NUMERIC, fmt, target_rows
from of2tools.commands.options import progress as make_progress  # a bar, or plain lines off a terminal
from of2tools.commands.options import Json, console, fail, print_json


def bench_table(fig: dict, det: dict) -> Table:
    """The figures against their targets (with this run's floor and the ratio to it), then the
    details behind them."""
    targets = {r["figure"]: r for r in (fig.get("targets") or target_rows(fig))}
    t = Table(title=f"of2 bench: {fig['cpu_count']} × {fig['cpu_model']}", caption=fig["machine"])
    t.add_column("figure", no_wrap=True, min_width=28)
    # The value column folds long detail rows, so target and mark keep their width on an
    # 80-column terminal (or a pipe, where rich assumes 80).
    t.add_column("value", justify="right", overflow="fold")
    t.add_column("target", min_width=14)
    t.add_column("", justify="center", min_width=1)
    for key in KEYS:
        if key in NOT_NUMERIC:
            continue
        row = targets.get(key)
        met = row["met"] if row else None
        mark = "" if row is None else ("—" if met is None else "[green]✓[/]" if met else "[red]✗[/]")
        value = fmt(key, fig.get(key))
        text = row["target"] if row else ""
        if row and row["ratio"] is not None:
            value = f"{row['ratio']:.2f}× = " + value  # the ratio to this run's floor, named beside the target
            text += f" (floor {row['floor_key']})"
        t.add_row(key, value, text, mark)
    extra = []
    if "lockstep" in det:
        ls = det["lockstep"]
        extra.append(("lockstep open → closed", f"{ls['end_to_end_factor']:.1f}×"))
        for name, key in (("ctrl answer p50/p99", "answer_us"), ("sim state out p50/p99", "publish_us"),
                          ("sim physics p50/p99", "physics_us")):
            if ls.get(key):
                extra.append((name, f"{ls[key]['p50']:.0f} / {ls[key]['p99']:.0f} µs"))
        if ls.get("cpu_us_per_step"):
            extra.append(("CPU/step " + "/".join(n[:4] for n in ls["cpu_us_per_step"]),
                          " / ".join(f"{v:.0f}" for v in ls["cpu_us_per_step"].values()) + " µs"))
    if "inprocess" in det:
        extra.append(("in-process step, physics", f"{det['inprocess']['step_us']:.0f} µs, "
                                                  f"{100 * det['inprocess']['physics_share']:.0f} %"))
    if "steps" in det:
        extra.append(("firmware position tick", f"{det['steps']['firmware_position_step_us']:.1f} µs"))
    if "zenoh" in det:
        extra.append(("ping-pong payload", f"{det['zenoh']['payload_bytes']} B"))
    for name, v in (fig.get("scheduling") or {}).items():
        if v:
            extra.append((f"{name} scheduling", f"{v['policy']} {v.get('priority') or ''} CPU "
                                                f"{','.join(map(str, v['cpus']))}"))
    scale = fig.get("scale") or {}
    for n, v in (scale.get("viewers") or {}).items():
        if v.get("cpu_us_per_step_total") is not None:
            extra.append((f"scale: {n} viewer(s)", f"{v['cpu_us_per_step_total']:.0f} µs CPU/step, loop "
                                                    f"{v['loop_rtt_us_p50']:.0f} µs, {v['realtime_factor']:.2f}×"))
    c = scale.get("contacts")
    if c and c.get("cpu_us_per_step_total") is not None:
        extra.append(("scale: state + contacts", f"{c['cpu_us_per_step_total']:.0f} µs CPU/step, loop "
                                                 f"{c['loop_rtt_us_p50']:.0f} µs, {c['realtime_factor']:.2f}×"))
    for size, v in (scale.get("payload_bytes") or {}).items():
        extra.append((f"scale: ping-pong {size} B", f"{v['rtt_us_p50']:.0f} µs, "
                                                   f"{(v.get('cpu_us_per_rtt') or 0):.0f} µs CPU (ping side)"))
    for pid, v in (det.get("realtime_rt_neighbours") or {}).items():
        extra.append(("[yellow]other RT process on the loop's CPU[/]",
                      f"{v['comm']} (pid {pid}) {v['policy']} {v['priority']} CPU {','.join(map(str, v['cpus']))}"))
    if "recorder" in det:
        extra.append(("blast publisher, gaps", f"{det['recorder']['publish_msgs_per_s']:,.0f} msg/s, "
                                               f"{det['recorder']['gaps']}"))
    for name, value in extra:
        t.add_row(f"[dim]{name}[/]", f"[dim]{value}[/]", "", "")
    return t


def controllers_table(section: dict) -> Table:
    """Per-step CPU time of every controller, and of the NN controller against its hidden size."""
    t = Table(title="controller step cost (CPU time per 1 kHz step, closed loop ω = 1 rad/s)",
              caption=f"{section.get('clock', '')}; load average {section.get('load') or 0:.1f}")
    t.add_column("controller", no_wrap=True)
    t.add_column("median", justify="right")
    t.add_column("p99", justify="right")
    for name, c in section["per_step_us"].items():
        if "error" in c:
            t.add_row(name, "[red]does not load[/]", "")
        else:
            t.add_row(name, f"{c['p50']:.1f} µs", f"{c['p99']:.1f} µs")
    for row in section.get("nn_hidden_us", []):
        t.add_row(f"[dim]nn, hidden = {row['hidden']}[/]", f"[dim]{row['p50']:.1f} µs[/]", f"[dim]{row['p99']:.1f} µs[/]")
    return t


def bench_cmd(
    quick: Annotated[bool, typer.Option("--quick", help="Short runs (5 s lockstep, 10 s realtime, 20k messages): "
                                                         "a smoke test, noisier figures.")] = False,
    out: Annotated[Optional[Path], typer.Option(file_okay=False, help="Keep the bench's recordings and service "
                                                                      "logs here (default: a temporary folder).")] = None,
    rt_priority: Annotated[Optional[int], typer.Option(
        "--rt-priority", min=0, max=98,
        help="SCHED_FIFO priority for sim, controller and the ping-pong pair (OF2_RT_PRIORITY; needs "
             "CAP_SYS_NICE); 0: ordinary scheduling. Default: the services' own default, SCHED_FIFO 20 "
             "where permitted (the table says what each service got).")] = None,
    cpu_affinity: Annotated[Optional[str], typer.Option(
        "--cpu-affinity",
        help="OF2_CPU_AFFINITY for the services: auto (sim and controller share the last CPU, the "
             "recorder may use any), off, or a CPU list such as 1 or 0,2-3 for the loop (the recorder "
             "then gets the rest). Default: auto.")] = None,
    ros: Annotated[bool, typer.Option("--ros", help="Also measure what the Baxter bridge adds (state in on ROS → "
                                                    "command out on ROS) over a private roscore (needs ROS 1: "
                                                    "scripts/install-ros.sh).")] = False,
    repeat: Annotated[int, typer.Option(
        "--repeat", min=1, max=20,
        help="Run the whole bench N times and report each figure's median (a shared, noisy machine "
             "needs several runs); --json adds every run's figures under 'runs'.")] = 1,
    json_out: Json = False,
) -> None:
    """Measure the loop on this machine: bare Zenoh and loop round trips, lockstep and in-process speed,
    realtime deadline misses and jitter, control-law step cost, recorder throughput.

    Also: CPU per simulated step of each service, the lockstep floor and the ratio to it, the in-process
    engine's trials per hour per core, peak memory and idle cost of each service, and scale figures (0, 1
    and 4 extra viewers on <ns>/**, a state with contacts, ping-pong payloads up to 32 KB).

    Starts its own services (separate processes on loopback) under a private namespace. Takes about
    3 minutes (--quick: about 1 minute). Prints a table on stderr; with --json, one JSON object on stdout.
    """
    from of2tools.bench.harness import BenchConfig, median_figures, run_bench
    from of2.errors import OF2Error

    opts = {"out_dir": out, "rt_priority": rt_priority, "cpu_affinity": cpu_affinity}
    try:
        cfg = BenchConfig.quick(**opts) if quick else BenchConfig(**opts)
    except ValueError as exc:
        raise typer.BadParameter(str(exc))
    tasks: dict[str, TaskID] = {}
    with make_progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f} %"),
                       TimeElapsedColumn()) as prog:
        def progress(stage: str, fraction: float) -> None:
            if stage not in tasks:
                for tid in tasks.values():
                    prog.update(tid, completed=1.0)
                tasks[stage] = prog.add_task(stage, total=1.0)
            prog.update(tasks[stage], completed=max(0.0, min(1.0, fraction)))

        runs, failed = [], []
        for i in range(repeat):
            def stage_progress(stage: str, fraction: float, i: int = i) -> None:
                progress(f"run {i + 1}/{repeat}: {stage}" if repeat > 1 else stage, fraction)

            try:
                fig_i, det_i = run_bench(cfg, progress=stage_progress)
            except (OF2Error, RuntimeError, OSError) as exc:
                if repeat == 1:
                    raise fail(f"the bench could not finish: {exc}")
                # One run of several lost (a shared machine): say so, keep the others' figures.
                failed.append(f"run {i + 1} of {repeat}: {exc}")
                console.print(f"[yellow]bench run {i + 1} of {repeat} could not finish:[/] {exc}")
                continue
            fig, det = fig_i, det_i
            runs.append(fig)
        if not runs:
            raise fail(f"no bench run could finish: {'; '.join(failed)}")
        if repeat > 1:
            fig = median_figures(runs)
            if failed:
                fig["failed_runs"] = failed
        if ros:  # an optional section of its own: of2tools/bench/ros.py
            from of2tools.bench.ros import ros_bridge_bench

            try:
                fig["ros"] = ros_bridge_bench(duration=3.0 if quick else 10.0, out_dir=out, progress=progress)
            except (OF2Error, RuntimeError, OSError) as exc:
                fig["ros"] = {"skipped": f"the ROS bridge section could not finish: {exc}"}
    console.print(bench_table(fig, det))
    if "controllers" in det:
        console.print(controllers_table(det["controllers"]))
    if ros:
        _print_ros(fig["ros"])
    for part in ("lockstep", "realtime"):
        for problem in det.get(part, {}).get("problems", []):
            console.print(f"[yellow]{part} trial:[/] {problem}")
    if det.get("realtime_rt_neighbours"):
        n = len(det["realtime_rt_neighbours"])
        console.print(f"[yellow]realtime trial:[/] {n} other real-time process(es) could run on the loop's CPU "
                      "meanwhile (listed above): they delay its ticks and spend its CPU's real-time budget, so "
                      "its misses and jitter say more about them than about the loop; compare with the floor "
                      "(realtime_floor_*) and rerun on a machine without them")
    if json_out:
        print_json({**fig, **({"controllers": det["controllers"]} if "controllers" in det else {}),
                    **({"rt_neighbours": {str(k): v for k, v in det["realtime_rt_neighbours"].items()}}
                       if det.get("realtime_rt_neighbours") else {})})


def _print_ros(ros: dict) -> None:
    """The Baxter bridge's figures (of2 bench --ros)."""
    if "skipped" in ros:
        console.print(f"[yellow]ROS bridge section skipped:[/] {ros['skipped']}")
        return
    t = Table(title="Baxter bridge over ROS 1 (realtime PID trial through the bridge)")
    t.add_column("figure", no_wrap=True)
    t.add_column("value", justify="right")
    from of2tools.bench.ros import KEYS

    for key in KEYS:
        v = ros.get(key)
        if v is not None and key == "ros_late_ratio":
            text = f"{100 * v:.1f} %"
        elif v is not None and key == "ros_state_rate_hz":
            text = f"{v:.0f} Hz"
        else:
            text = fmt(key, v)
        t.add_row(key, text)
    console.print(t)
    for problem in ros.get("problems", []):
        console.print(f"[yellow]ROS trial:[/] {problem}")


def register(app: typer.Typer) -> None:
    app.command("bench")(bench_cmd)

"""``of2 teach | trial pick-place | trial disturbance | compare | gains check | paper``.

The paper's experiments 3 and 4, the comparison of recordings and the whole
reproduction. Every trial runs through the real services over Zenoh and is
recorded; every number printed is computed from the MCAP files.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from pathlib import Path
from typing import Annotated, Any, Optional

import typer
from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.markup import escape
from rich.table import Table

from of2 import robot
from of2.errors import OF2Error, RecordingError
from of2.recording import read_trial

from of2tools.commands.options import progress as make_progress  # a bar, or plain lines off a terminal
from of2tools.commands.options import (setup_logging, RecordingPaths, Strict, compact_table, one_recording, print_skipped,
                                       recording_files)
from of2tools.commands.options import (DEFAULT_NS, Actuator, Connect, ControllerName, GainsFile, Json, Mode, Namespace, Spawn,
                       ZConfig, BUS_PANEL, OUT_HELP, OUTPUT_PANEL, announce, console, fail, gains_for, print_json, trial_bus_config)
from of2tools.paper import experiments
from of2tools.paper.compare import COLUMNS, Prefetch, compare_files, flag_sentence, fmt
from of2tools.run.trial import Session
from of2tools.commands.trial import trial_app

Recordings = RecordingPaths  # files or folders of them; expand with recording_files()


SpawnOpt = Annotated[Spawn, typer.Option(help="auto: use running services if found, else start our own; always; never.",
                                         rich_help_panel=BUS_PANEL)]
OutDir = Annotated[Path, typer.Option(file_okay=False, rich_help_panel=OUTPUT_PANEL, help=OUT_HELP)]


_cfg = trial_bus_config


class _Bar:
    """A rich progress bar: one line for the trials done, one for the trial under way."""

    def __init__(self, total: int, title: str = "trials"):
        self.prog = make_progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.fields[info]}"),
                             TimeElapsedColumn(), TimeRemainingColumn(), transient=False)
        self.n, self.done_n = total, 0
        self.total = self.prog.add_task(title, total=total, info=f"0/{total} trials")
        self.current = None

    def __enter__(self) -> "_Bar":
        self.prog.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self.prog.__exit__(*exc)

    def start(self, label: str, duration: float) -> None:
        if self.current is not None:
            self.prog.remove_task(self.current)
        self.current_total = max(duration, 1e-3)
        self.current = self.prog.add_task(f"  {label}", total=self.current_total, info=f"0.0/{duration:g} s sim")

    def advance(self, t: float, duration: float) -> None:
        if self.current is not None:
            self.prog.update(self.current, completed=min(t, duration), info=f"{t:.1f}/{duration:g} s sim")

    def done(self, label: str, path: Path, problems: list[str]) -> None:
        if self.current is not None:  # a demonstration ends when the operator lets go, before its limit
            self.prog.update(self.current, completed=self.current_total)
        self.done_n += 1
        self.prog.update(self.total, advance=1, info=f"{self.done_n}/{self.n} trials")
        if problems:
            console.print(f"[yellow]{label}: {'; '.join(problems)}[/]")


def _run_specs(specs: list, cfg, out: Path, spawn: str) -> list[Path]:

    out.mkdir(parents=True, exist_ok=True)
    paths, problems = [], []
    try:
        with Session(cfg, out, spawn=spawn, announce=announce) as session, _Bar(len(specs)) as bar:
            for spec in specs:
                bar.start(spec.name(), spec.duration)
                res = session.run(spec, progress=bar.advance)
                bar.done(spec.name(), res.path, res.problems)
                paths.append(res.path)
                problems += [f"{res.path.name}: {p}" for p in res.problems]
    except OF2Error as exc:
        raise fail(str(exc))
    if problems:
        raise fail("the data of some trials is incomplete or suspect:\n  " + "\n  ".join(problems))
    return paths


def _print_compare(result: dict, json_out: bool) -> None:

    if json_out:
        print_json(result)
        return
    console.print("[bold]computed from the MCAP files; mean ± sd over the files of a group[/]")
    conditions: dict[str, list[dict]] = {}
    for g in result["groups"]:
        conditions.setdefault(g["condition"], []).append(g)
    for cond, groups in conditions.items():
        cols = COLUMNS[groups[0]["kind"]]
        t = compact_table(cond, title_justify="left")  # 80 columns: headers wrap, nothing is cut to "…"
        t.add_column("controller", no_wrap=True)
        t.add_column("n", justify="right")
        for _m, head in cols:
            t.add_column(head, justify="right", overflow="fold")
        for g in groups:
            # escape: labels hold [N=…] marks, which rich would read as markup
            t.add_row(escape(g["label"]), str(g["n"]), *[fmt(g["metrics"].get(m)) for m, _h in cols])
        console.print(t)
        if len({g["samples"] for g in groups}) > 1:
            console.print("  rows of different N (steps) are not averaged together: Eq. (33) sums over the steps "
                          "and grows like √N")
        for g in groups:
            if "error_norm_s0" in g["metrics"]:
                per = "  ".join(f"{j} {fmt(g['metrics'].get(f'error_norm_{j}'))}" for j in robot.JOINTS)
                console.print(f"  {g['label']} Eq33 per joint (rad): {per}", markup=False)
            words = flag_sentence(g)
            if words:
                console.print(f"  {g['label']}: {words}", style="yellow", markup=False)
            for rec in g["recovered"]:
                console.print(f"  {g['label']}: {rec} is a fragment rebuilt by of2 recover ({g['samples']} steps)",
                              markup=False)
            for w in g["warnings"]:
                console.print(f"[yellow]warning:[/] {w}")
    mixed = result["physics_versions"]
    if mixed and not any(g["warnings"] for g in result["groups"]):  # rows side by side, each of one version
        what = "; ".join(f"{name} " + ", ".join(seen) for name, seen in mixed.items())
        console.print(f"[yellow]warning:[/] the rows compare recordings made with different physics versions "
                      f"({what}); see docs/reproducibility.md")
    print_skipped(result["skipped"])


# --- commands --------------------------------------------------------------------------------
def teach_cmd(
    out: Annotated[Path, typer.Option("--out", dir_okay=False, help="The demonstration's MCAP file, e.g. demo.mcap.")],
    duration: Annotated[float, typer.Option(min=0.01, max=600.0, help="Longest the demonstration may last (s); it ends when the operator lets go.")] = 40.0,
    actuator: Annotated[Actuator, typer.Option(help="Actuator model the demonstration is recorded with.")] = Actuator.sea,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace an existing file.")] = False,
    spawn: SpawnOpt = Spawn.auto,
    mode: Mode = "peer", connect: Connect = None, config: ZConfig = None, namespace: Namespace = DEFAULT_NS,
    json_out: Json = False,
) -> None:
    """Record a demonstration for experiment 3 (zero-G teaching, a simulated operator).

    The arm is in zero-G teaching mode (gravity compensation only, no controller); a simulated operator
    guides the hand to the cube on the table, grasps it, carries it to the place spot, releases it and
    withdraws. The recording is the demonstration `of2 trial pick-place --demo` replays.
    """
    from of2tools.paper.teach import TeachSpec, run_teach  # here: `of2 --help` stays quick

    setup_logging()
    if not out.name.endswith(".mcap"):
        raise typer.BadParameter(f"--out {out} must name a .mcap file")
    if out.exists() and not overwrite:
        raise fail(f"{out} exists; pass --overwrite to replace it")
    try:
        spec = TeachSpec(duration=duration, actuator=actuator.value)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    folder = out.parent if str(out.parent) else Path(".")
    folder.mkdir(parents=True, exist_ok=True)
    try:
        with Session(_cfg(mode, connect, config, namespace), folder, spawn=spawn.value, announce=announce) as session, \
                _Bar(1, "demonstration") as bar:
            bar.start(spec.label, spec.duration)
            res = run_teach(spec, session.bus, record_name=out.name, out_dir=folder, progress=bar.advance,
                            service_check=session.check_local, overwrite=overwrite)
            res = dataclasses.replace(res, path=session.deliver(res.path, overwrite=overwrite))
            bar.done(spec.label, res.path, res.problems)
    except OF2Error as exc:
        raise fail(str(exc))
    if json_out:
        print_json(res.as_dict())
    else:
        sc = res.sim_summary.get("scenario", {})
        console.print(f"demonstration: [bold]{res.path}[/] ({res.sim_summary['t']:.2f} s; grasps {sc.get('grasps', 0)}, "
                      f"releases {sc.get('releases', 0)}, missed grasps {sc.get('grasp_misses', 0)})")
    if res.problems:
        raise fail("the demonstration is incomplete:\n  " + "\n  ".join(res.problems))


def pick_place_cmd(
    demo: Annotated[Path, typer.Option("--demo", exists=True, readable=True, callback=one_recording, help="A demonstration recorded with `of2 teach` (or a folder holding just that one).")],
    controller: ControllerName = "of2",
    gains: GainsFile = None,
    repeats: Annotated[int, typer.Option(min=1, max=1000, help="How many replays (each its own MCAP, its own encoder-noise seed).")] = 10,
    rate: Annotated[float, typer.Option(min=0.1, max=1000.0, help="Downsample the demonstrated positions to this rate (Hz) for replay.")] = 50.0,
    noise: Annotated[float, typer.Option(min=0.0, max=0.1, help="Encoder noise σ (rad) in the replays.")] = 1e-4,
    seed_base: Annotated[int, typer.Option(min=0, help="Replay i uses seed seed_base + i.")] = 100,
    tail: Annotated[float, typer.Option(min=0.0, max=60.0, help="Hold time after the demonstration ends (s).")] = 1.0,
    out: OutDir = Path("runs"), spawn: SpawnOpt = Spawn.auto,
    mode: Mode = "peer", connect: Connect = None, config: ZConfig = None, namespace: Namespace = DEFAULT_NS,
    json_out: Json = False,
) -> None:
    """Replay a demonstration (experiment 3) with OF² or the factory PID.

    Reports Eq. (33), Eq. (34) both ways, contact peaks and impulses against the table and the cube, and
    whether the cube ended at the place spot, all computed from the MCAP files.
    """
    # here, not at the top: `of2 --help` and the other commands stay quick
    from of2tools.paper.teach import load_demo, pick_place_specs

    setup_logging()
    try:
        d = load_demo(demo)
        g = gains_for(gains, controller)
        specs = [dataclasses.replace(s, gains=g) for s in
                 pick_place_specs(d, controller, repeats, tail=tail, rate_hz=rate, noise=noise, seed_base=seed_base)]
    except (RecordingError, ValueError) as exc:
        raise typer.BadParameter(str(exc), param_hint="--demo") from None
    paths = _run_specs(specs, _cfg(mode, connect, config, namespace), out, spawn.value)
    _print_compare(compare_files(paths, strict=True), json_out)
    if not json_out:
        for p in paths:
            console.print(f"recording: [bold]{p}[/]")


def disturbance_cmd(
    controller: ControllerName = "of2",
    gains: GainsFile = None,
    force: Annotated[float, typer.Option(min=-500.0, max=500.0, help="Push size (N), horizontal, along the tangent of s0's rotation at the pushed link (positive turns s0 positive).")] = 30.0,
    force_xyz: Annotated[Optional[tuple[float, float, float]], typer.Option("--force-xyz", help="Explicit world-frame push force (N) instead of --force.")] = None,
    body: Annotated[str, typer.Option(help="Link pushed, e.g. right_upper_forearm (the forearm), right_lower_elbow.")] = "right_upper_forearm",
    point: Annotated[Optional[tuple[float, float, float]], typer.Option(help="Push point in the link's frame (m); default its centre of mass.")] = None,
    at: Annotated[float, typer.Option("--at", min=0.0, max=3600.0, help="Push start (s of sim time).")] = 3.0,
    push_duration: Annotated[float, typer.Option(min=0.001, max=60.0, help="Push length (s).")] = 0.2,
    duration: Annotated[float, typer.Option(min=0.1, max=3600.0, help="Trial length (s).")] = 8.0,
    move_start: Annotated[float, typer.Option(min=0.0, max=3600.0, help="When the s0 move to −π/6 starts (s).")] = 0.5,
    move_duration: Annotated[float, typer.Option(min=0.01, max=3600.0, help="How long the s0 move takes (s).")] = 1.5,
    actuator: Annotated[Actuator, typer.Option(help="sea or rigid.")] = Actuator.sea,
    out: OutDir = Path("runs"), spawn: SpawnOpt = Spawn.auto,
    mode: Mode = "peer", connect: Connect = None, config: ZConfig = None, namespace: Namespace = DEFAULT_NS,
    json_out: Json = False,
) -> None:
    """Experiment 4: s0 to −π/6, then a push on the arm; deviation, return time, torque.

    Default push: 30 N at the forearm for 0.2 s at t = 3 s. The peak deviation, the time to return within
    0.01 rad and the torque used are computed from the MCAP.
    """

    setup_logging()
    try:
        plan = experiments.Plan("cli", disturbance_duration=duration, push_time=at, push_duration=push_duration,
                          push_force=force, move_start=move_start, move_duration=move_duration)
        spec = dataclasses.replace(experiments.disturbance_spec(controller, plan, body=body, force_xyz=force_xyz, point=point,
                                                          actuator=actuator.value), gains=gains_for(gains, controller))
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from None
    paths = _run_specs([spec], _cfg(mode, connect, config, namespace), out, spawn.value)
    _print_compare(compare_files(paths, strict=True), json_out)
    if not json_out:
        console.print(f"recording: [bold]{paths[0]}[/]")


def compare_cmd(files: Recordings, strict: Strict = False, json_out: Json = False) -> None:
    """Every metric of each recording, from the files alone, grouped by condition and controller (mean ± sd).

    Trials of different length (N steps) are never averaged together; fragments rebuilt by `of2 recover`
    are marked. Unreadable files are skipped and named (exit 1 only when none is readable, or with --strict).
    """
    files = recording_files(files)
    try:
        with make_progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                           TimeElapsedColumn(), unit=" files") as prog:
            task = prog.add_task("compare", total=len(files))

            def loaded(_rec: Any, _fr: Any) -> None:
                prog.advance(task)

            if len(files) > 4:  # read in worker processes, one per core (up to two)
                with Prefetch(workers=max(1, min(2, os.cpu_count() or 1))) as pre:
                    for f in files:
                        pre.submit(f)
                    result = compare_files(files, loaded, prefetch=pre, strict=strict)
            else:
                result = compare_files(files, loaded, strict=strict)
            prog.update(task, completed=len(files))  # the skipped files too
    except OF2Error as exc:
        raise fail(str(exc))
    _print_compare(result, json_out)


def gains_check_cmd(
    files: Annotated[Optional[list[Path]], typer.Argument(exists=True, readable=True,
                                                          help="Recordings (or folders of them) whose desired "
                                                               "trajectories to check; none: the standard experiments.")] = None,
    demo: Annotated[Optional[Path], typer.Option(exists=True, dir_okay=False, help="Also check a demonstration's replay trajectory.")] = None,
    duration: Annotated[float, typer.Option(min=0.01, max=600.0, help="Length of the standard trajectories (s).")] = 20.0,
    json_out: Json = False,
) -> None:
    """Check Eq. (20), K₁ᵢ > ‖Y_dᵢ‖∞ + ‖Ẏ_dᵢ‖∞, along each experiment's desired trajectory.

    Y_d by inverse dynamics of the rigid nominal model, minus the gravity compensation the robot adds;
    prints the margin per joint.
    """
    # here, not at the top: `of2 --help` and the other commands stay quick
    from of2tools.paper import gains
    from of2tools.paper.teach import load_demo
    checks = []
    files = recording_files(files) if files else files
    n_checks = (len(files) if files else len(experiments.TABLE_I_CONDITIONS) + 1) + (demo is not None)
    try:
        with make_progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                           TimeElapsedColumn(), unit=" trajectories") as prog:
            task = prog.add_task("gains check", total=n_checks)

            def add(check: Any) -> None:
                checks.append(check)
                prog.advance(task)

            if files:
                for f in files:
                    add(gains.check_recording(f.name, read_trial(f).trial))
            else:
                for (w, m) in experiments.TABLE_I_CONDITIONS:
                    traj = {"kind": "elbow_sine", "q0": list(robot.PAPER_Q0), "amplitude": math.pi / 6, "omega": w,
                            "joint": 3}
                    add(gains.check(f"tracking ω={w:g}, {m:g} kg", traj, duration, m))
                plan = experiments.Plan("cli")
                dspec = experiments.disturbance_spec("of2", plan)
                add(gains.check("disturbance (s0 → −π/6)", dspec.trajectory, dspec.duration))
            if demo is not None:
                d = load_demo(demo)
                add(gains.check(f"replay of {demo.name}", d.trajectory_spec(), d.duration))
    except (OF2Error, ValueError) as exc:
        raise fail(str(exc))
    if json_out:
        print_json({"k1": list(robot.PAPER_K1), "checks": [c.as_dict() for c in checks]})
        return
    t = compact_table("Eq. (20): margin K₁ᵢ − (‖Y_dᵢ‖∞ + ‖Ẏ_dᵢ‖∞) in N·m (negative: the condition fails)")
    t.add_column("trajectory", overflow="fold")
    for j in robot.JOINTS:
        t.add_column(j, justify="right")
    t.add_column("holds")
    for c in checks:
        t.add_row(c.name, *[f"[{'green' if v > 0 else 'red'}]{v:.2f}[/]" for v in c.margin], "yes" if c.holds.all() else "no")
    console.print(t)


def paper_cmd(
    out: Annotated[Path, typer.Option("--out", file_okay=False, help="Folder for report.md, figures/ and recordings/.")],
    quick: Annotated[bool, typer.Option("--quick", help="Shorter trials and 2 replays per controller (≈ 3 min).")] = False,
    smoke: Annotated[bool, typer.Option("--smoke", hidden=True, help="~0.5 s trials, for tests of the pipeline.")] = False,
    report_only: Annotated[bool, typer.Option("--report-only", help="Run nothing: rewrite DIR/report.md from the recordings listed in DIR/run.json.")] = False,
    more: Annotated[Optional[str], typer.Option(
        "--controllers", help="Also run Table I, the pick-and-place replays and the push with these further "
                              "controllers (comma-separated, e.g. pd-gravity,computed-torque,rise,nn, or 'all' for every "
                              "registered one but of2 and pid) and add a \"more baselines\" section with their "
                              "per-step CPU cost.")] = None,
    gains: GainsFile = None,
    calibration: Annotated[Optional[Path], typer.Option("--calibration", exists=True, file_okay=False, help="Add a \"calibrated twin\" section from this `of2 calibrate` result folder (holds calibration.json).")] = None,
    calibrate: Annotated[bool, typer.Option("--calibrate", help="Run a small calibration (72 in-process trials on Ray) into DIR/calibration first and add its section.")] = False,
    sweep: Annotated[Optional[list[Path]], typer.Option("--sweep", exists=True, file_okay=False, help="Add the SALib sensitivity section of this `of2 sweep` folder (repeatable).")] = None,
    stability: Annotated[Optional[Path], typer.Option("--stability", exists=True, dir_okay=False, help="Add OF²'s stability map section from this map file (docs/data/stability-map.json, `python -m of2tools.studies.stability run`).")] = None,
    spawn: SpawnOpt = Spawn.auto,
    mode: Mode = "peer", connect: Connect = None, config: ZConfig = None, namespace: Namespace = DEFAULT_NS,
    json_out: Json = False,
) -> None:
    """Reproduce the paper: every experiment in one session of services, then DIR/report.md.

    Runs experiments 1–4 (the pick-and-place replays ten times per controller), the sensitivity study and the
    gain check, and writes DIR/report.md (Table I beside the paper's, Figures 2–6) from the recordings alone.
    """
    # here, not at the top: `of2 --help` and the other commands stay quick
    from of2tools.paper.run import PaperRun, planned_trials, run_all
    from of2tools.report.build import write_report


    setup_logging()
    if quick and smoke:
        raise typer.BadParameter("--quick and --smoke exclude each other")
    if calibrate and calibration is not None:
        raise typer.BadParameter("--calibrate runs a new calibration; --calibration uses an existing one: pick one")
    if calibrate:
        # here, not at the top: `of2 --help` and the other commands stay quick
        from of2tools.studies.calibrate import calibrate as run_calibration, small_plan

        console.print("[bold]calibrating the twin (small plan)…[/]")
        calibration = out / "calibration"
        try:
            run_calibration(small_plan(), calibration)
        except OF2Error as exc:
            raise fail(str(exc))
    twin = {"calibration": calibration, "sweeps": tuple(sweep or ()), "stability": stability}
    if report_only:

        try:
            run = PaperRun.from_dict(json.loads((out / "run.json").read_text(encoding="utf-8")))
            report = write_report(out, run, command=f"of2 paper --out {out} --report-only", **twin)
        except (OSError, ValueError) as exc:
            raise fail(f"cannot rewrite the report from {out / 'run.json'}: {exc}")
        except OF2Error as exc:
            raise fail(str(exc))
        console.print(f"report: [bold]{report}[/]")
        return
    plan = experiments.SMOKE if smoke else experiments.QUICK if quick else experiments.FULL
    extra, extra_gains = _more_controllers(more, gains)
    rec_dir = out / "recordings"
    rec_dir.mkdir(parents=True, exist_ok=True)
    wall0 = time.monotonic()
    try:
        with Prefetch() as prefetch:
            with Session(_cfg(mode, connect, config, namespace), rec_dir, spawn=spawn.value, announce=announce) as session, \
                    _Bar(planned_trials(plan, extra), f"of2 paper ({plan.name})") as bar:
                run = run_all(session, plan, bar, prefetch, controllers=extra, gains=extra_gains)
            if extra:
                # here, not at the top: `of2 --help` and the other commands stay quick
                from of2tools.bench.controllers import bench_section

                console.print("[bold]measuring every controller's per-step CPU cost…[/]")
                run.cost = bench_section(duration=min(2.0, plan.table_duration))
            trials_s = time.monotonic() - wall0
            run.wall_s["total"] = trials_s
            (out / "run.json").write_text(json.dumps(run.to_dict(), indent=1), encoding="utf-8")
            console.print("[bold]computing the report from the recordings…[/]")
            cmd = ("of2 paper --out " + str(out) + (" --quick" if quick else "") + (" --smoke" if smoke else "")
                   + (f" --controllers {','.join(extra)}" if extra else "") + (f" --gains {gains}" if gains else ""))
            report = write_report(out, run, command=cmd, prefetch=prefetch, **twin)
    except OF2Error as exc:
        raise fail(str(exc))
    wall = time.monotonic() - wall0
    if json_out:
        print_json({"report": str(report), "plan": plan.name, "wall_s": wall,
                    "files": [str(p) for p in run.all_files()], "problems": run.problems})
    else:
        console.print(f"report: [bold]{report}[/] ({len(run.all_files())} recordings, {wall:.0f} s)")


def _more_controllers(more: str | None, gains: Path | None) -> tuple[tuple[str, ...], dict[str, dict]]:
    """The further controllers of ``--controllers`` and their parameters from ``--gains`` (per-controller tables)."""
    from of2 import controllers  # with the imports below: only --controllers needs them

    # here, not at the top: `of2 --help` and the other commands stay quick
    from of2tools.run import gains_file

    if not more:
        if gains is not None:
            raise typer.BadParameter("--gains needs --controllers (it sets the further controllers' parameters)",
                                     param_hint="--gains")
        return (), {}
    known = controllers.names()
    names = [n for n in known if n not in ("of2", "pid", *controllers.EXPERIMENTS)] if more.strip() == "all" else \
        [n.strip() for n in more.split(",") if n.strip()]
    for n in names:
        if n not in known:
            raise typer.BadParameter(f"no controller named {n!r}; registered: {', '.join(known)}",
                                     param_hint="--controllers")
        if n in ("of2", "pid"):
            raise typer.BadParameter(f"{n} is in the paper's experiments already; name further controllers only",
                                     param_hint="--controllers")
    if len(set(names)) != len(names):
        raise typer.BadParameter("a controller is named twice", param_hint="--controllers")
    out: dict[str, dict] = {}
    if gains is not None:
        try:
            data = gains_file.read(gains)
            for n in names:
                g = gains_file.for_controller(data, n, gains, required=False)
                if g is not None:
                    out[n] = g
        except gains_file.GainsFileError as exc:
            raise typer.BadParameter(str(exc), param_hint="--gains") from None
    return tuple(names), out


def register(app: typer.Typer) -> None:
    """Add teach, compare, gains check and paper to ``app``, and pick-place / disturbance to ``of2 trial``."""
    app.command("teach")(teach_cmd)
    app.command("compare")(compare_cmd)
    app.command("paper")(paper_cmd)
    gains_app = typer.Typer(help="The paper's gain condition, Eq. (20).", no_args_is_help=True)
    gains_app.command("check")(gains_check_cmd)
    app.add_typer(gains_app, name="gains")
    trial_app.command("pick-place")(pick_place_cmd)
    trial_app.command("disturbance")(disturbance_cmd)

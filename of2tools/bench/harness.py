"""``of2 bench``: how fast the 1 kHz loop runs on this machine, measured in one go.

Every figure comes from the real code on the real transport:

- ``zenoh_rtt_us_p50/p99`` — the floor: bare Zenoh ping-pong between two processes
  with a JointState-sized payload, through the same :class:`of2.bus.Bus` set-up the
  services use (peer sessions on loopback, one listening; express, real-time priority,
  reliable, CongestionControl.BLOCK publishers; a FIFO channel pulled with a blocking
  ``recv``), answered at once with the same bytes.
- ``loop_rtt_us_p50/p99`` — the sim's own measure, in a lockstep trial with the three
  services as separate processes: from the moment state k is handed to Zenoh to the
  moment the command answering k is in the sim loop's hands (the controller's decode,
  validation, trajectory, OF² step, encode and both hops in between).
- ``lockstep_realtime_factor`` — simulated s per wall s of that trial's loop (a 20 s
  OF² trial; ``--quick``: 5 s), recorder on; the trial must record every message.
- ``inprocess_realtime_factor`` — the same trial with BaxterSim, OF2Law and the
  trajectory in one loop in this process, no bus and no recorder: the ceiling (median of
  :data:`INPROCESS_TRIALS` such trials, as are the other ``inprocess_*`` figures).
- ``realtime_deadline_miss_ratio`` and ``realtime_jitter_us_p50/p99/max`` — a 60 s
  (``--quick``: 10 s) trial in realtime timing at 1 kHz with the recorder on: the share
  of steps whose command missed its deadline (0.9 ms after the state), and how late
  each tick started against the 1 kHz wall-clock grid.
- ``realtime_floor_miss_ratio``, ``realtime_floor_jitter_us_p99/max`` — the machine's
  floor for those, just before the realtime trial: a bare 1 kHz tick loop with the sim's
  scheduling and wait (:func:`tick_floor`); its misses are ticks woken after the command
  deadline, which no loop can beat.
- ``realtime_floor_rtt_us_p50/p99``, ``realtime_floor_rtt_miss_ratio`` — the transport's
  floor at the loop's pace, just after: the bare ping-pong of ``zenoh_rtt_us_*`` with one
  round trip a millisecond (:func:`zenoh_rtt` ``period_s``), so that both ends sleep between
  round trips as the loop's do; its misses are round trips longer than the deadline.
- ``realtime_overruns`` — ticks of the realtime trial that started more than a period late,
  after which the loop restarted its grid (:class:`of2.service.TickGrid`).
- ``of2_step_us`` / ``pid_step_us`` — one OF² law step (services/controller/of2_equations.py)
  and one step of the sim firmware's factory position PID as the sim runs it
  (services/sim/firmware.py: ``Firmware.step`` in raw position mode, gravity compensation
  off, so the PID without the limiter and the gravity model), median over batches.
- ``recorder_msgs_per_s`` / ``recorder_lost`` — a recorder process sustaining a blast of
  JointStates from another process over Zenoh, timed from the first publication to the
  last message written; lost = published minus distinct sequence numbers in the MCAP.

:func:`run_bench` returns one flat map with exactly :data:`KEYS` (the table of figures,
:mod:`of2tools.bench.figures`); a part that was not run (see :class:`BenchConfig` ``parts``)
has None. The parts live one role to a file: :mod:`~of2tools.bench.inprocess` (step costs, the
in-process loop), :mod:`~of2tools.bench.helpers` (the helper processes: ping, pong, ticks,
viewer, blast), :mod:`~of2tools.bench.trials` (idle, lockstep, realtime and scale trials
through the services), :mod:`~of2tools.bench.recorder` (the recorder blast),
:mod:`~of2tools.bench.procfs` (what is read from /proc). This module runs them and derives
the figures that combine them.
"""

from __future__ import annotations


from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from of2.service import CPU_AFFINITY_ENV, RT_PRIORITY_ENV

from of2tools.bench.config import PARTS, SERVICE_NAMES, TRIAL_S, BenchConfig, Progress, quiet
from of2tools.bench.figures import FIGURES, KEYS, NOT_NUMERIC, TARGETS, check_targets, read, target_rows
from of2tools.bench.helpers import FLOOR_LATE_S, sample_state, tick_floor, zenoh_rtt
from of2tools.bench.inprocess import INPROCESS_TRIALS, inprocess_trial, inprocess_trials, step_costs
from of2tools.bench.procfs import machine_info, rt_neighbours
from of2tools.bench.recorder import recorder_throughput
from of2tools.bench.trials import scale_payloads, service_trials

# What the bench's callers (of2 bench, the tests) take from here besides run_bench.
__all__ = ["BenchConfig", "FLOOR_LATE_S", "KEYS", "PARTS", "TARGETS", "check_targets", "derive", "inprocess_trial",
           "inprocess_trials", "machine_info", "median_figures", "rt_neighbours", "run_bench", "sample_state",
           "step_costs", "target_rows", "tick_floor", "zenoh_rtt"]


def run_bench(cfg: BenchConfig | None = None, progress: Progress = quiet) -> tuple[dict[str, Any], dict[str, Any]]:
    """Measure the parts in ``cfg.parts``.

    Returns:
        ``(figures, details)``: figures has exactly :data:`KEYS` (None for parts not
        run); details holds the raw results behind them (paths, extra percentiles,
        problems found by the trials).
    """
    cfg = cfg or BenchConfig()
    out = Path(cfg.out_dir or tempfile.mkdtemp(prefix="of2-bench-"))
    out.mkdir(parents=True, exist_ok=True)
    fig: dict[str, Any] = {k: None for k in KEYS}
    fig.update(machine_info())
    wanted = {RT_PRIORITY_ENV: None if cfg.rt_priority is None else ("off" if cfg.rt_priority == 0
                                                                      else str(cfg.rt_priority)),
              CPU_AFFINITY_ENV: cfg.cpu_affinity}
    saved = {k: os.environ.get(k) for k in wanted}
    for k, v in wanted.items():  # inherited by the service and helper processes
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v
    try:
        fig, det = _run_parts(cfg, out, fig, progress)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    fig["machine"] += ", " + _scheduling_text(cfg, det.get("scheduling"))
    return fig, det


def median_figures(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The figures of several bench runs as one: each numeric key the median over the runs
    that measured it (None if none did); the targets judged on those medians; the rest
    (scheduling, scale, the machine) from the last run, with ``machine`` saying how many runs the medians are of. ``runs`` keeps every
    run's numeric figures, ``repeat`` their number.

    Raises:
        ValueError: no runs.
    """
    if not runs:
        raise ValueError("median_figures needs at least one run")
    out: dict[str, Any] = dict(runs[-1])
    numeric = [k for k in KEYS if k not in NOT_NUMERIC]
    for k in numeric:
        vals = [r[k] for r in runs if isinstance(r.get(k), (int, float)) and not isinstance(r.get(k), bool)]
        out[k] = float(np.median(vals)) if vals else None
    if len(runs) > 1:
        out["machine"] = f"median of {len(runs)} runs; last run: {runs[-1]['machine']}"
    out["targets"] = target_rows(out)  # judged on the medians, each floor the median of its own runs
    out["runs"] = [{k: r.get(k) for k in numeric} | {"machine": r.get("machine")} for r in runs]
    out["repeat"] = len(runs)
    return out


def _scheduling_text(cfg: BenchConfig, sched: dict | None) -> str:
    """What the services asked for and what they got, in words."""
    asked = ("ordinary scheduling asked" if cfg.rt_priority == 0 else
             f"SCHED_FIFO {cfg.rt_priority} asked" if cfg.rt_priority else "default scheduling (SCHED_FIFO where permitted)")
    if not sched:
        return asked
    return asked + "; got " + "; ".join(_sched_one(n, v) for n, v in sched.items())


def _sched_one(name: str, v: dict) -> str:
    if not v:
        return f"{name} unknown"
    pol = v["policy"] + (f" {v['priority']}" if v.get("priority") else "")
    return f"{name} {pol} on CPU {','.join(map(str, v['cpus']))}"


def _run_parts(cfg: BenchConfig, out: Path, fig: dict[str, Any], progress: Progress) -> tuple[dict, dict]:
    det: dict[str, Any] = {"config": {k: (str(v) if isinstance(v, Path) else v)
                                      for k, v in cfg.__dict__.items()}, "out_dir": str(out)}
    if "steps" in cfg.parts:
        progress("control-law step cost", 0.0)
        det["steps"] = step_costs(cfg.step_samples)
    if "inprocess" in cfg.parts:
        det["inprocess"] = inprocess_trials(cfg.lockstep_s, INPROCESS_TRIALS, progress)
    if "zenoh" in cfg.parts:
        det["zenoh"] = zenoh_rtt(cfg.rtt_samples, progress, log=out / "bench-helpers.log")
    if {"lockstep", "realtime", "scale"} & set(cfg.parts):
        det.update(service_trials(cfg, out, progress))
    if "controllers" in cfg.parts:  # every controller's per-step CPU cost, the NN's against its size
        # deferred: it imports every controller plug-in (their numba kernels), wanted only here
        from of2tools.bench.controllers import bench_section

        full = cfg.lockstep_s >= 20.0  # --quick: half-length loops
        det["controllers"] = bench_section(duration=2.0 if full else 1.0, nn_duration=1.0 if full else 0.5,
                                           progress=progress)
    if "recorder" in cfg.parts:
        det["recorder"] = recorder_throughput(cfg.recorder_messages, out, progress)
    if "scale" in cfg.parts:
        det["scale_payloads"] = scale_payloads(cfg, out, progress)
    for f in FIGURES:  # every figure read from where the table says
        if f.row is not None:
            fig[f.key] = read(det, f.row)
    derive(fig, det)
    return fig, det


_SCALE_FIELDS = ("cpu_us_per_step", "cpu_us_per_step_total", "loop_rtt_us_p50", "realtime_factor")


def derive(fig: dict[str, Any], det: dict[str, Any]) -> None:
    """Figures computed from others of the same run: the per-service sums (CPU per step,
    idle), the scheduling and scale summaries, the loop/bare ratio, the lockstep floor, one
    20 s in-process trial's CPU, and the targets with their floors (:func:`target_rows`).

    The floor is the lockstep factor the loop would reach if a step cost nothing but the
    bare Zenoh round trip and the in-process step (sim + law, no bus), both measured in
    this run: ``dt / (rtt_p50 + step)`` = 1000 µs / (rtt µs + step µs). The step is the
    in-process loop's CPU time per step where measured (its wall time otherwise): the bench
    process runs with ordinary scheduling, so on a loaded machine its wall time counts the
    waits for a CPU that the real-time loop does not have; on an idle machine the two agree."""
    cpu = [fig.get(f"cpu_us_per_step_{n}") for n in SERVICE_NAMES]
    if all(v is not None for v in cpu):
        fig["cpu_us_per_step_total"] = sum(cpu)
    if det.get("idle"):
        fig["idle_cpu_percent"] = sum(det["idle"].values())
    if det.get("scheduling"):
        fig["scheduling"] = dict(det["scheduling"])
    if "realtime_rt_neighbours" in det:
        fig["realtime_rt_neighbours"] = len(det["realtime_rt_neighbours"])
    if "scale_payloads" in det:
        trials = det.get("scale_trials") or {}
        fig["scale"] = {"viewers": {k: {kk: v[kk] for kk in _SCALE_FIELDS} for k, v in trials.get("viewers", {}).items()},
                        "contacts": {kk: trials["contacts"][kk] for kk in _SCALE_FIELDS} if trials else None,
                        "payload_bytes": det["scale_payloads"]}
    if fig.get("inprocess_cpu_us_per_step") is not None:
        fig["inprocess_cpu_s_per_trial"] = fig["inprocess_cpu_us_per_step"] * 1e-6 * TRIAL_S / 0.001
    bare, loop = fig.get("zenoh_rtt_us_p50"), fig.get("loop_rtt_us_p50")
    if bare and loop:
        fig["loop_rtt_ratio"] = loop / bare
    step = fig.get("inprocess_cpu_us_per_step") or fig.get("inprocess_step_us")
    if bare and step:
        fig["lockstep_floor_factor"] = 1000.0 / (bare + step)
        if fig.get("lockstep_realtime_factor"):
            fig["lockstep_floor_ratio"] = fig["lockstep_realtime_factor"] / fig["lockstep_floor_factor"]
    fig["targets"] = target_rows(fig)



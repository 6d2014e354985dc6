"""The bench's in-process figures: the cost of one step's parts (the OF² law, the clip, the
firmware and physics) measured alone, and the default lockstep trial on the in-process runner
(:mod:`of2tools.run.inprocess`, the trial core with the controller's ``Answerer`` and no bus),
the ceiling the services' loop is compared with."""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np

from of2 import robot, wire

from of2tools.bench.config import TRIAL_S, Progress, quiet


def _median_batch_us(fn: Callable[[], Any], n: int, batches: int = 5) -> float:
    """Median over ``batches`` of the mean cost of ``fn()`` in µs (each batch ``n`` calls)."""
    fn()  # warm caches
    per = []
    for _ in range(batches):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        per.append((time.perf_counter() - t0) / n * 1e6)
    return float(np.median(per))


def step_costs(n: int = 20_000) -> dict[str, float]:
    """Cost of one control-law step, µs: ``of2_step_us`` (OF2Law.step on a moving
    reference) and ``pid_step_us`` (the sim firmware's factory PID on its production path:
    ``Firmware.step`` in raw position mode with gravity compensation off),
    plus ``firmware_position_step_us`` (the whole position-mode firmware tick:
    rate limiter, PID and gravity model) for context."""
    # deferred (as below): importing the services' laws and physics loads their numba kernels
    from services.controller.of2_equations import OF2Law
    from services.sim.firmware import Firmware, tuned_pid_gains

    law = OF2Law()
    rng = np.random.default_rng(0)
    q = robot.PAPER_Q0 + rng.normal(0, 0.01, robot.N_JOINTS)
    qs = [q + 0.001 * i for i in range(16)]
    q_d = robot.PAPER_Q0.copy()
    i = [0]

    def of2_step() -> None:
        i[0] = (i[0] + 1) & 15
        law.step(qs[i[0]], q_d)

    # The PID alone as the sim runs it: one raw-position tick (setpoint = command, no
    # limiter) without gravity compensation, through Firmware.step and the compiled tick.
    pid = Firmware(tuned_pid_gains("sea"), gravity_comp=False)
    pid.reset(robot.PAPER_Q0)
    q_pid = robot.PAPER_Q0 + rng.normal(0, 0.01, robot.N_JOINTS)
    qd_pid = rng.normal(0, 0.1, robot.N_JOINTS)
    out = {"of2_step_us": _median_batch_us(of2_step, n),
           "pid_step_us": _median_batch_us(
               lambda: pid.step(wire.RAW_POSITION_MODE, robot.PAPER_Q0, q_pid, qd_pid), n)}
    fw = Firmware(tuned_pid_gains("sea"))
    fw.reset(robot.PAPER_Q0)
    qd = np.zeros(robot.N_JOINTS)
    target = robot.PAPER_Q0 + 0.01
    out["firmware_position_step_us"] = _median_batch_us(
        lambda: fw.step(wire.POSITION_MODE, target, robot.PAPER_Q0, qd), max(10, n // 4))
    return out


# --------------------------------------------------------------------------- in-process ceiling


def inprocess_trial(duration: float, progress: Progress = quiet) -> dict[str, float]:
    """A default OF² lockstep trial on the in-process runner (:func:`of2tools.run.inprocess.run_inprocess`,
    what sweeps and studies run), no bus and no recording.

    Returns ``realtime_factor`` (sim s / wall s), ``step_us`` (wall µs per step), the share of
    the trial's wall time its physics steps take (``physics_share``: the trial's own commands
    stepped again through a fresh BaxterSim of its SimConfig, timed alone), ``cpu_us_per_step``
    (this thread's CPU time per step: the figure a loaded machine does not inflate much) and
    ``trials_per_hour_per_core`` (20 s trials one core's CPU runs in an hour).
    """
    # deferred: importing the sim and the runner loads their numba kernels (seconds), wanted only here
    from of2tools.run.inprocess import run_inprocess
    from of2tools.run.trial import TrialSpec
    from services.sim.physics import BaxterSim

    spec = TrialSpec(controller="of2", duration=duration)
    res = run_inprocess(spec, progress=lambda t, d: progress("in-process trial", t / d))
    steps, dt = res.steps, res.sim_config.timestep
    sim = BaxterSim(res.sim_config)
    sim.reset(np.asarray(spec.q0))
    commands = res.data.commands["command"]
    p0 = time.perf_counter()
    for k in range(steps):
        sim.step(wire.TORQUE_MODE, commands[k])
    physics = time.perf_counter() - p0
    cpu_step = res.cpu_s / steps
    return {"realtime_factor": duration / res.wall_s, "step_us": res.wall_s / steps * 1e6,
            "physics_share": min(1.0, physics / res.wall_s), "cpu_us_per_step": cpu_step * 1e6,
            "trials_per_hour_per_core": 3600.0 / (cpu_step * TRIAL_S / dt)}


# The in-process figures are the median of this many trials: one trial (0.15 s of CPU with
# --quick) is as short as a burst of other load on a shared machine, which moved single-trial
# figures by up to 2× between minutes (docs/performance.md).
INPROCESS_TRIALS = 5


def inprocess_trials(duration: float, n: int = INPROCESS_TRIALS, progress: Progress = quiet) -> dict:
    """:func:`inprocess_trial` ``n`` times (odd ``n``): each figure the median over the trials
    (the same trial's for the CPU per step and the trials per hour, which fall as it rises),
    and every trial's figures under ``"trials"``."""
    if n < 1 or n % 2 == 0:
        raise ValueError(f"the number of in-process trials must be odd and >= 1, not {n}")
    runs = []
    for i in range(n):
        runs.append(inprocess_trial(duration, lambda stage, f, i=i: progress(stage, (i + f) / n)))
    out: dict = {k: float(np.median([r[k] for r in runs])) for k in runs[0]}
    out["trials"] = runs
    return out



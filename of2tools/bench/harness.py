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

:func:`run_bench` returns one flat map with exactly :data:`KEYS`; a part that was not
run (see :class:`BenchConfig` ``parts``) has None. ``python -m of2tools.bench.harness ping|pong|blast``
are the helper processes.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from of2 import codec, robot, wire
from of2.bus import Bus, BusConfig, free_tcp_port
from of2.errors import ServiceUnavailable

KEYS = (
    "zenoh_rtt_us_p50", "zenoh_rtt_us_p99",
    "loop_rtt_us_p50", "loop_rtt_us_p99",
    "lockstep_realtime_factor", "inprocess_realtime_factor",
    "realtime_deadline_miss_ratio",
    "realtime_jitter_us_p50", "realtime_jitter_us_p99", "realtime_jitter_us_max",
    "realtime_overruns",  # ticks more than a period late, after which the loop restarts its grid (2026-12-16)
    # the machine's own floor for those: a bare tick loop with the sim's scheduling, same run
    "realtime_floor_miss_ratio", "realtime_floor_jitter_us_p99", "realtime_floor_jitter_us_max",
    # the bare Zenoh round trip paced at 1 kHz as the realtime loop is, same run (2026-12-16)
    "realtime_floor_rtt_us_p50", "realtime_floor_rtt_us_p99", "realtime_floor_rtt_miss_ratio",
    # other real-time processes (not the bench's) seen on the loop's CPUs meanwhile
    "realtime_rt_neighbours",
    "of2_step_us", "pid_step_us",
    "recorder_msgs_per_s", "recorder_lost",
    "recorder_cpu_us_per_msg",  # issue 13: the recorder's CPU per message of the blast (robust on a shared machine)
    # issue 13: CPU per step, the lockstep floor, the in-process engine's throughput, memory, idle
    "cpu_us_per_step_sim", "cpu_us_per_step_controller", "cpu_us_per_step_recorder", "cpu_us_per_step_total",
    "loop_rtt_ratio", "lockstep_floor_factor", "lockstep_floor_ratio",
    "inprocess_step_us", "inprocess_cpu_us_per_step", "inprocess_trials_per_hour_per_core",
    "rss_peak_mb_sim", "rss_peak_mb_controller", "rss_peak_mb_recorder",
    "idle_cpu_percent", "scheduling", "scale",
    "cpu_count", "cpu_model", "machine",
)

PARTS = ("steps", "inprocess", "zenoh", "lockstep", "realtime", "recorder", "controllers", "scale")
SERVICE_NAMES = ("sim", "controller", "recorder")
# The scale part: extra viewers subscribed to <ns>/** beside a short lockstep trial, and
# ping-pong payload sizes (bytes; 541 is a JointState).
SCALE_VIEWERS = (0, 1, 4)
SCALE_PAYLOADS = (541, 2048, 8192, 32768)
# A 20 s trial (the paper's length) for the in-process engine's trials per hour per core.
TRIAL_S = 20.0

# The targets of issue #6 on a 2-core machine: (key, comparison, bound, what it means).
TARGETS = (
    ("loop_rtt_us_p50", "<=x", 1.3, "≤ 1.3× bare Zenoh"),
    ("lockstep_realtime_factor", ">=", 5.0, "≥ 5× (recording)"),
    ("inprocess_realtime_factor", ">=", 30.0, "≥ 30×"),
    ("cpu_us_per_step_total", "<=", 350.0, "≤ 350 µs (issue 13)"),
    ("lockstep_floor_ratio", ">=", 0.7, "≥ 0.7 × floor (issue 13)"),
    ("idle_cpu_percent", "<=", 1.0, "≤ 1 % of a core (issue 13)"),
    ("realtime_deadline_miss_ratio", "<=", 0.001, "≤ 0.1 %"),
    ("realtime_jitter_us_p99", "<=", 200.0, "≤ 200 µs"),
    ("of2_step_us", "<=", 10.0, "≤ 10 µs"),
    ("recorder_msgs_per_s", ">=", 40000.0, "≥ 40,000 msg/s (issue 13)"),
    ("recorder_lost", "<=", 0, "0"),
)


@dataclass(frozen=True)
class BenchConfig:
    """What to measure and for how long.

    Attributes:
        lockstep_s: simulated length of the lockstep and in-process trials (s).
        realtime_s: length of the realtime trial (s of wall and sim time).
        rtt_samples: ping-pong round trips timed (after a warm-up).
        recorder_messages: JointStates blasted at the recorder.
        step_samples: law steps per timing batch (5 batches; the median is reported).
        parts: which of :data:`PARTS` to run; the others report None.
        out_dir: where trial recordings and service logs go (default: a temporary folder).
        rt_priority: run the loop's processes (sim, controller and the ping-pong pair)
            under SCHED_FIFO at this priority (``OF2_RT_PRIORITY``, see
            :func:`of2.service.realtime_priority`); None: the services' default
            (SCHED_FIFO :data:`of2.service.DEFAULT_RT_PRIORITY` where permitted); 0:
            ordinary scheduling.
        cpu_affinity: ``OF2_CPU_AFFINITY`` for the services and helpers (``auto``, ``off`` or a
            CPU list, see :func:`of2.service.cpu_affinity`); None: the default (auto).
        scale_s: simulated length of each short lockstep trial of the scale part (s).
        idle_s: how long the idle services are watched for ``idle_cpu_percent`` (s).
    """

    lockstep_s: float = 20.0
    realtime_s: float = 60.0
    rtt_samples: int = 5000
    recorder_messages: int = 100_000
    step_samples: int = 20_000
    parts: tuple[str, ...] = PARTS
    out_dir: Path | None = None
    rt_priority: int | None = None
    cpu_affinity: str | None = None
    scale_s: float = 2.0
    idle_s: float = 10.0

    def __post_init__(self) -> None:
        if self.rt_priority is not None and not (isinstance(self.rt_priority, int) and 0 <= self.rt_priority <= 98):
            raise ValueError(f"rt_priority must be an integer in 0..98 (0: ordinary scheduling), not {self.rt_priority!r}")
        if self.cpu_affinity is not None and not isinstance(self.cpu_affinity, str):
            raise ValueError(f"cpu_affinity must be 'auto', 'off' or a CPU list, not {self.cpu_affinity!r}")
        unknown = set(self.parts) - set(PARTS)
        if unknown:
            raise ValueError(f"unknown bench part(s) {sorted(unknown)}; known: {', '.join(PARTS)}")
        for name in ("lockstep_s", "realtime_s", "scale_s", "idle_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.01 <= v <= 3600):
                raise ValueError(f"{name} must be a duration in [0.01, 3600] s, not {v!r}")
        for name in ("rtt_samples", "recorder_messages", "step_samples"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 10):
                raise ValueError(f"{name} must be an integer ≥ 10, not {v!r}")

    @classmethod
    def quick(cls, **changes: Any) -> "BenchConfig":
        """Shorter runs for a smoke test (CI): 5 s lockstep, 10 s realtime."""
        return replace(cls(lockstep_s=5.0, realtime_s=10.0, rtt_samples=2000, recorder_messages=20_000,
                           step_samples=5000, scale_s=1.0, idle_s=5.0), **changes)


Progress = Callable[[str, float], None]  # (stage description, fraction done 0..1)


def _quiet(_stage: str, _fraction: float) -> None:
    pass


# --------------------------------------------------------------------------- machine


def machine_info() -> dict[str, Any]:
    """cpu_count, cpu_model and a one-line description of this machine."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        load = "load average %.2f %.2f %.2f at start" % os.getloadavg()
    except OSError:
        load = "load average unknown"
    from importlib.metadata import PackageNotFoundError, version

    def ver(dist: str) -> str:
        try:
            return version(dist)
        except PackageNotFoundError:
            return "?"

    desc = (f"{platform.system()} {platform.release()} {platform.machine()}, {os.cpu_count()} CPU(s) {model}, "
            f"Python {platform.python_version()}, eclipse-zenoh {ver('eclipse-zenoh')}, "
            f"mujoco {ver('mujoco')}, {load}")
    return {"cpu_count": os.cpu_count(), "cpu_model": model, "machine": desc}


# --------------------------------------------------------------------------- step costs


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


def inprocess_trial(duration: float, progress: Progress = _quiet) -> dict[str, float]:
    """The lockstep trial's work with no bus: BaxterSim + OF2Law + trajectory, one loop.

    Per step exactly what sim and controller do between them: the sim's state (its rows,
    as the sim service takes them for its message), the reference at its time, one OF²
    step on the measured positions, the clip, one firmware + physics step. Returns
    ``realtime_factor`` (sim s / wall s), ``step_us`` (wall µs per step), the share of time
    in physics (``physics_share``), ``cpu_us_per_step``
    (this process's CPU time per step: the figure a loaded machine does not inflate much)
    and ``trials_per_hour_per_core`` (20 s trials one core's CPU runs in an hour).
    """
    from services.controller.core import clip_effort
    from services.controller.of2_equations import OF2Law
    from services.controller.trajectories import from_spec
    from services.sim.physics import BaxterSim, SimConfig

    from of2tools.run.trial import TrialSpec, sim_config

    spec = TrialSpec(controller="of2", duration=duration)
    sim = BaxterSim(SimConfig(**sim_config(spec)))
    sim.reset(np.asarray(spec.q0))
    traj = from_spec(spec.trajectory_spec())
    law = OF2Law(dt=sim.config.timestep)
    steps = int(round(duration / sim.config.timestep))
    physics = 0.0
    every = max(1, steps // 50)
    rows = np.empty((5, robot.N_JOINTS))  # the state as the sim service takes it (BaxterSim.state_into)
    c0 = time.process_time()
    t0 = time.perf_counter()
    for k in range(steps):
        sim.state_into(rows)
        q_d = traj.sample(sim.time).q
        tau = law.step(rows[0], q_d)
        clip_effort(tau)  # the controller's clip (services/controller/core.py; OF² stays finite here)
        p0 = time.perf_counter()
        sim.step(wire.TORQUE_MODE, tau)
        physics += time.perf_counter() - p0
        if k % every == 0:
            progress("in-process loop", k / steps)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0
    cpu_step = cpu / steps
    return {"realtime_factor": duration / wall, "step_us": wall / steps * 1e6, "physics_share": physics / wall,
            "cpu_us_per_step": cpu_step * 1e6,
            "trials_per_hour_per_core": 3600.0 / (cpu_step * TRIAL_S / sim.config.timestep)}


# The in-process figures are the median of this many trials: one trial (0.15 s of CPU with
# --quick) is as short as a burst of other load on a shared machine, which moved single-trial
# figures by up to 2× between minutes (docs/performance.md, issue 13).
INPROCESS_TRIALS = 5


def inprocess_trials(duration: float, n: int = INPROCESS_TRIALS, progress: Progress = _quiet) -> dict:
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


# --------------------------------------------------------------------------- bare Zenoh


PING, PONG = "bench/ping", "bench/pong"
# Offered load of the recorder test (msg/s): above issue 13's 40,000 msg/s target, evenly
# paced (a sender that cannot keep the pace sends as fast as it can: "blast publisher" in the table).
BLAST_RATE = 50_000.0


def sample_state(seq: int = 0, t: float = 0.0, trial_id: str | None = None) -> dict:
    """A JointState like the sim's (realistic values and trial id length)."""
    rng = np.random.default_rng(seq)
    vec = lambda: (robot.PAPER_Q0 + rng.normal(0, 0.1, robot.N_JOINTS)).tolist()  # noqa: E731
    return {"seq": seq, "t": t, "trial_id": trial_id or "tracking-of2-w1-m0-sea-20260101T000000-000000",
            "names": list(robot.JOINT_NAMES), "position": vec(), "velocity": vec(), "effort": vec(),
            "commanded_effort": vec(), "gravity_model_effort": vec(), "mode": wire.TORQUE_MODE, "holding": False}


def _helper(role: str, *args: str, log: Path | None = None, stdin: int = subprocess.DEVNULL) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "of2tools.bench.harness", role, *args]
    out = open(log, "ab") if log else subprocess.DEVNULL
    try:
        return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=out, stdin=stdin,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})
    finally:
        if log:
            out.close()


def zenoh_rtt(n: int = 5000, progress: Progress = _quiet, log: Path | None = None,
              payload_bytes: int = 0, period_s: float = 0.0, pids: set[int] | None = None) -> dict[str, float]:
    """Bare Zenoh round trip (µs) between two helper processes.

    ``ping`` plays the sim (it listens; express, real-time priority publisher; FIFO
    channel with blocking recv), ``pong`` the controller (it connects, and answers every
    ping with the same bytes at once). Both take the services' scheduling and CPU
    affinity (``OF2_RT_PRIORITY``, ``OF2_CPU_AFFINITY``, see :mod:`of2.service`).
    ``payload_bytes`` pads the JointState-sized payload to that size (0: as it is).
    ``period_s`` > 0 paces the pings as the realtime loop paces its states: ping ``i`` goes
    out at ``t0 + i·period_s`` (the sim's wait, :func:`of2.service.spin_until`, on its
    :class:`of2.service.TickGrid`: after a stall the pings stay paced), so both
    sides sleep between round trips, as the loop's do; 0 sends each ping as soon as the
    last answer is in (the lockstep loop's pattern).
    Returns ``p50``, ``p99``, ``payload_bytes``, ``cpu_us_per_rtt`` (the ping side's
    CPU time per round trip: its Python thread and its Zenoh threads) and ``miss_ratio``
    (the share of round trips longer than the realtime loop's command deadline,
    :data:`FLOOR_LATE_S`). ``pids``, when given, receives the helpers' pids.
    """
    if not (math.isfinite(period_s) and period_s >= 0.0):
        raise ValueError(f"period_s must be a finite number >= 0, not {period_s!r}")
    ns = f"bench-rtt-{os.getpid()}"
    for attempt in range(PORT_ATTEMPTS):
        try:
            return _ping_pong(f"tcp/127.0.0.1:{free_tcp_port()}", ns, n, payload_bytes, progress, log,
                              period_s, pids)
        except _PortTaken:
            # free_tcp_port's port was free a moment ago; someone else on the machine took it first
            if attempt == PORT_ATTEMPTS - 1:
                raise RuntimeError(f"the ping helper found {PORT_ATTEMPTS} free ports taken before it could "
                                   "listen on them; is something opening many ports on 127.0.0.1?") from None
    raise AssertionError("unreachable")


# zenoh_rtt tries this many free ports (a port free a moment ago can be taken before the helper listens).
PORT_ATTEMPTS = 3
# The ping helper's exit code when its listening port was taken meanwhile (EX_TEMPFAIL).
_EXIT_PORT_TAKEN = 75


class _PortTaken(Exception):
    pass


def _ping_pong(endpoint: str, ns: str, n: int, payload_bytes: int, progress: Progress,
               log: Path | None, period_s: float = 0.0, pids: set[int] | None = None) -> dict[str, float]:
    ping = _helper("ping", endpoint, ns, str(n), str(payload_bytes), str(int(round(period_s * 1e6))), log=log)
    pong = _helper("pong", endpoint, ns, log=log)
    if pids is not None:
        pids.update((ping.pid, pong.pid))
    try:
        deadline = time.monotonic() + 120.0 + n * 0.01
        result = None
        while result is None:
            line = ping.stdout.readline()
            if not line:
                code = ping.wait()
                if code == _EXIT_PORT_TAKEN:
                    raise _PortTaken()
                raise RuntimeError(f"the ping helper ended without a result (exit code {code})")
            msg = json.loads(line)
            if "progress" in msg:
                progress("Zenoh ping-pong", msg["progress"])
            else:
                result = msg
            if time.monotonic() > deadline:
                raise RuntimeError("the ping-pong did not finish in time")
    finally:
        for p in (ping, pong):
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    return result


def _ping(endpoint: str, ns: str, n: int, size: int = 0, period_us: int = 0) -> None:
    from of2.service import TickGrid, cpu_affinity, fine_timer_slack, realtime_priority, spin_until

    realtime_priority("sim")
    cpu_affinity("sim")
    period = period_us * 1e-6
    if period:
        fine_timer_slack()  # as the sim's loop thread
    payload = codec.encode(sample_state())
    if size > len(payload):
        payload += b"\x01" * (size - len(payload))  # padding: the bytes are only echoed
    try:
        bus = Bus(BusConfig(mode="peer", listen=(endpoint,), namespace=ns), source="bench-ping")
    except ServiceUnavailable as exc:
        if "Address already in use" in str(exc):
            raise SystemExit(_EXIT_PORT_TAKEN) from None
        raise
    with bus:
        pub = bus.publisher(PING, express=True, realtime=True)
        ch = bus.channel(PONG, capacity=64)
        deadline = time.monotonic() + 60.0
        while ch.recv(0.05) is None:  # until the helper answers: both ways are declared
            if time.monotonic() > deadline:
                raise SystemExit("the pong helper did not answer within 60 s")
            pub.put_bytes(payload)
        while ch.recv(0.1) is not None:  # drain the warm-up answers
            pass
        warm = 200
        rtt = np.empty(n)
        cpu0 = None
        grid = TickGrid(time.perf_counter(), period) if period else None  # the realtime sim's schedule
        for i in range(n + warm):
            if i == warm:
                cpu0 = time.process_time()
            if grid is not None:
                grid.woke(i, spin_until(grid.due(i)))
            t0 = time.perf_counter()
            pub.put_bytes(payload)
            if ch.recv(5.0) is None:
                raise SystemExit("a ping went unanswered for 5 s")
            if i >= warm:
                rtt[i - warm] = time.perf_counter() - t0
            if i % 500 == 0:
                print(json.dumps({"progress": i / (n + warm)}), flush=True)
        cpu = time.process_time() - cpu0
        pub.put_bytes(b"\x00")  # msgpack 0: "stop"
        time.sleep(0.2)
    us = rtt * 1e6
    print(json.dumps({"p50": float(np.percentile(us, 50)), "p99": float(np.percentile(us, 99)),
                      "payload_bytes": len(payload), "cpu_us_per_rtt": cpu / n * 1e6,
                      "miss_ratio": float(np.mean(rtt > FLOOR_LATE_S)), "period_us": period_us}), flush=True)


def _pong(endpoint: str, ns: str) -> None:
    from of2.service import cpu_affinity, realtime_priority

    realtime_priority("controller")
    cpu_affinity("controller")
    with Bus(BusConfig(mode="peer", connect=(endpoint,), namespace=ns), source="bench-pong") as bus:
        pub = bus.publisher(PONG, express=True, realtime=True)
        ch = bus.channel(PING, capacity=64)
        while True:
            item = ch.recv(60.0)
            if item is None or item[1] == b"\x00":
                return
            pub.put_bytes(item[1])


# The realtime loop's command deadline within a tick (services/sim: tick + 0.9 dt): a bare
# tick woken later than this leaves no time for any command, whatever the loop costs.
FLOOR_LATE_S = 0.0009
# The floor's tick loop runs as long as the realtime trial, at most this long (s).
FLOOR_MAX_S = 20.0
# The paced ping-pong of the floor: one round trip a millisecond for as long as the realtime
# trial, at most this long (s).
FLOOR_RTT_MAX_S = 10.0


def tick_floor(duration: float, log: Path | None = None, pids: set[int] | None = None) -> dict[str, float]:
    """The machine's own floor for the realtime figures: a bare 1 kHz tick loop in a helper
    process with the sim's scheduling (``OF2_RT_PRIORITY``/``OF2_CPU_AFFINITY`` as the sim
    takes them) and the sim's wait (:func:`of2.service.spin_until` on a
    :class:`of2.service.TickGrid`), doing nothing else.

    Returns ``miss_ratio`` (the share of ticks woken more than :data:`FLOOR_LATE_S` late:
    a lower bound on the realtime trial's deadline misses that no cut in our code can
    beat), ``jitter_us`` (p50, p99, max of the wake-up lateness), ``ticks`` and ``scheduling``.
    ``pids``, when given, receives the helper's pid (so a :class:`_NeighbourWatch` leaves it out).
    """
    proc = _helper("ticks", str(int(round(duration * 1000))), log=log)
    if pids is not None:
        pids.add(proc.pid)
    try:
        out, _ = proc.communicate(timeout=duration + 60.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise RuntimeError("the tick-loop helper did not finish in time") from None
    if proc.returncode != 0 or not out:
        raise RuntimeError(f"the tick-loop helper failed (exit code {proc.returncode})")
    return json.loads(out.decode().strip().splitlines()[-1])


_RT_POLICIES = {1: "SCHED_FIFO", 2: "SCHED_RR", 6: "SCHED_DEADLINE"}


def rt_neighbours(cpus: set[int], exclude: set[int]) -> dict[int, dict]:
    """User processes other than ``exclude`` whose main thread runs under a real-time policy
    (SCHED_FIFO/RR/DEADLINE) and may run on one of ``cpus``: ``{pid: {"comm", "policy",
    "priority", "cpus"}}`` (Linux /proc; kernel threads, which have no command line, are
    left out). At the same or a higher priority such a process delays the realtime loop's
    ticks by as long as it runs, and its load counts against the CPU's real-time budget
    (``sched_rt_runtime_us``): on a shared machine, the first thing to look at when the
    realtime figures are far above their floor."""
    found: dict[int, dict] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) in exclude:
            continue
        pid = int(entry)
        try:
            if not Path(f"/proc/{pid}/cmdline").read_bytes():
                continue  # a kernel thread
            stat = Path(f"/proc/{pid}/stat").read_text()
            comm = stat[stat.index("(") + 1:stat.rindex(")")]
            fields = stat.rsplit(")", 1)[1].split()
            priority, policy = int(fields[37]), int(fields[38])  # stat fields 40 and 41
            if policy not in _RT_POLICIES:
                continue
            allowed = os.sched_getaffinity(pid)
        except (OSError, ValueError, IndexError):  # gone meanwhile, or not ours to read
            continue
        if allowed & cpus:
            found[pid] = {"comm": comm, "policy": _RT_POLICIES[policy], "priority": priority,
                          "cpus": sorted(allowed)}
    return found


class _NeighbourWatch:
    """Samples :func:`rt_neighbours` every ``every_s`` on a thread while open; ``seen`` is the union."""

    def __init__(self, cpus: set[int], exclude: set[int], every_s: float = 0.5):
        self.cpus, self.exclude, self.every_s = cpus, exclude, every_s
        self.seen: dict[int, dict] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bench-rt-watch", daemon=True)

    def _run(self) -> None:
        while True:
            try:
                self.seen.update(rt_neighbours(self.cpus, self.exclude))
            except OSError:  # no /proc: nothing to say
                return
            if self._stop.wait(self.every_s):
                return

    def __enter__(self) -> "_NeighbourWatch":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)


def _ticks(n: int) -> None:
    from of2.service import TickGrid, cpu_affinity, fine_timer_slack, realtime_priority, scheduling_of, spin_until

    realtime_priority("sim")
    cpu_affinity("sim")
    fine_timer_slack()
    late = np.empty(n)
    grid = TickGrid(time.perf_counter() + 0.01, 0.001)  # the realtime sim's schedule, its restarts included
    for k in range(n):
        late[k] = grid.woke(k, spin_until(grid.due(k)))
    us = late * 1e6
    print(json.dumps({"miss_ratio": float(np.mean(late > FLOOR_LATE_S)), "ticks": n,
                      "jitter_us": {"p50": float(np.percentile(us, 50)), "p99": float(np.percentile(us, 99)),
                                    "max": float(us.max())},
                      "scheduling": scheduling_of(os.getpid())}), flush=True)


def _viewer(endpoint: str, ns: str) -> None:
    """An extra subscriber on ``<ns>/**``, as a live viewer would be: pulls every sample
    through a large FIFO channel (so it never pushes back) until its stdin closes, then
    prints how many it received."""
    import threading

    stop = threading.Event()

    def watch_stdin() -> None:
        sys.stdin.read()
        stop.set()

    threading.Thread(target=watch_stdin, daemon=True).start()
    n = 0
    with Bus(BusConfig(mode="peer", connect=(endpoint,), namespace=ns), source="bench-viewer") as bus:
        ch = bus.channel("**", capacity=1 << 16)
        print(json.dumps({"ready": True}), flush=True)
        while not stop.is_set():
            if ch.recv(0.2) is not None:
                n += 1
    print(json.dumps({"received": n}), flush=True)


# --------------------------------------------------------------------------- trials


def _recorded_extra(path: Path) -> dict[str, Any]:
    """The ``extra`` the trial stored in the recording's summary metadata (sim and
    controller stop reports), or {}."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            for m in make_reader(f).iter_metadata():
                if m.name == "of2.summary" and "extra" in m.metadata:
                    return json.loads(m.metadata["extra"])
    except Exception:  # a detail for the table only
        pass
    return {}


def _cpu_s(pid: int) -> float | None:
    """CPU time (user + system, s) a process has used so far, from /proc (Linux)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def _thread_cpu_s(pid: int) -> dict[str, float]:
    """CPU time (s) per thread name of a process so far, from /proc/<pid>/task/*/schedstat
    (ns) and .../comm (Linux; {} elsewhere). Threads of one name are summed; a thread that
    ends takes its time with it (the recorder's threads all live through its blast)."""
    out: dict[str, float] = {}
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tasks:
        try:
            name = Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()
            ns = int(Path(f"/proc/{pid}/task/{tid}/schedstat").read_text().split()[0])
        except (OSError, IndexError, ValueError):  # the thread ended meanwhile
            continue
        out[name] = out.get(name, 0.0) + ns / 1e9
    return out


def _cpu_threads_s(pid: int) -> float | None:
    """CPU time (s) the live threads of a process have used (:func:`_thread_cpu_s` summed;
    ns resolution, where /proc/<pid>/stat counts 10 ms ticks, too coarse for an idle service
    over a few seconds); None when the process is gone. A thread that ends between two
    readings takes its time with it, so this is for windows in which no thread ends (idle
    services); trials, whose loop threads end with them, use :func:`_cpu_s`."""
    threads = _thread_cpu_s(pid)
    return sum(threads.values()) if threads else None  # a live process has at least one thread


def _rss_peak_mb(pid: int) -> float | None:
    """Peak resident set size of a process (MB, VmHWM from /proc; Linux)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return None


def _cpu_per_step(procs: dict, before: dict, steps: int) -> dict[str, float]:
    """CPU µs each service process spent per simulated step since ``before``."""
    out = {}
    for name, proc in procs.items():
        now = _cpu_s(proc.pid)
        if now is not None and before.get(name) is not None and steps:
            out[name] = (now - before[name]) / steps * 1e6
    return out


def _trials(cfg: BenchConfig, out: Path, progress: Progress) -> dict[str, Any]:
    """Idle cost, the lockstep and the realtime trial, and the scale trials, on one set of
    service processes."""
    from of2.service import scheduling_of
    from of2tools.run.trial import Session, TrialSpec

    res: dict[str, Any] = {}
    bus_cfg = BusConfig(namespace=f"bench-{os.getpid()}")
    with Session(bus_cfg, out, spawn="always") as session:
        procs = session.local.procs if session.local is not None else {}
        res["scheduling"] = {n: scheduling_of(p.pid) for n, p in procs.items()}
        if procs:
            # Services up, no trial: what they cost doing nothing (one core = 100 %).
            progress("idle services", 0.0)
            _settle(procs)
            cpu0 = {n: _cpu_threads_s(p.pid) for n, p in procs.items()}
            t0 = time.monotonic()
            time.sleep(cfg.idle_s)
            wall = time.monotonic() - t0
            cpu1 = {n: _cpu_threads_s(p.pid) for n, p in procs.items()}
            res["idle"] = {n: 100.0 * (cpu1[n] - cpu0[n]) / wall for n in procs
                           if cpu0.get(n) is not None and cpu1.get(n) is not None}
        if "lockstep" in cfg.parts:
            spec = TrialSpec(controller="of2", duration=cfg.lockstep_s, label="bench-lockstep")
            cpu0 = {n: _cpu_s(p.pid) for n, p in procs.items()}
            r = session.run(spec, progress=lambda t, d: progress("lockstep trial (3 processes)", t / d))
            s = r.sim_summary
            res["lockstep"] = {"realtime_factor": spec.duration / s["wall_s"], "loop_rtt_us": s["loop_rtt_us"],
                               "publish_us": s.get("publish_us"), "physics_us": s.get("physics_us"),
                               "answer_us": _recorded_extra(r.path).get("controller", {}).get("answer_us"),
                               "cpu_us_per_step": _cpu_per_step(procs, cpu0, s["step"]),
                               "end_to_end_factor": spec.duration / r.wall_s, "problems": r.problems,
                               "path": str(r.path)}
        if "realtime" in cfg.parts:
            # The machine's floor first, with the services up and idle, as they are just before the trial.
            progress("bare tick loop (the realtime floor)", 0.0)
            loop_cpu_set = set((res["scheduling"].get("sim") or {}).get("cpus") or os.sched_getaffinity(0))
            ours = {os.getpid(), *(p.pid for p in procs.values())}
            with _NeighbourWatch(loop_cpu_set, ours) as watch:
                res["realtime_floor"] = tick_floor(min(cfg.realtime_s, FLOOR_MAX_S), log=out / "bench-helpers.log",
                                                   pids=ours)
                # ... and the bare transport at the loop's pace: a paced ping-pong with the loop's scheduling
                progress("paced ping-pong (the realtime floor)", 0.0)
                res["realtime_floor_rtt"] = zenoh_rtt(
                    int(min(cfg.realtime_s, FLOOR_RTT_MAX_S) * 1000), log=out / "bench-helpers.log",
                    period_s=0.001, pids=ours,
                    progress=lambda _s, f: progress("paced ping-pong (the realtime floor)", f))
                spec = TrialSpec(controller="of2", duration=cfg.realtime_s, timing="realtime",
                                 label="bench-realtime")
                cpu0 = {n: _cpu_s(p.pid) for n, p in procs.items()}
                r = session.run(spec, progress=lambda t, d: progress("realtime trial (1 kHz)", t / d))
            res["realtime_rt_neighbours"] = {pid: v for pid, v in watch.seen.items() if pid not in ours}
            s = r.sim_summary
            res["realtime"] = {"deadline_miss_ratio": s["deadline_miss_ratio"], "jitter_us": s["jitter_us"],
                               "loop_rtt_us": s.get("loop_rtt_us"), "missed": s["missed"], "steps": s["step"],
                               "overruns": s.get("overruns"),
                               "cpu_us_per_step": _cpu_per_step(procs, cpu0, s["step"]),
                               "problems": r.problems, "path": str(r.path)}
        if "scale" in cfg.parts and session.local is not None:
            res["scale_trials"] = _scale_trials(cfg, session, procs, out, progress)
        res["rss_peak_mb"] = {n: _rss_peak_mb(p.pid) for n, p in procs.items()}
    return res


def _settle(procs: dict, limit_s: float = 20.0) -> None:
    """Wait (at most ``limit_s``) until start-up work (imports, model compiles) is over: every
    process used under 2 % of a core over the last half second."""
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        before = {n: _cpu_threads_s(p.pid) for n, p in procs.items()}
        time.sleep(0.5)
        now = {n: _cpu_threads_s(p.pid) for n, p in procs.items()}
        if all(before[n] is None or now[n] is None or now[n] - before[n] < 0.01 for n in procs):
            return


def _short_trial(session, procs: dict, spec, progress: Progress, stage: str) -> dict[str, Any]:
    """One lockstep trial: its speed, loop round trip and CPU per step per service."""
    cpu0 = {n: _cpu_s(p.pid) for n, p in procs.items()}
    r = session.run(spec, progress=lambda t, d: progress(stage, t / d))
    s = r.sim_summary
    cpu = _cpu_per_step(procs, cpu0, s["step"])
    return {"realtime_factor": spec.duration / s["wall_s"], "loop_rtt_us_p50": s["loop_rtt_us"]["p50"],
            "loop_rtt_us_p99": s["loop_rtt_us"]["p99"], "cpu_us_per_step": cpu,
            "cpu_us_per_step_total": sum(cpu.values()) if cpu else None, "problems": r.problems}


def _scale_trials(cfg: BenchConfig, session, procs: dict, out: Path, progress: Progress) -> dict[str, Any]:
    """Short lockstep OF² trials with 0, 1 and 4 extra viewers on ``<ns>/**`` (separate
    processes, each a Zenoh peer pulling every message), and one with the sim's
    ContactState published every step (a larger state: two messages a step)."""
    from of2tools.run.trial import TrialSpec

    ns = session.local.namespace
    endpoint = session.local.endpoint
    viewers_out: dict[str, Any] = {}
    for n_viewers in SCALE_VIEWERS:
        viewers = [_helper("viewer", endpoint, ns, log=out / "logs" / "viewers.log", stdin=subprocess.PIPE)
                   for _ in range(n_viewers)]
        try:
            for v in viewers:  # each viewer says when its subscription is declared
                line = v.stdout.readline()
                if not line:
                    raise RuntimeError(f"a viewer helper ended before it subscribed (exit code {v.wait()})")
            time.sleep(0.3)  # let the subscriptions reach every peer
            spec = TrialSpec(controller="of2", duration=cfg.scale_s, label=f"bench-scale-v{n_viewers}")
            r = _short_trial(session, procs, spec, progress, f"scale: {n_viewers} extra viewer(s)")
        finally:
            received = []
            for v in viewers:
                v.stdin.close()
                try:
                    tail = v.communicate(timeout=10)[0].decode().strip().splitlines()
                    received.append(json.loads(tail[-1]).get("received") if tail else None)
                except (subprocess.TimeoutExpired, ValueError):
                    v.kill()
                    v.wait()
                    received.append(None)
        r["viewer_received"] = received
        viewers_out[str(n_viewers)] = r
    spec = TrialSpec(controller="of2", duration=cfg.scale_s, label="bench-scale-contacts",
                     scenario={"contacts": True})
    contacts = _short_trial(session, procs, spec, progress, "scale: state with contacts")
    return {"viewers": viewers_out, "contacts": contacts}


def _scale_payloads(cfg: BenchConfig, out: Path, progress: Progress) -> dict[str, Any]:
    """Bare ping-pong at each of :data:`SCALE_PAYLOADS` bytes: round trip and CPU per round trip."""
    n = max(200, cfg.rtt_samples // 5)
    res = {}
    for size in SCALE_PAYLOADS:
        z = zenoh_rtt(n, lambda stage, f, size=size: progress(f"scale: ping-pong {size} B", f),
                      log=out / "bench-helpers.log", payload_bytes=size)
        res[str(size)] = {"rtt_us_p50": z["p50"], "rtt_us_p99": z["p99"], "cpu_us_per_rtt": z.get("cpu_us_per_rtt")}
    return res


# --------------------------------------------------------------------------- recorder throughput


def recorder_throughput(n: int = 100_000, out: Path | None = None, progress: Progress = _quiet,
                        rate: float = BLAST_RATE) -> dict[str, Any]:
    """Sustained recording rate (msg/s) and loss for ``n`` JointStates sent to a recorder
    process by another process over Zenoh, with the sim's publisher settings (express,
    real-time priority, reliable, BLOCK) at an even offered load of ``rate`` msg/s
    (0: as fast as it can put them).

    The rate is the messages recorded over the time from the first publication to the
    last message written; lost = sent minus distinct sequence numbers in the MCAP (the
    recorder's own gap count is reported beside it)."""
    from mcap.reader import make_reader

    from of2tools.deploy.local import LocalServices

    out = Path(out or tempfile.mkdtemp(prefix="of2-bench-"))
    ns = f"bench-rec-{os.getpid()}"
    trial_id = f"bench-recorder-{os.getpid()}"
    name = f"{trial_id}.mcap"
    with LocalServices(namespace=ns, out_dir=out, services=("recorder",)) as local:
        # The recorder connects to this endpoint: this process listens, as the sim would.
        with Bus(BusConfig(mode="peer", listen=(local.endpoint,), namespace=ns), source="bench") as bus:
            if bus.wait_alive(["recorder"], timeout=60.0):
                raise RuntimeError(f"the recorder did not come up:\n{local.log_tail('recorder')}")
            bus.request("recorder", "open", {"name": name, "t0_ns": time.time_ns(), "trial_id": trial_id,
                                             "metadata": {"bench": "recorder throughput", "messages": n}})
            rec_pid = local.procs["recorder"].pid if "recorder" in local.procs else None
            cpu0 = _thread_cpu_s(rec_pid) if rec_pid else {}
            blaster = _helper("blast", local.endpoint, ns, str(n), trial_id, str(rate),
                              log=out / "logs" / "blast.log")
            t_done = None
            last, last_change = -1, time.monotonic()
            while True:
                st = bus.request("recorder", "status", {}, timeout=10.0)
                count = st["channels"].get(wire.JOINT_STATES, {}).get("count", 0)
                now = time.monotonic()
                if count >= n:
                    t_done = time.time()
                    break
                if count != last:
                    last, last_change = count, now
                elif now - last_change > 15.0 and blaster.poll() is not None:
                    break  # nothing more is coming
                progress("recorder blast", count / n)
                time.sleep(0.02)
            cpu1 = _thread_cpu_s(rec_pid) if rec_pid else {}
            report, _ = blaster.communicate(timeout=60)
            closed = bus.request("recorder", "close", {"expected": {wire.JOINT_STATES: n}, "wait_s": 5.0},
                                 timeout=60.0)
    sent = json.loads(report.decode().strip().splitlines()[-1])
    seqs = set()
    with open(closed["path"], "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(topics=[wire.key(ns, wire.JOINT_STATES)]):
            seqs.add(json.loads(message.data)["seq"])
    end = t_done if t_done is not None else time.time()
    recorded = len(seqs)
    # CPU of the recorder process from just before the blast to its last message recorded (all
    # threads: the writer thread's decode, validation and writing, Zenoh's receive threads, the
    # bench's status polls), per message recorded; per thread name beside it.
    threads = {name: cpu1[name] - cpu0.get(name, 0.0) for name in cpu1}
    cpu_us = 1e6 * sum(threads.values()) / recorded if recorded and threads else None
    return {"msgs_per_s": recorded / (end - sent["t_first"]), "lost": sent["sent"] - recorded,
            "publish_msgs_per_s": sent["sent"] / (sent["t_last"] - sent["t_first"]),
            "gaps": closed["channels"][wire.JOINT_STATES]["gaps"], "path": closed["path"],
            "cpu_us_per_msg": cpu_us,
            "cpu_us_per_msg_by_thread": {k: 1e6 * v / recorded for k, v in sorted(threads.items()) if v > 0}
            if recorded else {}}


def _blast(endpoint: str, ns: str, n: int, trial_id: str, rate: float) -> None:
    with Bus(BusConfig(mode="peer", connect=(endpoint,), namespace=ns), source="bench-blast") as bus:
        # The sim's publisher settings exactly: express, real-time priority, reliable, BLOCK
        # when congested (a recorder that falls behind more than its FIFO holds slows the
        # publisher down: the rate measured is then the recorder's).
        pub = bus.publisher(wire.JOINT_STATES, express=True, realtime=True)
        deadline = time.monotonic() + 30.0
        while not pub.matched():
            if time.monotonic() > deadline:
                raise SystemExit("no recorder subscribed within 30 s")
            time.sleep(0.01)
        time.sleep(0.2)  # let the recorder's subscription settle on every path
        base = sample_state(trial_id=trial_id)
        period = 1.0 / rate if rate else 0.0
        t_first = time.time()
        t0 = time.perf_counter()
        for k in range(n):
            base["seq"] = k
            base["t"] = k * 0.001
            payload = codec.encode(base)
            if period:
                while time.perf_counter() < t0 + k * period:  # an even offered load, no bursts
                    pass
            pub.put_bytes(payload)
        t_last = time.time()
        time.sleep(0.5)  # let Zenoh flush before the session closes
    print(json.dumps({"sent": n, "t_first": t_first, "t_last": t_last}), flush=True)


# --------------------------------------------------------------------------- all of it


def run_bench(cfg: BenchConfig | None = None, progress: Progress = _quiet) -> tuple[dict[str, Any], dict[str, Any]]:
    """Measure the parts in ``cfg.parts``.

    Returns:
        ``(figures, details)``: figures has exactly :data:`KEYS` (None for parts not
        run); details holds the raw results behind them (paths, extra percentiles,
        problems found by the trials).
    """
    from of2.service import CPU_AFFINITY_ENV, RT_PRIORITY_ENV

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
    that measured it (None if none did); the rest (scheduling, scale, the machine) from the
    last run, with ``machine`` saying how many runs the medians are of. ``runs`` keeps every
    run's numeric figures, ``repeat`` their number.

    Raises:
        ValueError: no runs.
    """
    if not runs:
        raise ValueError("median_figures needs at least one run")
    out: dict[str, Any] = dict(runs[-1])
    numeric = [k for k in KEYS if k not in ("cpu_count", "cpu_model", "machine", "scheduling", "scale")]
    for k in numeric:
        vals = [r[k] for r in runs if isinstance(r.get(k), (int, float)) and not isinstance(r.get(k), bool)]
        out[k] = float(np.median(vals)) if vals else None
    if len(runs) > 1:
        out["machine"] = f"median of {len(runs)} runs; last run: {runs[-1]['machine']}"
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
        det["steps"] = s = step_costs(cfg.step_samples)
        fig["of2_step_us"], fig["pid_step_us"] = s["of2_step_us"], s["pid_step_us"]
    if "inprocess" in cfg.parts:
        det["inprocess"] = r = inprocess_trials(cfg.lockstep_s, INPROCESS_TRIALS, progress)
        fig["inprocess_realtime_factor"] = r["realtime_factor"]
        fig["inprocess_step_us"] = r["step_us"]
        fig["inprocess_cpu_us_per_step"] = r["cpu_us_per_step"]
        fig["inprocess_trials_per_hour_per_core"] = r["trials_per_hour_per_core"]
    if "zenoh" in cfg.parts:
        det["zenoh"] = z = zenoh_rtt(cfg.rtt_samples, progress, log=out / "bench-helpers.log")
        fig["zenoh_rtt_us_p50"], fig["zenoh_rtt_us_p99"] = z["p50"], z["p99"]
    if {"lockstep", "realtime", "scale"} & set(cfg.parts):
        det.update(_trials(cfg, out, progress))
        sched = det.get("scheduling") or {}
        fig["scheduling"] = {n: v for n, v in sched.items()} or None
        if det.get("idle"):
            fig["idle_cpu_percent"] = sum(det["idle"].values())
        for name, v in (det.get("rss_peak_mb") or {}).items():
            if f"rss_peak_mb_{name}" in fig:
                fig[f"rss_peak_mb_{name}"] = v
        if "lockstep" in det:
            ls = det["lockstep"]
            fig["lockstep_realtime_factor"] = ls["realtime_factor"]
            fig["loop_rtt_us_p50"], fig["loop_rtt_us_p99"] = ls["loop_rtt_us"]["p50"], ls["loop_rtt_us"]["p99"]
            cpu = ls.get("cpu_us_per_step") or {}
            for name in SERVICE_NAMES:
                fig[f"cpu_us_per_step_{name}"] = cpu.get(name)
            if all(cpu.get(n) is not None for n in SERVICE_NAMES):
                fig["cpu_us_per_step_total"] = sum(cpu[n] for n in SERVICE_NAMES)
        if "realtime" in det:
            rt = det["realtime"]
            fig["realtime_deadline_miss_ratio"] = rt["deadline_miss_ratio"]
            for p in ("p50", "p99", "max"):
                fig[f"realtime_jitter_us_{p}"] = rt["jitter_us"][p]
            fig["realtime_overruns"] = rt.get("overruns")
        if "realtime_floor" in det:
            fl = det["realtime_floor"]
            fig["realtime_floor_miss_ratio"] = fl["miss_ratio"]
            fig["realtime_floor_jitter_us_p99"] = fl["jitter_us"]["p99"]
            fig["realtime_floor_jitter_us_max"] = fl["jitter_us"]["max"]
        if "realtime_floor_rtt" in det:
            fr = det["realtime_floor_rtt"]
            fig["realtime_floor_rtt_us_p50"], fig["realtime_floor_rtt_us_p99"] = fr["p50"], fr["p99"]
            fig["realtime_floor_rtt_miss_ratio"] = fr["miss_ratio"]
        if "realtime_rt_neighbours" in det:
            fig["realtime_rt_neighbours"] = len(det["realtime_rt_neighbours"])
    if "controllers" in cfg.parts:  # every controller's per-step CPU cost, the NN's against its size (issue #14)
        from of2tools.bench.controllers import bench_section

        full = cfg.lockstep_s >= 20.0  # --quick: half-length loops
        det["controllers"] = bench_section(duration=2.0 if full else 1.0, nn_duration=1.0 if full else 0.5,
                                           progress=progress)
    if "recorder" in cfg.parts:
        det["recorder"] = rec = recorder_throughput(cfg.recorder_messages, out, progress)
        fig["recorder_msgs_per_s"], fig["recorder_lost"] = rec["msgs_per_s"], rec["lost"]
        fig["recorder_cpu_us_per_msg"] = rec["cpu_us_per_msg"]
    if "scale" in cfg.parts:
        det["scale_payloads"] = _scale_payloads(cfg, out, progress)
        fig["scale"] = {"viewers": {k: {kk: v[kk] for kk in ("cpu_us_per_step", "cpu_us_per_step_total",
                                                              "loop_rtt_us_p50", "realtime_factor")}
                                    for k, v in (det.get("scale_trials") or {}).get("viewers", {}).items()},
                        "contacts": {kk: det["scale_trials"]["contacts"][kk]
                                     for kk in ("cpu_us_per_step", "cpu_us_per_step_total", "loop_rtt_us_p50",
                                                "realtime_factor")} if det.get("scale_trials") else None,
                        "payload_bytes": det["scale_payloads"]}
    _derived(fig, det)
    return fig, det


def _derived(fig: dict[str, Any], det: dict[str, Any]) -> None:
    """Figures computed from others of the same run: loop/bare ratio and the lockstep floor.

    The floor is the lockstep factor the loop would reach if a step cost nothing but the
    bare Zenoh round trip and the in-process step (sim + law, no bus), both measured in
    this run: ``dt / (rtt_p50 + step)`` = 1000 µs / (rtt µs + step µs). The step is the
    in-process loop's CPU time per step where measured (its wall time otherwise): the bench
    process runs with ordinary scheduling, so on a loaded machine its wall time counts the
    waits for a CPU that the real-time loop does not have; on an idle machine the two agree."""
    bare, loop = fig.get("zenoh_rtt_us_p50"), fig.get("loop_rtt_us_p50")
    if bare and loop:
        fig["loop_rtt_ratio"] = loop / bare
    step = fig.get("inprocess_cpu_us_per_step") or fig.get("inprocess_step_us")
    if bare and step:
        fig["lockstep_floor_factor"] = 1000.0 / (bare + step)
        if fig.get("lockstep_realtime_factor"):
            fig["lockstep_floor_ratio"] = fig["lockstep_realtime_factor"] / fig["lockstep_floor_factor"]


def check_targets(fig: dict[str, Any]) -> list[tuple[str, str, bool | None]]:
    """``(key, target text, met)`` per target of :data:`TARGETS`; met is None when not measured."""
    rows = []
    for key, op, bound, text in TARGETS:
        v = fig.get(key)
        if op == "<=x":
            base = fig.get("zenoh_rtt_us_p50")
            met = None if v is None or base is None else v <= bound * base
        elif v is None:
            met = None
        else:
            met = v <= bound if op == "<=" else v >= bound
        rows.append((key, text, met))
    return rows


def main(argv: list[str] | None = None) -> None:
    """Helper processes of the bench: ``ping ENDPOINT NS N [BYTES [PERIOD_US]]``, ``pong ENDPOINT NS``,
    ``viewer ENDPOINT NS``, ``ticks N`` and ``blast ENDPOINT NS N TRIAL_ID RATE``."""
    ap = argparse.ArgumentParser(prog="python -m of2tools.bench.harness")
    sub = ap.add_subparsers(dest="role", required=True)
    p = sub.add_parser("pong")
    p.add_argument("endpoint")
    p.add_argument("namespace")
    q = sub.add_parser("ping")
    q.add_argument("endpoint")
    q.add_argument("namespace")
    q.add_argument("n", type=int)
    q.add_argument("size", type=int, nargs="?", default=0)
    q.add_argument("period_us", type=int, nargs="?", default=0)
    v = sub.add_parser("viewer")
    v.add_argument("endpoint")
    v.add_argument("namespace")
    t = sub.add_parser("ticks")
    t.add_argument("n", type=int)
    b = sub.add_parser("blast")
    b.add_argument("endpoint")
    b.add_argument("namespace")
    b.add_argument("n", type=int)
    b.add_argument("trial_id")
    b.add_argument("rate", type=float)
    a = ap.parse_args(argv)
    if a.role == "pong":
        _pong(a.endpoint, a.namespace)
    elif a.role == "ping":
        _ping(a.endpoint, a.namespace, a.n, a.size, a.period_us)
    elif a.role == "viewer":
        _viewer(a.endpoint, a.namespace)
    elif a.role == "ticks":
        _ticks(a.n)
    else:
        _blast(a.endpoint, a.namespace, a.n, a.trial_id, a.rate)


if __name__ == "__main__":
    main()

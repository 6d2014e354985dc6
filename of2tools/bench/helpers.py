"""The bench's helper processes, one role each, and how the bench starts them:
``python -m of2tools.bench.helpers ping|pong|ticks|viewer|blast …``.

* ``ping`` / ``pong``: the bare Zenoh ping-pong (:func:`zenoh_rtt`), ``ping`` with the
  sim's scheduling and publisher settings, ``pong`` with the controller's;
* ``ticks``: the bare 1 kHz tick loop of the realtime floor (:func:`tick_floor`);
* ``viewer``: an extra subscriber on ``<ns>/**`` for the scale part;
* ``blast``: the JointState sender of the recorder part.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from of2 import codec, robot, wire
from of2.bus import Bus, BusConfig, free_tcp_port
from of2.errors import ServiceUnavailable
from of2.service import TickGrid, cpu_affinity, fine_timer_slack, realtime_priority, scheduling_of, spin_until

from of2tools.bench.config import Progress, quiet


PING, PONG = "bench/ping", "bench/pong"
# Offered load of the recorder test (msg/s): above the 40,000 msg/s target (TARGETS in figures.py), evenly
# paced (a sender that cannot keep the pace sends as fast as it can: "blast publisher" in the table).
BLAST_RATE = 50_000.0


def sample_state(seq: int = 0, t: float = 0.0, trial_id: str | None = None) -> dict:
    """A JointState like the sim's (realistic values and trial id length)."""
    rng = np.random.default_rng(seq)
    vec = lambda: (robot.PAPER_Q0 + rng.normal(0, 0.1, robot.N_JOINTS)).tolist()  # noqa: E731
    return {"seq": seq, "t": t, "trial_id": trial_id or "tracking-of2-w1-m0-sea-20260101T000000-000000",
            "names": list(robot.JOINT_NAMES), "position": vec(), "velocity": vec(), "effort": vec(),
            "commanded_effort": vec(), "gravity_model_effort": vec(), "mode": wire.TORQUE_MODE, "holding": False}


def launch_helper(role: str, *args: str, log: Path | None = None, stdin: int = subprocess.DEVNULL) -> subprocess.Popen:
    """Start ``python -m of2tools.bench.helpers ROLE ARGS…``, its stdout a pipe (its JSON lines), its
    stderr appended to ``log``."""
    cmd = [sys.executable, "-m", "of2tools.bench.helpers", role, *args]
    out = open(log, "ab") if log else subprocess.DEVNULL
    try:
        return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=out, stdin=stdin,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})
    finally:
        if log:
            out.close()


def zenoh_rtt(n: int = 5000, progress: Progress = quiet, log: Path | None = None,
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
    ping = launch_helper("ping", endpoint, ns, str(n), str(payload_bytes), str(int(round(period_s * 1e6))), log=log)
    pong = launch_helper("pong", endpoint, ns, log=log)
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
    ``pids``, when given, receives the helper's pid (so a :class:`of2tools.bench.procfs.NeighbourWatch` leaves it out).
    """
    proc = launch_helper("ticks", str(int(round(duration * 1000))), log=log)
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




def _ticks(n: int) -> None:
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




def main(argv: list[str] | None = None) -> None:
    """The helper processes: ``ping ENDPOINT NS N [BYTES [PERIOD_US]]``, ``pong ENDPOINT NS``,
    ``viewer ENDPOINT NS``, ``ticks N`` and ``blast ENDPOINT NS N TRIAL_ID RATE``."""
    ap = argparse.ArgumentParser(prog="python -m of2tools.bench.helpers")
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

"""What every service shares: control dispatch, rejection counting, liveliness, and
the entry point every service process runs through.

A service is constructed with a :class:`of2.bus.Bus` and exposes ``op_<name>``
methods for its control queryable. ``run`` blocks until ``stop()`` (called by a
signal handler or a test).

Each service package has ``main(config, bus)`` (build the service on ``bus``, serve
until stopped) and a thin ``__main__.py`` that calls :func:`entry_point`, so
``python -m services.<name>`` runs it with the same Zenoh flags for every service
(``--mode/--connect/--listen/--config/--namespace``, also as ``OF2_*`` variables).
"""

from __future__ import annotations

import argparse
import collections
import gc
import logging
import math
import os
import signal
import threading
import time
from typing import Any, Callable, Sequence

from . import wire
from .bus import Bus, BusConfig
from .errors import InvalidMessage, OF2Error, ServiceBusy

log = logging.getLogger("of2")

# What a busy refusal (ServiceBusy) tells the second user.
ALONGSIDE_HINT = ("To run a trial alongside it, give yours a private namespace and services of its own "
                  "(`of2 trial ... --namespace NAME --spawn always`), or wait until it has finished.")

# At most this many rejection events per second per service and key; the rest are only counted.
REJECT_EVENTS_PER_S = 20


class Service:
    """Base class: subclasses set ``name`` and define ``op_*`` handlers."""

    name = "service"

    def __init__(self, bus: Bus):
        self.bus = bus
        self.counters: collections.Counter[str] = collections.Counter()
        self.rejected: collections.Counter[str] = collections.Counter()
        self._stop = threading.Event()
        self._reject_windows: dict[str, tuple[float, int]] = {}  # per key: (window start, events in it)
        self._reject_lock = threading.Lock()  # rejections come from Zenoh, loop and writer threads
        self._lock = threading.RLock()
        self._ctl = None
        self._token = None

    def start_serving(self) -> None:
        """Declare the control queryable and the liveliness token (last, so a
        service is only seen alive once it can answer)."""
        self._ctl = self.bus.serve_control(self.name, self._dispatch, on_reject=self._reject_control)
        self._token = self.bus.declare_alive(self.name)
        watch = getattr(self.bus, "watch_connectivity", None)  # a scripted test bus may not have one
        if watch is not None:
            watch()
        self.bus.event("info", f"{self.name} service up", code="service_up")

    def _reject_control(self, op: str, exc: Exception) -> None:
        """A control request that was invalid, or whose params the handler refused.

        A busy refusal (:class:`ServiceBusy`: another trial holds the service) is only
        reported, not counted: the request was well formed, and counting it would mark
        the running trial, which did nothing wrong, as having seen rejected input."""
        if isinstance(exc, ServiceBusy):
            self.bus.event("info", f"{self.name} refused {op!r} while busy: {exc}", code="busy_refusal")
            return
        what = exc if isinstance(exc, InvalidMessage) else f"refused {op!r}: {type(exc).__name__}: {exc}"
        self.reject(wire.CONTROL_KEYS[self.name], what, op=op)

    def _dispatch(self, op: str, params: dict) -> dict:
        handler = getattr(self, f"op_{op}", None)
        if handler is None:
            raise ValueError(f"the {self.name} service does not support {op!r}")
        if not _json_like(params):
            raise ValueError("params must hold JSON values only (no binary or extension types)")
        with self._lock:
            return handler(params) or {}

    def op_status(self, params: dict) -> dict:
        """Counters, rejections and connectivity. With ``{"probe": TOKEN}`` the service also
        publishes an ``events`` entry (code ``route_probe``, ``data.probe`` = TOKEN, at most
        64 characters, ``data.service`` = its role: the Baxter bridge answers as ``sim``): the orchestrator asks the recorder whether it arrived, which proves
        that this service's messages reach the recorder before a trial starts."""
        probe = params.get("probe")
        if probe is not None:
            if not isinstance(probe, str) or not 0 < len(probe) <= wire.MAX_PROBE_CHARS:
                raise ValueError(f"probe must be a string of 1 to {wire.MAX_PROBE_CHARS} characters")
            self.bus.event("info", f"{self.name}: route probe {probe}", code=wire.ROUTE_PROBE,
                           data={"probe": probe, "service": self.name})
        return {"service": self.name, "wire": wire.VERSION, "counters": dict(self.counters),
                "rejected": dict(self.rejected), "bus": dict(getattr(self.bus, "connectivity", {}))}

    def rejected_since(self, mark: "collections.Counter[str]") -> dict[str, int]:
        """Rejections per key since ``mark`` (a copy of :attr:`rejected` taken at a trial's start)."""
        return {k: n - mark.get(k, 0) for k, n in self.rejected.items() if n - mark.get(k, 0) > 0}

    def reject(self, key_suffix: str, exc: InvalidMessage | str, **data: Any) -> None:
        """Count a rejected input and report it on ``events`` (rate-limited)."""
        with self._reject_lock:
            self.rejected[key_suffix] += 1
            count = self.rejected[key_suffix]
            now = time.monotonic()
            start, n = self._reject_windows.get(key_suffix, (0.0, 0))
            if now - start >= 1.0:
                start, n = now, 0
            n += 1
            self._reject_windows[key_suffix] = (start, n)
        if n <= REJECT_EVENTS_PER_S:
            self.bus.event("warning", f"{self.name} rejected a message on {key_suffix}: {str(exc)[:1000]}",
                           code="rejected_message", data={"key": key_suffix, "count": count, **data})

    def run(self) -> None:
        """Block until :meth:`stop`."""
        self._stop.wait()

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        """Withdraw the liveliness token and queryable."""
        for ent in (self._token, self._ctl):
            if ent is not None:
                try:
                    ent.undeclare()
                except Exception:
                    pass
        self._token = self._ctl = None


def _json_like(obj: Any, depth: int = 0) -> bool:
    """True when ``obj`` is made of JSON values only (msgpack also carries bytes and
    extension types, which params, metadata and recordings cannot hold)."""
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return True
    if depth > 64:
        return False
    if isinstance(obj, (list, tuple)):
        return all(_json_like(v, depth + 1) for v in obj)
    if isinstance(obj, dict):
        return all(isinstance(k, str) and _json_like(v, depth + 1) for k, v in obj.items())
    return False


def require_vector(params: dict, name: str, n: int = 7, default: Any = None) -> list[float]:
    """A length-``n`` list of finite floats from control params, or ValueError."""
    v = params.get(name, default)
    if v is None:
        raise ValueError(f"{name} is required")
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise ValueError(f"{name} must be a list of {n} numbers")
    out = []
    for x in v:
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise ValueError(f"{name} must hold finite numbers, got {x!r}")
        out.append(float(x))
    return out


def require_number(params: dict, name: str, default: float | None = None, *, lo: float | None = None,
                   hi: float | None = None) -> float:
    """A finite float from control params within [lo, hi], or ValueError."""
    v = params.get(name, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number, got {v!r}")
    if lo is not None and v < lo or hi is not None and v > hi:
        raise ValueError(f"{name} = {v} is outside [{lo}, {hi}]")
    return float(v)



# --- the process around a service ------------------------------------------------
RT_PRIORITY_ENV = "OF2_RT_PRIORITY"
CPU_AFFINITY_ENV = "OF2_CPU_AFFINITY"
LOOP_SERVICES = ("sim", "controller")  # the two ends of the 1 kHz loop
# SCHED_FIFO priority the loop's services ask for when OF2_RT_PRIORITY is not set: above
# every ordinary process, below the kernel's threaded interrupt handlers (priority 50 on
# PREEMPT_RT kernels), so the loop never starves the network interrupts it waits for.
DEFAULT_RT_PRIORITY = 20
_OFF = ("0", "off", "no", "false", "none")


def setup_logging(level: str = "INFO") -> None:
    logging.basicConfig(level=getattr(logging, level.upper(), logging.INFO),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def _parse_priority(raw: str) -> int | None:
    """The SCHED_FIFO priority an OF2_RT_PRIORITY value asks for (None: off)."""
    raw = raw.strip().lower()
    if not raw:
        return DEFAULT_RT_PRIORITY
    if raw in _OFF:
        return None
    try:
        prio = int(raw)
    except ValueError:
        prio = -1
    if not 1 <= prio <= 98:
        log.warning("%s=%r is not a priority in 1..98 (or 'off'); running without real-time scheduling",
                    RT_PRIORITY_ENV, raw)
        return None
    return prio


def realtime_priority(name: str) -> int | None:
    """Run this process (one end of the 1 kHz loop) under Linux SCHED_FIFO where permitted.

    By default (``OF2_RT_PRIORITY`` unset) the process asks for SCHED_FIFO priority
    :data:`DEFAULT_RT_PRIORITY`; ``OF2_RT_PRIORITY=<1..98>`` picks another priority,
    ``OF2_RT_PRIORITY=off`` (or 0) keeps ordinary scheduling. It is applied *before* the
    Zenoh session opens, so every thread the service starts (Zenoh's network threads
    included) inherits it and other work on a shared machine no longer delays the 1 kHz
    loop. It needs CAP_SYS_NICE or an RLIMIT_RTPRIO of at least the priority (root, a
    container with that capability, or ``ulimit -r``); without it the service logs a
    warning saying so and runs as usual. Linux's RT throttling still leaves 5 % of each CPU
    to ordinary processes. Returns the priority applied, or None.
    """
    prio = _parse_priority(os.environ.get(RT_PRIORITY_ENV, ""))
    if prio is None:
        return None
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
    except (AttributeError, OSError) as exc:
        log.warning("%s: real-time scheduling not permitted here (SCHED_FIFO %d: %s); running with ordinary "
                    "scheduling, so other load on this machine delays the 1 kHz loop. Grant CAP_SYS_NICE "
                    "(docker: cap_add SYS_NICE) or set %s=off to silence this.", name, prio, exc, RT_PRIORITY_ENV)
        return None
    log.info("%s runs under SCHED_FIFO priority %d", name, prio)
    return prio


def _parse_cpus(raw: str) -> set[int]:
    """CPUs of a list such as ``1`` or ``0,2-3``; ValueError if malformed."""
    cpus: set[int] = set()
    for part in raw.split(","):
        lo, _, hi = part.strip().partition("-")
        a = int(lo)
        b = int(hi) if hi else a
        if a < 0 or b < a:
            raise ValueError(part)
        cpus.update(range(a, b + 1))
    if not cpus:
        raise ValueError(raw)
    return cpus


def loop_cpus(allowed: set[int]) -> set[int]:
    """The CPU the loop's services share by default: the highest-numbered allowed one.

    Lockstep sim and controller never run at the same time (one waits for the other), so
    one CPU serves both, and a wake-up on the same CPU is much cheaper than across CPUs
    (docs/performance.md). The recorder and everything else keep the other CPUs. With a
    single allowed CPU there is nothing to choose: the set is returned unchanged.
    """
    return {max(allowed)} if len(allowed) > 1 else set(allowed)


def cpu_affinity(name: str, loop: bool | None = None) -> set[int] | None:
    """Pin a service process to CPUs where permitted (Linux); returns the CPUs set, or None.

    ``loop``: this process is one end of the 1 kHz loop (default: ``name`` is ``sim`` or
    ``controller``). ``OF2_CPU_AFFINITY`` unset or ``auto`` (the default): the loop's
    processes go to :func:`loop_cpus` of the CPUs this process may use, the recorder stays
    free to use every CPU (the real-time loop preempts it where they meet); ``off`` leaves
    every process where the OS puts it; a CPU list (``1``, ``0,2-3``) pins the loop there
    and the recorder to the other CPUs (if any are left). Other services are left alone. Refusals (a cgroup that forbids
    the CPU) are logged and the service runs unpinned.
    """
    loop = name in LOOP_SERVICES if loop is None else loop
    raw = os.environ.get(CPU_AFFINITY_ENV, "").strip().lower()
    if (raw in _OFF and raw != "0") or not (loop or name == "recorder"):  # "0" is CPU 0 here
        return None
    if not hasattr(os, "sched_getaffinity"):
        log.warning("%s: CPU affinity is not available on this platform; running unpinned", name)
        return None
    allowed = os.sched_getaffinity(0)
    if raw in ("", "auto"):
        if not loop:
            # The recorder keeps every CPU: the real-time loop preempts it wherever they meet,
            # and pinned to the other CPU alone it starved on a loaded machine (docs/performance.md).
            return None
        loop_set = loop_cpus(allowed)
    else:
        try:
            loop_set = _parse_cpus(raw) & allowed
        except ValueError:
            log.warning("%s=%r is not a CPU list (e.g. 1 or 0,2-3), 'auto' or 'off'; running unpinned",
                        CPU_AFFINITY_ENV, raw)
            return None
        if not loop_set:
            log.warning("%s=%r names no CPU this process may use (%s); running unpinned", CPU_AFFINITY_ENV, raw,
                        sorted(allowed))
            return None
    cpus = loop_set if loop else (allowed - loop_set)
    if not cpus or cpus == allowed:
        return None
    try:
        os.sched_setaffinity(0, cpus)
    except OSError as exc:
        log.warning("%s: could not pin to CPU(s) %s (%s); running unpinned", name, sorted(cpus), exc)
        return None
    log.info("%s pinned to CPU(s) %s", name, ",".join(map(str, sorted(cpus))))
    return cpus


def scheduling_of(pid: int) -> dict:
    """What a process got: ``{"policy": "SCHED_FIFO"|"SCHED_OTHER"|…, "priority": int,
    "cpus": [..]}`` (Linux; empty where the calls are unavailable or the process is gone)."""
    names = {getattr(os, n): n for n in ("SCHED_OTHER", "SCHED_FIFO", "SCHED_RR", "SCHED_BATCH", "SCHED_IDLE")
             if hasattr(os, n)}
    try:
        policy = os.sched_getscheduler(pid)
        return {"policy": names.get(policy, str(policy)), "priority": os.sched_getparam(pid).sched_priority,
                "cpus": sorted(os.sched_getaffinity(pid))}
    except (AttributeError, OSError):
        return {}


# spin_until sleeps until this long before its deadline, then spins (with the timer slack
# lowered, a sleep ends within ~20-70 µs of its target; the spin absorbs that).
SPIN_S = 0.00015


def spin_until(deadline: float) -> float:
    """Sleep, then spin, until ``time.perf_counter() >= deadline`` (s); return the wake time.

    The realtime loop's tick (services/sim) and the bench's bare tick loop (the floor its
    deadline misses are judged against) both wait with this."""
    while True:
        now = time.perf_counter()
        left = deadline - now
        if left <= 0:
            return now
        if left > SPIN_S + 0.0001:
            time.sleep(left - SPIN_S)


class TickGrid:
    """The realtime loop's schedule: tick ``k`` is due at ``t0 + k·dt`` (``time.perf_counter``
    seconds), until the loop wakes more than one whole period late (an *overrun*: the process
    was descheduled, a page fault, a burst of other load). The grid is then restarted at
    that wake-up, so the next tick is due one period later, instead of the lost ticks being
    run back to back: a burst of states faster than 1 kHz that no controller could answer in
    time, which on a loaded CPU kept the loop behind for the rest of the trial (seconds of
    lateness after one 50 ms stall, docs/performance.md). This is what periodic control loops
    do (ros2_control's, Orocos'): skip the lost periods, count them.

    :attr:`overruns` counts the restarts and :attr:`overrun_s` the lateness they absorbed
    (the trial's wall time is longer than its simulated time by about that much). The
    lateness of every tick, an overrun's included, is what :meth:`woke` returns: the loop's
    jitter.
    """

    def __init__(self, t0: float, dt: float) -> None:
        if not (math.isfinite(t0) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"a tick grid needs a finite start and a period > 0, not t0={t0!r}, dt={dt!r}")
        self.t0 = t0
        self.dt = dt
        self.overruns = 0
        self.overrun_s = 0.0

    def due(self, k: int) -> float:
        """When tick ``k`` is due."""
        return self.t0 + k * self.dt

    def woke(self, k: int, wake: float) -> float:
        """Tick ``k`` started at ``wake``: its lateness (s; restarts the grid after an overrun)."""
        late = wake - self.due(k)
        if late > self.dt:
            self.t0 += late
            self.overruns += 1
            self.overrun_s += late
        return late


def fine_timer_slack() -> None:
    """Ask Linux to end this thread's sleeps within 1 µs of their target instead of the
    default 50 µs slack (prctl PR_SET_TIMERSLACK); a no-op where that is unavailable."""
    try:
        # inside the try: where ctypes cannot load, this is the documented no-op
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(29, 1, 0, 0, 0)  # PR_SET_TIMERSLACK = 29, 1 ns
    except (OSError, AttributeError):
        pass


class GcPauses:
    """The cyclic collector's pauses in this process, per generation, since :meth:`reset`
    (a ``gc.callbacks`` hook: two clock reads a collection). :meth:`snapshot` gives
    ``{"collections": [n0, n1, n2], "max_ms": [..], "total_ms": float}``.

    The sim's trial summary and the controller's stop report carry it (``gc``), so a
    realtime trial's misses can be checked against the collector: a full collection walks
    every object of the process (51 ms in the sim, 32 ms in the controller on the VM of
    docs/performance.md, ~50 missed ticks if one ran mid-trial). Measured: none runs
    during a trial (the hot path frees what it makes), so gc.freeze() was not needed."""

    def __init__(self) -> None:
        self._t0 = 0.0
        self.reset()
        gc.callbacks.append(self._hook)

    def reset(self) -> None:
        self.count = [0, 0, 0]
        self.max_s = [0.0, 0.0, 0.0]
        self.total_s = 0.0

    def _hook(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
            return
        g = min(int(info.get("generation", 0)), 2)
        d = time.perf_counter() - self._t0
        self.count[g] += 1
        self.total_s += d
        if d > self.max_s[g]:
            self.max_s[g] = d

    def snapshot(self) -> dict:
        return {"collections": list(self.count), "max_ms": [round(v * 1e3, 3) for v in self.max_s],
                "total_ms": round(self.total_s * 1e3, 3)}

    def close(self) -> None:
        try:
            gc.callbacks.remove(self._hook)
        except ValueError:
            pass


def serve_until_stopped(svc: Service) -> None:
    """Run ``svc`` until SIGINT/SIGTERM (or ``svc.stop()``), then close it."""
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: svc.stop())
    try:
        log.info("%s serving on namespace %r", svc.name, svc.bus.namespace)
        svc.run()
    finally:
        svc.close()


def bus_parser(name: str, description: str) -> argparse.ArgumentParser:
    """The flags every service process takes, with ``OF2_*`` environment defaults."""
    env = os.environ.get
    p = argparse.ArgumentParser(prog=f"python -m services.{name}", description=description)
    p.add_argument("--mode", default=env("OF2_MODE", "peer"), choices=("peer", "client"),
                   help="Zenoh mode of this process (default peer; client behind a router).")
    p.add_argument("--connect", "-e", action="append", default=None,
                   help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable; env OF2_CONNECT).")
    p.add_argument("--listen", "-l", action="append", default=None,
                   help="Zenoh endpoint to listen on (repeatable; env OF2_LISTEN).")
    p.add_argument("--config", default=env("OF2_ZENOH_CONFIG"), help="Zenoh JSON5 configuration file.")
    p.add_argument("--namespace", default=env("OF2_NAMESPACE", wire.DEFAULT_NAMESPACE),
                   help="Key-expression prefix shared by every service of one robot.")
    p.add_argument("--log-level", default=env("OF2_LOG_LEVEL", "info"),
                   choices=("debug", "info", "warning", "error"), help="Log level.")
    return p


def _env_list(name: str) -> tuple[str, ...]:
    raw = os.environ.get(name, "")
    return tuple(x for x in raw.replace(",", " ").split() if x)


def entry_point(name: str, main: Callable[[Any, Bus], None], *, description: str,
                add_arguments: Callable[[argparse.ArgumentParser], None] | None = None,
                config_from_args: Callable[[argparse.Namespace], Any] | None = None,
                realtime_loop: bool = False, argv: Sequence[str] | None = None) -> int:
    """Parse the flags, open the bus, run ``main(config, bus)``; the exit code.

    ``add_arguments`` adds the service's own flags; ``config_from_args`` turns the parsed
    flags into the service's config (a ValueError there is a usage error).
    ``realtime_loop``: this service is one end of the 1 kHz loop, so it asks for real-time
    scheduling (``OF2_RT_PRIORITY``, :func:`realtime_priority`); every service then takes
    its CPU affinity (``OF2_CPU_AFFINITY``, :func:`cpu_affinity`), before the bus opens.
    """
    parser = bus_parser(name, description)
    if add_arguments is not None:
        add_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    try:
        config = config_from_args(args) if config_from_args is not None else None
        bus_cfg = BusConfig(mode=args.mode, connect=tuple(args.connect or _env_list("OF2_CONNECT")),
                            listen=tuple(args.listen or _env_list("OF2_LISTEN")),
                            config_file=args.config or None, namespace=args.namespace)
    except ValueError as exc:
        parser.error(str(exc))
    if realtime_loop:
        realtime_priority(name)
    cpu_affinity(name, loop=realtime_loop)
    try:
        bus = Bus(bus_cfg, source=name)
    except OF2Error as exc:
        log.error("%s", exc)
        return 1
    try:
        main(config, bus)
    except OF2Error as exc:
        log.error("%s", exc)
        return 1
    finally:
        bus.event("info", f"{name} service down", code="service_down")
        bus.close()
    return 0

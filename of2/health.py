"""The application-level health signal: does a service still *answer*?

A liveliness token says that a service's Zenoh session exists. A process that is
stopped (SIGSTOP), deadlocked or stalled in a long pause keeps its session, and so its
token, while doing nothing. The health signal is therefore a round trip through the
service's own code: a ``status`` request on its control queryable, answered within
:data:`HEALTH_DEADLINE_S`. The request goes through the service's dispatch lock (which
the controller's state handler takes too), so a deadlock in the loop shows as well.

Three users: the lockstep sim, which probes the controller while it waits for a command
(services/sim/service.py), the trial orchestrator, which probes the controller and the
recorder for the length of a trial (of2tools/run/follow.py), and ``of2 status``.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Iterable

from of2.bus import Bus
from of2.errors import ControlError, ServiceUnavailable

# A healthy service answers `status` within this many seconds (the round trips measured
# during lockstep trials on the shared 2-core machine are in docs/safety.md: far below it).
HEALTH_DEADLINE_S = 1.0
# How often a watch asks.
HEALTH_PERIOD_S = 0.2


@dataclass(frozen=True)
class Health:
    """One probe's outcome: ``answered`` within the deadline, the round trip in ms, the
    service's status reply (empty when it did not answer) and why not (``error``)."""

    service: str
    answered: bool
    rtt_ms: float | None
    reply: dict
    error: str = ""

    def as_dict(self) -> dict:
        return {"answered": self.answered, "rtt_ms": self.rtt_ms, "error": self.error}


def probe(bus: Bus, service: str, deadline: float = HEALTH_DEADLINE_S) -> Health:
    """Ask ``service`` for its status once; :class:`Health` (never raises for a silent service)."""
    t0 = time.monotonic()
    try:
        reply = bus.request(service, "status", {}, timeout=deadline)
    except (ServiceUnavailable, ControlError) as exc:
        return Health(service, False, None, {}, str(exc))
    return Health(service, True, round((time.monotonic() - t0) * 1e3, 2), reply)


class HealthWatch:
    """Probes services every :data:`HEALTH_PERIOD_S` in one thread each.

    :meth:`silent_for` is the time since a service last answered within the deadline;
    :meth:`reply` its latest status reply (the recorder's carries ``write_failed``) and
    :meth:`replied_at` when that reply came (``time.monotonic()``). Use as a context manager.

    With ``on_demand`` the threads probe only between :meth:`demand` and :meth:`relax`
    (the lockstep sim asks only while it waits for a command), and silence is counted from
    the :meth:`demand` that started the current stretch.
    """

    def __init__(self, bus: Bus, services: Iterable[str], *, period: float = HEALTH_PERIOD_S,
                 deadline: float = HEALTH_DEADLINE_S, on_demand: bool = False):
        self.bus, self.period, self.deadline = bus, period, deadline
        now = time.monotonic()
        self._last_ok = {s: now for s in services}
        self._reply: dict[str, dict] = {}
        self._replied_at: dict[str, float] = {}
        self._stop = threading.Event()
        self._wanted = threading.Event()
        if not on_demand:
            self._wanted.set()
        self._threads = [threading.Thread(target=self._loop, args=(s,), name=f"health-{s}", daemon=True)
                         for s in self._last_ok]

    def _loop(self, service: str) -> None:
        while not self._stop.is_set():
            if not self._wanted.wait(self.period) or self._stop.is_set():
                continue
            t0 = time.monotonic()
            h = probe(self.bus, service, self.deadline)
            if h.answered and self._wanted.is_set():
                self._last_ok[service] = self._replied_at[service] = time.monotonic()
                self._reply[service] = h.reply
            self._stop.wait(max(0.0, self.period - (time.monotonic() - t0)))

    def demand(self) -> None:
        """Start probing (on-demand watches); silence counts from now."""
        if not self._wanted.is_set():
            now = time.monotonic()
            for s in self._last_ok:
                self._last_ok[s] = now
            self._reply.clear()
            self._replied_at.clear()
            self._wanted.set()

    def relax(self) -> None:
        """Stop probing until the next :meth:`demand` (on-demand watches)."""
        self._wanted.clear()

    def silent_for(self, service: str) -> float:
        """Seconds since ``service`` last answered a status request within the deadline."""
        return time.monotonic() - self._last_ok[service]

    def watches(self, service: str) -> bool:
        return service in self._last_ok

    def restart_clock(self, service: str) -> None:
        """Count silence from now (a service that was gone and is back)."""
        self._last_ok[service] = time.monotonic()

    def reply(self, service: str) -> dict:
        return self._reply.get(service, {})

    def replied_at(self, service: str) -> float | None:
        """When the latest reply of :meth:`reply` arrived (``time.monotonic()``), or None."""
        return self._replied_at.get(service)

    def __enter__(self) -> "HealthWatch":
        for th in self._threads:
            th.start()
        return self

    def stop(self) -> None:
        """End the probing without waiting for a probe in flight (its thread ends after it)."""
        self._stop.set()
        self._wanted.set()

    def __exit__(self, *exc: object) -> None:
        self.stop()
        for th in self._threads:
            th.join(timeout=self.deadline + 1.0)

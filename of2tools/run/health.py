"""The application-level health signal: does a service still *answer*?

A liveliness token says that a service's Zenoh session exists. A process that is
stopped (SIGSTOP), deadlocked or stalled in a long pause keeps its session, and so its
token, while doing nothing. The health signal used by the trial orchestrator
(:func:`of2tools.run.trial._follow`) and by ``of2 status`` is therefore a round trip through
the service's own code: a ``status`` request on its control queryable, answered within
:data:`HEALTH_DEADLINE_S`. The request goes through the service's dispatch lock (which
the controller's state handler takes too), so a deadlock in the loop shows as well.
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
# How often the orchestrator asks during a trial.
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
    """Probes services every :data:`HEALTH_PERIOD_S` in one thread each, for the length of a trial.

    :meth:`silent_for` is the time since a service last answered within the deadline;
    :meth:`reply` its latest status reply (the recorder's carries ``write_failed``).
    Use as a context manager.
    """

    def __init__(self, bus: Bus, services: Iterable[str], *, period: float = HEALTH_PERIOD_S,
                 deadline: float = HEALTH_DEADLINE_S):
        self.bus, self.period, self.deadline = bus, period, deadline
        now = time.monotonic()
        self._last_ok = {s: now for s in services}
        self._reply: dict[str, dict] = {}
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._loop, args=(s,), name=f"health-{s}", daemon=True)
                         for s in self._last_ok]

    def _loop(self, service: str) -> None:
        while not self._stop.is_set():
            t0 = time.monotonic()
            h = probe(self.bus, service, self.deadline)
            if h.answered:
                self._last_ok[service] = time.monotonic()
                self._reply[service] = h.reply
            self._stop.wait(max(0.0, self.period - (time.monotonic() - t0)))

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

    def __enter__(self) -> "HealthWatch":
        for th in self._threads:
            th.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        for th in self._threads:
            th.join(timeout=self.deadline + 1.0)

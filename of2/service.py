"""What every service shares: control dispatch, rejection counting, liveliness.

A service is constructed with a :class:`of2.bus.Bus` and exposes ``op_<name>``
methods for its control queryable. ``run`` blocks until ``stop()`` (called by a
signal handler or a test).
"""

from __future__ import annotations

import collections
import threading
import time
from typing import Any

from .bus import Bus
from .errors import InvalidMessage

# At most this many rejection events per second per service; the rest are counted.
REJECT_EVENTS_PER_S = 20


class Service:
    """Base class: subclasses set ``name`` and define ``op_*`` handlers."""

    name = "service"

    def __init__(self, bus: Bus):
        self.bus = bus
        self.counters: collections.Counter[str] = collections.Counter()
        self.rejected: collections.Counter[str] = collections.Counter()
        self._stop = threading.Event()
        self._reject_window = (0.0, 0)
        self._lock = threading.RLock()
        self._ctl = None
        self._token = None

    def start_serving(self) -> None:
        """Declare the control queryable and the liveliness token (last, so a
        service is only seen alive once it can answer)."""
        self._ctl = self.bus.serve_control(self.name, self._dispatch)
        self._token = self.bus.declare_alive(self.name)
        self.bus.event("info", f"{self.name} service up", code="service_up")

    def _dispatch(self, op: str, params: dict) -> dict:
        handler = getattr(self, f"op_{op}", None)
        if handler is None:
            raise ValueError(f"the {self.name} service does not support {op!r}")
        with self._lock:
            return handler(params) or {}

    def op_status(self, params: dict) -> dict:
        return {"service": self.name, "counters": dict(self.counters), "rejected": dict(self.rejected)}

    def reject(self, key_suffix: str, exc: InvalidMessage | str, **data: Any) -> None:
        """Count a rejected input and report it on ``events`` (rate-limited)."""
        self.rejected[key_suffix] += 1
        now = time.monotonic()
        start, n = self._reject_window
        if now - start >= 1.0:
            start, n = now, 0
        n += 1
        self._reject_window = (start, n)
        if n <= REJECT_EVENTS_PER_S:
            self.bus.event("warning", f"{self.name} rejected a message on {key_suffix}: {exc}",
                           code="rejected_message",
                           data={"key": key_suffix, "count": self.rejected[key_suffix], **data})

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


def require_vector(params: dict, name: str, n: int = 7, default: Any = None) -> list[float]:
    """A length-``n`` list of finite floats from control params, or ValueError."""
    import math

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
    import math

    v = params.get(name, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number, got {v!r}")
    if lo is not None and v < lo or hi is not None and v > hi:
        raise ValueError(f"{name} = {v} is outside [{lo}, {hi}]")
    return float(v)


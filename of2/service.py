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
        """A control request that was invalid, or whose params the handler refused."""
        from . import wire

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
        return {"service": self.name, "counters": dict(self.counters), "rejected": dict(self.rejected),
                "bus": dict(getattr(self.bus, "connectivity", {}))}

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


"""A Zenoh router in the foreground (services run as ``python -m services.<name>``)."""

from __future__ import annotations

import logging
import signal
import threading

import zenoh

from of2.bus import BusConfig, zenoh_message
from of2.errors import ServiceUnavailable


log = logging.getLogger("of2")


def _on_signals(stop) -> None:
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop())


def run_router(config: BusConfig, ready: threading.Event | None = None, stop: threading.Event | None = None) -> None:
    """A Zenoh router (the same Rust engine, in router mode) until stopped."""
    stop = stop or threading.Event()
    try:
        session = zenoh.open(config.with_(mode="router").zenoh_config())
    except zenoh.ZError as exc:
        raise ServiceUnavailable(f"could not start a Zenoh router on {list(config.listen)}: {zenoh_message(exc)}") from exc
    _on_signals(stop.set)
    log.info("zenoh router listening on %s", ", ".join(config.listen) or "its configured endpoints")
    if ready is not None:
        ready.set()
    try:
        stop.wait()
    finally:
        session.close()

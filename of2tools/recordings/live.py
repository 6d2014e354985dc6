"""Live view: serve the bus traffic of one namespace as a Foxglove WebSocket server.

Foxglove (or Lichtblick) connects to ``ws://<host>:<port>`` while a trial runs
and sees the same channels a recording holds: the bus channels as JSON with
the project's JSON Schemas, and the derived Foxglove channels (transforms,
scene, joint states, log, see :mod:`services.recorder.viz`). The server is
foxglove-sdk's, bound to 127.0.0.1 unless told otherwise.

The Zenoh callback only queues the payload; a worker thread decodes, validates
and forwards it, and only for channels that a client subscribes to (so an idle
view costs almost nothing). Log times are the wall clock at reception: live
data has no recording t0. When the worker falls behind, the oldest samples are
dropped and counted, never the Zenoh thread blocked.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import Counter
from typing import Any

from of2 import codec, wire
from of2.bus import Bus
from of2.errors import InvalidMessage

from services.recorder import foxglove as fx
from services.recorder.viz import FoxgloveDeriver
from services.sim.model import build_mjcf

log = logging.getLogger(__name__)

_DERIVED_FROM = frozenset(k for k in (wire.JOINT_STATES, wire.EVENTS, getattr(wire, "CONTACTS", None)) if k)
QUEUE_LIMIT = 20_000  # samples; about 9 s of a 1 kHz trial's streams (2 a step, a ControllerOutput every 20)


class LiveView:
    """A Foxglove WebSocket server fed from ``bus`` until :meth:`close`.

    Args:
        bus: the bus to listen on (its namespace is served).
        host: interface to bind (default loopback only).
        port: TCP port; 0 picks a free one (see :attr:`port`).
        rate_hz: 3D / joint-state rate in simulated time (Hz).
        name: server name shown by Foxglove.

    Raises:
        OSError-like errors from foxglove-sdk when the port cannot be bound (re-raised
        as RuntimeError with the address).
    """

    def __init__(self, bus: Bus, host: str = "127.0.0.1", port: int = 8765, *, rate_hz: float = 50.0,
                 name: str = "of2 live"):
        # here, not at the top: the Foxglove server's native module loads only for `of2 view`
        import foxglove

        self.bus = bus
        self.counters: Counter[str] = Counter()
        self._ctx = foxglove.Context()
        self._channels: dict[str, Any] = {}
        for suffix in wire.STREAM_KEYS:
            t = wire.MESSAGE_TYPE[suffix]
            self._channels[suffix] = foxglove.Channel(
                wire.key(bus.namespace, suffix), message_encoding=wire.MCAP_MESSAGE_ENCODING, context=self._ctx,
                schema=foxglove.Schema(name=t, encoding=wire.MCAP_SCHEMA_ENCODING, data=codec.schema_text(t).encode()))
        try:
            for suffix, t in fx.FOXGLOVE_TYPES.items():
                self._channels[suffix] = foxglove.Channel(
                    wire.key(bus.namespace, suffix), message_encoding=wire.MCAP_MESSAGE_ENCODING, context=self._ctx,
                    schema=foxglove.Schema(name=t, encoding=wire.MCAP_SCHEMA_ENCODING, data=fx.schema_text(t).encode()))
            self._deriver: FoxgloveDeriver | None = FoxgloveDeriver(None, model_mjcf=build_mjcf("rigid", table=True), rate_hz=rate_hz)
        except fx.FoxgloveUnavailable as exc:
            log.warning("live view without Foxglove channels: %s", exc)
            self._deriver = None
        try:
            self.server = foxglove.start_server(name=name, host=host, port=port, context=self._ctx)
        except Exception as exc:  # foxglove-sdk raises its own error types for bind failures
            raise RuntimeError(f"could not serve Foxglove on {host}:{port}: {exc}") from None
        self.host = host
        self._q: "queue.Queue[tuple[str, bytes, int] | None]" = queue.Queue(maxsize=QUEUE_LIMIT)
        self._prefix = bus.namespace + "/"
        self._thread = threading.Thread(target=self._work, name="live-view", daemon=True)
        self._thread.start()
        self._sub = bus.subscribe("**", self._on_sample)

    @property
    def port(self) -> int:
        """The TCP port the server listens on."""
        return self.server.port

    @property
    def topics(self) -> list[str]:
        """Every topic the server advertises."""
        return [c.topic() for c in self._channels.values()]

    def _on_sample(self, full_key: str, payload: bytes) -> None:
        item = (full_key, payload, time.time_ns())
        try:
            self._q.put_nowait(item)
        except queue.Full:
            try:
                self._q.get_nowait()
                self.counters["dropped"] += 1
            except queue.Empty:
                pass
            try:
                self._q.put_nowait(item)
            except queue.Full:
                self.counters["dropped"] += 1

    def _viz_wanted(self) -> bool:
        return self._deriver is not None and any(self._channels[s].has_sinks() for s in fx.VIZ_KEYS)

    def _work(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            full_key, payload, lt = item
            suffix = full_key[len(self._prefix):] if full_key.startswith(self._prefix) else None
            msg_type = wire.MESSAGE_TYPE.get(suffix) if suffix else None
            if msg_type is None:
                if suffix in wire.BATCH_TYPE:
                    self._forward_batch(suffix, payload, lt)
                else:
                    self.counters["other_keys"] += 1
                continue
            ch = self._channels[suffix]
            direct = ch.has_sinks()
            derive = suffix in _DERIVED_FROM and self._viz_wanted()
            if not direct and not derive:
                self.counters["unwatched"] += 1
                continue
            try:
                msg = codec.decode(msg_type, payload)
            except InvalidMessage:
                self.counters["rejected"] += 1
                continue
            if direct:
                ch.log(codec.to_json(msg), log_time=lt)
                self.counters["forwarded"] += 1
            if derive:
                try:
                    for vs, data in self._deriver.derive(suffix, msg, lt):
                        vch = self._channels[vs]
                        if vch.has_sinks():
                            vch.log(data, log_time=lt)
                            self.counters["derived"] += 1
                except Exception:  # a broken 3D view must not stop the plain channels
                    log.exception("live view: deriving Foxglove channels failed; 3D view off")
                    self._deriver = None

    def _forward_batch(self, suffix: str, payload: bytes, lt: int) -> None:
        """The messages a batch (a ControllerOutput) carries, each on its own channel, as a
        recording holds them; decoded only when a client watches one of them."""
        if not any(self._channels[s].has_sinks() for s in wire.BATCH_SPLITS_INTO[suffix]):
            self.counters["unwatched"] += 1
            return
        try:
            parts = codec.split_output(codec.decode(wire.BATCH_TYPE[suffix], payload))
        except InvalidMessage:
            self.counters["rejected"] += 1
            return
        for part_suffix, msg in parts:
            ch = self._channels[part_suffix]
            if ch.has_sinks():
                ch.log(codec.to_json(msg), log_time=lt)
                self.counters["forwarded"] += 1

    def close(self) -> None:
        """Stop listening, stop the server."""
        try:
            self._sub.undeclare()
        except Exception:
            pass
        self._q.put(None)
        self._thread.join(timeout=2.0)
        try:
            self.server.stop()
        finally:
            for ch in self._channels.values():
                ch.close()

    def __enter__(self) -> "LiveView":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

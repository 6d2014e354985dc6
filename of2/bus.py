"""Zenoh session set-up and the narrow seam the services talk through.

Services receive a :class:`Bus` (publish, subscribe, query, serve queries,
liveliness); they never open Zenoh sessions themselves. Every CLI command that
touches the bus takes the same ``--mode/--connect/--listen/--config/--namespace``
options, turned into a :class:`BusConfig` by one helper.
"""

from __future__ import annotations

import json
import logging
import queue
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import zenoh

from . import codec, wire
from .errors import ControlError, InvalidMessage, ServiceUnavailable

log = logging.getLogger(__name__)

MODES = ("peer", "client", "router")
DEFAULT_ROUTER_ENDPOINT = "tcp/127.0.0.1:7447"


@dataclass(frozen=True)
class BusConfig:
    """How to join the Zenoh network.

    ``connect``/``listen`` are Zenoh endpoints (``tcp/127.0.0.1:7447``).
    ``config_file`` is a Zenoh JSON5 configuration loaded first (for a secure
    profile: credentials, TLS); the other fields are applied on top of it.
    Multicast scouting stays off unless asked, so nothing leaves loopback.
    """

    mode: str = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: Path | None = None
    namespace: str = wire.DEFAULT_NAMESPACE
    multicast_scouting: bool = False

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {', '.join(MODES)}, not {self.mode!r}")
        for ep in self.connect + self.listen:
            if "/" not in ep:
                raise ValueError(f"endpoint {ep!r} is not of the form <proto>/<address>, e.g. tcp/127.0.0.1:7447")
        ns = self.namespace
        if not ns or ns.startswith("/") or ns.endswith("/") or any(c in ns for c in "*$?#"):
            raise ValueError(f"namespace {ns!r} must be a plain key prefix such as 'of2' or 'lab/robot1'")
        if self.config_file is not None and not Path(self.config_file).is_file():
            raise ValueError(f"zenoh config file {self.config_file} does not exist")

    def zenoh_config(self) -> zenoh.Config:
        """The Zenoh configuration for this bus."""
        conf = zenoh.Config.from_file(str(self.config_file)) if self.config_file else zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        if not self.multicast_scouting:
            conf.insert_json5("scouting/multicast/enabled", "false")
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        if self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        elif self.mode == "peer" and not self.config_file:
            # A peer listens on loopback only (Zenoh's default would bind every interface).
            conf.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
        return conf

    def with_(self, **changes: Any) -> "BusConfig":
        """A copy with some fields changed."""
        fields = {f: getattr(self, f) for f in self.__dataclass_fields__}
        fields.update(changes)
        return BusConfig(**fields)


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def endpoint_reachable(endpoint: str, timeout: float = 0.3) -> bool:
    """True when something accepts TCP connections at a ``tcp/host:port`` endpoint.

    Non-TCP endpoints (tls/, udp/, quic/) are assumed reachable: Zenoh will say.
    """
    proto, _, addr = endpoint.partition("/")
    if proto != "tcp":
        return True
    host, _, port = addr.rpartition(":")
    host = host.strip("[]")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout):
            return True
    except (OSError, ValueError):
        return False


class Publisher:
    """A declared publisher that encodes message maps to msgpack."""

    def __init__(self, pub: zenoh.Publisher):
        self._pub = pub
        self.count = 0

    def put(self, msg: dict) -> None:
        self._pub.put(codec.encode(msg))
        self.count += 1

    def put_bytes(self, payload: bytes) -> None:
        self._pub.put(payload)
        self.count += 1

    def undeclare(self) -> None:
        self._pub.undeclare()


class Bus:
    """One Zenoh session, scoped to a namespace.

    Keys passed to the methods are *suffixes* (``wire.JOINT_STATES``); the bus
    adds the namespace prefix.
    """

    def __init__(self, config: BusConfig, *, source: str = "cli"):
        self.config = config
        self.namespace = config.namespace
        self.source = source
        try:
            self.session = zenoh.open(config.zenoh_config())
        except zenoh.ZError as exc:
            raise ServiceUnavailable(f"could not open a Zenoh session ({config.mode}, connect={list(config.connect)}): {exc}") from exc
        self._closed = False
        self._lock = threading.Lock()
        self._control_queues: list[queue.SimpleQueue] = []
        self._events = self.publisher(wire.EVENTS, express=False)

    # --- keys ---------------------------------------------------------
    def key(self, suffix: str) -> str:
        return wire.key(self.namespace, suffix)

    # --- pub/sub --------------------------------------------------------
    def publisher(self, suffix: str, *, express: bool = True, realtime: bool = False) -> Publisher:
        """Declare a reliable publisher. ``express`` sends without batching
        (latency over throughput); ``realtime`` gives it Zenoh's top priority."""
        pub = self.session.declare_publisher(
            self.key(suffix),
            express=express,
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.REAL_TIME if realtime else zenoh.Priority.DATA,
            reliability=zenoh.Reliability.RELIABLE,
        )
        return Publisher(pub)

    def subscribe(self, suffix: str, callback: Callable[[str, bytes], None]):
        """Call ``callback(full_key, payload_bytes)`` for each sample on ``suffix``
        (which may hold wildcards). The callback runs on a Zenoh thread: keep it short."""

        def _cb(sample: zenoh.Sample) -> None:
            try:
                callback(str(sample.key_expr), sample.payload.to_bytes())
            except Exception:  # a bug in a handler must not kill Zenoh's thread silently
                log.exception("subscriber callback for %s failed", suffix)

        return self.session.declare_subscriber(self.key(suffix), _cb)

    def event(self, level: str, text: str, *, code: str | None = None, t: float | None = None,
              trial_id: str | None = None, data: dict | None = None) -> None:
        """Publish an ``events`` entry and log it locally."""
        msg: dict[str, Any] = {"level": level, "source": self.source, "text": text, "t_wall": time.time()}
        if code:
            msg["code"] = code
        if t is not None:
            msg["t"] = float(t)
        if trial_id:
            msg["trial_id"] = trial_id
        if data:
            msg["data"] = data
        getattr(log, {"fatal": "critical", "warning": "warning"}.get(level, level), log.info)(
            "[%s] %s%s", self.source, text, f" ({code})" if code else "")
        if not self._closed:
            try:
                self._events.put(codec.validate(wire.MESSAGE_TYPE[wire.EVENTS], msg))
            except InvalidMessage:
                log.exception("dropping an event that does not match its own schema: %r", msg)
            except zenoh.ZError:
                log.warning("could not publish event (session closing?)")

    # --- control queryables -------------------------------------------------
    def serve_control(self, service: str, handler: Callable[[str, dict], dict]):
        """Serve ``<service>/control``: decode + validate each ControlRequest,
        call ``handler(op, params)`` and reply with a ControlReply. Handler
        exceptions become ``ok: false`` replies with the message."""
        suffix = wire.CONTROL_KEYS[service]
        # Requests are handled on a worker thread, never on Zenoh's receive thread: a handler
        # that waits (the recorder's close waits for the last messages) must not stall the
        # very link that delivers what it waits for.
        pending: "queue.SimpleQueue[zenoh.Query | None]" = queue.SimpleQueue()

        def _worker() -> None:
            while True:
                query = pending.get()
                if query is None:
                    return
                _handle(query)
                del query  # dropping the query finalises it for the requester

        def _handle(query: zenoh.Query) -> None:
            op = "?"
            try:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                req = codec.decode(wire.CONTROL_REQUEST, payload)
                op = req["op"]
                data = handler(op, req.get("params", {}))
                reply = {"ok": True, "op": op, "service": service, "data": data or {}}
            except InvalidMessage as exc:
                self.event("warning", f"rejected control request: {exc}", code="rejected_message")
                reply = {"ok": False, "op": op, "service": service, "error": str(exc)}
            except (ValueError, KeyError, TypeError, ControlError) as exc:
                reply = {"ok": False, "op": op, "service": service, "error": f"{type(exc).__name__}: {exc}"}
            except Exception as exc:
                log.exception("control handler %s/%s crashed", service, op)
                reply = {"ok": False, "op": op, "service": service, "error": f"internal error: {exc!r}"}
            try:
                query.reply(query.key_expr, codec.encode(reply))
            except zenoh.ZError:
                log.warning("could not reply to %s request %s", service, op)

        threading.Thread(target=_worker, name=f"{service}-control", daemon=True).start()
        queryable = self.session.declare_queryable(self.key(suffix), pending.put)
        self._control_queues.append(pending)
        return queryable

    def request(self, service: str, op: str, params: dict | None = None, *, timeout: float = 5.0) -> dict:
        """Send a ControlRequest to a service and return its reply's ``data``.

        Raises ServiceUnavailable when nobody answers within ``timeout``
        seconds, ControlError when the service refuses.
        """
        req = {"op": op, "params": params or {}}
        codec.validate(wire.CONTROL_REQUEST, req)
        replies = self.session.get(self.key(wire.CONTROL_KEYS[service]), payload=codec.encode(req), timeout=timeout)
        for r in replies:
            if r.ok is None:
                continue
            rep = codec.decode(wire.CONTROL_REPLY, r.ok.payload.to_bytes())
            if not rep["ok"]:
                raise ControlError(f"{service} refused {op!r}: {rep.get('error', 'no reason given')}")
            return rep.get("data", {})
        raise ServiceUnavailable(
            f"the {service} service did not answer {op!r} within {timeout:g} s on namespace "
            f"{self.namespace!r}; is it running (of2 up, or docker compose up)?")

    # --- liveliness ------------------------------------------------------
    def declare_alive(self, service: str):
        """Liveliness token ``<ns>/alive/<service>``: present while we run."""
        return self.session.liveliness().declare_token(wire.alive_key(self.namespace, service))

    def alive(self, timeout: float = 1.0) -> set[str]:
        """Names of the services whose liveliness tokens are up."""
        found = set()
        prefix = wire.alive_key(self.namespace, "")
        for r in self.session.liveliness().get(wire.alive_key(self.namespace, "*"), timeout=timeout):
            if r.ok is not None:
                found.add(str(r.ok.key_expr)[len(prefix):])
        return found

    def wait_alive(self, services: Iterable[str], timeout: float) -> set[str]:
        """Wait until every named service is alive; return the ones still missing."""
        want = set(services)
        deadline = time.monotonic() + timeout
        while True:
            missing = want - self.alive(timeout=min(1.0, max(0.1, deadline - time.monotonic())))
            if not missing or time.monotonic() >= deadline:
                return missing
            time.sleep(0.05)

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
        for q in self._control_queues:
            q.put(None)
        try:
            self.session.close()
        except zenoh.ZError:
            pass

    def __enter__(self) -> "Bus":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

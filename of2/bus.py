"""Zenoh session set-up and the narrow seam the services talk through.

Services receive a :class:`Bus` (publish, subscribe, query, serve queries,
liveliness); they never open Zenoh sessions themselves. Every CLI command that
touches the bus takes the same ``--mode/--connect/--listen/--config/--namespace``
options, turned into a :class:`BusConfig` by one helper.
"""

from __future__ import annotations

import functools
import json
import logging
import math
import queue
import re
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
# Client mode: how long zenoh.open waits for a router, and how often a lost router is re-dialled.
CLIENT_CONNECT_TIMEOUT_MS = 5000
CLIENT_CONNECT_RETRY = {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}
# How often a service checks that it still reaches the network (Bus.watch_connectivity).
CONNECTIVITY_POLL_S = 0.5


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
        # No shared-memory copies of large messages: Zenoh's default sends every put of 3 KB or
        # more through a 16 MB pool with two watchdog threads, and the controller's
        # ControllerOutput batches (~15 kB, 50 a second) are such puts: +27 MB resident in the
        # controller for no gain at that rate (docs/performance.md, "Wire version 2").
        conf.insert_json5("transport/shared_memory/transport_optimization/enabled", "false")
        if not self.multicast_scouting:
            conf.insert_json5("scouting/multicast/enabled", "false")
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        if self.mode == "client":
            # A client keeps trying to reach its router: for a bounded time at open (then
            # zenoh.open raises), and again, quickly, whenever the link drops. A config
            # file's own connect/timeout_ms and connect/retry win.
            if json.loads(conf.get_json("connect/timeout_ms")) is None:
                conf.insert_json5("connect/timeout_ms", str(CLIENT_CONNECT_TIMEOUT_MS))
            if json.loads(conf.get_json("connect/retry")) is None:
                conf.insert_json5("connect/retry", json.dumps(CLIENT_CONNECT_RETRY))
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

    def matched(self) -> bool:
        """True once some subscriber (anywhere on the network) matches this publisher."""
        return bool(self._pub.matching_status.matching)

    def undeclare(self) -> None:
        self._pub.undeclare()


# A wake-up sample for a Channel's own session: empty payload and this attachment prefix.
# Real messages are never empty (a msgpack map is at least one byte).
_WAKE_PREFIX = b"of2/wake/"
# Channel.recv waits at most this long by polling try_recv (every _SHORT_POLL_S); longer
# waits block in recv() and the waker ends them. Was 4 ms: the realtime sim's wait for each
# command (~0.9 ms) then polled, ~15 wake-ups a step at real-time priority on the loop's CPU,
# which with the controller there too pushed the CPU past its real-time budget
# (sched_rt_runtime_us): ~50 % of deadlines missed in 5 s realtime trials, against 0.7-3 %
# blocking (docs/performance.md). The waker's lateness (tens of µs) only delays a missed step.
_SHORT_WAIT_S = 0.0002
_SHORT_POLL_S = 0.00005


def _is_wake(sample: zenoh.Sample) -> bool:
    """True for a Channel's wake-up sample (never for a message from the network)."""
    if len(sample.payload) != 0:
        return False
    att = sample.attachment
    return att is not None and att.to_bytes().startswith(_WAKE_PREFIX)


class _Waker(threading.Thread):
    """Ends a Channel's blocking ``recv()`` at a deadline.

    zenoh-python's channel handlers have a blocking ``recv()`` (GIL released, woken by
    Zenoh's own thread: the fastest way for a Python thread to get a sample) but no
    timeout. This thread gives them one. It sleeps until the armed deadline (or, when
    nothing is armed, until armed) and, once a deadline has passed with the same wait
    still armed, puts an empty sample with the channel's wake attachment on the
    channel's key, session-local (``Locality.SESSION_LOCAL``: it never leaves the
    process), which ends that ``recv()``.

    On the hot path ``arm(gen, deadline)`` is an attribute write and a comparison: a
    loop that re-arms with the same timeout every step moves the deadline later, so the
    sleeping thread is not disturbed (it wakes at the old deadline, sees the new one and
    sleeps on); only an earlier deadline, or arming an idle waker, notifies it. A lockstep
    loop with a 1 s timeout thus costs this thread about one wake-up a second.
    """

    def __init__(self, fire: Callable[[int], None]):
        super().__init__(name="bus-channel-waker", daemon=True)
        self._fire = fire
        self._armed: tuple[int, float] | None = None
        self._wake_at = math.inf  # when the thread will next look (inf: not until notified)
        self._closed = False
        self._cond = threading.Condition()

    def arm(self, gen: int, deadline: float) -> None:
        self._armed = (gen, deadline)  # written before _wake_at is read: see run()
        if deadline < self._wake_at:
            with self._cond:
                self._cond.notify()

    def disarm(self) -> None:
        self._armed = None

    def close(self) -> None:
        self._closed = True
        with self._cond:
            self._cond.notify()

    def run(self) -> None:
        fired = -1
        with self._cond:
            while not self._closed:
                armed = self._armed
                now = time.perf_counter()
                live = armed is not None and armed[0] != fired
                if live and now >= armed[1]:
                    fired = armed[0]
                    self._wake_at = math.inf
                    try:
                        self._fire(fired)
                    except Exception:  # the session is closing: the recv() ends with it
                        return
                    continue
                self._wake_at = armed[1] if live else math.inf
                if self._armed is not armed:
                    continue  # re-armed meanwhile: arm() may have read the old _wake_at
                self._cond.wait(None if not live else armed[1] - now)


class Channel:
    """The samples of one subscription, pulled by the thread that handles them.

    Backed by a Zenoh FIFO channel of ``capacity`` samples (``ring=True``: a ring that
    drops the oldest when full; the receiver must then count sequence gaps). Zenoh's
    receiving thread only pushes into it and never takes Python's GIL, so a busy
    consumer never stalls the network; a FIFO that is full makes Zenoh push back
    (reliable publishers with CongestionControl.BLOCK then wait), it never drops.

    :meth:`recv` returns ``(full_key, payload)`` or None at its timeout. Use one
    receiving thread per Channel.
    """

    def __init__(self, bus: "Bus", suffix: str, capacity: int, ring: bool):
        if capacity < 1:
            raise ValueError(f"a channel needs a capacity of at least 1, not {capacity}")
        self._session = bus.session
        self.key_expr = bus.key(suffix)
        # A concrete key inside the subscription for wake-ups ('**' and '*' each stand for one chunk).
        self._wake_key = "/".join("_wake" if ("*" in c or "$" in c) else c for c in self.key_expr.split("/"))
        handler = zenoh.handlers.RingChannel(capacity) if ring else zenoh.handlers.FifoChannel(capacity)
        self._sub = self._session.declare_subscriber(self.key_expr, handler)
        self._h = self._sub.handler
        self._gen = 0
        self._waker: _Waker | None = None
        self.capacity = capacity
        # Wake-ups name their channel: another Channel of this session on an overlapping
        # key (a '**' recorder beside a concrete one) sees them too, and must not take them.
        self._wake_tag = _WAKE_PREFIX + f"{id(self):x}/".encode()

    def _fire(self, gen: int) -> None:
        self._session.put(self._wake_key, b"", attachment=self._wake_tag + str(gen).encode(),
                          allowed_destination=zenoh.Locality.SESSION_LOCAL)

    def _unwrap(self, sample: zenoh.Sample) -> tuple[str, bytes] | None:
        if len(sample.payload) == 0 and _is_wake(sample):
            return None
        return str(sample.key_expr), sample.payload.to_bytes()

    def try_recv(self) -> tuple[str, bytes] | None:
        """The next sample if one is waiting, else None; never blocks."""
        while True:
            sample = self._h.try_recv()
            if sample is None:
                return None
            item = self._unwrap(sample)
            if item is not None:
                return item  # a stray wake-up is skipped

    def recv(self, timeout: float | None = None) -> tuple[str, bytes] | None:
        """The next sample, waiting at most ``timeout`` s (None: until one comes).

        Raises:
            ServiceUnavailable: the session was closed while waiting.
        """
        item = self.try_recv()
        if item is not None or (timeout is not None and timeout <= 0):
            return item
        try:
            if timeout is None:
                while True:
                    item = self._unwrap(self._h.recv())
                    if item is not None:
                        return item
            deadline = time.perf_counter() + timeout
            if timeout <= _SHORT_WAIT_S:
                while True:  # too short for the waker's resolution: poll
                    left = deadline - time.perf_counter()
                    if left <= 0:
                        return None
                    time.sleep(min(left, _SHORT_POLL_S))
                    item = self.try_recv()
                    if item is not None:
                        return item
            if self._waker is None:
                self._waker = _Waker(self._fire)
                self._waker.start()
            self._gen += 1
            gen = self._gen
            self._waker.arm(gen, deadline)
            try:
                while True:
                    sample = self._h.recv()
                    if len(sample.payload) == 0 and _is_wake(sample):
                        if sample.attachment.to_bytes() == self._wake_tag + str(gen).encode():
                            return None
                        continue  # the wake-up of an earlier wait that ended on a sample
                    return str(sample.key_expr), sample.payload.to_bytes()
            finally:
                self._waker.disarm()
        except zenoh.ZError as exc:
            raise ServiceUnavailable(f"the bus closed while waiting on {self.key_expr}: {zenoh_message(exc)}") from None

    def interrupt(self) -> None:
        """End the blocking :meth:`recv` another thread is in now: it returns None, as at its
        timeout (for a consumer that blocks long while idle and must stop at once). A call
        with no ``recv`` waiting leaves a stray wake-up that the next ``recv`` skips."""
        try:
            self._fire(self._gen)
        except zenoh.ZError:  # the session is closing: the recv() ends with it
            pass

    def __iter__(self):
        """Samples until the session closes."""
        while True:
            try:
                yield self.recv()
            except ServiceUnavailable:
                return

    def close(self) -> None:
        """Stop the waker and undeclare the subscription (not while another thread is in recv())."""
        if self._waker is not None:
            self._waker.close()
        try:
            self._sub.undeclare()
        except (zenoh.ZError, RuntimeError):
            pass

    undeclare = close


_RUST_SOURCE = re.compile(r"\s+at\s+\S+\.rs:\d+(:\d+)?\.?")


def zenoh_message(exc: BaseException) -> str:
    """A Zenoh error's text without the Rust source location the library appends
    (`` at /root/.cargo/…/orchestrator.rs:388.``): it tells a user nothing."""
    text = _RUST_SOURCE.sub("", str(exc)).strip()
    return text.rstrip(".") or type(exc).__name__


def cut_to(text: str, limit: int) -> str:
    """``text`` if it has at most ``limit`` characters, else its start with a note of
    the cut, ``limit`` characters in all (a note too long for ``limit``: a plain cut).

    For the free-text fields of the schemas (``maxLength``): the sender shortens what it
    writes, so a long exception text still reaches the receiver, which refuses (rightly)
    anything longer than the schema allows."""
    if len(text) <= limit:
        return text
    note = f" … [cut to {limit} of {len(text)} characters]"
    if len(note) >= limit:
        return text[:limit]
    return text[:limit - len(note)] + note


def control_reply(service: str, op: str, *, data: dict | None = None, error: str | None = None) -> dict:
    """The ControlReply of ``service`` to ``op``: ``ok`` with ``data``, or, when ``error``
    is given, refused with that reason (cut to the schema's ``maxLength`` of ``error``).

    The reply is checked against its own schema here, at the sender: one that would not
    pass (a handler's data with a NaN, a service or op name past its bound) becomes a
    refusal that says so, so the requester gets a reason instead of an InvalidMessage."""
    bounds = _reply_bounds()
    if error is None:
        reply = {"ok": True, "op": op[:bounds["op"]], "service": service[:bounds["service"]], "data": data or {}}
    else:
        reply = {"ok": False, "op": op[:bounds["op"]], "service": service[:bounds["service"]],
                 "error": cut_to(error, bounds["error"])}
    try:
        return codec.validate(wire.CONTROL_REPLY, reply)
    except InvalidMessage as exc:
        if error is not None:  # cannot happen: every string is cut to its bound above
            raise
        return control_reply(service, op, error=f"internal error: the reply does not match its schema ({exc})")


# maxLength of an Event's text (schemas/Event.json): what Bus.event cuts a long text to.
_EVENT_TEXT_MAX = int(codec.schema(wire.MESSAGE_TYPE[wire.EVENTS])["properties"]["text"]["maxLength"])


@functools.lru_cache(maxsize=None)
def _reply_bounds() -> dict[str, int]:
    """maxLength of ControlReply's strings, from its schema (the one place they are set)."""
    props = codec.schema(wire.CONTROL_REPLY)["properties"]
    return {name: int(props[name]["maxLength"]) for name in ("op", "service", "error")}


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
            msg = zenoh_message(exc)
            if config.connect:
                msg += ("" if msg.endswith(("!", "?")) else ".") + (
                    " Is a Zenoh router or a service listening there? (`of2 up` starts one; check host and port.)")
            raise ServiceUnavailable(f"could not open a Zenoh session ({config.mode}, connect={list(config.connect)}): "
                                     f"{msg}") from exc
        self._closed = False
        self._lock = threading.Lock()
        self._control_queues: list[queue.SimpleQueue] = []
        self._events = self.publisher(wire.EVENTS, express=False)

    # --- keys ---------------------------------------------------------
    def key(self, suffix: str) -> str:
        return wire.key(self.namespace, suffix)

    # --- pub/sub --------------------------------------------------------
    def publisher(self, suffix: str, *, express: bool = True, realtime: bool = False,
                  drop_when_congested: bool = False) -> Publisher:
        """Declare a reliable publisher. ``express`` sends without batching
        (latency over throughput); ``realtime`` gives it Zenoh's top priority.

        ``drop_when_congested``: CongestionControl.DROP instead of BLOCK. With BLOCK a
        subscriber that stops reading (a full receive channel, a stalled process) makes
        ``put`` wait, for seconds if need be; with DROP the message is dropped *for that
        subscriber's link only* once its queue stays full (``wait_before_drop``), and
        every other subscriber still gets it. The loop's streams use DROP so that no
        observer can stall the robot; they carry sequence numbers, so a receiver counts
        what it missed (the recorder's gaps)."""
        pub = self.session.declare_publisher(
            self.key(suffix),
            express=express,
            congestion_control=zenoh.CongestionControl.DROP if drop_when_congested else zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.REAL_TIME if realtime else zenoh.Priority.DATA,
            reliability=zenoh.Reliability.RELIABLE,
        )
        return Publisher(pub)

    def subscribe(self, suffix: str, callback: Callable[[str, bytes], None]):
        """Call ``callback(full_key, payload_bytes)`` for each sample on ``suffix``
        (which may hold wildcards). The callback runs on a Zenoh thread: keep it short."""

        def _cb(sample: zenoh.Sample) -> None:
            if len(sample.payload) == 0 and _is_wake(sample):
                return  # a Channel's session-local wake-up, not a message
            try:
                callback(str(sample.key_expr), sample.payload.to_bytes())
            except Exception:  # a bug in a handler must not kill Zenoh's thread silently
                log.exception("subscriber callback for %s failed", suffix)

        return self.session.declare_subscriber(self.key(suffix), _cb)

    def channel(self, suffix: str, *, capacity: int = 1024, ring: bool = False) -> Channel:
        """Subscribe to ``suffix`` (wildcards allowed) through a :class:`Channel` that
        the handling thread pulls from with ``recv(timeout)``: no callback thread and
        no Python-side queue between Zenoh and the consumer (the 1 kHz loop's path)."""
        return Channel(self, suffix, capacity, ring)

    def event(self, level: str, text: str, *, code: str | None = None, t: float | None = None,
              trial_id: str | None = None, data: dict | None = None) -> None:
        """Publish an ``events`` entry and log it locally. A ``text`` longer than the Event
        schema allows is cut to its bound with a note (:func:`cut_to`), not dropped."""
        msg: dict[str, Any] = {"level": level, "source": self.source, "text": cut_to(text, _EVENT_TEXT_MAX),
                               "t_wall": time.time()}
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
    def serve_control(self, service: str, handler: Callable[[str, dict], dict],
                      on_reject: Callable[[str, Exception], None] | None = None):
        """Serve ``<service>/control``: decode + validate each ControlRequest,
        call ``handler(op, params)`` and reply with a ControlReply. Handler
        exceptions become ``ok: false`` replies with the message.

        ``on_reject(op, exc)``, if given, is told of every refused request (an
        invalid ControlRequest, or params the handler refused) and reports it
        (the service counts it); without it an invalid request is only an event."""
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
                reply = control_reply(service, op, data=handler(op, req.get("params", {})) or {})
            except InvalidMessage as exc:
                if on_reject is not None:
                    on_reject(op, exc)
                else:
                    self.event("warning", f"rejected control request: {exc}", code="rejected_message")
                reply = control_reply(service, op, error=str(exc))
            except (ValueError, KeyError, TypeError, ControlError) as exc:
                if on_reject is not None:
                    on_reject(op, exc)
                reply = control_reply(service, op, error=f"{type(exc).__name__}: {exc}")
            except Exception as exc:
                log.exception("control handler %s/%s crashed", service, op)
                reply = control_reply(service, op, error=f"internal error: {exc!r}")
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

    def watch_alive(self, callback: Callable[[str, bool], None]):
        """Call ``callback(service, present)`` whenever a service's liveliness token
        appears (True) or goes (False); tokens already up are reported at once.
        Runs on a Zenoh thread. Returns the subscriber (undeclare it when done)."""
        prefix = wire.alive_key(self.namespace, "")

        def _cb(sample: zenoh.Sample) -> None:
            try:
                callback(str(sample.key_expr)[len(prefix):], sample.kind == zenoh.SampleKind.PUT)
            except Exception:
                log.exception("liveliness callback failed")

        return self.session.liveliness().declare_subscriber(wire.alive_key(self.namespace, "*"), _cb, history=True)

    # --- connectivity ------------------------------------------------------
    def _linked(self) -> bool:
        """True while the session reaches a router (client) or a router or peer (peer)."""
        info = self.session.info
        if any(True for _ in info.routers_zid()):
            return True
        return self.config.mode == "peer" and any(True for _ in info.peers_zid())

    def watch_connectivity(self, interval: float = CONNECTIVITY_POLL_S) -> None:
        """Watch, in a daemon thread, whether the session still reaches the network.

        Polls the session's routers (and peers, in peer mode) every ``interval`` s. When
        the last one goes after the session had been linked, logs and publishes a
        ``bus_disconnected`` warning (it reaches others only if some link is left); when
        a link is back, a ``bus_reconnected`` event with the outage's length. The figures
        are kept in ``self.connectivity`` (services show them in op ``status``). Zenoh
        itself re-dials a lost router (client mode: ``CLIENT_CONNECT_RETRY``).
        """
        if getattr(self, "_watcher", None) is not None:
            return
        self.connectivity: dict[str, Any] = {"linked": False, "disconnects": 0, "reconnects": 0,
                                             "last_outage_s": None}

        def loop() -> None:
            ever, down_at = False, None
            while not self._closed:
                try:
                    up = self._linked()
                except Exception:  # session closing under us
                    return
                c = self.connectivity
                if up and not c["linked"]:
                    c["linked"] = True
                    if down_at is not None:
                        outage = time.monotonic() - down_at
                        c["reconnects"] += 1
                        c["last_outage_s"] = round(outage, 3)
                        self.event("info", f"{self.source} reconnected to the bus after {outage:.1f} s",
                                   code="bus_reconnected", data={"outage_s": round(outage, 3)})
                    ever, down_at = True, None
                elif not up and c["linked"]:
                    c["linked"] = False
                    down_at = time.monotonic()
                    c["disconnects"] += 1
                    if ever:
                        self.event("warning", f"{self.source} lost the bus (no router or peer reachable); "
                                   "Zenoh keeps re-dialling", code="bus_disconnected")
                time.sleep(interval)

        self._watcher = threading.Thread(target=loop, name="bus-connectivity", daemon=True)
        self._watcher.start()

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

"""The recorder service: everything under the namespace into one MCAP per trial.

The Zenoh callback only appends ``(suffix, payload)`` to a queue; a writer
thread decodes, validates and writes, so recording never sits on the control
loop's critical path. ``open`` starts a file, ``close`` waits (bounded) for
the message counts the other services report, then finishes the file with
per-channel counts and sequence gaps in its metadata.
"""

from __future__ import annotations

import errno
import logging
import queue
import re
import threading
import time
from pathlib import Path
from typing import Any

from of2 import codec, wire
from of2.bus import Bus
from of2.errors import InvalidMessage, ServiceBusy, ServiceUnavailable
from of2.service import ALONGSIDE_HINT, Service, require_number, serve_until_stopped

from .writer import TrialWriter

log = logging.getLogger(__name__)
# Samples the recorder's FIFO holds before Zenoh pushes back on publishers: 2^16 is
# about 6 s of the lockstep loop at 5x real time (2 messages a step and a ControllerOutput
# every 20), ~40 MB at most.
CHANNEL_CAPACITY = 1 << 16
IDLE_POLL_S = 0.001
# After this long without a message the writer stops polling and blocks in the channel's
# recv (woken by the first message, by close() through Channel.interrupt, or every
# IDLE_BLOCK_S to look at the stop flag): an idle recorder then wakes a few times a second
# instead of 1,000 (each wake-up of an idle Python thread costs ~100 µs on the VM of
# docs/performance.md).
IDLE_AFTER_S = 0.1
IDLE_BLOCK_S = 1.0
# Samples the writer thread takes from the FIFO at once (all that are waiting, up to this):
# the idle checks and calls around each message are paid once per batch.
BATCH_MAX = 256
_SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,200}\.mcap$")


class RecorderService(Service):
    name = "recorder"

    def __init__(self, bus: Bus, out_dir: Path):
        super().__init__(bus)
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        # Zenoh's receiving thread pushes every sample into this FIFO without taking the GIL,
        # so a busy writer thread never stalls the network; it drops nothing (a full FIFO
        # makes Zenoh push back on the publishers instead), and ChannelStats counts any gap.
        self._sub = bus.channel("**", capacity=CHANNEL_CAPACITY)
        self._stopping = threading.Event()
        self._idle_since: float | None = None  # monotonic time the channel was last found empty
        self._writer: TrialWriter | None = None
        self._file = None
        self.path: Path | None = None
        self.trial_id = ""
        self._other_trial = 0  # messages of another trial dropped while this recording is open
        self.write_failed: dict | None = None  # why the open file could not be written (None: fine)
        self.probes: dict[str, list[str]] = {}  # route probes recorded since open: source → tokens
        self._wlock = threading.Lock()
        self._thread = threading.Thread(target=self._drain, name="recorder-writer", daemon=True)
        self._thread.start()
        self.start_serving()

    def _next(self, stop_by: list) -> tuple[str, bytes] | None:
        """The next sample; None when idle for a moment; raises StopIteration once
        stopping and the channel is empty (or after 2 s of stopping)."""
        try:
            if not self._stopping.is_set():
                item = self._sub.try_recv()
                if item is not None:
                    self._idle_since = None
                    return item
                now = time.monotonic()
                if self._idle_since is None:
                    self._idle_since = now
                if now - self._idle_since < IDLE_AFTER_S:
                    # Idle for now: look again in a millisecond and then drain everything that
                    # came meanwhile. One wake-up a millisecond instead of one per message
                    # saves the 2-core machine ~10 µs of CPU per message (the FIFO holds them).
                    time.sleep(IDLE_POLL_S)
                    return None
                item = self._sub.recv(IDLE_BLOCK_S)  # long idle: block until a message comes
                if item is not None:
                    self._idle_since = None
                return item
            if not stop_by:
                stop_by.append(time.monotonic() + 2.0)
            item = self._sub.try_recv()
        except ServiceUnavailable:  # the session closed under us
            raise StopIteration from None
        if item is None or time.monotonic() > stop_by[0]:
            raise StopIteration
        return item

    def _drain(self) -> None:
        # full key → (suffix, message type): one lookup per message for the key's route
        prefix = self.bus.namespace + "/"
        routes = {prefix + suffix: (suffix, msg_type) for suffix, msg_type in wire.MESSAGE_TYPE.items()}
        batches = {prefix + suffix: (suffix, msg_type) for suffix, msg_type in wire.BATCH_TYPE.items()}
        stop_by: list = []
        while True:
            try:
                item = self._next(stop_by)
            except StopIteration:
                return
            if item is None:
                with self._wlock:
                    if self._writer is not None and self.write_failed is None:
                        try:
                            self._writer.maybe_flush()
                        except OSError as exc:
                            self._writing_failed(exc)
                continue
            # Everything already waiting, taken at once; each message is decoded, written and
            # dropped before the next (a batch of decoded messages kept alive would be promoted
            # by the cyclic GC and make its full collections more frequent).
            for full_key, payload in self._take_waiting(item):
                route = routes.get(full_key)
                if route is None:
                    batch = batches.get(full_key)
                    if batch is None:
                        self.counters["unknown_key"] += 1
                    else:
                        self._store_batch(*batch, payload)
                    continue
                suffix, msg_type = route
                try:
                    msg = codec.decode(msg_type, payload)
                    data = codec.to_json(msg)
                except InvalidMessage as exc:
                    self.reject(suffix, exc)
                    continue
                except (TypeError, ValueError) as exc:  # binary or extension values: valid msgpack, not JSON
                    self.reject(suffix, f"not representable as JSON ({type(exc).__name__}: {exc})")
                    continue
                with self._wlock:
                    self._store(suffix, msg, data)

    def _store_batch(self, suffix: str, msg_type: str, payload: bytes) -> None:
        """Record a batch (a ControllerOutput) as the messages it carries, one per sample per
        channel, as if they had come one by one; a bad batch is rejected whole."""
        try:
            parts = [(s, m, codec.to_json(m)) for s, m in codec.split_output(codec.decode(msg_type, payload))]
        except InvalidMessage as exc:
            self.reject(suffix, exc)
            return
        except (TypeError, ValueError) as exc:  # valid msgpack that JSON cannot hold
            self.reject(suffix, f"not representable as JSON ({type(exc).__name__}: {exc})")
            return
        with self._wlock:
            for part in parts:
                self._store(*part)

    def _take_waiting(self, item: tuple[str, bytes]) -> list[tuple[str, bytes]]:
        """``item`` and up to ``BATCH_MAX - 1`` samples already waiting in the channel (never waits)."""
        batch = [item]
        try_recv = self._sub.try_recv
        try:
            while len(batch) < BATCH_MAX:
                nxt = try_recv()
                if nxt is None:
                    break
                batch.append(nxt)
        except ServiceUnavailable:  # the session closed: record what was taken; _next then stops
            pass
        return batch

    def _store(self, suffix: str, msg: dict, data: bytes) -> None:
        """Write one validated message and its JSON (called with ``_wlock`` held)."""
        if self._writer is None:
            self.counters["unrecorded"] += 1
            return
        if self.write_failed is not None:  # the file cannot take more: count what is lost
            self.counters["lost_after_write_failure"] += 1
            return
        tid = msg.get("trial_id")
        if tid and self.trial_id and tid != self.trial_id:
            # another trial's message (a controller resumed after its trial failed sends what it
            # still held under that trial's id): it belongs in no other trial's file
            self._other_trial += 1
            return
        if suffix == wire.EVENTS and msg.get("code") == wire.ROUTE_PROBE:
            self._note_probe(msg)
        try:
            self._writer.write(suffix, msg, json_bytes=data)
        except OSError as exc:  # the disk is full, gone or read-only: data is being lost
            self._writing_failed(exc)
        except Exception as exc:  # the writer thread must outlive any one message
            self.counters["write_errors"] += 1
            log.exception("could not record a message on %s", suffix)
            self.bus.event("error", f"recorder could not write a message on {suffix}: {exc}",
                           code="write_error")

    def _note_probe(self, msg: dict) -> None:
        """Remember a route probe (called with ``_wlock`` held): its source's messages reach us."""
        data = msg.get("data") or {}
        token = data.get("probe")
        if isinstance(token, str):
            # keyed by the service's role (the Baxter bridge is "sim"), else by the bus source
            tokens = self.probes.setdefault(str(data.get("service") or msg.get("source", "")), [])
            if len(tokens) < 16:  # a handful per trial; never an unbounded list
                tokens.append(token)

    def _writing_failed(self, exc: OSError) -> None:
        """The open file cannot be written (called with ``_wlock`` held): stop writing it,
        say so at once (``events`` code ``recording_failed``, and ``write_failed`` in op
        ``status``, which the orchestrator polls), so that the trial is stopped instead of
        running on unrecorded. What reached the disk stays readable (``of2 recover``)."""
        path = self.path
        where = path.parent if path is not None else self.out_dir
        why = ("the disk is full" if exc.errno == errno.ENOSPC else
               "the disk quota is exhausted" if exc.errno == errno.EDQUOT else "the file cannot be written")
        text = (f"recorder cannot write {path}: {why} ({exc.strerror or exc}, errno {exc.errno}) in {where}; "
                f"recording stopped, the partial file is readable with `of2 recover {path} FIXED.mcap`")
        self.write_failed = {"path": str(path), "folder": str(where), "errno": exc.errno,
                             "error": exc.strerror or str(exc), "text": text}
        self.counters["write_errors"] += 1
        log.error("%s", text)
        self.bus.event("error", text, code="recording_failed", trial_id=self.trial_id,
                       data={k: v for k, v in self.write_failed.items() if k != "text"})

    # --- control ops -------------------------------------------------------------
    def op_open(self, params: dict) -> dict:
        name = str(params.get("name", ""))
        if not _SAFE_NAME.match(name):
            raise ValueError(f"file name {name!r} must be a plain name ending in .mcap (letters, digits, . _ -)")
        t0_ns = int(params.get("t0_ns", time.time_ns()))
        meta = params.get("metadata", {})
        if not isinstance(meta, dict):
            raise ValueError("metadata must be a map")
        model = params.get("model")  # the arm's MJCF text, for the 3D view (the contract carries it)
        if model is not None and not (isinstance(model, str) and model.lstrip().startswith("<mujoco")):
            raise ValueError("model must be MJCF text (a <mujoco> document) or absent")
        with self._wlock:
            if self._writer is not None:
                raise ServiceBusy(f"a recording is already open: {self.path} (trial {self.trial_id or 'unnamed'} "
                                  f"on namespace {self.bus.namespace!r}); this recorder serves one trial at a time. "
                                  f"{ALONGSIDE_HINT}")
            path = self.out_dir / name
            if path.exists() and not params.get("overwrite", False):
                raise ValueError(f"{path} exists; choose another name or pass overwrite")
            self._file = open(path, "wb")  # buffered: mcap ignores short writes; Writer.flush() flushes it
            self._writer = TrialWriter(self._file, self.bus.namespace, t0_ns, trial_metadata=meta, model_mjcf=model)
            self.path = path
            self.trial_id = str(params.get("trial_id", ""))
            self._other_trial = 0
            self.write_failed = None
            self.probes = {}
            self._rejected_mark = self.rejected.copy()  # the file's metadata counts this recording's only
        self.bus.event("info", f"recording {path}", code="recording_open", trial_id=self.trial_id)
        return {"path": str(path.resolve())}

    def op_close(self, params: dict) -> dict:
        """Finish the file. ``expected`` maps key suffixes to the number of
        messages their publishers sent; wait up to ``wait_s`` for them."""
        expected = params.get("expected", {}) or {}
        wait_s = require_number(params, "wait_s", 10.0, lo=0.0, hi=600.0)
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            with self._wlock:
                if self._writer is None:
                    raise ValueError("no recording is open")
                stats = self._writer.stats
                if self.write_failed is not None or all(stats.get(k) is not None and stats[k].count >= int(n) for k, n in expected.items()):
                    break
            time.sleep(0.01)
        return self._finish({"expected": expected, "closed_by": "request",
                             **({"extra": params["extra"]} if isinstance(params.get("extra"), dict) else {})})

    def _finish(self, extra: dict[str, Any]) -> dict:
        with self._wlock:
            if self._writer is None:
                raise ValueError("no recording is open")
            rejected = self.rejected_since(getattr(self, "_rejected_mark", {}))
            extra = {**extra, "rejected": rejected, "trial_id": self.trial_id, "other_trial": self._other_trial}
            self.counters["other_trial"] += self._other_trial
            failed = self.write_failed
            if failed is None:
                try:
                    channels = self._writer.finish(extra)
                    self._file.close()
                except OSError as exc:  # the footer did not fit either
                    self._writing_failed(exc)
                    failed = self.write_failed
            if failed is not None:  # leave the file as it is: complete chunks are recoverable
                channels = self._writer.summary()
                try:
                    self._file.close()
                except OSError:
                    pass  # what is still buffered cannot be written; the disk has what it has
            path = self.path
            self._writer = self._file = self.path = None
            self.probes = {}
        if failed is not None:
            self.bus.event("error", f"recording left unfinished: {path} ({failed['error']})",
                           code="recording_closed", trial_id=self.trial_id)
            return {"path": str(path.resolve()), "channels": channels, "rejected": rejected, "write_failed": failed}
        self.bus.event("info", f"recording finished: {path}", code="recording_closed", trial_id=self.trial_id)
        return {"path": str(path.resolve()), "channels": channels, "rejected": rejected}

    def op_status(self, params: dict) -> dict:
        base = super().op_status(params)
        with self._wlock:
            base.update({"open": self._writer is not None, "path": str(self.path) if self.path else None,
                         "trial_id": self.trial_id if self._writer is not None else "",
                         "write_failed": self.write_failed,
                         "probes": {src: list(t) for src, t in self.probes.items()},
                         "channels": self._writer.summary() if self._writer else {}})
        return base

    def close(self) -> None:
        """Finish any open file (normal stop, SIGINT, SIGTERM), then leave the bus."""
        super().close()
        # Let the writer thread write what is already queued (at most 2 s), then finish the file.
        self._stopping.set()
        self._sub.interrupt()  # a writer blocked in an idle recv looks at the flag now
        self._thread.join(timeout=3.0)
        with self._wlock:
            open_now = self._writer is not None
        if open_now:
            self._finish({"closed_by": "shutdown"})
        if not self._thread.is_alive():
            self._sub.close()



def main(config: Path, bus: Bus) -> None:
    """Record trials on ``bus`` into the folder ``config`` until SIGINT/SIGTERM."""
    serve_until_stopped(RecorderService(bus, Path(config)))

"""The controller service: answers every JointState with a JointCommand.

The law is a plug-in (:mod:`of2.controllers`): ``configure`` names a registered controller
(``of2``, ``pid``, the baselines of services/controller/laws/, or an installed package's),
its gains and, for one that declares ``NEEDS_MODEL``, the nominal model's MJCF text
(``model``). Every state is answered by one ``step(t, q, reference)`` of the law on the
measured joint *positions* only (velocity in the JointState is never handed to a law:
a law that needs velocity estimates it from positions and says so). Torque-mode commands
are clipped to the effort limits, position commands to the joint limits; a non-finite
command is withheld (the sim's watchdog then holds the arm). As on the real robot:

* ``of2`` — the OF² law computes a torque and sends it in TORQUE mode; the robot adds
  its gravity compensation;
* ``pid`` — the factory baseline: the desired trajectory is streamed as POSITION commands
  (or RAW_POSITION, bypassing the speed-ratio limiter) and the robot's own emulated
  factory PID acts.

Every command carries the ``seq`` of the state it answers, and goes out first. The reference
and the controller's internal signals of each step follow in a ControllerOutput, up to
``wire.OUTPUT_BATCH`` steps (or ``wire.OUTPUT_WINDOW_S`` of simulated time) in one message,
and whatever is left at ``stop``: the recorder writes them as one Reference and one
ControllerTelemetry per step (wire version 2; docs/design.md, "Wire versions").
"""

from __future__ import annotations

import logging
import threading
import time

import numpy as np

from of2 import codec, robot, wire
from of2.bus import Bus
from of2.errors import InvalidMessage
from of2.service import GcPauses, Service, serve_until_stopped

from . import of2_equations  # noqa: F401  (the default law's compiled step loads at start-up, not inside a configure)
from .answers import Answerer, configure

NAMES = list(robot.JOINT_NAMES)
# JointStates the bus may hold for the controller before Zenoh pushes back on the sim.
STATE_CHANNEL_CAPACITY = 256
ANSWER_TIMES = 1 << 16
log = logging.getLogger(__name__)


class ControllerService(Service):
    name = "controller"

    def __init__(self, bus: Bus):
        super().__init__(bus)
        self.kind: str | None = None
        self.law = None  # the configured controller (of2.controllers.Controller)
        self._core: Answerer | None = None  # the configured law's answers (services/controller/answers.py)
        self._torque = True  # its mode is TORQUE_MODE (else a position mode)
        self.dt = 0.001
        self.trajectory = None
        self.trial_id = ""
        self.pid_mode = wire.POSITION_MODE
        self.armed = False
        self.last_seq = -1
        self.published = 0
        # State in → command handed to Zenoh, s, for the last ANSWER_TIMES states (op stop reports it).
        self._answer_s = np.zeros(ANSWER_TIMES)
        self._t_cmd = 0.0
        self._gc = GcPauses()  # the collector's pauses during a trial (op stop reports them)
        self._cmd_pub = bus.publisher(wire.JOINT_COMMAND, express=True, realtime=True)
        # the reference and telemetry of the steps answered since the last ControllerOutput
        self._out_pub = bus.publisher(wire.CONTROLLER_OUTPUT, express=False, drop_when_congested=True)
        self._samples: list[dict] = []
        self._samples_t0 = 0.0  # simulated time of the first of them
        # JointStates are pulled by a thread of our own straight from Zenoh's channel (no
        # callback thread, no Python queue): the state → command path is the loop's latency.
        self._state_sub = bus.channel(wire.JOINT_STATES, capacity=STATE_CHANNEL_CAPACITY)
        self._rx = threading.Thread(target=self._receive, name="controller-rx", daemon=True)
        self._rx.start()
        self.start_serving()

    def _receive(self) -> None:
        """Answer every JointState until the bus closes."""
        for key, payload in self._state_sub:
            t0 = time.perf_counter()
            n = self.published
            try:
                self._on_state(key, payload)
            except Exception:  # a bug must not stop the controller answering
                log.exception("handling a joint state failed")
            if self.published != n:
                self._answer_s[n % ANSWER_TIMES] = self._t_cmd - t0

    # --- control ops ------------------------------------------------------------
    def op_configure(self, params: dict) -> dict:
        cfg = configure(params)  # refused params change nothing (services/controller/answers.py)
        with self._lock:
            self.armed = False
            self._send_output()  # what a trial never stopped had not sent goes out under its own trial_id
            self.kind = cfg.kind
            self.trajectory = cfg.trajectory
            self.law = cfg.law
            self._core = Answerer(cfg)
            self._torque = cfg.mode == wire.TORQUE_MODE
            self.pid_mode = cfg.mode
            self.dt = cfg.dt
            self.trial_id = cfg.trial_id
        return cfg.reply

    def op_start(self, params: dict) -> dict:
        if self.kind is None:
            raise ValueError("configure the controller before start")
        self._core.start()  # the law is reset with the first state's q and q_d
        with self._lock:
            self._send_output()  # the same, for a start with no configure before it
        self.last_seq = -1
        self.published = 0
        self._answer_s[:] = 0.0
        self._rejected_mark = self.rejected.copy()
        self._gc.reset()
        self.armed = True
        return {"armed": True}

    def op_stop(self, params: dict) -> dict:
        with self._lock:  # after the answer being given, if one is: its sample goes out too
            self.armed = False
            self._send_output()  # the steps since the last ControllerOutput, before the reply
        us = self._answer_s[:min(self.published, ANSWER_TIMES)] * 1e6
        answer = ({"p50": float(np.percentile(us, 50)), "p99": float(np.percentile(us, 99)), "max": float(us.max()),
                   "n": int(us.size)} if us.size else {})
        return {"published": self.published, "last_seq": self.last_seq,
                "rejected": self.rejected_since(getattr(self, "_rejected_mark", {})), "answer_us": answer,
                "gc": self._gc.snapshot()}

    def op_status(self, params: dict) -> dict:
        base = super().op_status(params)
        base.update({"armed": self.armed, "controller": self.kind, "trial_id": self.trial_id,
                     "published": self.published, "last_seq": self.last_seq})
        return base

    def close(self) -> None:
        self._gc.close()  # unhook the collector's pause counter from this process
        super().close()

    # --- the hot path -------------------------------------------------------------
    def _on_state(self, key: str, payload: bytes) -> None:
        try:
            st = codec.decode("JointState", payload)
            if st["names"] != NAMES:
                raise InvalidMessage("JointState", f"names must be {NAMES} in this order")
        except InvalidMessage as exc:
            self.reject(wire.JOINT_STATES, exc)
            return
        with self._lock:
            if not self.armed or st["trial_id"] != self.trial_id:
                self.counters["ignored_states"] += 1
                return
            k = st["seq"]
            if k <= self.last_seq:
                self.reject(wire.JOINT_STATES, f"state seq {k} is not after {self.last_seq} (duplicate or out of order)")
                return
            self.last_seq = k
            self._answer(st)

    def _answer(self, st: dict) -> None:
        k, t = st["seq"], st["t"]
        q = np.asarray(st["position"], dtype=float)  # positions only: observer-free
        core = self._core
        base = {"seq": k, "t": t, "trial_id": self.trial_id}
        try:
            ref, cmd = core.command(t, q)
        except Exception as exc:  # a plug-in's failure: no command, the sim's watchdog holds the arm
            self.bus.event("error", f"controller {self.kind!r} failed at step {k}: {type(exc).__name__}: {exc}; "
                           "command withheld", code="controller_error", t=t, trial_id=self.trial_id)
            return
        if cmd is None:  # never send a non-finite command: the sim's watchdog will hold the arm
            self.bus.event("error", f"controller {self.kind!r} produced a non-finite command at step {k}; "
                           "command withheld", code="nonfinite_torque", t=t, trial_id=self.trial_id)
            return
        mode = self.pid_mode
        cmd_l = cmd.tolist()
        self._cmd_pub.put({**base, "mode": mode, "names": NAMES, "command": cmd_l})
        self._t_cmd = time.perf_counter()
        # Off the critical path from here: the sim is already stepping with the command.
        samples = self._samples
        if not samples:
            self._samples_t0 = t
        samples.append(core.sample(k, t, q, ref, cmd_l))
        self.published += 1
        # sent by count or by simulated span, never by the wall clock: the same trial sends the
        # same messages whatever the machine's load
        if len(samples) >= wire.OUTPUT_BATCH or t - self._samples_t0 >= wire.OUTPUT_WINDOW_S * (1 - 1e-9):
            self._send_output()
        core.prefetch(t)

    def _send_output(self) -> None:
        """Publish the steps answered since the last ControllerOutput (with ``_lock`` held)."""
        if self._samples:
            self._out_pub.put({"trial_id": self.trial_id, "samples": self._samples})
            self._samples = []


def main(config: None, bus: Bus) -> None:
    """Serve the controller on ``bus`` until SIGINT/SIGTERM (``config``: the controller takes none;
    everything else arrives in its control requests)."""
    serve_until_stopped(ControllerService(bus))

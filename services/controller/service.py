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

Every command carries the ``seq`` of the state it answers. The reference and the
controller's internal signals go out on their own keys for recording.
"""

from __future__ import annotations

import logging
import math
import threading
import time

import numpy as np

from of2 import codec, controllers, robot, vocab, wire
from of2.bus import Bus
from of2.errors import InvalidMessage
from of2.service import Service, serve_until_stopped

from . import of2_law  # noqa: F401  (the default law's compiled step loads at start-up, not inside a configure)
from .trajectories import from_spec

PID_MODES = {"position": wire.POSITION_MODE, "raw": wire.RAW_POSITION_MODE}  # vocab.PID_MODE → JointCommand mode
# The law signals ControllerTelemetry carries (schemas/ControllerTelemetry.json); others are dropped.
TELEMETRY_SIGNALS = frozenset(("e", "e_f", "r_f", "p", "tau_d_hat", "sgn"))
MAX_MODEL_CHARS = 1 << 20  # a nominal model's MJCF text (≈ 10 kB for the arm)
NAMES = list(robot.JOINT_NAMES)
# JointStates the bus may hold for the controller before Zenoh pushes back on the sim.
STATE_CHANNEL_CAPACITY = 256
ANSWER_TIMES = 1 << 16
log = logging.getLogger(__name__)
_NEG_EFFORT_LIMIT = -robot.EFFORT_LIMIT


class ControllerService(Service):
    name = "controller"

    def __init__(self, bus: Bus):
        super().__init__(bus)
        self.kind: str | None = None
        self.law = None  # the configured controller (of2.controllers.Controller)
        self._step = None  # its bound step method, looked up once per configure
        self._torque = True  # its mode is TORQUE_MODE (else a position mode)
        self._fresh = False  # reset the law at the next state (the trial's first)
        self._tel_ok = False  # the law's telemetry names have been checked against the schema
        self.dt = 0.001
        self.trajectory = None
        self._next_ref = None  # (t, TrajectorySample) prepared for the next state
        self.trial_id = ""
        self.pid_mode = wire.POSITION_MODE
        self.armed = False
        self.last_seq = -1
        self.published = 0
        # State in → command handed to Zenoh, s, for the last ANSWER_TIMES states (op stop reports it).
        self._answer_s = np.zeros(ANSWER_TIMES)
        self._t_cmd = 0.0
        self._cmd_pub = bus.publisher(wire.JOINT_COMMAND, express=True, realtime=True)
        self._ref_pub = bus.publisher(wire.REFERENCE, express=False, drop_when_congested=True)
        self._tel_pub = bus.publisher(wire.TELEMETRY, express=False, drop_when_congested=True)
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
        kind = params.get("controller", vocab.CONTROLLER.default)
        cls = controllers.load(kind)  # UnknownController / ControllerError: a ValueError, answered as such
        traj = from_spec(params.get("trajectory") or {"kind": "elbow_sine"})
        pid_mode = vocab.PID_MODE.check(params.get("pid_mode", vocab.PID_MODE.default))
        gains = params.get("gains") or {}
        if kind == "pid" and isinstance(gains, dict) and "mode" not in gains:
            gains = {**gains, "mode": pid_mode}  # the PID's mode as configure has always taken it
        gains = controllers.validate_params(cls, gains)
        model = params.get("model")
        if cls.NEEDS_MODEL:
            if not isinstance(model, str) or not 0 < len(model) <= MAX_MODEL_CHARS:
                raise ValueError(f"controller {kind!r} needs the nominal model: pass its MJCF text "
                                 f"(at most {MAX_MODEL_CHARS} characters) as 'model'")
        else:
            model = None
        dt = params.get("dt", 0.001)
        ctx = controllers.ControllerContext(dt=dt, model_mjcf=model)
        try:
            law = cls(gains, ctx)  # refused params change nothing
            mode = controllers.check_mode(law, kind)
        except controllers.ControllerError:
            raise
        except Exception as exc:  # a plug-in's own failure, answered with its name
            raise controllers.ControllerError(f"controller {kind!r} could not be configured: "
                                              f"{type(exc).__name__}: {exc}") from exc
        with self._lock:
            self.armed = False
            self.kind = kind
            self.trajectory = traj
            self._next_ref = None
            self.law = law
            self._step = law.step
            self._torque = mode == wire.TORQUE_MODE
            self.pid_mode = mode
            self.dt = ctx.dt
            self.trial_id = str(params.get("trial_id", ""))[:128]
        return {"controller": kind, "gains": gains, "trajectory": traj.to_spec(),
                "pid_mode": pid_mode, "mode": wire.MODE_NAMES[mode],
                "reads_velocity": cls.READS_VELOCITY, "needs_model": cls.NEEDS_MODEL}

    def op_start(self, params: dict) -> dict:
        if self.kind is None:
            raise ValueError("configure the controller before start")
        self._fresh = True  # the law is reset with the first state's q and q_d
        self._tel_ok = False
        self.last_seq = -1
        self.published = 0
        self._answer_s[:] = 0.0
        self._rejected_mark = self.rejected.copy()
        self.armed = True
        return {"armed": True}

    def op_stop(self, params: dict) -> dict:
        self.armed = False
        us = self._answer_s[:min(self.published, ANSWER_TIMES)] * 1e6
        answer = ({"p50": float(np.percentile(us, 50)), "p99": float(np.percentile(us, 99)), "max": float(us.max()),
                   "n": int(us.size)} if us.size else {})
        return {"published": self.published, "last_seq": self.last_seq,
                "rejected": self.rejected_since(getattr(self, "_rejected_mark", {})), "answer_us": answer}

    def op_status(self, params: dict) -> dict:
        base = super().op_status(params)
        base.update({"armed": self.armed, "controller": self.kind, "trial_id": self.trial_id,
                     "published": self.published, "last_seq": self.last_seq})
        return base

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
        nxt = self._next_ref
        # The reference for this t was computed after the previous answer, off the critical
        # path, if t is exactly the time predicted then; otherwise compute it now.
        ref = nxt[1] if nxt is not None and nxt[0] == t else self.trajectory.sample(t)
        q_d = ref.q
        base = {"seq": k, "t": t, "trial_id": self.trial_id}
        if self._fresh:
            self.law.reset(q, q_d)
            self._fresh = False
        try:
            cmd = self._step(t, q, ref)
            # cmd·cmd is finite for any sane command (one dot product); only when it is not does
            # the exact element-wise test decide.
            if not math.isfinite(cmd.dot(cmd)) and not np.isfinite(cmd).all():
                # Never send it: the sim's watchdog will hold the arm.
                self.bus.event("error", f"controller {self.kind!r} produced a non-finite command at step {k}; "
                               "command withheld", code="nonfinite_torque", t=t, trial_id=self.trial_id)
                return
            if self._torque:
                # = np.clip for a finite command, in place (it is ours); out= also refuses any shape but (7,)
                np.maximum(cmd, _NEG_EFFORT_LIMIT, out=cmd)
                np.minimum(cmd, robot.EFFORT_LIMIT, out=cmd)
            else:
                if cmd.shape != (7,):
                    raise ValueError(f"step() returned shape {cmd.shape}, not (7,)")
                cmd = np.clip(cmd, robot.POSITION_LOWER, robot.POSITION_UPPER)
        except Exception as exc:  # a plug-in's failure: no command, the sim's watchdog holds the arm
            self.bus.event("error", f"controller {self.kind!r} failed at step {k}: {type(exc).__name__}: {exc}; "
                           "command withheld", code="controller_error", t=t, trial_id=self.trial_id)
            return
        mode = self.pid_mode
        cmd_l = cmd.tolist()
        self._cmd_pub.put({**base, "mode": mode, "names": NAMES, "command": cmd_l})
        self._t_cmd = time.perf_counter()
        # Off the critical path from here: the sim is already stepping with the command.
        try:
            tel = self.law.telemetry()
            if not self._tel_ok:  # checked on the first step: a law whose names all fit is trusted after
                if tel.keys() <= TELEMETRY_SIGNALS:
                    self._tel_ok = True
                else:
                    tel = {n: v for n, v in tel.items() if n in TELEMETRY_SIGNALS}
        except Exception:  # a plug-in's telemetry is optional; its command has gone out already
            tel = {}
        if "e" not in tel:
            tel = {"e": (q_d - q).tolist(), **tel}
        if self._torque:
            self._tel_pub.put({**base, "controller": self.kind, **tel, "tau": cmd_l, "mode": mode, "command": cmd_l})
        else:
            self._tel_pub.put({**base, "controller": self.kind, **tel, "mode": mode, "command": cmd_l})
        self.published += 1
        qd_d = ref.qd
        self._ref_pub.put({**base, "q_d": q_d.tolist(), "qd_d": None if qd_d is None else qd_d.tolist()})
        self._prefetch(t)

    def _prefetch(self, t: float) -> None:
        """Evaluate the reference for the next state's time while the sim steps.

        The sim's clock advances by ``t + dt`` in float64 (MuJoCo: ``time += timestep``),
        so the prediction is exact; :meth:`_answer` uses it only when the state's t is
        equal to it, bit for bit, so the result never differs from evaluating afresh.
        """
        t_next = t + self.dt
        try:
            self._next_ref = (t_next, self.trajectory.sample(t_next))
        except ValueError:  # outside what the trajectory can say: leave it to the next answer
            self._next_ref = None


def main(config: None, bus: Bus) -> None:
    """Serve the controller on ``bus`` until SIGINT/SIGTERM (``config``: the controller takes none;
    everything else arrives in its control requests)."""
    serve_until_stopped(ControllerService(bus))

"""The sim service: Baxter's right arm in MuJoCo behind Baxter's interface.

Publishes a JointState every physics step and applies JointCommands.

Timing (DESIGN.md):

* ``lockstep`` — publish state k, wait for the command answering k (matched by
  ``seq``), then step. When no command arrives within ``lockstep_timeout``
  (default 1 s of wall time: sim time stands still meanwhile, so the arm does
  not move while the sim waits) the watchdog trips: the arm leaves torque mode
  and holds its current angles in position mode (as Baxter does after 0.2 s
  without commands), and the remaining steps wait only
  one timestep each, so the trial goes on at about real-time pace until
  commands resume.
* ``realtime`` — step on the wall clock at 1 kHz and apply the newest command
  (zero-order hold); a step whose own command has not arrived counts as a
  deadline miss; the watchdog trips after ``command_timeout`` seconds without
  a valid command.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from typing import Any

import numpy as np

from of2 import codec, robot, wire
from of2.bus import Bus
from of2.errors import InvalidMessage
from of2.service import Service, require_number, require_vector

from .physics import BaxterSim, SimConfig

TIMINGS = ("lockstep", "realtime")
LOCKSTEP_TIMEOUT = 1.0  # s of wall time a lockstep step waits for its command before the watchdog trips
NAMES = list(robot.JOINT_NAMES)


def _spin_until(deadline: float) -> float:
    """Sleep then spin until ``time.perf_counter() >= deadline``; return the wake time."""
    while True:
        now = time.perf_counter()
        left = deadline - now
        if left <= 0:
            return now
        if left > 0.0006:
            time.sleep(left - 0.0005)


class SimService(Service):
    """Runs one BaxterSim; trials are reset → start → (status…) → done."""

    name = "sim"

    def __init__(self, bus: Bus):
        super().__init__(bus)
        self.sim: BaxterSim | None = None
        self.sim_config: SimConfig | None = None
        self._cmds: "queue.SimpleQueue[dict]" = queue.SimpleQueue()
        self._state_pub = bus.publisher(wire.JOINT_STATES, express=True, realtime=True)
        self._cmd_sub = bus.subscribe(wire.JOINT_COMMAND, self._on_command)
        self._thread: threading.Thread | None = None
        self._abort = threading.Event()
        self.trial: dict[str, Any] = {}
        self.summary: dict[str, Any] = {}
        self._estop = False
        self.start_serving()

    # --- bus input ---------------------------------------------------------
    def _on_command(self, key: str, payload: bytes) -> None:
        try:
            msg = codec.decode("JointCommand", payload)
            if msg["names"] != NAMES:
                raise InvalidMessage("JointCommand", f"names must be {NAMES} in this order")
        except InvalidMessage as exc:
            self.reject(wire.JOINT_COMMAND, exc)
            return
        msg["_rx"] = time.perf_counter()
        self._cmds.put(msg)

    # --- control ops ---------------------------------------------------------
    def op_reset(self, params: dict) -> dict:
        if self.running:
            raise ValueError("a trial is running; stop it before reset")
        q0 = np.array(require_vector(params, "q0", default=list(robot.PAPER_Q0)))
        if np.any(q0 < robot.POSITION_LOWER) or np.any(q0 > robot.POSITION_UPPER):
            raise ValueError(f"q0 {q0.tolist()} is outside the joint limits")
        cfg = SimConfig(**_sim_config_params(params))
        if self.sim is None or cfg != self.sim_config:
            self.sim = BaxterSim(cfg)
            self.sim_config = cfg
        self.sim.reset(q0)
        self._estop = False
        self._drain()
        return {"q0": q0.tolist(), "config": _config_dict(cfg)}

    def op_start(self, params: dict) -> dict:
        if self.sim is None:
            raise ValueError("reset the sim before start")
        if self.running:
            raise ValueError("a trial is already running")
        timing = params.get("timing", "lockstep")
        if timing not in TIMINGS:
            raise ValueError(f"timing must be one of {TIMINGS}, not {timing!r}")
        duration = require_number(params, "duration", 20.0, lo=1e-3, hi=3600.0)
        timeout = require_number(params, "command_timeout", robot.DEFAULT_COMMAND_TIMEOUT, lo=1e-3, hi=60.0)
        # Lockstep: sim time stands still while the sim waits, so the arm cannot move; the wait is
        # only there to notice a dead controller, and a loaded machine must not trip it.
        lockstep_timeout = require_number(params, "lockstep_timeout", LOCKSTEP_TIMEOUT, lo=1e-3, hi=60.0)
        trial_id = str(params.get("trial_id", ""))[:128]
        steps = int(round(duration / self.sim.config.timestep))
        self.trial = {"trial_id": trial_id, "timing": timing, "duration": duration,
                      "command_timeout": timeout, "lockstep_timeout": lockstep_timeout, "steps": steps}
        self.summary = {"trial_id": trial_id, "done": False, "step": 0, "t": 0.0, "published": 0,
                        "commands_applied": 0, "missed": 0, "late": 0, "stale": 0, "future": 0,
                        "holding_steps": 0, "watchdog_trips": 0, "faults": []}
        self._abort.clear()
        self._drain()
        target = self._lockstep if timing == "lockstep" else self._realtime
        self._thread = threading.Thread(target=self._run_trial, args=(target,), name="sim-loop", daemon=True)
        self._thread.start()
        self.bus.event("info", f"trial {trial_id} started: {timing}, {duration:g} s", code="trial_started",
                       trial_id=trial_id)
        return {"steps": steps}

    def op_stop(self, params: dict) -> dict:
        self._abort.set()
        th = self._thread
        if th is not None and th is not threading.current_thread():
            th.join(timeout=5.0)
        return self._public_summary()

    def op_status(self, params: dict) -> dict:
        base = super().op_status(params)
        base.update({"running": self.running, "trial": self.trial, "summary": self._public_summary()})
        return base

    def op_estop(self, params: dict) -> dict:
        """Emergency stop: hold the current angles in position mode at once."""
        self._estop = True
        self.bus.event("warning", "emergency stop: holding current angles", code="estop",
                       trial_id=self.trial.get("trial_id"))
        return {"estop": True}

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _public_summary(self) -> dict:
        s = dict(self.summary)
        s["rejected"] = dict(self.rejected)
        return s

    def _drain(self) -> None:
        while True:
            try:
                self._cmds.get_nowait()
            except queue.Empty:
                return

    # --- the loop --------------------------------------------------------------
    def _state_msg(self, k: int) -> dict:
        st = self.sim.state()
        return {
            "seq": k, "t": float(st.t), "trial_id": self.trial["trial_id"], "names": NAMES,
            "position": st.position.tolist(), "velocity": st.velocity.tolist(), "effort": st.effort.tolist(),
            "commanded_effort": st.commanded_effort.tolist(),
            "gravity_model_effort": st.gravity_model_effort.tolist(),
            "mode": int(st.mode), "holding": bool(self._holding),
        }

    def _publish_state(self, k: int) -> dict:
        msg = self._state_msg(k)
        self._state_pub.put(msg)
        self.summary["published"] += 1
        return msg

    def _trip(self, k: int, t: float, why: str) -> None:
        """Command watchdog: leave torque mode, hold the current angles."""
        self._holding = True
        self._hold_q = self.sim.state().position.copy()
        self.summary["watchdog_trips"] += 1
        self.bus.event("warning", f"{why}: holding current angles in position mode", code="watchdog_hold",
                       t=t, trial_id=self.trial["trial_id"], data={"step": k})

    def _resume(self, k: int, t: float) -> None:
        self._holding = False
        self.bus.event("info", "commands resumed: leaving hold", code="watchdog_resume", t=t,
                       trial_id=self.trial["trial_id"], data={"step": k})

    def _apply(self, cmd: dict | None) -> None:
        if self._estop or cmd is None:
            if not self._holding:
                self._holding = True
                self._hold_q = self.sim.state().position.copy()
            self.summary["holding_steps"] += 1
            self.sim.step(wire.POSITION_MODE, self._hold_q)
        else:
            self.sim.step(cmd["mode"], np.asarray(cmd["command"], dtype=float))
            self.summary["commands_applied"] += 1

    def _run_trial(self, loop) -> None:
        self._holding = False
        self._hold_q = None
        try:
            loop()
        except Exception as exc:  # physics blew up or a bug: report, hold, never crash the service
            self.summary["faults"].append(f"{type(exc).__name__}: {exc}")
            self.bus.event("error", f"sim loop stopped: {exc}", code="sim_fault", trial_id=self.trial["trial_id"])
        finally:
            self.summary["done"] = True
            self.summary["rejected"] = dict(self.rejected)
            self.bus.event("info", f"trial {self.trial['trial_id']} finished after {self.summary['step']} steps",
                           code="trial_finished", t=self.summary["t"], trial_id=self.trial["trial_id"],
                           data={k: v for k, v in self.summary.items() if k != "faults"})

    def _match(self, c: dict, k: int) -> bool:
        """True when ``c`` answers state ``k``; counts stale and future commands."""
        tid = c.get("trial_id")
        if tid is not None and tid != self.trial["trial_id"]:
            self.summary["stale"] += 1
            return False
        if c["seq"] == k:
            return True
        if c["seq"] < k:
            self.summary["stale"] += 1
        else:
            self.summary["future"] += 1
            self.reject(wire.JOINT_COMMAND, f"command seq {c['seq']} is ahead of state {k}")
        return False

    def _lockstep(self) -> None:
        steps, timeout, dt = self.trial["steps"], self.trial["lockstep_timeout"], self.sim.config.timestep
        for k in range(steps):
            if self._abort.is_set():
                break
            st = self._publish_state(k)
            wait = dt if (self._holding or self._estop) else timeout
            deadline = time.perf_counter() + wait
            cmd = None
            while cmd is None:
                left = deadline - time.perf_counter()
                if left <= 0:
                    break
                try:
                    c = self._cmds.get(timeout=left)
                except queue.Empty:
                    break
                if self._match(c, k):
                    cmd = c
            if cmd is None:
                self.summary["missed"] += 1
                if not self._holding:
                    self._trip(k, st["t"], f"no command for step {k} within {timeout:g} s")
            elif self._holding and not self._estop:
                self._resume(k, st["t"])
            self._apply(cmd)
            self.summary["step"] = k + 1
            self.summary["t"] = st["t"]

    def _realtime(self) -> None:
        steps, timeout, dt = self.trial["steps"], self.trial["command_timeout"], self.sim.config.timestep
        latest: dict | None = None
        last_valid = time.perf_counter()
        jitter = np.zeros(steps)
        t_start = time.perf_counter()
        for k in range(steps):
            if self._abort.is_set():
                break
            tick = t_start + k * dt
            wake = _spin_until(tick)
            jitter[k] = wake - tick
            st = self._publish_state(k)
            # The command answering state k must arrive before tick k+1.
            _spin_until(tick + dt * 0.9)
            got_k = False
            while True:
                try:
                    c = self._cmds.get_nowait()
                except queue.Empty:
                    break
                if c.get("trial_id") not in (None, self.trial["trial_id"]):
                    self.summary["stale"] += 1
                    continue
                if c["seq"] > k:
                    self.summary["future"] += 1
                    continue
                if latest is None or c["seq"] >= latest["seq"]:
                    latest = c
                last_valid = c["_rx"]
                got_k = got_k or c["seq"] == k
                if c["seq"] < k:
                    self.summary["late"] += 1
            if not got_k:
                self.summary["missed"] += 1
            now = time.perf_counter()
            if now - last_valid > timeout and not self._holding:
                self._trip(k, st["t"], f"no command for {timeout:g} s")
                latest = None
            elif self._holding and latest is not None and now - last_valid <= timeout and not self._estop:
                self._resume(k, st["t"])
            self._apply(None if self._holding else latest)
            self.summary["step"] = k + 1
            self.summary["t"] = st["t"]
        n = max(1, self.summary["step"])
        j = jitter[:n] * 1e6
        self.summary["jitter_us"] = {"p50": float(np.percentile(j, 50)), "p99": float(np.percentile(j, 99)),
                                     "max": float(j.max())}
        self.summary["deadline_miss_ratio"] = self.summary["missed"] / n


def _sim_config_params(params: dict) -> dict:
    """SimConfig keyword arguments from control params (unknown keys refused)."""
    allowed = {"actuator", "payload_kg", "speed_ratio", "gravity_comp", "encoder_resolution",
               "encoder_noise_std", "seed", "pick_object"}
    cfg = params.get("config", {})
    if not isinstance(cfg, dict):
        raise ValueError("config must be a map")
    unknown = set(cfg) - allowed
    if unknown:
        raise ValueError(f"unknown sim config option(s): {', '.join(sorted(unknown))}; known: {', '.join(sorted(allowed))}")
    return dict(cfg)


def _config_dict(cfg: SimConfig) -> dict:
    import dataclasses

    out = {}
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if dataclasses.is_dataclass(v):
            v = {g.name: _plain(getattr(v, g.name)) for g in dataclasses.fields(v)}
        out[f.name] = _plain(v)
    return out


def _plain(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return v

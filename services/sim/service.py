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

import dataclasses
import math
import queue
import threading
import time
from typing import Any

import numpy as np

from of2 import codec, robot, vocab, wire
from of2.bus import Bus
from of2.errors import InvalidMessage, ServiceBusy
from of2.service import (ALONGSIDE_HINT, GcPauses, Service, TickGrid, fine_timer_slack, require_vector,
                         serve_until_stopped, spin_until)

from .actuator import SeaParams
from .effects import EffectParams
from .firmware import FirmwareOptions
from .interface import InterfaceLink, InterfaceProfile, run_lockstep
from .physics import BaxterSim, SimConfig
from .scenario import Scenario, ScenarioSpec

LOCKSTEP_TIMEOUT = vocab.LOCKSTEP_TIMEOUT.default  # s of wall time a lockstep step waits for its command before the watchdog trips
NAMES = list(robot.JOINT_NAMES)


# JointCommands the bus may hold for the sim (a lockstep loop has at most a few in flight;
# between trials, ~1 s of a 1 kHz sender).
COMMAND_CHANNEL_CAPACITY = 1024
# Between trials the command channel is emptied this often (s): well within the ~1 s a
# 1 kHz sender needs to fill it, and 5 wake-ups a second. A wake-up of an idle Python
# thread costs ~100 µs of CPU on the 2-vCPU VM of docs/performance.md (0.21 % of a core
# at 20 a second), so this is most of the sim's idle cost.
IDLE_DRAIN_S = 0.2
def _percentiles_us(seconds: np.ndarray) -> dict:
    """p50/p99/max of durations in s, in µs (zeros for an empty array)."""
    if seconds.size == 0:
        return {"p50": 0.0, "p99": 0.0, "max": 0.0, "n": 0}
    us = seconds * 1e6
    return {"p50": float(np.percentile(us, 50)), "p99": float(np.percentile(us, 99)), "max": float(us.max()),
            "n": int(us.size)}


class _CommandInbox:
    """JointCommands pulled by the sim loop's own thread straight from the bus channel.

    Decoding and validation happen here, in the loop's thread (no callback thread and
    no Python queue between Zenoh and the loop); invalid commands are rejected and
    counted by ``decode``. The interface is a queue's: ``get(timeout)`` and
    ``get_nowait()`` return a valid command map (with ``_rx``, its arrival time on
    ``time.perf_counter()``) or raise :class:`queue.Empty`.
    """

    def __init__(self, channel, decode):
        self._ch = channel
        self._decode = decode

    def _take(self, item) -> dict | None:
        """The valid command in a received ``(key, payload)``, stamped ``_rx``; None if rejected."""
        if item is None:
            raise queue.Empty
        rx = time.perf_counter()
        msg = self._decode(item[1])
        if msg is not None:
            msg["_rx"] = rx
        return msg

    def get(self, timeout: float) -> dict:
        deadline = time.perf_counter() + timeout
        while True:
            msg = self._take(self._ch.recv(deadline - time.perf_counter()))
            if msg is not None:
                return msg

    def get_nowait(self) -> dict:
        while True:
            msg = self._take(self._ch.try_recv())
            if msg is not None:
                return msg


class SimService(Service):
    """Runs one BaxterSim; trials are reset → start → (status…) → done."""

    name = "sim"

    def __init__(self, bus: Bus):
        super().__init__(bus)
        self.sim: BaxterSim | None = None
        self.sim_config: SimConfig | None = None
        self._state_pub = bus.publisher(wire.JOINT_STATES, express=True, realtime=True)
        self._cmd_sub = bus.channel(wire.JOINT_COMMAND, capacity=COMMAND_CHANNEL_CAPACITY)
        self._cmds = _CommandInbox(self._cmd_sub, self._decode_command)
        self._t_pub = 0.0  # perf_counter() when the latest state went out
        self._gc = GcPauses()
        self._contacts_pub = bus.publisher(wire.CONTACTS, express=False)
        self._scenario: Scenario | None = None  # pushes, grasps, teaching operator: services/sim/scenario.py
        self._thread: threading.Thread | None = None
        self._abort = threading.Event()
        self.trial: dict[str, Any] = {}
        self.summary: dict[str, Any] = {}
        self._estop = False
        self._rejected_mark = self.rejected.copy()  # rejections before the current trial
        self._overspeed_seen = 0
        self._link: InterfaceLink | None = None
        self._idle_thread: threading.Thread | None = None
        self._start_idle_drain()
        self.start_serving()

    # --- bus input ---------------------------------------------------------
    def _decode_command(self, payload: bytes) -> dict | None:
        """A validated JointCommand, or None after rejecting (and counting) it."""
        try:
            msg = codec.decode("JointCommand", payload)
            if msg["names"] != NAMES:
                raise InvalidMessage("JointCommand", f"names must be {NAMES} in this order")
        except InvalidMessage as exc:
            self.reject(wire.JOINT_COMMAND, exc)
            return None
        return msg

    # --- control ops ---------------------------------------------------------
    def op_reset(self, params: dict) -> dict:
        if self._busy():
            raise ServiceBusy(f"trial {self.trial.get('trial_id', '')!r} is running; {ALONGSIDE_HINT}")
        q0 = np.array(require_vector(params, "q0", default=list(robot.PAPER_Q0)))
        if np.any(q0 < robot.POSITION_LOWER) or np.any(q0 > robot.POSITION_UPPER):
            raise ValueError(f"q0 {q0.tolist()} is outside the joint limits")
        cfg = SimConfig(**_sim_config_params(params))
        if self.sim is None or cfg != self.sim_config:
            self.sim = BaxterSim(cfg)
            self.sim_config = cfg
        self.sim.reset(q0)
        self._drain()  # an engaged e-stop stays engaged: only op estop {"release": true} clears it
        return {"q0": q0.tolist(), "config": _config_dict(cfg)}

    def op_start(self, params: dict) -> dict:
        if self.sim is None:
            raise ValueError("reset the sim before start")
        if self._busy():
            raise ServiceBusy(f"trial {self.trial.get('trial_id', '')!r} is already running; {ALONGSIDE_HINT}")
        if self._estop:
            raise ValueError("the emergency stop is engaged; release it first (of2 estop --release)")
        timing = vocab.TIMING.check(params.get("timing", vocab.TIMING.default))
        duration = vocab.DURATION.check(params.get("duration", vocab.DURATION.default))
        timeout = vocab.COMMAND_TIMEOUT.check(params.get("command_timeout", vocab.COMMAND_TIMEOUT.default))
        # Lockstep: sim time stands still while the sim waits, so the arm cannot move; the wait is
        # only there to notice a dead controller, and a loaded machine must not trip it.
        lockstep_timeout = vocab.LOCKSTEP_TIMEOUT.check(params.get("lockstep_timeout", LOCKSTEP_TIMEOUT))
        trial_id = str(params.get("trial_id", ""))[:128]
        steps = int(round(duration / self.sim.config.timestep))
        # Robot interface profile (services/sim/interface.py); ideal = the loops below as they are.
        profile = InterfaceProfile.from_dict(params.get("interface"))
        if profile.name != "ideal" and timing != "lockstep":
            raise ValueError(f"interface {profile.name} needs lockstep timing (its delays are simulated time)")
        self._link = (None if profile.name == "ideal" else
                      InterfaceLink(profile, self.sim.config.timestep, self.sim.config.seed))
        self.trial = {"trial_id": trial_id, "timing": timing, "duration": duration,
                      "command_timeout": timeout, "lockstep_timeout": lockstep_timeout, "steps": steps,
                      "interface": profile.to_dict()}
        self.summary = {"trial_id": trial_id, "done": False, "step": 0, "t": 0.0, "published": 0,
                        "commands_applied": 0, "missed": 0, "late": 0, "stale": 0, "future": 0,
                        "holding_steps": 0, "watchdog_trips": 0, "faults": []}
        self.summary.update(estop=self._estop, overspeed_steps=0)
        self._gc.reset()  # the trial's collector pauses go into its summary ("gc")
        self._stop_idle_drain()  # the loop owns the command channel from here
        self._drain()  # what came between trials is judged (and counted) before this trial's mark
        self._rejected_mark = self.rejected.copy()
        self._overspeed_seen = self.sim.firmware.overspeed_steps
        scenario = params.get("scenario")
        self._scenario = None if scenario is None else Scenario(ScenarioSpec.from_dict(scenario), self.sim,
                                                                self._scenario_event)
        self._abort.clear()
        self._drain()
        target = self._lockstep if timing == "lockstep" else self._realtime
        if self._scenario is not None and self._scenario.free_running:
            target = self._free_run  # zero-G teaching: no controller to wait for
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
        base.update({"running": self.running, "trial": self.trial, "summary": self._public_summary(),
                     "estop": self._estop})
        return base

    def op_estop(self, params: dict) -> dict:
        """Emergency stop: from the next step on, hold the current angles in position mode
        whatever the commands say, until ``{"release": true}`` (reset does not clear it, and
        no trial starts while it is engaged). After a release during a trial the hold ends
        with the next command that answers its state."""
        release = params.get("release", False)
        if not isinstance(release, bool):
            raise ValueError(f"release must be true or false, not {release!r}")
        tid = self.trial.get("trial_id") if self.running else None
        was = self._estop
        if release:
            self._estop = False
            self.bus.event("warning", "emergency stop released: the next matching command ends the hold",
                           code="estop_released", trial_id=tid)
        else:
            self._estop = True
            if self.running:
                self.summary["estop"] = True
            self.bus.event("warning", "emergency stop: holding current angles", code="estop", trial_id=tid,
                           t=self.summary.get("t") if self.running else None)
        return {"estop": self._estop, "was_engaged": was, "running": self.running, "trial_id": tid or "",
                "t": float(self.summary.get("t", 0.0)) if self.running else 0.0}

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _busy(self) -> bool:
        """A trial is running. One that is done (summary final) and only posting its last
        event is waited for, briefly, so that a back-to-back trial is not refused."""
        th = self._thread
        if th is not None and th.is_alive() and self.summary.get("done"):
            th.join(timeout=5.0)
        return self.running

    def _public_summary(self) -> dict:
        s = dict(self.summary)
        if not s.get("done"):  # once done, the trial's count is frozen (see _run_trial)
            s["rejected"] = self.rejected_since(self._rejected_mark)  # this trial's; op status has the totals
        return s

    # --- between trials --------------------------------------------------------------
    def _start_idle_drain(self) -> None:
        """Between trials a thread empties the command channel every IDLE_DRAIN_S: invalid commands
        are rejected (counted, reported) at once, valid ones only counted
        (``commands_while_idle``); nothing is applied, and the channel never fills up (a
        full FIFO makes Zenoh push back on whoever sends). It polls with ``try_recv`` so
        that it never competes for the channel's wake-ups; the loop takes over at start."""
        stop = threading.Event()
        self._idle_stop = stop
        self._idle_thread = threading.Thread(target=self._idle_drain, args=(stop,), name="sim-idle-inbox",
                                             daemon=True)
        self._idle_thread.start()

    def _stop_idle_drain(self) -> None:
        th = self._idle_thread
        if th is not None:
            self._idle_stop.set()
            th.join(timeout=2.0)
            self._idle_thread = None

    def _idle_drain(self, stop: threading.Event) -> None:
        while not stop.wait(IDLE_DRAIN_S):
            while not stop.is_set():
                try:
                    item = self._cmd_sub.try_recv()
                except Exception:  # the session is closing
                    return
                if item is None:
                    break
                if self._decode_command(item[1]) is not None:
                    self.counters["commands_while_idle"] += 1

    def _drain(self) -> None:
        while True:
            try:
                self._cmds.get_nowait()
            except queue.Empty:
                return

    # --- the loop --------------------------------------------------------------
    def _state_msg(self, k: int) -> dict:
        sim = self.sim
        rows = np.empty(STATE_ROWS_SHAPE)
        sim.state_into(rows)
        return state_message(rows, sim.time, sim.firmware.mode, k, self.trial["trial_id"], self._holding)

    def _publish_state(self, k: int) -> dict:
        msg = self._state_msg(k)
        payload = codec.encode(msg)
        self._t_pub = time.perf_counter()  # the loop round trip starts here (bench: loop_rtt_us)
        self._state_pub.put_bytes(payload)
        self.summary["published"] += 1
        if self._scenario is not None and self._scenario.spec.contacts:
            self._contacts_pub.put(self._scenario.contact_message(k, msg["t"], msg["trial_id"]))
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
        if self._scenario is not None:
            self._scenario.before_step()
        if self._estop or cmd is None:
            if not self._holding:
                self._holding = True
                self._hold_q = self.sim.state().position.copy()
            self.summary["holding_steps"] += 1
            self.sim.step(wire.POSITION_MODE, self._hold_q)
        else:
            self.sim.step(cmd["mode"], command_array(cmd))
            self.summary["commands_applied"] += 1
        if self.sim.firmware.overspeed_steps != self._overspeed_seen:
            self._overspeed()

    def _overspeed(self) -> None:
        """A joint went past its velocity limit this step: count it, say so once per trial."""
        fw = self.sim.firmware
        first = self.summary["overspeed_steps"] == 0
        self._overspeed_seen = fw.overspeed_steps
        self.summary["overspeed_steps"] += 1
        if first:
            joints = [robot.JOINTS[j] for j in np.flatnonzero(fw.overspeed_peak > 1.0)]
            # through _scenario_event: the in-process engine (of2tools/run/inprocess.py) records it instead
            self._scenario_event("warning", f"joint velocity over Baxter's limit on {', '.join(joints)} "
                                 f"(firmware velocity_guard={fw.velocity_guard}); further steps are only counted",
                                 "velocity_limit", self.sim.time, {"peak_ratio": fw.overspeed_peak.round(3).tolist()})

    def close(self) -> None:
        gcp = getattr(self, "_gc", None)  # (the tools' in-process engine's port has none)
        if gcp is not None:
            gcp.close()  # unhook the collector's pause counter from this process
        super().close()

    def _run_trial(self, loop) -> None:
        self._holding = False
        self._hold_q = None
        try:
            loop()
        except Exception as exc:  # physics blew up or a bug: report, hold, never crash the service
            self.summary["faults"].append(f"{type(exc).__name__}: {exc}")
            self.bus.event("error", f"sim loop stopped: {exc}", code="sim_fault", trial_id=self.trial["trial_id"])
        finally:
            if self._scenario is not None:
                self.summary["scenario"] = self._scenario.summary()
            self.summary["rejected"] = self.rejected_since(self._rejected_mark)
            gcp = getattr(self, "_gc", None)  # (the tools' in-process engine runs this loop without one)
            if gcp is not None:
                self.summary["gc"] = gcp.snapshot()
            self.summary["done"] = True
            self._start_idle_drain()
            self.bus.event("info", f"trial {self.trial['trial_id']} finished after {self.summary['step']} steps",
                           code="trial_finished", t=self.summary["t"], trial_id=self.trial["trial_id"],
                           data={k: v for k, v in self.summary.items() if k != "faults"})

    def _scenario_event(self, level: str, text: str, code: str, t: float, data: dict) -> None:
        self.bus.event(level, text, code=code, t=t, trial_id=self.trial["trial_id"], data=data)

    def _free_run(self) -> None:
        """Zero-G teaching mode: torque mode with no controller torque, so the firmware adds
        gravity compensation only; states are published as usual, nothing is awaited, and
        the trial ends when the scenario's operator lets go (or at its duration)."""
        zero = {"mode": wire.TORQUE_MODE, "command": [0.0] * len(NAMES)}
        for k in range(self.trial["steps"]):
            if self._abort.is_set() or self._scenario.finished:
                break
            st = self._publish_state(k)
            self._apply(zero)
            self.summary["step"] = k + 1
            self.summary["t"] = st["t"]

    def _await_command(self, seq: int, wait: float) -> dict | None:
        """The command that answers state ``seq``, or None after ``wait`` s of wall time
        (commands for other states that arrive meanwhile are dropped by :meth:`_match`)."""
        deadline = time.perf_counter() + wait
        while True:
            left = deadline - time.perf_counter()
            if left <= 0:
                return None
            try:
                c = self._cmds.get(timeout=left)
            except queue.Empty:
                return None
            if self._match(c, seq):
                return c

    def _match(self, c: dict, k: int) -> bool:
        """True when ``c`` answers state ``k``; counts stale and future commands."""
        tid = c.get("trial_id")
        if tid is not None and tid != self.trial["trial_id"]:
            self.summary["stale"] += 1
            self.reject(wire.JOINT_COMMAND, f"command for trial {tid[:40]!r}, not this one", seq=c["seq"])
            return False
        if c["seq"] == k:
            return True
        if c["seq"] < k:
            self.summary["stale"] += 1
            self.reject(wire.JOINT_COMMAND, f"command seq {c['seq']} is behind state {k} (duplicate or late)")
        else:
            self.summary["future"] += 1
            self.reject(wire.JOINT_COMMAND, f"command seq {c['seq']} is ahead of state {k}")
        return False

    def _lockstep(self) -> None:
        if self._link is not None:  # a non-ideal robot interface: services/sim/interface.py
            return run_lockstep(self, self._link)
        steps, timeout, dt = self.trial["steps"], self.trial["lockstep_timeout"], self.sim.config.timestep
        rtt = np.empty(steps)  # state k out → command k in, s (the loop's round trip)
        n_rtt = 0
        # Where a step's wall time goes: building + publishing the state, and firmware + physics.
        pub_s, step_s = np.zeros(steps), np.zeros(steps)
        wall0 = time.perf_counter()
        for k in range(steps):
            if self._abort.is_set():
                break
            t0 = time.perf_counter()
            st = self._publish_state(k)
            pub_s[k] = time.perf_counter() - t0
            cmd = self._await_command(k, dt if (self._holding or self._estop) else timeout)
            if cmd is not None:
                rtt[n_rtt] = cmd["_rx"] - self._t_pub
                n_rtt += 1
            if cmd is None:
                self.summary["missed"] += 1
                if not self._holding:
                    self._trip(k, st["t"], f"no command for step {k} within {timeout:g} s")
            elif self._holding and not self._estop:
                self._resume(k, st["t"])
            t0 = time.perf_counter()
            self._apply(cmd)
            step_s[k] = time.perf_counter() - t0
            self.summary["step"] = k + 1
            self.summary["t"] = st["t"]
        n = self.summary["step"]
        self.summary["wall_s"] = time.perf_counter() - wall0
        self.summary["loop_rtt_us"] = _percentiles_us(rtt[:n_rtt])
        self.summary["publish_us"] = _percentiles_us(pub_s[:n])
        self.summary["physics_us"] = _percentiles_us(step_s[:n])

    def _realtime(self) -> None:
        steps, timeout, dt = self.trial["steps"], self.trial["command_timeout"], self.sim.config.timestep
        latest: dict | None = None
        last_valid = time.perf_counter()
        jitter = np.zeros(steps)
        rtt = np.empty(steps)
        n_rtt = 0
        fine_timer_slack()
        t_start = time.perf_counter()
        grid = TickGrid(t_start, dt)  # restarted after an overrun: lost ticks are not run back to back
        for k in range(steps):
            if self._abort.is_set():
                break
            wake = spin_until(grid.due(k))
            jitter[k] = grid.woke(k, wake)
            tick = grid.due(k)
            st = self._publish_state(k)
            # The command answering state k must arrive before tick + 0.9 dt. Wait for it
            # (sleeping, not spinning: the controller needs the CPU) and step as soon as it
            # is here, so that state k+1 is ready well before tick k+1.
            deadline = tick + dt * 0.9
            got_k = False
            while True:
                try:
                    if got_k:
                        c = self._cmds.get_nowait()  # whatever else is queued, then step
                    else:
                        c = self._cmds.get(timeout=deadline - time.perf_counter())
                except queue.Empty:
                    break
                if c.get("trial_id") not in (None, self.trial["trial_id"]):
                    self.summary["stale"] += 1
                    self.reject(wire.JOINT_COMMAND, "command for another trial", seq=c["seq"])
                    continue
                if c["seq"] > k:
                    self.summary["future"] += 1
                    self.reject(wire.JOINT_COMMAND, f"command seq {c['seq']} is ahead of state {k}")
                    continue
                if latest is not None and c["seq"] <= latest["seq"]:
                    self.summary["stale"] += 1
                    self.reject(wire.JOINT_COMMAND, f"command seq {c['seq']} is not after {latest['seq']} "
                                "(duplicate or out of order)")
                    continue
                if latest is None or c["seq"] >= latest["seq"]:
                    latest = c
                last_valid = c["_rx"]
                if c["seq"] == k and not got_k:
                    got_k = True
                    rtt[n_rtt] = c["_rx"] - self._t_pub
                    n_rtt += 1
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
        self.summary["overruns"] = grid.overruns
        self.summary["overrun_s"] = grid.overrun_s
        self.summary["loop_rtt_us"] = _percentiles_us(rtt[:n_rtt])
        self.summary["wall_s"] = time.perf_counter() - t_start


STATE_ROWS_SHAPE = (5, robot.N_JOINTS)  # what BaxterSim.state_into fills


def state_message(rows: np.ndarray, t: float, mode: int, k: int, trial_id: str, holding: bool) -> dict:
    """The JointState message of step ``k`` from :meth:`BaxterSim.state_into`'s (5, 7) rows
    (position, velocity, effort, commanded effort, gravity compensation) at time ``t`` (s) in
    firmware ``mode`` (one ``tolist`` for all five: the values of :meth:`BaxterSim.state`
    without its five copies). The sim loop publishes it and the tools' in-process engine
    records it, so both carry the same values."""
    position, velocity, effort, commanded, gravity = rows.tolist()
    return {
        "seq": k, "t": float(t), "trial_id": trial_id, "names": NAMES,
        "position": position, "velocity": velocity, "effort": effort, "commanded_effort": commanded,
        "gravity_model_effort": gravity, "mode": int(mode), "holding": bool(holding),
    }


def command_array(cmd: dict) -> np.ndarray:
    """A validated JointCommand's ``command`` as the (7,) float64 array the sim steps with."""
    return np.asarray(cmd["command"], dtype=float)


def _sim_config_params(params: dict) -> dict:
    """SimConfig keyword arguments from control params (unknown keys refused)."""
    allowed = {"actuator", "payload_kg", "speed_ratio", "gravity_comp", "encoder_resolution",
               "encoder_noise_std", "seed", "pick_object", "velocity_guard", *_NESTED}
    cfg = params.get("config", {})
    if not isinstance(cfg, dict):
        raise ValueError("config must be a map")
    unknown = set(cfg) - allowed
    if unknown:
        raise ValueError(f"unknown sim config option(s): {', '.join(sorted(unknown))}; known: {', '.join(sorted(allowed))}")
    out = dict(cfg)
    for name, cls in _NESTED.items():  # issue 11: maps of FirmwareOptions / EffectParams / SeaParams fields
        if name in out:
            sub = out[name]
            known = {f.name for f in dataclasses.fields(cls)}
            if not isinstance(sub, dict) or set(sub) - known:
                raise ValueError(f"config.{name} must be a map of {', '.join(sorted(known))}; got {sub!r}")
            out[name] = cls(**sub)
    return out


_NESTED = {"firmware": FirmwareOptions, "effects": EffectParams, "sea": SeaParams}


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


def main(config: None, bus: Bus) -> None:
    """Serve the sim on ``bus`` until SIGINT/SIGTERM (``config``: the sim takes none;
    everything else arrives in its control requests)."""
    serve_until_stopped(SimService(bus))

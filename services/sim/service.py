"""The sim service: Baxter's right arm in MuJoCo behind Baxter's interface.

Publishes a JointState every physics step and applies JointCommands. The trial loops
are :class:`services.sim.loops.TrialCore`'s; this service gives them their port over the
bus (:class:`BusPort`) and answers the control requests.

Timing (docs/design.md, "Timing"):

* ``lockstep`` — publish state k, wait for the command answering k (matched by
  ``seq``), then step. No wall clock enters the physics: the sim waits as long as the
  controller is alive (its liveliness token) and answers health probes (``status``
  within :data:`of2.health.HEALTH_DEADLINE_S`, asked only while the sim waits). A
  controller whose token goes, that stays silent for longer than the trial's
  ``health_limit`` (default 10 s of wall time), or that took state k but withholds its
  command, fails the trial: the arm holds its angles and the loop ends, the summary's
  ``failed`` saying which and for how long. With no controller service on the bus (a
  test answering the states itself) the limit bounds the wait for each command.
* ``realtime`` — step on the wall clock at 1 kHz and apply the newest command
  (zero-order hold); a step whose own command has not arrived counts as a
  deadline miss; the watchdog holds the arm after ``command_timeout`` seconds without
  a valid command (Baxter: 0.2 s) and the next valid command resumes control.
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
from of2.health import HEALTH_DEADLINE_S, HealthWatch
from of2.service import ALONGSIDE_HINT, GcPauses, Service, require_vector, serve_until_stopped

from .actuator import SeaParams
from .effects import EffectParams
from .firmware import FirmwareOptions
from .interface import InterfaceLink, InterfaceProfile
from .loops import TrialCore
from .physics import BaxterSim, SimConfig
from .scenario import Scenario, ScenarioSpec

NAMES = list(robot.JOINT_NAMES)


# JointCommands the bus may hold for the sim (a lockstep loop has at most a few in flight;
# between trials, ~1 s of a 1 kHz sender).
COMMAND_CHANNEL_CAPACITY = 1024
# Between trials the command channel is emptied this often (s): well within the ~1 s a
# 1 kHz sender needs to fill it, and 5 wake-ups a second. A wake-up of an idle Python
# thread costs ~100 µs of CPU on the 2-vCPU VM of docs/performance.md (0.21 % of a core
# at 20 a second), so this is most of the sim's idle cost.
IDLE_DRAIN_S = 0.2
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
        self._gc = GcPauses()
        self._contacts_pub = bus.publisher(wire.CONTACTS, express=False)
        self._thread: threading.Thread | None = None
        self._abort = threading.Event()
        self.trial: dict[str, Any] = {}
        self._core: TrialCore | None = None
        self._estop = False
        self._rejected_mark = self.rejected.copy()  # rejections before the current trial
        # The services whose liveliness tokens are up (the lockstep wait asks about the controller's).
        self._alive: set[str] = set()
        self._alive_sub = bus.watch_alive(self._on_token)
        self._idle_thread: threading.Thread | None = None
        self._start_idle_drain()
        self.start_serving()

    @property
    def summary(self) -> dict[str, Any]:
        """The current (or latest) trial's summary; empty before the first."""
        return self._core.summary if self._core is not None else {}

    def _on_token(self, name: str, up: bool) -> None:
        if up:
            self._alive.add(name)
        else:
            self._alive.discard(name)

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
        cfg = SimConfig(**sim_config_params(params))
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
        health_limit = vocab.HEALTH_LIMIT.check(params.get("health_limit", vocab.HEALTH_LIMIT.default))
        trial_id = str(params.get("trial_id", ""))[:128]
        steps = int(round(duration / self.sim.config.timestep))
        # Robot interface profile (services/sim/interface.py); ideal = the plain loops.
        profile = InterfaceProfile.from_dict(params.get("interface"))
        if profile.name != "ideal" and timing != "lockstep":
            raise ValueError(f"interface {profile.name} needs lockstep timing (its delays are simulated time)")
        link = None if profile.name == "ideal" else InterfaceLink(profile, self.sim.config.timestep,
                                                                   self.sim.config.seed)
        scenario = params.get("scenario")
        scenario_spec = None if scenario is None else ScenarioSpec.from_dict(scenario)
        trial = {"trial_id": trial_id, "timing": timing, "duration": duration, "command_timeout": timeout,
                 "health_limit": health_limit, "steps": steps, "interface": profile.to_dict()}
        self._gc.reset()  # the trial's collector pauses go into its summary ("gc")
        self._stop_idle_drain()  # the loop owns the command channel from here
        self._drain()  # what came between trials is judged (and counted) before this trial's mark
        self._rejected_mark = self.rejected.copy()
        self._abort.clear()
        self._drain()
        port = BusPort(self, trial_id, health_limit, watch=timing == "lockstep")
        sc = None if scenario_spec is None else Scenario(scenario_spec, self.sim, port.event)
        self.trial = trial
        self._core = TrialCore(self.sim, trial, port, scenario=sc, link=link)
        self._thread = threading.Thread(target=self._run_trial, args=(self._core, port), name="sim-loop",
                                        daemon=True)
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

    # --- the trial ------------------------------------------------------------
    def close(self) -> None:
        self._gc.close()  # unhook the collector's pause counter from this process
        try:
            self._alive_sub.undeclare()
        except Exception:  # the session is closing
            pass
        super().close()

    def _run_trial(self, core: TrialCore, port: "BusPort") -> None:
        try:
            core.run()
        except Exception as exc:  # physics blew up or a bug: report, hold, never crash the service
            core.summary["faults"].append(f"{type(exc).__name__}: {exc}")
            self.bus.event("error", f"sim loop stopped: {exc}", code="sim_fault", trial_id=core.trial["trial_id"])
        finally:
            port.close()
            summary = core.summary
            summary["rejected"] = self.rejected_since(self._rejected_mark)
            summary["gc"] = self._gc.snapshot()
            summary["done"] = True
            self._start_idle_drain()
            self.bus.event("info", f"trial {core.trial['trial_id']} finished after {summary['step']} steps",
                           code="trial_finished", t=summary["t"], trial_id=core.trial["trial_id"],
                           data={k: v for k, v in summary.items() if k != "faults"})


# The lockstep sim asks about this service's health while it waits for a command.
ANSWERER = "controller"


class BusPort:
    """The trial loop's port over the bus (:class:`services.sim.loops.SimPort`), one per trial.

    States and contacts go out on their keys; commands come from the service's inbox
    (decoded and validated on the loop's thread); events carry the trial id. In lockstep
    (``watch``) :meth:`answerer_fault` judges the controller while the loop waits: its
    liveliness token, and a status probe every :data:`of2.health.HEALTH_PERIOD_S` that
    starts only once the loop has waited a slice (so a trial that never waits asks nothing).
    """

    def __init__(self, svc: SimService, trial_id: str, health_limit: float, *, watch: bool):
        self._svc, self._sim = svc, svc.sim
        self.trial_id, self.health_limit = trial_id, health_limit
        self.t_pub = 0.0  # perf_counter() when the latest state went out
        # Watch the controller if its token is up as the trial starts (else a test answers the states).
        self._watched = watch and ANSWERER in svc._alive
        self._health = HealthWatch(svc.bus, [ANSWERER], on_demand=True).__enter__() if self._watched else None
        self._probing = False
        self._took_at: float | None = None  # when a probe first said the controller had taken the awaited state

    def publish_state(self, k: int, holding: bool) -> float:
        sim = self._sim
        rows = np.empty(STATE_ROWS_SHAPE)
        sim.state_into(rows)
        t = sim.time
        payload = codec.encode(state_message(rows, t, sim.firmware.mode, k, self.trial_id, holding))
        self.t_pub = time.perf_counter()  # the loop round trip starts here (bench: loop_rtt_us)
        self._svc._state_pub.put_bytes(payload)
        return float(t)

    def publish_contacts(self, msg: dict) -> None:
        self._svc._contacts_pub.put(msg)

    def receive(self, timeout: float) -> dict | None:
        try:
            c = self._svc._cmds.get(timeout) if timeout > 0 else self._svc._cmds.get_nowait()
        except queue.Empty:
            return None
        if self._probing:  # a command came: the wait is over
            self._probing = False
            self._took_at = None
            self._health.relax()
        return c

    def reject(self, text: str, **data: Any) -> None:
        self._svc.reject(wire.JOINT_COMMAND, text, **data)

    def answerer_fault(self, seq: int, waited_s: float) -> str | None:
        limit = self.health_limit
        if not self._watched:
            if waited_s > limit:
                return (f"no command for state {seq} in {waited_s:.1f} s (the health limit is {limit:g} s) and no "
                        f"{ANSWERER} service on the bus to ask")
            return None
        if not self._probing:
            self._probing = True
            self._health.demand()
        if ANSWERER not in self._svc._alive:
            return (f"the {ANSWERER} is gone (its liveliness token went away: the process exited or lost the bus) "
                    f"while the sim waited {waited_s:.1f} s for the command answering state {seq}")
        silent = self._health.silent_for(ANSWERER)
        if silent > limit:
            return (f"the {ANSWERER} has not answered a health probe (status within {HEALTH_DEADLINE_S:g} s) for "
                    f"{silent:.1f} s, over the {limit:g} s health limit (stopped, deadlocked or stalled), while the "
                    f"sim waited for the command answering state {seq}")
        reply = self._health.reply(ANSWERER)
        running = bool(reply.get("armed")) and reply.get("trial_id") == self.trial_id
        if running and reply.get("last_seq", -1) >= seq:
            at = self._health.replied_at(ANSWERER)
            if self._took_at is None:
                self._took_at = at
            elif at - self._took_at >= HEALTH_DEADLINE_S:
                return (f"the {ANSWERER} took state {seq} but sent no command for it in {waited_s:.1f} s (it "
                        "withholds a command it could not compute or that was not finite: see its events)")
        if running and reply.get("last_seq", -1) < seq and waited_s > limit:
            return (f"the {ANSWERER} answers but has not taken state {seq} in {waited_s:.1f} s (the health limit is "
                    f"{limit:g} s; the last state it took: {reply.get('last_seq')})")
        if reply and not running and waited_s > limit:
            return (f"no command for state {seq} in {waited_s:.1f} s (the health limit is {limit:g} s) and the "
                    f"{ANSWERER} is not running this trial (armed: {reply.get('armed')}, trial "
                    f"{str(reply.get('trial_id'))[:40]!r})")
        return None

    def event(self, level: str, text: str, code: str, t: float | None, data: dict | None) -> None:
        self._svc.bus.event(level, text, code=code, t=t, trial_id=self.trial_id, data=data)

    def aborted(self) -> bool:
        return self._svc._abort.is_set()

    def estop(self) -> bool:
        return self._svc._estop

    def close(self) -> None:
        if self._health is not None:
            self._health.stop()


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


def sim_config_params(params: dict) -> dict:
    """SimConfig keyword arguments from a reset request's params (its ``config`` map; unknown
    keys refused). The in-process engine builds its SimConfig with it too."""
    allowed = {"actuator", "payload_kg", "speed_ratio", "gravity_comp", "encoder_resolution",
               "encoder_noise_std", "seed", "pick_object", "velocity_guard", *_NESTED}
    cfg = params.get("config", {})
    if not isinstance(cfg, dict):
        raise ValueError("config must be a map")
    unknown = set(cfg) - allowed
    if unknown:
        raise ValueError(f"unknown sim config option(s): {', '.join(sorted(unknown))}; known: {', '.join(sorted(allowed))}")
    out = dict(cfg)
    for name, cls in _NESTED.items():  # maps of FirmwareOptions / EffectParams / SeaParams fields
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

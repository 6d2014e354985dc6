"""The sim's trial loops over a port: one trial core for the bus service and the in-process engine.

:class:`TrialCore` owns one trial: its steps, the command watchdog, the hold, the summary.
It does no I/O of its own; everything that leaves or enters the sim goes through a
:class:`SimPort`, which the sim service supplies over the bus (services/sim/service.py)
and the tools' in-process engine in this process (of2tools/run/inprocess.py). The loops:

* **lockstep** (ideal interface): publish state k, wait for the command answering k, step
  with it. No wall clock enters the physics: the wait lasts as long as it takes, and ends
  only with the command, an e-stop (the arm holds at once), a stop, or the port saying
  that the answering side is lost (:meth:`SimPort.answerer_fault`: dead, silent for longer
  than the trial's ``health_limit``, or withholding its command). Then the trial fails:
  the arm holds its current angles and the loop ends (``summary["failed"]`` says why).
* **lockstep, robot interface** (baxter-sdk): the same waits, every ``period`` steps, with
  the commands delayed and held by an :class:`~services.sim.interface.InterfaceLink`.
* **realtime**: step on the wall clock at 1 kHz with the newest command (zero-order hold);
  after ``command_timeout`` without a valid command the watchdog holds the arm, and the
  first valid command after that resumes control (Baxter's behaviour).
* **free run** (zero-G teaching): publish states, await nothing.
"""

from __future__ import annotations

import time
from typing import Any, Callable, Protocol

import numpy as np

from of2 import robot, wire
from of2.errors import TrialFailed
from of2.service import TickGrid, fine_timer_slack, spin_until

from .interface import InterfaceLink
from .physics import BaxterSim
from .scenario import Scenario

# While it waits for a lockstep command the loop asks the port about the answering side this
# often (s of wall time). It decides nothing about the physics: only how soon an e-stop, a
# stop or a lost controller ends the wait.
WAIT_SLICE_S = 0.1


class AnswererLost(TrialFailed):
    """The side that answers the sim's states is dead, silent for too long, or withholds its command."""


class SimPort(Protocol):
    """What a trial loop needs from the world around the sim; the loop owns the rest.

    ``t_pub`` is ``time.perf_counter()`` when the latest state went out (the round trip of
    a command is ``command["_rx"] - t_pub``).
    """

    t_pub: float

    def publish_state(self, k: int, holding: bool) -> float:
        """Publish state ``k`` of the sim (``holding``: the watchdog or e-stop holds the arm);
        return its simulated time (s)."""

    def publish_contacts(self, msg: dict) -> None:
        """Publish the scenario's contact message of the step just published."""

    def receive(self, timeout: float) -> dict | None:
        """The next valid JointCommand (a map with ``seq``, ``mode``, ``command``, ``_rx``), or
        None when none came within ``timeout`` s of wall time (0: only what is already here)."""

    def reject(self, text: str, **data: Any) -> None:
        """A command the loop refuses (another trial's, a duplicate, one ahead): count, report."""

    def answerer_fault(self, seq: int, waited_s: float) -> str | None:
        """Asked while a lockstep loop has waited ``waited_s`` s for the command answering state
        ``seq``: why to stop waiting (the answerer is lost), or None to keep waiting."""

    def event(self, level: str, text: str, code: str, t: float | None, data: dict | None) -> None:
        """An ``events`` entry of this trial."""

    def aborted(self) -> bool:
        """The trial was stopped from outside."""

    def estop(self) -> bool:
        """The emergency stop is engaged (hold, whatever the commands say)."""


def new_summary(trial_id: str, estop: bool = False) -> dict[str, Any]:
    """The summary a trial starts with (the loops fill it in; op status shows it)."""
    return {"trial_id": trial_id, "done": False, "step": 0, "t": 0.0, "published": 0,
            "commands_applied": 0, "missed": 0, "late": 0, "stale": 0, "future": 0,
            "holding_steps": 0, "watchdog_trips": 0, "faults": [], "estop": estop, "overspeed_steps": 0}


def percentiles_us(seconds: np.ndarray) -> dict:
    """p50/p99/max of durations in s, in µs (zeros for an empty array)."""
    if seconds.size == 0:
        return {"p50": 0.0, "p99": 0.0, "max": 0.0, "n": 0}
    us = seconds * 1e6
    return {"p50": float(np.percentile(us, 50)), "p99": float(np.percentile(us, 99)), "max": float(us.max()),
            "n": int(us.size)}


def command_array(cmd: dict) -> np.ndarray:
    """A validated JointCommand's ``command`` as the (7,) float64 array the sim steps with."""
    return np.asarray(cmd["command"], dtype=float)


class TrialCore:
    """One trial of ``sim`` over ``port``.

    Args:
        sim: the simulation, reset to the trial's start.
        trial: ``trial_id``, ``timing`` ("lockstep" / "realtime"), ``steps``, ``duration`` (s),
            ``command_timeout`` (s, realtime), ``health_limit`` (s, lockstep; used by the port).
        port: the world around the sim.
        scenario: pushes, grasps, the teaching operator (its events go to ``port.event``).
        link: the robot interface's command path (None: the ideal interface).
    """

    def __init__(self, sim: BaxterSim, trial: dict, port: SimPort, *, scenario: Scenario | None = None,
                 link: InterfaceLink | None = None):
        self.sim, self.trial, self.port = sim, trial, port
        self.scenario, self.link = scenario, link
        self.summary = new_summary(trial["trial_id"], port.estop())
        self.holding = False
        self.hold_q: np.ndarray | None = None
        self._overspeed_seen = sim.firmware.overspeed_steps
        self._answered = -1  # the seq of the latest command matched to its state

    def loop(self) -> Callable[[], None]:
        """The loop this trial runs (see the module's docstring)."""
        if self.scenario is not None and self.scenario.free_running:
            return self.free_run
        if self.trial["timing"] != "lockstep":
            return self.realtime
        return self.lockstep if self.link is None else self.lockstep_interface

    def run(self) -> None:
        """Run the trial's loop. A lost answerer fails the trial: the arm holds, the loop ends,
        ``summary["failed"]`` says why (other exceptions propagate)."""
        try:
            self.loop()()
        except AnswererLost as exc:
            self._fail(str(exc))
        finally:
            if self.scenario is not None:
                self.summary["scenario"] = self.scenario.summary()
            if self.link is not None:
                self.summary.setdefault("interface", self.link.summary())

    # --- one step ------------------------------------------------------------------------
    def _publish(self, k: int) -> float:
        t = self.port.publish_state(k, self.holding)
        self.summary["published"] += 1
        sc = self.scenario
        if sc is not None and sc.spec.contacts:
            self.port.publish_contacts(sc.contact_message(k, t, self.trial["trial_id"]))
        return t

    def _apply(self, cmd: dict | None) -> None:
        if self.scenario is not None:
            self.scenario.before_step()
        if cmd is None or self.port.estop():
            if not self.holding:
                self.holding = True
                self.hold_q = self.sim.state().position.copy()
            self.summary["holding_steps"] += 1
            self.sim.step(wire.POSITION_MODE, self.hold_q)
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
            self.port.event("warning", f"joint velocity over Baxter's limit on {', '.join(joints)} "
                            f"(firmware velocity_guard={fw.velocity_guard}); further steps are only counted",
                            "velocity_limit", self.sim.time, {"peak_ratio": fw.overspeed_peak.round(3).tolist()})

    def _trip(self, k: int, t: float, why: str) -> None:
        """Command watchdog: leave torque mode, hold the current angles."""
        self.holding = True
        self.hold_q = self.sim.state().position.copy()
        self.summary["watchdog_trips"] += 1
        self.port.event("warning", f"{why}: holding current angles in position mode", "watchdog_hold", t,
                        {"step": k})

    def _resume(self, k: int, t: float) -> None:
        self.holding = False
        self.port.event("info", "commands resumed: leaving hold", "watchdog_resume", t, {"step": k})

    def _fail(self, why: str) -> None:
        """The trial cannot go on: hold the current angles, stop, say why."""
        self.holding = True
        self.hold_q = self.sim.state().position.copy()
        self.summary["failed"] = why
        self.summary["holding"] = True
        self.port.event("error", f"{why}; the trial is stopped, the arm holding its angles", "trial_failed",
                        self.summary["t"], {"step": self.summary["step"]})

    # --- lockstep ------------------------------------------------------------------------
    def _match(self, c: dict, seq: int) -> bool:
        """True when ``c`` answers state ``seq``; counts (and refuses) the others. A command for
        an earlier state that the sim stepped past without (under the e-stop) is late, not bad
        input: counted as ``late``; a duplicate of one applied is refused as ``stale``."""
        tid = c.get("trial_id")
        if tid is not None and tid != self.trial["trial_id"]:
            self.summary["stale"] += 1
            self.port.reject(f"command for trial {tid[:40]!r}, not this one", seq=c["seq"])
            return False
        s = c["seq"]
        if s == seq:
            self._answered = s
            return True
        if s < seq:
            if s > self._answered:
                self.summary["late"] += 1
            else:
                self.summary["stale"] += 1
                self.port.reject(f"command seq {s} is behind state {seq} (duplicate or late)")
        else:
            self.summary["future"] += 1
            self.port.reject(f"command seq {s} is ahead of state {seq}")
        return False

    def _await(self, seq: int) -> dict | None:
        """The command answering state ``seq``: waited for as long as it takes (see
        :meth:`SimPort.answerer_fault`); None under the e-stop or after a stop.

        Raises:
            AnswererLost: the port says the answering side is lost.
        """
        port = self.port
        if port.estop():  # the arm holds whatever comes; one step's worth of wall time for the command
            return self._await_within(seq, self.sim.config.timestep)
        t0 = time.perf_counter()
        while True:
            c = port.receive(WAIT_SLICE_S)
            if c is not None:
                if self._match(c, seq):
                    return c
                continue
            if port.aborted() or port.estop():
                return None
            why = port.answerer_fault(seq, time.perf_counter() - t0)
            if why is not None:
                raise AnswererLost(why)

    def _await_within(self, seq: int, wait: float) -> dict | None:
        deadline = time.perf_counter() + wait
        while True:
            left = deadline - time.perf_counter()
            if left <= 0:
                return None
            c = self.port.receive(left)
            if c is None:
                return None
            if self._match(c, seq):
                return c

    def lockstep(self) -> None:
        steps, port = self.trial["steps"], self.port
        rtt = np.empty(steps)  # state k out → command k in, s (the loop's round trip)
        n_rtt = 0
        # Where a step's wall time goes: building + publishing the state, and firmware + physics.
        pub_s, step_s = np.zeros(steps), np.zeros(steps)
        wall0 = time.perf_counter()
        try:
            for k in range(steps):
                if port.aborted():
                    break
                t0 = time.perf_counter()
                t = self._publish(k)
                pub_s[k] = time.perf_counter() - t0
                cmd = self._await(k)
                if cmd is None:
                    if port.aborted():
                        break
                    self.summary["missed"] += 1  # under the e-stop: the step goes on holding
                else:
                    rtt[n_rtt] = cmd["_rx"] - port.t_pub
                    n_rtt += 1
                    if self.holding and not port.estop():
                        self._resume(k, t)
                t0 = time.perf_counter()
                self._apply(cmd)
                step_s[k] = time.perf_counter() - t0
                self.summary["step"] = k + 1
                self.summary["t"] = t
        finally:
            n = self.summary["step"]
            self.summary["wall_s"] = time.perf_counter() - wall0
            self.summary["loop_rtt_us"] = percentiles_us(rtt[:n_rtt])
            self.summary["publish_us"] = percentiles_us(pub_s[:n])
            self.summary["physics_us"] = percentiles_us(step_s[:n])

    def lockstep_interface(self) -> None:
        """Lockstep under a non-ideal robot interface (services/sim/interface.py).

        States go out every ``link.period`` steps, numbered n = k / period (so ``seq`` stays
        contiguous for the recorder's gap check; ``t`` is the simulated time); the loop waits
        for the command answering each (as the ideal loop does), hands it to ``link``, and
        every physics step applies the command in force (zero-order hold). Before the first
        command takes effect the robot holds its start angles in position mode, as an enabled
        Baxter does. The e-stop and holding rules are the ideal loop's.
        """
        link, port, steps = self.link, self.port, self.trial["steps"]
        start_hold = {"mode": wire.POSITION_MODE, "command": self.sim.state().position.tolist(), "seq": -1}
        rtt = []
        wall0 = time.perf_counter()
        try:
            for k in range(steps):
                if port.aborted():
                    break
                t_state = self.sim.time
                if link.delivers(k):
                    n = k // link.period
                    self._publish(n)
                    cmd = self._await(n)
                    if cmd is None:
                        if port.aborted():
                            break
                        self.summary["missed"] += 1
                    else:
                        rtt.append(cmd["_rx"] - port.t_pub)
                        link.submit(cmd, k)
                        if self.holding and not port.estop():
                            self._resume(k, t_state)
                current = link.due(k)
                if current is None:
                    link.pre_command_steps += 1
                    current = start_hold
                self._apply(None if self.holding else current)
                self.summary["step"] = k + 1
                self.summary["t"] = t_state
        finally:
            self.summary["wall_s"] = time.perf_counter() - wall0
            self.summary["loop_rtt_us"] = percentiles_us(np.asarray(rtt))
            self.summary["interface"] = link.summary()

    # --- realtime ------------------------------------------------------------------------
    def realtime(self) -> None:
        steps, timeout, dt = self.trial["steps"], self.trial["command_timeout"], self.sim.config.timestep
        port = self.port
        latest: dict | None = None
        last_valid = time.perf_counter()
        jitter = np.zeros(steps)
        rtt = np.empty(steps)
        n_rtt = 0
        fine_timer_slack()
        t_start = time.perf_counter()
        grid = TickGrid(t_start, dt)  # restarted after an overrun: lost ticks are not run back to back
        for k in range(steps):
            if port.aborted():
                break
            wake = spin_until(grid.due(k))
            jitter[k] = grid.woke(k, wake)
            tick = grid.due(k)
            t = self._publish(k)
            # The command answering state k must arrive before tick + 0.9 dt. Wait for it
            # (sleeping, not spinning: the controller needs the CPU) and step as soon as it
            # is here, so that state k+1 is ready well before tick k+1.
            deadline = tick + dt * 0.9
            got_k = False
            while True:
                c = port.receive(0.0 if got_k else max(0.0, deadline - time.perf_counter()))
                if c is None:
                    break
                if c.get("trial_id") not in (None, self.trial["trial_id"]):
                    self.summary["stale"] += 1
                    port.reject("command for another trial", seq=c["seq"])
                    continue
                if c["seq"] > k:
                    self.summary["future"] += 1
                    port.reject(f"command seq {c['seq']} is ahead of state {k}")
                    continue
                if latest is not None and c["seq"] <= latest["seq"]:
                    self.summary["stale"] += 1
                    port.reject(f"command seq {c['seq']} is not after {latest['seq']} (duplicate or out of order)")
                    continue
                latest = c
                last_valid = c["_rx"]
                if c["seq"] == k and not got_k:
                    got_k = True
                    rtt[n_rtt] = c["_rx"] - port.t_pub
                    n_rtt += 1
                if c["seq"] < k:
                    self.summary["late"] += 1
            if not got_k:
                self.summary["missed"] += 1
            now = time.perf_counter()
            if now - last_valid > timeout and not self.holding:
                self._trip(k, t, f"no command for {timeout:g} s")
                latest = None
            elif self.holding and latest is not None and now - last_valid <= timeout and not port.estop():
                self._resume(k, t)
            self._apply(None if self.holding else latest)
            self.summary["step"] = k + 1
            self.summary["t"] = t
        n = max(1, self.summary["step"])
        j = jitter[:n] * 1e6
        self.summary["jitter_us"] = {"p50": float(np.percentile(j, 50)), "p99": float(np.percentile(j, 99)),
                                     "max": float(j.max())}
        self.summary["deadline_miss_ratio"] = self.summary["missed"] / n
        self.summary["overruns"] = grid.overruns
        self.summary["overrun_s"] = grid.overrun_s
        self.summary["loop_rtt_us"] = percentiles_us(rtt[:n_rtt])
        self.summary["wall_s"] = time.perf_counter() - t_start

    # --- zero-G teaching -----------------------------------------------------------------
    def free_run(self) -> None:
        """Torque mode with no controller torque, so the firmware adds gravity compensation
        only; states are published as usual, nothing is awaited, and the trial ends when the
        scenario's operator lets go (or at its duration)."""
        zero = {"mode": wire.TORQUE_MODE, "command": [0.0] * robot.N_JOINTS}
        for k in range(self.trial["steps"]):
            if self.port.aborted() or self.scenario.finished:
                break
            t = self._publish(k)
            self._apply(zero)
            self.summary["step"] = k + 1
            self.summary["t"] = t

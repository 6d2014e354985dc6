"""The in-process trial engine: one TrialSpec, sim and controller in this process, no bus.

A lockstep trial through the services is, step by step: the sim publishes state k, the
controller answers it, the sim steps with the command. This engine runs the sim's own
trial core (:class:`services.sim.loops.TrialCore`: the lockstep loop, the robot-interface
loop, the teaching free run, the scenario's pushes, grasps and contacts) over a port of
its own (:class:`InProcessPort`) in place of the sim service's bus port: where the service
would publish state k and wait for the command that answers it, this port hands the state
to the controller service's own configure and answer (:mod:`services.controller.core`)
and gives the answer back at once. msgpack and JSON carry float64 exactly, so nothing on
the wire changes a number: the recorded commands are the same bit for bit
(tests/test_engine.py proves it against the three services, for the ideal and the
baxter-sdk interface and for a pick-and-place replay). What it leaves out is what a
lockstep trial in one process cannot meet: a lost controller, the e-stop.

It optionally writes the same MCAP as the recorder (:class:`services.recorder.writer.TrialWriter`),
so a sweep trial can be replayed, compared and opened in Foxglove like any other.

Beyond the TrialSpec a trial may change the sim's own model (``sim_overrides``: the
:class:`~services.sim.physics.SimConfig` fields the services' reset does not take, such
as the SEA parameters): that is how a sweep samples the priors.
"""

from __future__ import annotations

import dataclasses
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from of2 import codec, robot, wire
from of2.errors import TrialFailed
from of2.recording import TrialData
from services.controller.core import Answerer, configure
from services.recorder.writer import TrialWriter
from services.sim.interface import InterfaceLink, InterfaceProfile
from services.sim.loops import TrialCore
from services.sim.physics import BaxterSim, SimConfig
from services.sim.scenario import Scenario, ScenarioSpec
from services.sim.service import STATE_ROWS_SHAPE, sim_config_params, state_message

from of2 import analysis
from of2tools.run.trial import (TrialSpec, controller_configure, interface_params, new_trial_id, sim_config, trial_metadata,
                    view_model)

ENGINE = "inprocess"  # the name sweep rows carry for trials run here (the services' path: "services")
NAMESPACE = wire.DEFAULT_NAMESPACE
NAMES = list(robot.JOINT_NAMES)


def engine_sim_config(spec: TrialSpec, sim_overrides: dict[str, Any] | None = None) -> SimConfig:
    """The SimConfig the sim service would build for ``spec``, with ``sim_overrides``
    (SimConfig field → value; ``sea`` a map of SeaParams fields) applied on top.

    Raises:
        ValueError: an unknown field or a value SimConfig refuses.
    """
    params = dict(sim_config(spec))
    known = {f.name for f in dataclasses.fields(SimConfig)}
    for name, value in (sim_overrides or {}).items():
        if name not in known:
            raise ValueError(f"unknown sim setting {name!r}; known: {', '.join(sorted(known))}")
        if isinstance(value, dict) and isinstance(params.get(name), dict):
            value = {**params[name], **value}
        params[name] = value
    nested = {k: params.pop(k) for k in ("sea", "firmware", "effects") if isinstance(params.get(k), dict)}
    for k, v in nested.items():  # the sim service's own conversion of its maps (and its refusals)
        try:
            params[k] = sim_config_params({"config": {k: v}})[k]
        except ValueError as exc:
            raise ValueError(str(exc).replace(f"config.{k}", f"unknown {k} setting(s) in")) from None
        except TypeError as exc:
            raise ValueError(f"unknown {k} setting(s): {exc}") from None
    return SimConfig(**params)


@dataclass
class EngineResult:
    """One in-process trial.

    Attributes:
        spec: the trial.
        trial_id: its id (as in a recording's metadata).
        metrics: :func:`of2.analysis.tracking_metrics` of the trial's arrays.
        data: the arrays (as :func:`of2.recording.read_trial` would give them from a recording).
        steps: physics steps run.
        wall_s, cpu_s: wall and process CPU time of the loop (s).
        path: the MCAP written, or None.
        sim_config: the SimConfig used.
    """

    spec: TrialSpec
    trial_id: str
    metrics: dict[str, Any]
    data: TrialData
    steps: int
    wall_s: float
    cpu_s: float
    path: Path | None
    sim_config: SimConfig
    engine: str = ENGINE
    extra: dict[str, Any] = field(default_factory=dict)



def _cpu_s() -> float:
    """This thread's CPU time (s), to the nanosecond (getrusage counts in scheduler ticks)."""
    return time.thread_time()


class InProcessPort:
    """The trial core's port in this process (:class:`services.sim.loops.SimPort`).

    Publishing state k writes it into this trial's arrays (and its recording), hands its
    positions to the controller (``services.controller.core``) and keeps the answer, which
    :meth:`receive` then returns at once; events go to a list (and the recording). Nothing
    stops a trial from outside and there is no e-stop.
    """

    def __init__(self, sim: BaxterSim, trial: dict, answerer: Answerer | None, n_states: int,
                 writer: TrialWriter | None, progress: Callable[[float, float], None] | None):
        self.sim, self.trial = sim, trial
        self.t_pub = 0.0
        self.events: list[dict] = []
        self._ctl = answerer
        self._answer: dict | None = None
        self._writer = writer
        self._progress = progress
        self._every = max(1, n_states // 50)
        self.published = 0
        n = robot.N_JOINTS
        self.t = np.empty(n_states)
        # Every published state's rows as BaxterSim.state_into writes them (position, velocity,
        # effort, commanded effort, gravity compensation): the sim writes into the record itself.
        self.rows = np.empty((n_states, *STATE_ROWS_SHAPE))
        self.q_d = np.full((n_states, n), np.nan)
        self.holding = np.zeros(n_states, dtype=bool)
        self.commands = np.empty((n_states, n))
        self.modes = np.empty(n_states, dtype=int)

    def publish_state(self, k: int, holding: bool) -> float:
        """State k to the controller and its answer kept, as the bus would carry them.

        The sim writes the state straight into this trial's arrays (``BaxterSim.state_into``)
        and the controller's command stays the float64 array it computed: msgpack and JSON
        carry float64 exactly, so the services' lists give the same numbers. The messages
        themselves (JointState, JointCommand, telemetry, reference) are built only to be
        recorded.
        """
        sim = self.sim
        i = self.published
        self.published = i + 1
        rows = self.rows[i]
        sim.state_into(rows)
        tk = sim.time
        self.t[i] = tk
        self.holding[i] = holding
        w = self._writer
        if w is not None:
            w.write(wire.JOINT_STATES, state_message(rows, tk, sim.firmware.mode, k, self.trial["trial_id"], holding))
        self._answer = None
        ctl = self._ctl
        if ctl is not None:
            pos = rows[0].copy()  # what the controller decodes: positions only (its own copy, as there)
            try:
                ref, cmd = ctl.command(tk, pos)
            except Exception as exc:
                raise TrialFailed(f"controller {ctl.kind!r} failed at state {k}: {type(exc).__name__}: {exc}; "
                                  "the services would withhold the command and fail the trial") from None
            if cmd is None:
                raise TrialFailed(f"controller {ctl.kind!r} produced a non-finite command at state {k}; "
                                  "the services would withhold it and fail the trial")
            command = self.commands[i]
            command[:] = cmd  # the sim steps with the recorded row, which nothing writes again
            self.modes[i] = ctl.mode
            q_d = ref.q
            self.q_d[i] = q_d
            self._answer = {"seq": k, "mode": ctl.mode, "command": command, "_rx": time.perf_counter()}
            if w is not None:
                cmd_l = command.tolist()
                base = {"seq": k, "t": tk, "trial_id": self.trial["trial_id"]}
                w.write(wire.JOINT_COMMAND, {**base, "mode": ctl.mode, "names": NAMES, "command": cmd_l})
                # the ControllerOutput sample, written as the recorder writes it
                for suffix, msg in codec.split_output({"trial_id": base["trial_id"],
                                                       "samples": [ctl.sample(k, tk, pos, ref, cmd_l)]}):
                    w.write(suffix, msg)
            ctl.prefetch(tk)
        if self._progress is not None and i % self._every == 0:
            self._progress(tk, float(self.trial["duration"]))
        self.t_pub = time.perf_counter()
        return tk

    def publish_contacts(self, msg: dict) -> None:
        if self._writer is not None:
            self._writer.write(wire.CONTACTS, msg)

    def receive(self, timeout: float) -> dict | None:
        ans, self._answer = self._answer, None
        return ans

    def reject(self, text: str, **data: Any) -> None:  # the answer always matches: anything else is a bug
        raise TrialFailed(f"in-process trial: the controller's answer was refused: {text}")

    def answerer_fault(self, seq: int, waited_s: float) -> str | None:
        return f"in-process trial: no command for state {seq} (the controller answers every state it is given)"

    def event(self, level: str, text: str, code: str, t: float | None, data: dict | None) -> None:
        ev = {"level": level, "source": "sim", "text": text, "t_wall": time.time(), "code": code,
              "trial_id": self.trial["trial_id"], **({"t": float(t)} if t is not None else {}),
              **({"data": data} if data else {})}
        self.events.append(ev)
        if self._writer is not None:
            self._writer.write(wire.EVENTS, ev)

    @staticmethod
    def aborted() -> bool:
        return False

    @staticmethod
    def estop() -> bool:
        return False

    def data(self, path: Path, trial: dict, summary: dict) -> TrialData:
        n = self.published
        seq = np.arange(n)
        q, qdot, effort, cmd_eff, grav = (np.ascontiguousarray(self.rows[:n, j]) for j in range(5))
        return TrialData(path=path, namespace=NAMESPACE, seq=seq, t=self.t[:n], q=q, qdot=qdot,
                         effort=effort, commanded_effort=cmd_eff, gravity=grav,
                         q_d=self.q_d[:n], holding=self.holding[:n], trial=trial, summary=dict(summary),
                         events=list(self.events),
                         commands={"seq": seq.copy(), "mode": self.modes[:n], "command": self.commands[:n]})


def _run(*, cfg: SimConfig, q0, duration: float, interface: dict, scenario: dict | None,
         controller: dict | None, trial_id: str, metadata: dict, model_mjcf: str | None, record: Path | None,
         progress: Callable[[float, float], None] | None) -> tuple[TrialCore, InProcessPort, float, float]:
    """The sim service's reset and start, the controller's configure and start, the trial core's loop."""
    sim = BaxterSim(cfg)
    sim.reset(np.array(list(q0), dtype=float))
    dt = cfg.timestep
    steps = int(round(float(duration) / dt))
    profile = InterfaceProfile.from_dict(interface)
    link = None if profile.name == "ideal" else InterfaceLink(profile, dt, cfg.seed)
    period = 1 if link is None else link.period
    answerer = None
    if controller is not None:
        answerer = Answerer(configure(controller))
        answerer.start()
    trial = {"trial_id": trial_id, "timing": "lockstep", "duration": float(duration), "steps": steps,
             "interface": profile.to_dict()}
    writer = stream = None
    if record is not None:
        record = Path(record)
        record.parent.mkdir(parents=True, exist_ok=True)
        stream = open(record, "wb")
        writer = TrialWriter(stream, NAMESPACE, metadata.get("t0_ns", time.time_ns()),
                             trial_metadata={**metadata, "engine": ENGINE}, model_mjcf=model_mjcf)
    port = InProcessPort(sim, trial, answerer, (steps + period - 1) // period, writer, progress)
    sc = None if scenario is None else Scenario(ScenarioSpec.from_dict(scenario), sim, port.event)
    core = TrialCore(sim, trial, port, scenario=sc, link=link)
    wall0, cpu0 = time.perf_counter(), _cpu_s()
    try:
        core.run()
        if "failed" in core.summary:  # a lockstep loop in this process never waits: a bug if it does
            raise TrialFailed(core.summary["failed"])
        core.summary["done"] = True
    except Exception as exc:
        if writer is not None:
            writer.finish({"aborted": True, "engine": ENGINE, "fault": f"{type(exc).__name__}: {exc}"})
            stream.close()
        if isinstance(exc, (TrialFailed, ValueError)):
            raise
        raise TrialFailed(f"in-process trial failed at sim time {sim.time:.3f} s: {type(exc).__name__}: {exc}") from exc
    wall, cpu = time.perf_counter() - wall0, _cpu_s() - cpu0
    if writer is not None:
        writer.finish({"engine": ENGINE, "sim": {**{k: v for k, v in core.summary.items() if k != "faults"},
                                                 "wall_s": wall, "pid": os.getpid()}})
        stream.close()
    return core, port, wall, cpu


def run_inprocess(spec: TrialSpec, *, sim_overrides: dict[str, Any] | None = None, record: Path | None = None,
                  trial_id: str | None = None, progress: Callable[[float, float], None] | None = None
                  ) -> EngineResult:
    """Run ``spec`` in this process; its metrics, arrays and (``record``) its MCAP.

    Args:
        spec: a lockstep trial: tracking, a pick-and-place replay (the scenario's grasps and
            contacts), pushes; the ideal or the baxter-sdk interface. Realtime timing needs
            the services: refused here.
        sim_overrides: SimConfig changes beyond the spec (see :func:`engine_sim_config`).
        record: write the trial's MCAP here (the recorder's format, Foxglove channels as
            ``OF2_FOXGLOVE`` says).
        trial_id: the id to stamp (default: a new one from the spec's name).
        progress: ``progress(t_sim, duration)`` every ~2 % of the trial.

    Raises:
        ValueError: a spec this engine cannot run, or bad overrides.
        TrialFailed: the physics failed (non-finite state) or the controller failed or gave
            a non-finite command.
    """
    if spec.timing != "lockstep":
        raise ValueError("the in-process engine runs lockstep trials; run realtime trials through the services "
                         "(of2 trial --timing realtime)")
    if spec.scenario is not None and ScenarioSpec.from_dict(spec.scenario).teach:
        raise ValueError("a teaching scenario has no controller: use run_teach_inprocess")
    cfg = engine_sim_config(spec, sim_overrides)
    trial_id = trial_id or new_trial_id(spec.name())
    t0_ns = time.time_ns()
    core, port, wall, cpu = _run(cfg=cfg, q0=spec.q0, duration=spec.duration, interface=interface_params(spec),
                           scenario=spec.scenario, controller=controller_configure(spec, trial_id), trial_id=trial_id,
                           metadata=trial_metadata(spec, trial_id, t0_ns) if record is not None else {},
                           model_mjcf=view_model(spec) if record is not None else None, record=record,
                           progress=progress)
    data = port.data(record or Path(f"<{ENGINE}:{trial_id}>"), {"spec": spec.to_dict(), "trial_id": trial_id,
                                                                 "engine": ENGINE}, core.summary)
    return EngineResult(spec=spec, trial_id=trial_id, metrics=analysis.tracking_metrics(data), data=data,
                        steps=core.summary["step"], wall_s=wall, cpu_s=cpu, path=record, sim_config=cfg,
                        extra={"summary": core.summary})


def run_teach_inprocess(spec, *, record: Path | None = None, trial_id: str | None = None,
                        progress: Callable[[float, float], None] | None = None) -> EngineResult:
    """A teaching demonstration (:class:`of2tools.paper.teach.TeachSpec`) in this process: the
    sim service's zero-G free run with the simulated operator, no controller (what
    :func:`of2tools.paper.teach.run_teach` records through the services). ``metrics`` is
    empty; ``data.events`` holds the grasp and release events."""
    trial_id = trial_id or new_trial_id(spec.label)
    cfg = SimConfig(**sim_config_params({"config": {"actuator": spec.actuator, "payload_kg": 0.0,
                                                      "seed": int(spec.seed), "pick_object": True}}))
    t0_ns = time.time_ns()
    meta = {"spec": spec.to_dict(), "trial_id": trial_id, "t0_ns": t0_ns, "scenario": spec.scenario}
    core, port, wall, cpu = _run(cfg=cfg, q0=spec.q0, duration=spec.duration, interface={"name": "ideal"},
                           scenario=spec.scenario, controller=None, trial_id=trial_id, metadata=meta,
                           model_mjcf=None, record=record, progress=progress)
    data = port.data(record or Path(f"<{ENGINE}:{trial_id}>"), meta, core.summary)
    return EngineResult(spec=spec, trial_id=trial_id, metrics={}, data=data, steps=core.summary["step"],
                        wall_s=wall, cpu_s=cpu, path=record, sim_config=cfg, extra={"summary": core.summary})

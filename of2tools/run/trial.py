"""Run one trial through the real services and compute its metrics from the MCAP.

``run_trial`` drives sim, controller and recorder through their control
queryables: open the recording, configure the controller, reset the sim,
start both, follow the sim's progress, stop, close the recording once every
published message has reached it, then read the file back.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import math
import platform
import shutil
import time
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

import of2
from of2 import controllers, recording, robot, vocab, wire
from of2 import analysis
from of2tools.run import robot_params
from of2.bus import DEFAULT_ROUTER_ENDPOINT, Bus, BusConfig, endpoint_reachable
from of2.errors import ControlError, ServiceUnavailable, TrialFailed, WireMismatch
from of2.health import HEALTH_DEADLINE_S
from of2tools.run.follow import follow_trial, recording_failed
from of2tools.deploy.local import LocalServices
from of2.recording import Scene
from services.sim.actuator import SeaParams
from services.sim.effects import EffectParams
from services.sim.firmware_options import FirmwareOptions
from services.sim.interface import InterfaceProfile
from services.sim.model import build_mjcf, scene

# How long `--spawn auto/always` waits for the services it started: their start imports
# MuJoCo and Zenoh, which takes tens of seconds on a loaded 2-core machine.
LOCAL_START_TIMEOUT_S = 90.0


# The sim's option dataclasses whose switches a trial carries, by the key of the sim's reset
# config they travel under (services/sim/service.py): each of their vocab.switch fields is a
# TrialSpec field (vocab.with_switches), an `of2 trial tracking` option and a sweep parameter.
SWITCH_SOURCES = {"firmware": FirmwareOptions, "effects": EffectParams}
SIM_SWITCHES = vocab.trial_terms(*SWITCH_SOURCES.values())


@dataclass(frozen=True)
@vocab.with_switches(*SWITCH_SOURCES.values(), after="interface_jitter_s")
class TrialSpec:
    """Everything that defines a trial; stored in the recording's metadata.

    ``omega`` is the angular frequency (rad/s) of q_d,e1(t) = q0_e1 + (π/6) sin(ωt),
    our reading of the paper's "speed".
    """

    kind: str = "tracking"
    controller: str = vocab.CONTROLLER.default
    omega: float = vocab.switch(vocab.OMEGA)
    payload_kg: float = vocab.switch(vocab.PAYLOAD)
    duration: float = vocab.switch(vocab.DURATION)
    actuator: str = vocab.switch(vocab.ACTUATOR)
    speed_ratio: float = vocab.switch(vocab.SPEED_RATIO)
    pid_mode: str = vocab.switch(vocab.PID_MODE)
    timing: str = vocab.switch(vocab.TIMING)
    seed: int = vocab.switch(vocab.SEED)
    encoder_noise_std: float = vocab.switch(vocab.ENCODER_NOISE)
    command_timeout: float = vocab.switch(vocab.COMMAND_TIMEOUT)
    health_limit: float = vocab.switch(vocab.HEALTH_LIMIT)  # lockstep: wall s a silent or gone controller is waited for
    velocity_guard: str = vocab.switch(vocab.VELOCITY_GUARD)  # the sim firmware's handling of joints past their velocity limit
    q0: tuple[float, ...] = tuple(robot.PAPER_Q0.tolist())
    gains: dict | None = None
    trajectory: dict | None = None
    label: str = ""
    pick_object: bool = False  # the pick-and-place object on the table (experiment 3)
    scenario: dict | None = None  # sim-side pushes/grasps/teaching (services/sim/scenario.py ScenarioSpec)
    # The robot interface.
    interface: str = vocab.switch(vocab.INTERFACE)
    state_rate_hz: float = vocab.switch(vocab.STATE_RATE)  # used by interface baxter-sdk only
    interface_latency_s: float | None = None  # baxter-sdk: state → command delay (s); None = the profile's
    interface_jitter_s: float | None = None  # baxter-sdk: spread of that delay (s); None = the profile's
    # Here follow the sim's switches, not written out: one field per SIM_SWITCHES term (the
    # FirmwareOptions and EffectParams switches, e.g. pid_velocity, s1_spring), each named, typed,
    # defaulted and checked by its term; the docstring's end lists them.
    wrist_stiffness: float = vocab.switch(vocab.WRIST_STIFFNESS)
    effects: dict | None = None  # further services/sim/effects.py EffectParams (friction, hysteresis, …)
    # a measured robot's parameters (of2tools/run/robot_params.py, `of2 identify`): applied over `effects`
    robot_params: dict | None = None

    def __post_init__(self) -> None:
        def bad(msg: str) -> None:
            raise ValueError(msg)

        try:
            cls = controllers.load(self.controller)  # open set: the registered plug-ins
        except controllers.ControllerError as exc:
            bad(str(exc))
        vocab.check_fields(self, owner="", normalise=False)  # every switch(…) field against its term
        if len(self.q0) != 7:
            bad("q0 must have 7 joint angles")
        q0 = np.asarray(self.q0, dtype=float)
        if not np.all(np.isfinite(q0)) or np.any(q0 < robot.POSITION_LOWER) or np.any(q0 > robot.POSITION_UPPER):
            bad(f"q0 {self.q0} is outside the joint limits")
        if not isinstance(self.pick_object, bool) or not (self.scenario is None or isinstance(self.scenario, dict)):
            bad("pick_object must be true/false and scenario a map (or None)")
        if self.effects is not None and not isinstance(self.effects, dict):
            bad(f"effects must be a map of EffectParams fields (services/sim/effects.py), not {self.effects!r}")
        if self.interface != "ideal":
            if self.timing != "lockstep":
                bad(f"interface {self.interface} needs lockstep timing (its delays are simulated time)")
            if abs(1000.0 / self.state_rate_hz - round(1000.0 / self.state_rate_hz)) > 1e-9:
                bad(f"state_rate_hz {self.state_rate_hz:g} must divide 1000 Hz (1000, 500, 250, 200, 125, 100, …)")
        for name in ("interface_latency_s", "interface_jitter_s"):
            v = getattr(self, name)
            if v is not None:
                if self.interface == "ideal":
                    bad(f"{name} needs interface baxter-sdk (the ideal interface has no delay)")
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                    bad(f"{name} must be a number of seconds ≥ 0 (or None for the profile's), not {v!r}")
        if self.interface != "ideal":
            try:  # the sim's own check of the profile, here at the boundary
                InterfaceProfile.from_dict(interface_params(self))
            except ValueError as exc:
                bad(str(exc))
        if self.robot_params is not None:
            try:
                robot_params.validate(self.robot_params, "robot_params")
            except robot_params.RobotParamsError as exc:
                bad(str(exc))
        if self.gains is not None and not isinstance(self.gains, dict):
            bad(f"gains must be a map of the controller's parameters (`of2 controllers` lists them), "
                f"not {self.gains!r}")
        try:  # the controller's own check, here at the boundary
            controllers.validate_params(cls, self.controller_params())
        except controllers.ControllerError as exc:
            bad(f"gains {self.gains} are not usable: {exc}")

    def controller_params(self) -> dict:
        """The gains the controller is configured with (the PID's mode comes from ``pid_mode``)."""
        if self.controller == "pid":
            return {"mode": self.pid_mode, **(self.gains or {})}
        return dict(self.gains or {})

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "TrialSpec":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown trial option(s): {', '.join(sorted(unknown))}")
        d = dict(d)
        if "q0" in d:
            d["q0"] = tuple(d["q0"])
        return cls(**d)

    def trajectory_spec(self) -> dict:
        if self.trajectory is not None:
            return self.trajectory
        return {"kind": "elbow_sine", "q0": list(self.q0), "amplitude": math.pi / 6, "omega": self.omega, "joint": 3}

    def name(self) -> str:
        base = self.label or (f"{self.kind}-{self.controller}-w{self.omega:g}-m{self.payload_kg:g}-{self.actuator}"
                              + ("" if self.controller != "pid" else
                                 (f"-raw" if self.pid_mode == "raw" else f"-r{self.speed_ratio:g}"))
                              + ("" if self.interface == "ideal" else f"-sdk{self.state_rate_hz:g}Hz"))
        return base.replace(" ", "_")


@dataclass
class TrialResult:
    """One finished trial: its spec (a TrialSpec, or a TeachSpec for a demonstration), id,
    recording, metrics (Eq. 33/34; none for a demonstration), the sim's summary, the
    recorder's answer to close, the wall time (s) and what makes its data suspect."""

    spec: Any
    trial_id: str
    path: Path
    metrics: dict[str, Any]
    sim_summary: dict[str, Any]
    recorder: dict[str, Any]
    wall_s: float
    problems: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        return {"trial_id": self.trial_id, "path": str(self.path), "spec": self.spec.to_dict(),
                "metrics": self.metrics, "sim": self.sim_summary, "recorder": self.recorder,
                "wall_s": self.wall_s, "realtime_factor": self.spec.duration / self.wall_s if self.wall_s else None,
                "problems": self.problems}


def software_versions() -> dict[str, str]:
    """What a recording's numbers depend on besides its spec (metadata ``of2.trial`` → ``software``;
    :data:`of2.recording.PHYSICS_VERSIONS` names the entries that change a trial's physics)."""
    # here, not at the top: only for their version strings (MuJoCo is heavy to load)
    import mujoco
    import zenoh

    return {"of2": of2.__version__, "python": platform.python_version(), "mujoco": mujoco.__version__,
            "zenoh": getattr(zenoh, "__version__", "1.x"), "numpy": np.__version__,
            "numba": importlib.metadata.version("numba"),  # the version without importing numba (~0.6 s)
            "machine": platform.machine()}


def view_model(spec: TrialSpec) -> str:
    """The arm's MJCF for the recorder's 3D view and the recording's attachment (rigid
    actuators: only its kinematics and geometry are used)."""
    return build_mjcf("rigid", payload_kg=float(spec.payload_kg), table=True, pick_object=spec.pick_object)


def view_scene(spec: TrialSpec) -> Scene:
    """The facts of the scene of :func:`view_model` (and of the sim's, built by the same code)."""
    return scene(table=True, pick_object=spec.pick_object)


def nominal_model_mjcf() -> str:
    """The nominal dynamics model a model-based controller is given (MJCF text): the rigid arm
    with the motors' reflected inertia, no payload, no table, what the robot's maker knows."""
    return build_mjcf("rigid", 0.0, table=False)


def sim_config(spec: TrialSpec) -> dict:
    """The sim's reset ``config`` for a spec; the firmware's and the effects' switches only
    where they differ from their defaults (the sim records every value in its answer either way)."""
    cfg = {"actuator": spec.actuator, "payload_kg": float(spec.payload_kg), "speed_ratio": float(spec.speed_ratio),
           "encoder_noise_std": float(spec.encoder_noise_std), "seed": int(spec.seed),
           "velocity_guard": spec.velocity_guard, **({"pick_object": True} if spec.pick_object else {})}
    moved = {group: {name: getattr(spec, name) for name, term in vocab.trial_terms(cls).items()
                     if getattr(spec, name) != term.default} for group, cls in SWITCH_SOURCES.items()}
    if moved["firmware"]:
        cfg["firmware"] = moved["firmware"]
    effects = {**(spec.effects or {}), **moved["effects"]}
    effects = robot_params.apply_to_effects(effects, spec.robot_params)
    if effects:
        cfg["effects"] = effects
    if spec.wrist_stiffness != vocab.WRIST_STIFFNESS.default:
        cfg["sea"] = {"spring_stiffness": list(SeaParams().spring_stiffness[:4]) + [float(spec.wrist_stiffness)] * 3}
    return cfg


def interface_params(spec: TrialSpec) -> dict:
    """The sim's start ``interface`` map (services/sim/interface.py InterfaceProfile)."""
    if spec.interface == "ideal":
        return {"name": "ideal"}
    out = {"name": spec.interface, "state_rate_hz": float(spec.state_rate_hz)}
    if spec.interface_latency_s is not None:
        out["latency_s"] = float(spec.interface_latency_s)
    if spec.interface_jitter_s is not None:
        out["jitter_s"] = float(spec.interface_jitter_s)
    return out


def control_dt(spec: TrialSpec) -> float:
    """The controller's period (s): 1 ms, or the interface's state period."""
    return 0.001 if spec.interface == "ideal" else 1.0 / float(spec.state_rate_hz)


# Before a trial starts, every publisher the recorder records must be heard by it (a route
# probe, of2/wire.py ROUTE_PROBE): right after services start, Zenoh may not have routed
# one peer's messages to another yet. Re-probe this often, give up after the timeout.
ROUTE_TIMEOUT_S = 15.0
ROUTE_REPROBE_S = 0.5
RECORDED_PUBLISHERS = ("sim", "controller")


def new_trial_id(label: str) -> str:
    """A trial id: the label and a wall-clock stamp (unique per microsecond)."""
    stamp = time.strftime("%Y%m%dT%H%M%S") + f"-{time.time_ns() % 1_000_000:06d}"
    return f"{label}-{stamp}"


@dataclass(frozen=True)
class TrialPlan:
    """What one trial asks of the services; :class:`TrialLifecycle` carries it out.

    Attributes:
        trial_id: the trial's id (also in every message the services publish for it).
        record_name: the MCAP file name the recorder writes.
        t0_ns: the trial's start, ns since the epoch (the recording's timeline origin).
        metadata: the ``of2.trial`` metadata.
        model_mjcf: the arm's MJCF for the recorder's 3D view (None: no 3D channels).
        sim_reset: params of the sim's ``reset`` (``q0``, ``config``).
        sim_start: params of the sim's ``start`` (``duration``, ``timing``, …).
        controller: params of the controller's ``configure``; None runs no controller
            (zero-G teaching), and then only the sim and the recorder are needed.
        overwrite: let the recorder replace an existing file of that name.
    """

    trial_id: str
    record_name: str
    t0_ns: int
    metadata: dict
    model_mjcf: str | None
    sim_reset: dict
    sim_start: dict
    controller: dict | None = None
    overwrite: bool = False

    @property
    def services(self) -> tuple[str, ...]:
        return wire.SERVICES if self.controller is not None else ("sim", "recorder")

    @property
    def duration(self) -> float:
        return float(self.sim_start["duration"])


@dataclass
class TrialOutcome:
    """What a finished trial left: the sim's summary, the recorder's answer to close, the
    message counts the publishers reported, the controller's answer to stop, the faults the
    orchestrator saw, the recording's path as seen from here, and the wall time (s)."""

    summary: dict[str, Any]
    closed: dict[str, Any]
    expected: dict[str, int]
    controller: dict[str, Any] | None
    faults: list[str]
    path: Path
    wall_s: float

    def problems(self) -> list[str]:
        return find_problems(self.summary, self.closed, self.expected, controller=self.controller, faults=self.faults)


def check_wire(service: str, status: dict) -> dict:
    """``status`` (a service's ``status`` reply), if the service speaks this process's wire
    version (``of2.wire.VERSION``; a reply without ``wire`` is from version 1).

    Raises:
        WireMismatch: it speaks another; the message says what to do.
    """
    theirs = status.get("wire", 1)
    if theirs != wire.VERSION:
        raise WireMismatch(
            f"the {service} speaks wire version {theirs}, this of2 ({of2.__version__}) version {wire.VERSION}: "
            f"their messages would not be understood (docs/design.md, \"Wire versions\"). Run one version of of2 "
            "for every service: upgrade the older install (or rebuild the image: `docker compose build`)")
    return status


class TrialLifecycle:
    """The one trial lifecycle: open the recording → configure the controller → reset the
    sim → start both → follow → stop → close the recording once every published message
    has reached it.

    Used as a context manager: entering opens the recording (unless the sim's e-stop is
    engaged: then it refuses before any file exists); :meth:`run` does the rest; leaving on
    an exception stops the sim and still finishes the file, so nothing recorded is lost. A
    trial refused before the sim started (the e-stop, a configuration the controller or sim
    refused, no route to the recorder) holds no step: its file is removed where this process
    sees it. Every experiment (tracking, pick-and-place, disturbance, teaching) runs
    through it with its own :class:`TrialPlan`.

    Args:
        bus: reaches the services.
        plan: what to run.
        progress: ``progress(t_sim, duration)`` as the sim advances.
        service_check: may raise to abort (e.g. a local service process died).
        out_dir: where the recordings appear on this machine, if the recorder runs elsewhere
            with the same folder mounted.

    Raises:
        ServiceUnavailable: a service the plan needs is not running.
    """

    def __init__(self, bus: Bus, plan: TrialPlan, *, progress: Callable[[float, float], None] | None = None,
                 service_check: Callable[[], None] | None = None, out_dir: Path | None = None):
        self.bus, self.plan = bus, plan
        self.progress, self.service_check, self.out_dir = progress, service_check, out_dir
        self._open = False
        self._started = False  # the sim accepted start: from then on the recording holds the trial
        self._wall0 = 0.0

    def __enter__(self) -> "TrialLifecycle":
        missing = self.bus.wait_alive(self.plan.services, timeout=5.0)
        if missing:
            raise ServiceUnavailable(
                f"service(s) not running on namespace {self.bus.namespace!r}: {', '.join(sorted(missing))}. "
                "Start them with `of2 up` (or docker compose up), or run `of2 trial` without --connect "
                "to let it start its own.")
        # A robot that will refuse to start gets no recording: an e-stop engaged now refuses the
        # trial before anything is written (engaged later, __exit__ removes the empty file).
        if self.bus.request("sim", "status", {}).get("estop"):
            raise ControlError(
                f"the emergency stop is engaged on namespace {self.bus.namespace!r}: no trial starts and nothing "
                "was recorded. Release it first (of2 estop --release) once the arm is safe.")
        self._wall0 = time.monotonic()
        p = self.plan
        opened = self.bus.request("recorder", "open", {
            "name": p.record_name, "t0_ns": p.t0_ns, "trial_id": p.trial_id, "metadata": p.metadata,
            **({"model": p.model_mjcf} if p.model_mjcf else {}), **({"overwrite": True} if p.overwrite else {})})
        self._open = True
        self.recording = opened.get("path", p.record_name)
        return self

    def _await_routes(self) -> None:
        """Wait until the recorder hears each publisher of the plan (sim, controller).

        Each is asked for a route probe (``status {"probe": token}``: an ``events`` entry,
        recorded like any other); the recorder's status lists the probes it received since
        ``open``. Liveliness alone does not prove it: a token can reach this process while
        the publisher's messages do not yet reach the recorder.

        Raises:
            ServiceUnavailable: a publisher's probe did not reach the recorder in ROUTE_TIMEOUT_S.
        """
        pending = [s for s in self.plan.services if s in RECORDED_PUBLISHERS]
        token = f"{self.plan.trial_id[:40]}-{time.monotonic_ns() % 10**9}"
        deadline = time.monotonic() + ROUTE_TIMEOUT_S
        probed = -math.inf
        while pending:
            now = time.monotonic()
            if now - probed >= ROUTE_REPROBE_S:  # again: a probe sent before the route was up is lost
                for name in pending:
                    check_wire(name, self.bus.request(name, "status", {"probe": token}))
                probed = now
            status = check_wire("recorder", self.bus.request("recorder", "status", {}))
            heard = status.get("probes")
            if heard is None:  # a recorder from before route probes: nothing to check against
                return
            pending = [s for s in pending if token not in heard.get(s, ())]
            if not pending:
                return
            if now > deadline:
                raise ServiceUnavailable(
                    f"the recorder does not receive the messages of {', '.join(pending)} "
                    f"(no route probe arrived in {ROUTE_TIMEOUT_S:g} s on namespace {self.bus.namespace!r}); "
                    "check that every service reaches the others (`of2 status`), e.g. that they share a router")
            time.sleep(0.005)

    def run(self) -> TrialOutcome:
        """Configure, reset, start, follow, stop and close; the outcome."""
        bus, p = self.bus, self.plan
        ctl = None
        if p.controller is not None:
            ctl = bus.request("controller", "configure", p.controller)
        # A robot (the Baxter bridge) moves to q0 at its speed ratio before it answers.
        meta_sim = bus.request("sim", "reset", p.sim_reset, timeout=30.0)
        self._await_routes()
        if p.controller is not None:
            bus.request("controller", "start", {})
        bus.request("sim", "start", {"trial_id": p.trial_id, **p.sim_start})
        self._started = True

        def rearm() -> None:  # a restarted controller: the same trial, its law reset (e(0) at its first step)
            bus.request("controller", "configure", p.controller)
            bus.request("controller", "start", {})

        timing = p.sim_start.get("timing", vocab.TIMING.default)
        watch: dict[str, Any] = {"faults": [], "present": True, "timing": timing,
                                 "health_limit": p.sim_start.get("health_limit", vocab.HEALTH_LIMIT.default)}
        try:
            summary = follow_trial(bus, p.duration, self.progress, self.service_check,
                              rearm=rearm if p.controller is not None and timing != "lockstep" else None,
                              watch=watch, services=p.services)
        except TrialFailed as exc:
            if watch.get("recorder_lost"):  # nobody to finish the file: it stays as written, recoverable
                self._open = False
                raise TrialFailed(f"{exc}\nthe partial recording is at {self.recording}",
                                  path=str(self.recording)) from None
            raise TrialFailed(f"{exc}\nrecording kept (finished and marked aborted; unfinished if the disk was "
                              f"full) at {self.recording}", path=str(self.recording)) from None
        faults = watch["faults"]
        expected = {wire.JOINT_STATES: summary["published"]}
        ctl_stop: dict[str, Any] | None = None
        if p.controller is not None:
            ctl_stop = {"published": None}
            if watch["present"]:
                try:
                    ctl_stop = bus.request("controller", "stop", {})
                except ServiceUnavailable as exc:
                    faults.append(f"controller did not answer stop: {exc}")
            else:
                faults.append("controller absent at the end of the trial")
            if ctl_stop["published"] is not None:
                expected.update({k: ctl_stop["published"] for k in (wire.JOINT_COMMAND, wire.REFERENCE,
                                                                     wire.TELEMETRY)})
        if "scenario" in summary:
            expected[wire.CONTACTS] = summary["scenario"]["contacts_published"]
        self._await_recorded(expected, float(watch["health_limit"]), float(summary.get("t", 0.0)))
        extra: dict[str, Any] = {"sim": summary, "sim_config": meta_sim.get("config", {})}
        if p.controller is not None:
            extra.update({"controller": ctl_stop, "faults": faults, "controller_config": ctl})
        closed = bus.request("recorder", "close", {"expected": expected, "wait_s": 15.0, "extra": extra},
                             timeout=30.0)
        self._open = False
        return TrialOutcome(summary=summary, closed=closed, expected=expected, controller=ctl_stop, faults=faults,
                            path=self._visible(closed["path"]), wall_s=time.monotonic() - self._wall0)

    def _await_recorded(self, expected: dict[str, int], limit: float, t_sim: float) -> None:
        """Wait until the recorder holds every message the publishers report, for as long as
        its counts keep growing (a loaded machine may leave it seconds behind a fast lockstep
        trial); after ``limit`` s without progress, ``close`` says what is missing.

        Raises:
            TrialFailed: the recorder reports ``write_failed`` (the disk filled up behind the sim).
        """
        last: dict[str, int] | None = None
        since = time.monotonic()
        while time.monotonic() - since <= limit:
            try:
                status = self.bus.request("recorder", "status", {}, timeout=HEALTH_DEADLINE_S)
            except ServiceUnavailable:
                continue
            if status.get("write_failed"):
                raise recording_failed(self.bus, t_sim, status["write_failed"])
            channels = status.get("channels", {})
            counts = {k: int(channels.get(k, {}).get("count", 0)) for k in expected}
            if all(counts[k] >= n for k, n in expected.items()):
                return
            if counts != last:
                last, since = counts, time.monotonic()
            time.sleep(0.05)

    def _visible(self, recorded: str) -> Path:
        path = Path(recorded)
        if not path.exists() and self.out_dir is not None and (Path(self.out_dir) / path.name).exists():
            path = Path(self.out_dir) / path.name  # the recorder runs elsewhere (a container) with the folder mounted
        if not path.exists():
            raise TrialFailed(f"the recorder wrote {recorded}, which is not visible here; "
                              "mount its output folder and pass it as --out")
        return path

    def __exit__(self, *exc: object) -> None:
        if self._open:  # something failed mid-trial: still finish the file so nothing recorded is lost
            self._open = False
            try:
                self.bus.request("sim", "stop", {}, timeout=5.0)
            except Exception:
                pass
            try:
                closed = self.bus.request("recorder", "close", {"expected": {}, "wait_s": 1.0,
                                                                "extra": {"aborted": True}}, timeout=10.0)
            except Exception:
                return
            if not self._started:  # refused before its first step (e.g. the e-stop): the file holds no trial
                self._discard(closed.get("path", self.recording))

    def _discard(self, recorded: str) -> None:
        """Remove the recording of a trial that never started, where this process sees it (a
        recorder elsewhere keeps its file, finished and marked aborted)."""
        for path in (Path(recorded), *([Path(self.out_dir) / Path(recorded).name] if self.out_dir else [])):
            try:
                path.unlink()
                return
            except OSError:
                continue


def trial_metadata(spec: TrialSpec, trial_id: str, t0_ns: int) -> dict:
    """The ``of2.trial`` metadata of a trial."""
    info = controllers.describe(spec.controller)
    return {"spec": spec.to_dict(), "trial_id": trial_id, recording.TRIAL_SOFTWARE: software_versions(),
            # every parameter of the controller, defaults filled in (for OF²: k2, kd, k1)
            "gains": controllers.validate_params(controllers.load(spec.controller), spec.controller_params()),
            "controller": {"name": spec.controller, "target": info.target, "distribution": info.distribution,
                           "reads_velocity": info.reads_velocity, "needs_model": info.needs_model,
                           "commands": info.commands},
            "trajectory": spec.trajectory_spec(), "t0_ns": t0_ns,
            # the scene facts the metrics need (the cube's resting height…), so the file alone suffices
            recording.TRIAL_SCENE: view_scene(spec).to_dict(),
            "readings": {"q0": "paper's [0,0,3.14,0.872,0,0] read as [0,0,3.05,0.872,0,0,0] (e0 limit ±3.054)",
                         "speed": "omega of q_d,e1 = 0.872 + (pi/6) sin(omega t)"}}


# What a Session starts when no services are running (its first line names them)
LOCAL_LABEL = "sim, controller and recorder"


def plan_trial(spec: TrialSpec, record_name: str | None = None) -> TrialPlan:
    """The plan of a controlled trial (tracking, pick-and-place, disturbance)."""
    trial_id = new_trial_id(spec.name())
    t0_ns = time.time_ns()
    return TrialPlan(
        trial_id=trial_id, record_name=record_name or f"{trial_id}.mcap", t0_ns=t0_ns,
        metadata=trial_metadata(spec, trial_id, t0_ns), model_mjcf=view_model(spec),
        sim_reset={"q0": list(spec.q0), "config": sim_config(spec)},
        sim_start={"duration": spec.duration, "timing": spec.timing, "command_timeout": spec.command_timeout,
                   "health_limit": spec.health_limit, "interface": interface_params(spec),
                   **({"scenario": spec.scenario} if spec.scenario is not None else {})},
        controller=controller_configure(spec, trial_id))


def controller_configure(spec: TrialSpec, trial_id: str) -> dict:
    """The controller's ``configure`` params for a spec (the services' and the in-process engine's)."""
    return {"controller": spec.controller, "trial_id": trial_id, "trajectory": spec.trajectory_spec(),
            "gains": spec.controller_params(), "pid_mode": spec.pid_mode, "dt": control_dt(spec),
            # a model-based law gets the nominal model through the contract, never the sim's own
            **({"model": nominal_model_mjcf()} if controllers.load(spec.controller).NEEDS_MODEL else {})}


def run_trial(spec: TrialSpec, bus: Bus, *, progress: Callable[[float, float], None] | None = None,
              record_name: str | None = None, out_dir: Path | None = None,
              service_check: Callable[[], None] | None = None, start_extra: dict | None = None) -> TrialResult:
    """Run one trial on services reachable through ``bus``; its metrics from the recording.

    ``progress(t_sim, duration)`` is called as the sim advances.
    ``service_check`` may raise to abort (e.g. a local process died).
    ``start_extra`` goes into the robot's start request (the Baxter bridge's
    ``command_mode`` / ``confirm_torque``: of2tools/deploy/ros_local.py).
    Raises ServiceUnavailable when a service is missing.
    """
    plan = plan_trial(spec, record_name)
    if start_extra:
        plan = dataclasses.replace(plan, sim_start={**plan.sim_start, **start_extra})
    with TrialLifecycle(bus, plan, progress=progress, service_check=service_check, out_dir=out_dir) as life:
        out = life.run()
    data = recording.read_trial(out.path)
    return TrialResult(spec=spec, trial_id=plan.trial_id, path=out.path, metrics=analysis.tracking_metrics(data),
                       sim_summary=out.summary, recorder=out.closed, wall_s=out.wall_s, problems=out.problems())


def find_problems(summary: dict, closed: dict, expected: dict, *, controller: dict | None = None,
                  faults: list[str] | None = None) -> list[str]:
    """Everything that makes a trial's data incomplete or suspect.

    ``summary`` is the sim's trial summary, ``closed`` the recorder's answer to close,
    ``expected`` the message counts the publishers reported, ``controller`` the
    controller's answer to stop, ``faults`` what the orchestrator saw (services lost).
    """
    problems = [f"fault: {f}" for f in faults or ()]
    for suffix, st in closed["channels"].items():
        if st["gaps"]:
            problems.append(f"{suffix}: {st['gaps']} message(s) missing (sequence gaps)")
        if st["duplicates"]:
            problems.append(f"{suffix}: {st['duplicates']} duplicate or out-of-order message(s)")
        want = expected.get(suffix)
        if want is not None and st["count"] < want:
            problems.append(f"{suffix}: recorded {st['count']} of {want} published messages")
    for where, rej in (("sim", summary.get("rejected", {})), ("recorder", closed.get("rejected", {})),
                       ("controller", (controller or {}).get("rejected", {}))):
        for key, n in rej.items():
            if n:
                problems.append(f"{where} rejected {n} message(s) on {key}")
    if summary.get("estop"):
        problems.append("sim: emergency stop engaged during the trial (the arm held its angles from then on)")
    if summary.get("missed"):
        problems.append(f"sim: {summary['missed']} step(s) without their command"
                        f" (watchdog trips: {summary.get('watchdog_trips', 0)})")
    for fault in summary.get("faults", []):
        problems.append(f"sim fault: {fault}")
    return problems


# How long a trial waits for running services (a router at the default endpoint, or
# --connect) to show their liveliness tokens: on a loaded machine a token query can take
# seconds to be answered (a 1 s probe missed there), and a missing service must still be
# named within seconds.
RUNNING_WAIT_S = 8.0


class Session:
    """The services a CLI command works with: running ones, or its own.

    Which, decided by a condition, never by a timing race: with ``connect`` endpoints or a
    Zenoh config file given, the services there; else, when a router answers at the default
    endpoint (`of2 up`, docker compose), that router's; else (``spawn`` allowed)
    LocalServices starts them for the duration of the ``with`` block. Running services are
    waited for (:data:`RUNNING_WAIT_S`) and the ones missing are named; ``spawn="always"``
    starts our own whatever runs, ``"never"`` refuses to.

    ``announce(text)`` gets one line saying which services the session uses, as soon as
    that is decided (before our own services' slow start). Recordings end up in
    ``out_dir``: a running recorder writes into its own folder, and :meth:`deliver` moves
    each file from there into ``out_dir`` when this machine sees it.
    """

    def __init__(self, bus_config: BusConfig, out_dir: Path, *, spawn: str = "auto", quiet: bool = False,
                 local_factory: Callable[[str, Path], LocalServices] | None = None,
                 start_extra: Callable[[TrialSpec], dict] | None = None, local_label: str = LOCAL_LABEL,
                 announce: Callable[[str], None] | None = None, router: str = DEFAULT_ROUTER_ENDPOINT):
        vocab.SPAWN.check(spawn)
        self.router = router  # where `of2 up` and docker compose put their router
        self.bus_config = bus_config
        self.out_dir = Path(out_dir)
        self.spawn = spawn
        self.local: LocalServices | None = None
        # Another set of local services (the Baxter bridge over ROS: of2tools/deploy/ros_local.py) and what
        # each trial adds to the robot's start request.
        self.local_factory = local_factory or (lambda ns, out: LocalServices(ns, out))
        self.local_label = local_label  # what local_factory starts, for the trial's first line
        self.start_extra = start_extra
        self.announce = announce or (lambda text: None)
        self.bus: Bus | None = None
        self._stack = ExitStack()

    def _running(self) -> tuple[BusConfig, str] | None:
        """The running services' bus and where they are, or None to start our own."""
        cfg = self.bus_config
        if self.spawn == "always":
            return None
        if cfg.connect or cfg.config_file:
            where = ", ".join(cfg.connect) if cfg.connect else f"the endpoints of {cfg.config_file}"
            return cfg, f"the running services at {where}"
        if endpoint_reachable(self.router):
            return (cfg.with_(mode="client", connect=(self.router,)),
                    f"the running services (`of2 up` or docker compose) at the router {self.router}")
        if self.spawn == "never":
            raise ServiceUnavailable(
                f"service(s) not running on namespace {cfg.namespace!r}: {', '.join(wire.SERVICES)} (no router "
                f"answers at {self.router}, and --spawn never forbids starting them); start them "
                "(`of2 up`), pass --connect ENDPOINT, or use --spawn auto")
        return None

    def __enter__(self) -> "Session":
        ns = self.bus_config.namespace
        running = self._running()
        if running is None:
            self.announce(f"services: this trial's own {self.local_label} on loopback "
                          f"(namespace {ns!r}), started now and stopped afterwards")
            self.local = self._stack.enter_context(self.local_factory(ns, self.out_dir))
            cfg = self.local.bus
        else:
            cfg, where = running
            self.announce(f"services: {where}, namespace {ns!r}")
        self.bus = self._stack.enter_context(Bus(cfg))
        if self.local is not None:
            missing = self.bus.wait_alive(wire.SERVICES, timeout=LOCAL_START_TIMEOUT_S)
            if missing:
                tails = "\n".join(f"--- {m}.log ---\n{self.local.log_tail(m)}" for m in sorted(missing))
                self._stack.close()
                raise ServiceUnavailable(f"local service(s) did not come up: {', '.join(sorted(missing))}\n{tails}")
        else:
            missing = self.bus.wait_alive(wire.SERVICES, timeout=RUNNING_WAIT_S)
            if missing:
                self._stack.close()
                raise ServiceUnavailable(
                    f"service(s) not running on namespace {ns!r}: {', '.join(sorted(missing))}; waited "
                    f"{RUNNING_WAIT_S:g} s for their liveliness tokens at {where}. Start them (`of2 up`, "
                    "`of2 serve NAME`, docker compose up), check --namespace, or pass --spawn always to start "
                    "this trial's own.")
        return self

    def check_local(self) -> None:
        if self.local is not None:
            dead = self.local.dead()
            if dead:
                raise ServiceUnavailable("service process(es) exited: " +
                                         ", ".join(f"{n} (code {c})" for n, c in dead.items()))

    def deliver(self, path: Path, *, overwrite: bool = False) -> Path:
        """Move a finished recording into ``out_dir`` (the folder the command was asked to
        write to) when a running recorder wrote it elsewhere; its path there.

        A recorder in a container writes to its own folder; when that folder is mounted here
        as ``out_dir`` the file is there already. A file of that name in ``out_dir`` is
        replaced only with ``overwrite``; else the recording stays where the recorder wrote
        it, and that is said.

        Raises:
            TrialFailed: the file could not be moved (its path says where it is).
        """
        path = Path(path)
        target = self.out_dir / path.name
        if path.resolve().parent == self.out_dir.resolve():
            return path
        if target.exists() and not overwrite:
            raise TrialFailed(f"{target} exists already; the recording stays where the recorder wrote it: {path}")
        try:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            return Path(shutil.move(str(path), str(target)))
        except OSError as exc:
            raise TrialFailed(f"cannot move the recording {path} into {self.out_dir}: {exc.strerror or exc}; "
                              "it stays where the recorder wrote it") from None

    def run(self, spec: TrialSpec, **kw) -> TrialResult:
        if self.start_extra is not None:
            kw.setdefault("start_extra", self.start_extra(spec))
        res = run_trial(spec, self.bus, out_dir=self.out_dir, service_check=self.check_local, **kw)
        return dataclasses.replace(res, path=self.deliver(res.path))

    def __exit__(self, *exc: object) -> None:
        self._stack.close()

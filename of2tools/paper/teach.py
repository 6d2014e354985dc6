"""Experiment 3's demonstration: record it, and turn it into replayable trials.

``run_teach`` puts the sim in zero-G teaching mode (torque mode with no controller torque:
the firmware's gravity compensation only) with the pick object on the table, and lets the
simulated operator of :mod:`services.sim.operator` guide the hand through a pick and place.
No controller takes part: the sim publishes its states as usual without waiting for
commands, and the recorder records them (with the contact stream and the grasp/release
events) to one MCAP file — the demonstration.

``load_demo`` reads such a file back and ``pick_place_specs`` makes the replay trials: the
demonstrated joint positions (1 kHz, downsampled to :data:`of2tools.paper.experiments.DEMO_RATE_HZ`)
become a :class:`services.controller.trajectories.SampledTrajectory`, the demonstration's
grasp and release times become the sim's grasp schedule, and each replay gets its own
encoder-noise seed, so replays are distinct and each is reproducible.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from of2 import recording, robot, vocab


from of2.bus import Bus
from of2.errors import RecordingError
from of2tools.run.trial import TrialLifecycle, TrialPlan, TrialResult, TrialSpec, new_trial_id, software_versions
from services.sim.model import build_mjcf, scene
from services.sim.scenario import GraspEvent, ScenarioSpec

from of2tools.paper import experiments

TEACH_KIND = "teach"


@dataclass(frozen=True)
class TeachSpec:
    """One demonstration.

    Attributes:
        duration: the longest it may last (s); it ends when the operator lets go.
        q0: rest pose the operator starts from (rad, (7,)).
        actuator: ``sea`` or ``rigid``.
        seed: the sim's seed (encoder noise is off in teaching).
        scenario: the teaching scenario (ScenarioSpec as a map; default: experiments.teach_scenario()).
        label: file-name prefix.
    """

    duration: float = experiments.FULL.teach_max_duration
    q0: tuple[float, ...] = experiments.TEACH_REST_POSE
    actuator: str = "sea"
    seed: int = 0
    scenario: dict = field(default_factory=lambda: experiments.teach_scenario().to_dict())
    label: str = "teach-demo"

    def __post_init__(self) -> None:
        if not 0.01 <= self.duration <= 600.0:
            raise ValueError(f"teach duration must be in [0.01, 600] s, got {self.duration!r}")
        vocab.ACTUATOR.check(self.actuator, "TeachSpec")
        sc = ScenarioSpec.from_dict(self.scenario)  # validates
        if not sc.teach or sc.operator is None:
            raise ValueError("a demonstration needs a teaching scenario with an operator")
        q0 = np.asarray(self.q0, dtype=float)
        if q0.shape != (7,) or np.any(q0 < robot.POSITION_LOWER) or np.any(q0 > robot.POSITION_UPPER):
            raise ValueError(f"q0 {self.q0} must be 7 angles within the joint limits")

    def to_dict(self) -> dict:
        return {"kind": TEACH_KIND, "controller": "none", **dataclasses.asdict(self), "q0": list(self.q0)}


def run_teach(spec: TeachSpec, bus: Bus, *, record_name: str | None = None, out_dir: Path | None = None,
              progress: Callable[[float, float], None] | None = None,
              service_check: Callable[[], None] | None = None, overwrite: bool = False) -> TrialResult:
    """Record one demonstration on the services reachable through ``bus``.

    The trial lifecycle (:class:`of2tools.run.trial.TrialLifecycle`) without a controller: open
    the recording, reset the sim with the pick object, start it in teaching mode, follow it,
    close the recording once every published state and contact message has reached it.

    Raises:
        ServiceUnavailable: the sim or the recorder is not running.
        TrialFailed: the recording is not visible from here.
    """
    trial_id = new_trial_id(spec.label)
    t0_ns = time.time_ns()
    meta = {"spec": spec.to_dict(), "trial_id": trial_id, recording.TRIAL_SOFTWARE: software_versions(), "t0_ns": t0_ns,
            "scenario": spec.scenario, recording.TRIAL_SCENE: scene(table=True, pick_object=True).to_dict(),
            "readings": {"teaching": "zero-G teaching: torque mode, no controller torque, the robot's gravity "
                                     "compensation only; a simulated operator pushes the hand"}}
    plan = TrialPlan(trial_id=trial_id, record_name=record_name or f"{trial_id}.mcap", t0_ns=t0_ns, metadata=meta,
                     model_mjcf=build_mjcf("rigid", table=True, pick_object=True),
                     sim_reset={"q0": list(spec.q0), "config": {"actuator": spec.actuator, "payload_kg": 0.0,
                                                                "seed": int(spec.seed), "pick_object": True}},
                     sim_start={"duration": spec.duration, "timing": "lockstep", "scenario": spec.scenario},
                     controller=None, overwrite=overwrite)
    with TrialLifecycle(bus, plan, progress=progress, service_check=service_check, out_dir=out_dir) as life:
        out = life.run()
    summary, problems = out.summary, out.problems()
    if not summary.get("scenario", {}).get("operator_done"):
        problems.append(f"the operator did not finish the demonstration within {spec.duration:g} s")
    return TrialResult(spec=spec, trial_id=trial_id, path=out.path, metrics={}, sim_summary=summary,
                       recorder=out.closed, wall_s=out.wall_s, problems=problems)


@dataclass(frozen=True)
class Demo:
    """A demonstration read back from its recording.

    Attributes:
        path: the MCAP file.
        trial_id: its trial id.
        t: state times (s, (N,)), from 0 at the first state.
        q: recorded joint positions (rad, (N, 7)).
        grasp_t, release_t: sim times of the operator's grasp and release (s), None if absent.
        place_target: the place spot (m, (x, y)), None if not recorded.
        actuator: the actuator model it was recorded with.
    """

    path: Path
    trial_id: str
    t: np.ndarray
    q: np.ndarray
    grasp_t: float | None
    release_t: float | None
    place_target: tuple[float, float] | None
    actuator: str

    @property
    def duration(self) -> float:
        """Length of the demonstration (s): last state time plus one step."""
        dt = float(np.median(np.diff(self.t))) if len(self.t) > 1 else 0.001
        return float(self.t[-1] - self.t[0]) + dt

    def trajectory_spec(self, rate_hz: float = experiments.DEMO_RATE_HZ) -> dict:
        """The demonstrated joint path downsampled to ``rate_hz`` (plus the last sample),
        as a ``sampled`` trajectory spec (monotone cubic Hermite between the samples).

        Before decimation the 1 kHz positions pass a centred moving average one output
        period long (anti-aliasing; it also averages the encoder quantisation out of the
        knots, which would otherwise put steps of ≈1 rad/s² into q̈_d). The first and last
        samples are kept exact, so a replay starts and ends where the demonstration did.
        """
        if not 0.1 <= rate_hz <= 1000.0:
            raise ValueError(f"rate_hz must be in [0.1, 1000], got {rate_hz!r}")
        dt = float(np.median(np.diff(self.t))) if len(self.t) > 1 else 0.001
        stride = max(1, int(round(1.0 / (rate_hz * dt))))
        idx = np.arange(0, len(self.t), stride)
        if idx[-1] != len(self.t) - 1:
            idx = np.append(idx, len(self.t) - 1)
        if len(idx) < 2:
            raise RecordingError(f"{self.path}: the demonstration is too short to replay ({len(self.t)} states)")
        q = smooth(self.q, stride)[idx]
        q[0], q[-1] = self.q[0], self.q[-1]
        q = np.clip(q, robot.POSITION_LOWER, robot.POSITION_UPPER)
        return {"kind": "sampled", "times": (self.t[idx] - self.t[0]).tolist(), "positions": q.tolist()}


def smooth(q: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average of (N, 7) samples over ``window`` samples, edges held."""
    if window <= 1:
        return np.array(q, dtype=float)
    pad = np.pad(np.asarray(q, dtype=float), ((window // 2, window - 1 - window // 2), (0, 0)), mode="edge")
    c = np.cumsum(np.vstack([np.zeros((1, pad.shape[1])), pad]), axis=0)
    return (c[window:] - c[:-window]) / window


def load_demo(path: str | Path) -> Demo:
    """Read a demonstration written by :func:`run_teach`.

    Raises:
        RecordingError: not an of2 recording, or not a demonstration.
    """
    data = recording.read_trial(path)
    spec = data.trial.get("spec", {})
    if not isinstance(spec, dict) or spec.get("kind") != TEACH_KIND:
        raise RecordingError(f"{path}: not a teaching demonstration (kind {spec.get('kind') if isinstance(spec, dict) else None!r}); "
                             "record one with `of2 teach --out FILE`")
    return _demo(data, Path(path), str(data.trial.get("trial_id", "")),
                 spec.get("scenario") or data.trial.get("scenario") or {}, str(spec.get("actuator", "sea")))


def demo_from_data(data: recording.TrialData, trial_id: str, spec: TeachSpec) -> Demo:
    """A demonstration from the arrays and events of a teaching run that was not read from a
    file (the in-process engine's :func:`of2tools.run.inprocess.run_teach_inprocess`)."""
    return _demo(data, Path(data.path), trial_id, spec.scenario, spec.actuator)


def _demo(data: recording.TrialData, path: Path, trial_id: str, scenario: dict, actuator: str) -> Demo:
    grasp_t = release_t = None
    for ev in data.events:
        if ev.get("code") == "grasp" and grasp_t is None:
            grasp_t = float(ev["t"])
        elif ev.get("code") == "release" and grasp_t is not None and release_t is None:
            release_t = float(ev["t"])
    sc = ScenarioSpec.from_dict(scenario)
    return Demo(path=path, trial_id=trial_id, t=data.t - data.t[0], q=data.q, grasp_t=grasp_t, release_t=release_t,
                place_target=sc.place_target, actuator=actuator)


def pick_place_specs(demo: Demo, controller: str, replays: int, *, tail: float = experiments.FULL.replay_tail,
                     rate_hz: float = experiments.DEMO_RATE_HZ, noise: float = experiments.REPLAY_ENCODER_NOISE,
                     seed_base: int = experiments.REPLAY_SEED_BASE, actuator: str | None = None) -> list[TrialSpec]:
    """The replay trials of one demonstration for one controller.

    Replay i (0-based) has encoder-noise seed ``seed_base + i``: the same i gives the same
    recording, different i give distinct ones. The sim grasps and releases at the
    demonstration's times; the trial lasts the demonstration plus ``tail`` seconds.
    """
    if not 1 <= replays <= 1000:
        raise ValueError(f"replays must be in [1, 1000], got {replays!r}")
    grasps = []
    if demo.grasp_t is not None:
        grasps.append(GraspEvent(demo.grasp_t, "grasp"))
    if demo.release_t is not None:
        grasps.append(GraspEvent(demo.release_t, "release"))
    scenario = ScenarioSpec(contacts=True, grasps=tuple(grasps), place_target=demo.place_target).to_dict()
    traj = demo.trajectory_spec(rate_hz)
    q0 = tuple(float(v) for v in traj["positions"][0])
    return [TrialSpec(kind="pick_place", controller=controller, duration=round(demo.duration + tail, 6),
                      actuator=actuator or demo.actuator, seed=seed_base + i, encoder_noise_std=noise, q0=q0,
                      trajectory=traj, pick_object=True, scenario=scenario, label=f"pickplace-{controller}-r{i:02d}")
            for i in range(replays)]

"""The paper's experiments as data: conditions, durations, the operator, the push.

Everything a reader needs to know about *how* we ran the experiments is here, and goes
into each recording's metadata through the TrialSpec. The paper's own numbers
(Section III, Table I and the pick-and-place averages) are here too, labelled as the
paper's; nothing measured is typed in anywhere.

Joint order [s0, s1, e0, e1, w0, w1, w2]; rad, s, N, N·m, m (torso frame).
"""

from __future__ import annotations

import dataclasses

import math
from dataclasses import dataclass

import numpy as np

from of2 import robot, vocab
from of2tools.run.trial import TrialSpec
from services.sim import model
from services.sim import priors as sim_priors
from services.sim.operator import OperatorSpec, Waypoint
from services.sim.scenario import Push, ScenarioSpec

# --- the paper's values (Table I; Section III, experiment 3) ---------------------------------
# (ω rad/s, payload kg) → Eq. (33) total 2-norm error (rad) and Eq. (34) total |avg τ| (N·m)
PAPER_TABLE_I = {
    (1.0, 0.0): {"error_norm": {"pid": 38.1, "of2": 29.1}, "torque": {"pid": 29.3, "of2": 5.5}},
    (2.0, 0.0): {"error_norm": {"pid": 84.9, "of2": 35.2}, "torque": {"pid": 30.4, "of2": 7.6}},
    (1.0, 1.0): {"error_norm": {"pid": 39.2, "of2": 46.7}, "torque": {"pid": 41.6, "of2": 13.8}},
    (2.0, 1.0): {"error_norm": {"pid": 87.7, "of2": 58.2}, "torque": {"pid": 40.9, "of2": 15.4}},
}
PAPER_PICK_PLACE_TORQUE = {"of2": 3.3, "pid": 33.6}  # N·m, Eq. (34) averaged over ten replays
TABLE_I_CONDITIONS = tuple(PAPER_TABLE_I)  # (ω, payload) in the paper's row order

# --- experiment 3: the teaching scene ----------------------------------------------------------
# Rest pose of the demonstration: the gripper pointing down at (0.55, −0.55, 0.10) m, beside and
# above the table; found with a damped least-squares IK on the project's MJCF
# (tests/test_experiments.py checks it).
TEACH_REST_POSE = (0.2498, -0.9376, -0.0052, 1.8331, 0.0049, 0.6753, 0.2369)
PICK_SPOT = tuple(model.PICK_OBJECT_POS[:2])  # where the object starts (m)
PLACE_SPOT = (0.62, -0.10)  # where the operator puts it (m), 25 cm from the pick spot
OBJECT_TOP_Z = model.TABLE_TOP_Z + 2 * model.PICK_OBJECT_HALF_SIZE  # top face of the resting cube (m)
OBJECT_REST_Z = model.PICK_OBJECT_POS[2]  # centre of the resting cube (m)
GRASP_CLEARANCE = 0.010  # m: gripper frame above the cube's top when grasping (its tip box is 5 mm)
PLACE_DROP = 0.002  # m: the cube's bottom above the table when released
CARRY_HEIGHT = 0.12  # m above the cube's top
APPROACH_HEIGHT = 0.03  # m above the grasp/place height, where the operator slows down
SLOW_SPEED = 0.03  # m/s for the last few centimetres

# --- replays -----------------------------------------------------------------------------------
DEMO_RATE_HZ = 50.0  # the demonstration's 1 kHz positions are downsampled to this for replay
REPLAY_ENCODER_NOISE = 1e-4  # rad σ of encoder noise in replays, seeded per replay (assumption)
REPLAY_SEED_BASE = 100

# --- experiment 4: the push --------------------------------------------------------------------
DISTURBANCE_TARGET_S0 = -math.pi / 6
DEFAULT_PUSH_FORCE = 30.0  # N, a firm human push
DEFAULT_PUSH_BODY = "right_upper_forearm"
DEFAULT_PUSH_DURATION = 0.2  # s
DEFAULT_PUSH_TIME = 3.0  # s
# (the return tolerance of the disturbance metrics is of2.analysis.RETURN_TOLERANCE)

# --- sensitivity to the robot model --------------------------------------------------------------
# name → (actuator, PID mode, speed ratio, run OF² too). OF² does not depend on the PID's
# position-mode settings, so settings that only change those reuse the SEA OF² trials.
SENSITIVITY_SETTINGS = {
    "rigid actuators, PID r=0.3": ("rigid", "position", 0.3, True),
    "series-elastic (default), PID r=0.3": ("sea", "position", 0.3, True),
    "series-elastic, PID r=1.0": ("sea", "position", 1.0, False),
    "series-elastic, PID raw position mode": ("sea", "raw", 1.0, False),
}
SENSITIVITY_OF2_FROM = "series-elastic (default), PID r=0.3"
# Table I with one prior or documented setting moved (TrialSpec overrides) and the
# controllers it concerns; run at the sensitivity duration beside the default setting above.
WRIST_SWEEP = (vocab.WRIST_STIFFNESS.default / sim_priors.WRIST_RANGE_FACTOR, vocab.WRIST_STIFFNESS.default,
               vocab.WRIST_STIFFNESS.default * sim_priors.WRIST_RANGE_FACTOR)  # N·m/rad: nominal, ×/÷ the prior range factor
SENSITIVITY_VARIANTS: dict[str, tuple[dict, tuple[str, ...]]] = {
    f"wrist springs {WRIST_SWEEP[0]:.0f} N·m/rad": ({"wrist_stiffness": WRIST_SWEEP[0]}, ("of2", "pid")),
    f"wrist springs {WRIST_SWEEP[2]:.0f} N·m/rad": ({"wrist_stiffness": WRIST_SWEEP[2]}, ("of2", "pid")),
    "baxter-sdk interface (100 Hz, 4.6 ms + jitter)": ({"interface": "baxter-sdk"}, ("of2", "pid")),
    f"PID derivative from encoder differences ({vocab.VELOCITY_FILTER.default:g} Hz)": ({"pid_velocity": "encoder"}, ("pid",)),
}


@dataclass(frozen=True)
class Plan:
    """How long each part of ``of2 paper`` runs (simulated seconds) and how often.

    Attributes:
        name: ``full``, ``quick`` or ``smoke``.
        table_duration: each Table I trial.
        sensitivity_duration: each sensitivity trial (every setting, OF² and PID alike).
        replays: pick-and-place replays per controller.
        replay_tail: extra hold time after the demonstration ends (s).
        teach_max_duration: the demonstration ends when the operator lets go, at most this.
        disturbance_duration: each disturbance trial.
        move_start, move_duration: the s0 step (StepTo) of experiment 4.
        push_time, push_duration, push_force: the push.
    """

    name: str
    table_duration: float = 20.0
    sensitivity_duration: float = 10.0
    replays: int = 10
    replay_tail: float = 1.0
    teach_max_duration: float = 40.0
    disturbance_duration: float = 8.0
    move_start: float = 0.5
    move_duration: float = 1.5
    push_time: float = DEFAULT_PUSH_TIME
    push_duration: float = DEFAULT_PUSH_DURATION
    push_force: float = DEFAULT_PUSH_FORCE

    def __post_init__(self) -> None:
        if self.replays < 1:
            raise ValueError("replays must be at least 1")
        if not self.move_start + self.move_duration <= self.push_time < self.disturbance_duration:
            raise ValueError("the push must come after the s0 move and before the disturbance trial ends")


FULL = Plan("full")
QUICK = Plan("quick", table_duration=4.0, sensitivity_duration=1.0, replays=2, disturbance_duration=5.0)
SMOKE = Plan("smoke", table_duration=0.5, sensitivity_duration=0.3, replays=2, replay_tail=0.1,
             teach_max_duration=0.5, disturbance_duration=0.8, move_start=0.0, move_duration=0.2,
             push_time=0.3, push_duration=0.1)
PLANS = {p.name: p for p in (FULL, QUICK, SMOKE)}


# --- builders --------------------------------------------------------------------------------
def tracking_spec(controller: str, omega: float, payload: float, duration: float, *, actuator: str = "sea",
                  pid_mode: str = "position", speed_ratio: float = robot.DEFAULT_SPEED_RATIO) -> TrialSpec:
    """One trial of experiments 1–2 (the elbow sine)."""
    return TrialSpec(kind="tracking", controller=controller, omega=omega, payload_kg=payload, duration=duration,
                     actuator=actuator, pid_mode=pid_mode, speed_ratio=speed_ratio)


def table_i_specs(duration: float) -> list[TrialSpec]:
    """Experiments 1 and 2: four conditions × {PID, OF²}, SEA, PID at the default speed ratio."""
    return [tracking_spec(c, w, m, duration) for (w, m) in TABLE_I_CONDITIONS for c in ("pid", "of2")]


def variant_specs(duration: float) -> list[tuple[str, TrialSpec]]:
    """(variant name, spec) for Table I under each SENSITIVITY_VARIANTS entry."""
    out = []
    for name, (over, controllers) in SENSITIVITY_VARIANTS.items():
        for (w, m) in TABLE_I_CONDITIONS:
            for c in ("pid", "of2"):
                if c in controllers:
                    out.append((name, dataclasses.replace(tracking_spec(c, w, m, duration), **over)))
    return out


def baseline_specs(controller: str, plan: Plan) -> list[TrialSpec]:
    """Table I (four conditions, SEA) for one further controller of the "more baselines" section."""
    return [tracking_spec(controller, w, m, plan.table_duration) for (w, m) in TABLE_I_CONDITIONS]


def sensitivity_specs(duration: float) -> list[tuple[str, TrialSpec]]:
    """(setting name, spec) for Table I under each robot-model setting of SENSITIVITY_SETTINGS."""
    out = []
    for name, (actuator, mode, ratio, with_of2) in SENSITIVITY_SETTINGS.items():
        for (w, m) in TABLE_I_CONDITIONS:
            out.append((name, tracking_spec("pid", w, m, duration, actuator=actuator, pid_mode=mode,
                                            speed_ratio=ratio)))
            if with_of2:
                out.append((name, tracking_spec("of2", w, m, duration, actuator=actuator)))
    return out


def default_operator(rest_gripper: tuple[float, float, float] | None = None) -> OperatorSpec:
    """The demonstrator's plan: above the cube, slowly down, grasp, lift, carry, slowly
    down, release, withdraw (see services/sim/operator.py for the spring-damper)."""
    ox, oy = PICK_SPOT
    px, py = PLACE_SPOT
    grasp_z = OBJECT_TOP_Z + GRASP_CLEARANCE
    place_z = grasp_z + PLACE_DROP
    carry = OBJECT_TOP_Z + CARRY_HEIGHT
    wps = (
        Waypoint((ox, oy, carry - 0.02)),
        Waypoint((ox, oy, grasp_z + APPROACH_HEIGHT)),
        Waypoint((ox, oy, grasp_z), action="grasp", dwell=0.4, speed=SLOW_SPEED),
        Waypoint((ox, oy, carry)),
        Waypoint((px, py, carry)),
        Waypoint((px, py, place_z + APPROACH_HEIGHT)),
        Waypoint((px, py, place_z), action="release", dwell=0.4, speed=SLOW_SPEED),
        Waypoint((px, py, carry)),
    )
    return OperatorSpec(waypoints=wps)


def teach_scenario(operator: OperatorSpec | None = None) -> ScenarioSpec:
    """Zero-G teaching with the simulated operator, contacts recorded."""
    return ScenarioSpec(contacts=True, teach=True, operator=operator or default_operator(), place_target=PLACE_SPOT)


def disturbance_spec(controller: str, plan: Plan, *, force: float | None = None, body: str = DEFAULT_PUSH_BODY,
                     push_time: float | None = None, push_duration: float | None = None,
                     force_xyz: tuple[float, float, float] | None = None, point: tuple[float, float, float] | None = None,
                     duration: float | None = None, actuator: str = "sea") -> TrialSpec:
    """Experiment 4: s0 to −π/6 (StepTo from the paper's start pose), then a push.

    By default the push is ``plan.push_force`` N, horizontal, along the tangent of s0's
    rotation at ``body``'s centre of mass (so it turns s0 positive, away from −π/6);
    ``force_xyz`` gives an explicit world-frame force instead.
    """
    q0 = np.array(robot.PAPER_Q0)
    goal = q0.copy()
    goal[0] = DISTURBANCE_TARGET_S0
    traj = {"kind": "step_to", "q_start": q0.tolist(), "q_goal": goal.tolist(), "duration": plan.move_duration,
            "start_time": plan.move_start}
    push = Push(t=plan.push_time if push_time is None else push_time,
                duration=plan.push_duration if push_duration is None else push_duration, body=body,
                force=force_xyz, magnitude=plan.push_force if force is None else force, point=point)
    return TrialSpec(kind="disturbance", controller=controller, duration=duration or plan.disturbance_duration,
                     actuator=actuator, trajectory=traj, label=f"disturbance-{controller}",
                     scenario=ScenarioSpec(contacts=True, pushes=(push,)).to_dict())

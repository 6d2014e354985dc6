"""What happens to the arm during a trial besides the controller: the sim-side schedule.

A trial's ``scenario`` (a map in the sim's ``start`` request, see :class:`ScenarioSpec`)
asks the sim for any of:

* ``pushes`` — external forces on an arm link for a while (experiment 4's push);
* ``grasps`` — grasp and release the pick object at given times (experiment 3's
  replays, at the demonstration's grasp/release times). A grasp succeeds only when the
  gripper is within ``grasp_reach`` of the object's centre, as a real gripper closing on
  a 5 cm cube needs it roughly in place; a miss is reported, not faked;
* ``teach`` with an ``operator`` — zero-G teaching mode: no controller, the firmware adds
  gravity compensation only, and a simulated person (:mod:`services.sim.operator`) pushes
  the hand through a pick-and-place (experiment 3's demonstration). The sim then runs
  without waiting for commands and ends when the operator lets go;
* ``contacts`` — publish a ContactState (``baxter/right/contacts``) beside every
  JointState: normal contact forces per pair class, the grasp flag, gripper and object
  positions and the scenario's external force, so the recording holds them.

Every push and grasp event also goes on ``events`` with its parameters and sim time.
:class:`ScenarioSpec` is pure data; :class:`Scenario` acts on a
:class:`services.sim.physics.BaxterSim` through its public methods only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from .operator import Operator, OperatorSpec

if TYPE_CHECKING:  # the spec stays importable without MuJoCo
    from .physics import BaxterSim

GRIPPER_BODY = "right_gripper"
# Two bodies welded to the gripper: a torque on the hand is applied as a couple on them.
COUPLE_BODIES = ("right_hand", "payload")
COUPLE_ARM = 0.05  # m, half-distance between the couple's two forces
DEFAULT_GRASP_REACH = 0.045  # m, gripper frame to object centre (the cube's half size is 0.025 m)
PUSH_BODIES = ("right_upper_shoulder", "right_lower_shoulder", "right_upper_elbow", "right_lower_elbow",
               "right_upper_forearm", "right_lower_forearm", "right_wrist", "right_hand")

EventFn = Callable[[str, str, str, float, dict], None]  # level, text, code, t, data


def _num(name: str, v: Any, lo: float, hi: float) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
        raise ValueError(f"scenario {name} must be a number in [{lo:g}, {hi:g}], got {v!r}")
    return float(v)


def _vec(name: str, v: Any, n: int = 3, bound: float = 1e3) -> tuple[float, ...]:
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise ValueError(f"scenario {name} must be {n} numbers, got {v!r}")
    return tuple(_num(name, x, -bound, bound) for x in v)


def _only(where: str, d: Any, keys: set[str]) -> dict:
    if not isinstance(d, dict):
        raise ValueError(f"{where} must be a map, got {d!r}")
    unknown = set(d) - keys
    if unknown:
        raise ValueError(f"unknown {where} key(s): {', '.join(sorted(unknown))}; known: {', '.join(sorted(keys))}")
    return d


@dataclass(frozen=True)
class Push:
    """An external force on one arm link for a while.

    Attributes:
        t: start (s of sim time).
        duration: how long it lasts (s).
        body: the link pushed (one of :data:`PUSH_BODIES`).
        force: force (N, world frame); when None, ``magnitude`` N horizontally along the
            tangent of s0's rotation at the push point (positive: turning s0 positive).
        magnitude: used when ``force`` is None (N; sign picks the direction).
        point: application point in the link's frame (m); None = the link's centre of mass.
    """

    t: float
    duration: float
    body: str = "right_upper_forearm"
    force: tuple[float, float, float] | None = None
    magnitude: float = 30.0
    point: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "t", _num("push t", self.t, 0.0, 3600.0))
        object.__setattr__(self, "duration", _num("push duration", self.duration, 1e-3, 60.0))
        if self.body not in PUSH_BODIES:
            raise ValueError(f"push body must be one of {PUSH_BODIES}, not {self.body!r}")
        if self.force is not None:
            object.__setattr__(self, "force", _vec("push force", list(self.force), bound=500.0))
        object.__setattr__(self, "magnitude", _num("push magnitude", self.magnitude, -500.0, 500.0))
        if self.point is not None:
            object.__setattr__(self, "point", _vec("push point", list(self.point), bound=1.0))

    def to_dict(self) -> dict:
        return {"t": self.t, "duration": self.duration, "body": self.body,
                "force": None if self.force is None else list(self.force), "magnitude": self.magnitude,
                "point": None if self.point is None else list(self.point)}

    @classmethod
    def from_dict(cls, d: Any) -> "Push":
        d = _only("push", d, {"t", "duration", "body", "force", "magnitude", "point"})
        if "t" not in d or "duration" not in d:
            raise ValueError("a push needs t and duration")
        return cls(**d)


@dataclass(frozen=True)
class GraspEvent:
    """Grasp (``action="grasp"``) or release the pick object at sim time ``t`` (s)."""

    t: float
    action: str

    def __post_init__(self) -> None:
        object.__setattr__(self, "t", _num("grasp t", self.t, 0.0, 3600.0))
        if self.action not in ("grasp", "release"):
            raise ValueError(f"grasp action must be grasp or release, not {self.action!r}")

    def to_dict(self) -> dict:
        return {"t": self.t, "action": self.action}

    @classmethod
    def from_dict(cls, d: Any) -> "GraspEvent":
        d = _only("grasp event", d, {"t", "action"})
        if "t" not in d or "action" not in d:
            raise ValueError("a grasp event needs t and action")
        return cls(**d)


@dataclass(frozen=True)
class ScenarioSpec:
    """The sim-side schedule of one trial.

    Attributes:
        contacts: publish a ContactState every step.
        pushes: external pushes, any order.
        grasps: grasp/release times, any order.
        teach: zero-G teaching mode (no controller; the sim does not wait for commands).
        operator: the simulated person guiding the hand (needs ``teach``).
        grasp_reach: a grasp succeeds within this gripper-to-object-centre distance (m).
        place_target: where the object should end up, (x, y) on the table (m); recorded
            in the contact stream's summary for the place-success metric.
    """

    contacts: bool = True
    pushes: tuple[Push, ...] = ()
    grasps: tuple[GraspEvent, ...] = ()
    teach: bool = False
    operator: OperatorSpec | None = None
    grasp_reach: float = DEFAULT_GRASP_REACH
    place_target: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        for name in ("contacts", "teach"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"scenario {name} must be true or false")
        object.__setattr__(self, "pushes", tuple(p if isinstance(p, Push) else Push.from_dict(p) for p in self.pushes))
        object.__setattr__(self, "grasps", tuple(
            g if isinstance(g, GraspEvent) else GraspEvent.from_dict(g) for g in self.grasps))
        if len(self.pushes) > 100 or len(self.grasps) > 100:
            raise ValueError("at most 100 pushes and 100 grasp events per scenario")
        if self.operator is not None and not isinstance(self.operator, OperatorSpec):
            object.__setattr__(self, "operator", OperatorSpec.from_dict(self.operator))
        if self.operator is not None and not self.teach:
            raise ValueError("an operator guides the arm only in teaching mode (teach: true)")
        object.__setattr__(self, "grasp_reach", _num("grasp_reach", self.grasp_reach, 1e-3, 0.5))
        if self.place_target is not None:
            object.__setattr__(self, "place_target", _vec("place_target", list(self.place_target), n=2, bound=5.0))

    def to_dict(self) -> dict:
        return {"contacts": self.contacts, "pushes": [p.to_dict() for p in self.pushes],
                "grasps": [g.to_dict() for g in self.grasps], "teach": self.teach,
                "operator": None if self.operator is None else self.operator.to_dict(),
                "grasp_reach": self.grasp_reach,
                "place_target": None if self.place_target is None else list(self.place_target)}

    @classmethod
    def from_dict(cls, d: Any) -> "ScenarioSpec":
        d = _only("scenario", d, set(cls.__dataclass_fields__))
        d = dict(d)
        d["pushes"] = tuple(d.get("pushes") or ())
        d["grasps"] = tuple(d.get("grasps") or ())
        if d.get("operator") is not None:
            d["operator"] = OperatorSpec.from_dict(d["operator"])
        return cls(**d)


class Scenario:
    """Runs a :class:`ScenarioSpec` on one sim.

    Call :meth:`before_step` once per physics step, before the step (it applies what is
    due at the current sim time), and :meth:`contact_message` for each published state.

    Args:
        spec: the schedule.
        sim: the simulator (its public methods only).
        event: ``event(level, text, code, t, data)`` publishes an events entry.

    Raises:
        ValueError: the schedule needs the pick object and the sim has none.
    """

    def __init__(self, spec: ScenarioSpec, sim: "BaxterSim", event: EventFn):
        self.spec = spec
        self.sim = sim
        self._event = event
        self._has_object = "pick_object" in sim.body_poses()
        if (spec.grasps or spec.operator is not None) and not self._has_object:
            raise ValueError("grasp events and the operator need the pick object: reset with config pick_object=true")
        self._pushes = sorted(spec.pushes, key=lambda p: p.t)
        self._grasps = sorted(spec.grasps, key=lambda g: g.t)
        self._active: list[tuple[Push, np.ndarray]] = []  # pushes under way, with their world force
        self._next_push = 0
        self._next_grasp = 0
        self._operator = Operator(spec.operator) if spec.operator is not None else None
        self._op_force = np.zeros(3)
        self._op_torque = np.zeros(3)
        self.counts = {"pushes": 0, "grasps": 0, "grasp_misses": 0, "releases": 0, "contacts_published": 0}

    @property
    def free_running(self) -> bool:
        """Teaching mode: the sim steps without waiting for (or applying) controller commands."""
        return self.spec.teach

    @property
    def finished(self) -> bool:
        """The operator has completed the demonstration and let go."""
        return self._operator is not None and self._operator.done

    # --- per step ----------------------------------------------------------------
    def before_step(self) -> None:
        """Apply the pushes, grasps and operator wrench due at the sim's current time."""
        t = self.sim.time
        self._update_pushes(t)
        while self._next_grasp < len(self._grasps) and self._grasps[self._next_grasp].t <= t + 1e-9:
            self._grasp_action(self._grasps[self._next_grasp].action, t, scheduled=True)
            self._next_grasp += 1
        if self._operator is not None:
            self._operate(t)

    def _update_pushes(self, t: float) -> None:
        still = []
        for push, f in self._active:
            if t >= push.t + push.duration - 1e-9:
                self.sim.clear_external_force(push.body)
                self._event("info", f"push on {push.body} ended", "push_end", t,
                            {"body": push.body, "force": f.tolist(), "started": push.t})
            else:
                still.append((push, f))
        self._active = still
        while self._next_push < len(self._pushes) and self._pushes[self._next_push].t <= t + 1e-9:
            push = self._pushes[self._next_push]
            self._next_push += 1
            f = np.array(push.force) if push.force is not None else self._tangent_force(push)
            self.sim.apply_external_force(push.body, f, push.point)
            self._active.append((push, f))
            self.counts["pushes"] += 1
            self._event("info", f"push of {np.linalg.norm(f):.1f} N on {push.body} for {push.duration:g} s",
                        "push_start", t, {**push.to_dict(), "force_applied": f.tolist()})

    def _tangent_force(self, push: Push) -> np.ndarray:
        """``magnitude`` N, horizontal, along the tangent of s0's rotation at the push point."""
        poses = self.sim.body_poses()
        origin, quat = poses["right_upper_shoulder"]
        axis = rotation_matrix(quat)[:, 2]
        pos, bq = poses[push.body]
        point = pos + (rotation_matrix(bq) @ np.array(push.point) if push.point is not None else 0.0)
        tangent = np.cross(axis, point - origin)
        tangent[2] = 0.0
        n = float(np.linalg.norm(tangent))
        if n < 1e-6:
            raise ValueError(f"the push point on {push.body} lies on s0's axis: give an explicit force")
        return push.magnitude * tangent / n

    def _grasp_action(self, action: str, t: float, *, scheduled: bool) -> None:
        poses = self.sim.body_poses()
        gripper = poses[GRIPPER_BODY][0]
        obj = poses["pick_object"][0]
        dist = float(np.linalg.norm(obj - gripper))
        data = {"gripper": gripper.tolist(), "object": obj.tolist(), "distance": dist, "scheduled": scheduled}
        if action == "grasp":
            if self.sim.grasping:
                return
            if dist <= self.spec.grasp_reach:
                self.sim.set_grasp(True)
                self.counts["grasps"] += 1
                self._event("info", f"grasped the object ({dist * 100:.1f} cm from the gripper)", "grasp", t, data)
            else:
                self.counts["grasp_misses"] += 1
                self._event("warning", f"grasp missed: the object is {dist * 100:.1f} cm from the gripper "
                                       f"(reach {self.spec.grasp_reach * 100:.1f} cm)", "grasp_missed", t, data)
        else:
            if not self.sim.grasping:
                self._event("info", "release with nothing grasped", "release_empty", t, data)
                return
            self.sim.set_grasp(False)
            self.counts["releases"] += 1
            self._event("info", "released the object", "release", t, data)

    def _operate(self, t: float) -> None:
        poses = self.sim.body_poses()
        pos, quat = poses[GRIPPER_BODY]
        out = self._operator.step(t, pos, rotation_matrix(quat))
        if out.action:
            self._grasp_action(out.action, t, scheduled=False)
        if out.phase == "done" and self._op_force.any():
            self._event("info", "the operator let go of the arm", "operator_done", t, {})
        self._op_force, self._op_torque = out.force, out.torque
        self._apply_operator_wrench(poses)

    def _apply_operator_wrench(self, poses: dict) -> None:
        """Force at the gripper; torque as a couple ±f at ±r on two bodies welded to it."""
        c = poses[GRIPPER_BODY][0]
        self.sim.apply_external_force(GRIPPER_BODY, self._op_force, _local(poses[GRIPPER_BODY], c))
        tau = self._op_torque
        n = float(np.linalg.norm(tau))
        if n < 1e-12:
            f = np.zeros(3)
            r = np.array([COUPLE_ARM, 0.0, 0.0])
        else:
            # r ⊥ τ, |r| = COUPLE_ARM; then 2 r × f = τ for f = (τ × r) / (2 |r|²).
            helper = np.array([1.0, 0.0, 0.0]) if abs(tau[0]) < 0.9 * n else np.array([0.0, 1.0, 0.0])
            r = np.cross(tau, helper)
            r *= COUPLE_ARM / np.linalg.norm(r)
            f = np.cross(tau, r) / (2.0 * COUPLE_ARM**2)
        a, b = COUPLE_BODIES
        self.sim.apply_external_force(a, f, _local(poses[a], c + r))
        self.sim.apply_external_force(b, -f, _local(poses[b], c - r))

    # --- output ---------------------------------------------------------------------
    def external_force(self) -> np.ndarray:
        """Net external force the scenario applies now (N, world, (3,))."""
        total = self._op_force.copy()
        for _push, f in self._active:
            total = total + f
        return total

    def contact_message(self, seq: int, t: float, trial_id: str) -> dict:
        """The ContactState of the current state (schemas/ContactState.json)."""
        c = self.sim.contact_forces()
        poses = self.sim.body_poses()
        msg = {"seq": seq, "t": t, "trial_id": trial_id, "arm_table": c.arm_table, "object_table": c.object_table,
               "arm_object": c.arm_object, "arm_floor": c.arm_floor, "count": c.count,
               "grasping": self.sim.grasping, "gripper_position": poses[GRIPPER_BODY][0].tolist(),
               "external_force": self.external_force().tolist()}
        if self._has_object:
            msg["object_position"] = poses["pick_object"][0].tolist()
        if self._operator is not None:
            msg["external_torque"] = self._op_torque.tolist()
        self.counts["contacts_published"] += 1
        return msg

    def summary(self) -> dict:
        """Counts of what happened (pushes, grasps, misses, releases, contact messages)."""
        out = dict(self.counts)
        if self._operator is not None:
            out["operator_done"] = self._operator.done
        return out


def rotation_matrix(quat_wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = (float(v) for v in quat_wxyz)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _local(pose: tuple[np.ndarray, np.ndarray], point_world: np.ndarray) -> np.ndarray:
    """A world point in the frame of a body at ``pose`` (position, quaternion)."""
    pos, quat = pose
    return rotation_matrix(quat).T @ (np.asarray(point_world) - pos)

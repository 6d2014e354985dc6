"""A simulated human operator who guides Baxter's hand in zero-G teaching mode (pure numpy).

Experiment 3 of the paper starts with a person who puts Baxter in its teaching mode
(gravity compensation only, no controller), grabs the arm and moves the hand to an
object on a table, grasps it, carries it to a second spot and places it. This module
stands in for that person: a hand on the gripper cuff that pulls the gripper along a
sequence of waypoints with a Cartesian spring-damper, force-limited as a person's push is,
and keeps the gripper pointing down with a torque-limited rotational spring-damper (the
wrist grip). It decides *when* to grasp and release (once the gripper has arrived and
slowed down), just as the demonstrator does.

:class:`Operator` is a pure function of the gripper's pose over time: no MuJoCo, no bus.
The sim's scenario (:mod:`services.sim.scenario`) feeds it the gripper pose every physics
step and applies the wrench it returns to the hand.

Frames and units: world (torso) frame, metres, seconds, newtons, newton-metres.
The gripper's z axis points out of the gripper (the URDF ``right_gripper`` frame).

Motion of the pulling point (the "target"): from where the gripper is to the next waypoint
along a straight line with a minimum-jerk profile s(τ) = 10τ³ − 15τ⁴ + 6τ⁵, at an average
speed of ``speed``. The force is F = K (x_target − x) + D (v_target − v), clipped to
``max_force``; the torque is τ = K_r (z × z_des) − D_r ω, clipped to ``max_torque``, with
z_des = −z_world (gripper down). Velocities are finite differences of successive poses.
After the target reaches a waypoint the operator waits until the gripper is within
``tolerance`` and slower than ``settle_speed`` (or ``arrive_timeout`` has passed), then
performs the waypoint's action (grasp / release) and holds for its ``dwell``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

ACTIONS = ("", "grasp", "release")

# Phases of the operator's sequence, as reported in OperatorOutput.phase.
MOVING, ARRIVING, DWELL, SETTLING, DONE = "moving", "arriving", "dwell", "settling", "done"


def _finite(name: str, v: Any, *, lo: float | None = None, hi: float | None = None) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"operator {name} must be a finite number, got {v!r}")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ValueError(f"operator {name} = {v} is outside [{lo}, {hi}]")
    return float(v)


def _vec3(name: str, v: Any) -> tuple[float, float, float]:
    if not isinstance(v, (list, tuple)) or len(v) != 3:
        raise ValueError(f"{name} must be 3 numbers (m), got {v!r}")
    return tuple(_finite(name, x, lo=-5.0, hi=5.0) for x in v)  # type: ignore[return-value]


@dataclass(frozen=True)
class Waypoint:
    """One place the operator takes the gripper to.

    Attributes:
        position: gripper position to reach (m, world frame).
        action: ``""`` (just pass), ``"grasp"`` or ``"release"``, done on arrival.
        dwell: time held at the waypoint after arriving and acting (s, ≥ 0).
        speed: average speed on the way to this waypoint (m/s); 0 = the operator's own
            ``speed``. A person slows down for the last centimetres to an object.
    """

    position: tuple[float, float, float]
    action: str = ""
    dwell: float = 0.0
    speed: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", _vec3("waypoint position", list(self.position)))
        if self.action not in ACTIONS:
            raise ValueError(f"waypoint action must be one of {ACTIONS}, not {self.action!r}")
        object.__setattr__(self, "dwell", _finite("waypoint dwell", self.dwell, lo=0.0, hi=60.0))
        object.__setattr__(self, "speed", _finite("waypoint speed", self.speed, lo=0.0, hi=2.0))

    def to_dict(self) -> dict:
        return {"position": list(self.position), "action": self.action, "dwell": self.dwell, "speed": self.speed}

    @classmethod
    def from_dict(cls, d: Any) -> "Waypoint":
        if not isinstance(d, dict):
            raise ValueError(f"a waypoint must be a map, got {d!r}")
        unknown = set(d) - {"position", "action", "dwell", "speed"}
        if unknown:
            raise ValueError(f"unknown waypoint key(s): {', '.join(sorted(unknown))}")
        if "position" not in d:
            raise ValueError("a waypoint needs a position")
        return cls(position=d["position"], action=d.get("action", ""), dwell=d.get("dwell", 0.0),
                   speed=d.get("speed", 0.0))


@dataclass(frozen=True)
class OperatorSpec:
    """How the simulated person guides the hand; validated at construction.

    Attributes:
        waypoints: where to take the gripper, in order (at least one).
        speed: average speed of the pulling point along each segment (m/s).
        stiffness: Cartesian spring K (N/m).
        damping: Cartesian damper D (N·s/m).
        max_force: limit on |F| (N): a firm push or pull by a person, 20–40 N.
        rot_stiffness: K_r (N·m/rad) of the wrist grip keeping the gripper pointing down.
        rot_damping: D_r (N·m·s/rad).
        max_torque: limit on |τ| of the wrist grip (N·m).
        tolerance: arrival radius around a waypoint (m).
        settle_speed: arrival needs the gripper slower than this (m/s).
        arrive_timeout: give up waiting for arrival after this long (s); the action then
            happens where the gripper is.
        settle: after the last waypoint, keep holding this long, then let go (s).
        min_segment_time: shortest time for a segment (s).
    """

    waypoints: tuple[Waypoint, ...]
    speed: float = 0.15
    stiffness: float = 300.0
    damping: float = 40.0
    max_force: float = 30.0
    rot_stiffness: float = 8.0
    rot_damping: float = 0.8
    max_torque: float = 3.0
    tolerance: float = 0.008
    settle_speed: float = 0.02
    arrive_timeout: float = 3.0
    settle: float = 0.5
    min_segment_time: float = 0.5

    def __post_init__(self) -> None:
        wps = tuple(w if isinstance(w, Waypoint) else Waypoint.from_dict(w) for w in self.waypoints)
        if not wps:
            raise ValueError("the operator needs at least one waypoint")
        if len(wps) > 100:
            raise ValueError("at most 100 operator waypoints")
        object.__setattr__(self, "waypoints", wps)
        limits = {"speed": (1e-3, 2.0), "stiffness": (1.0, 1e4), "damping": (0.0, 1e3), "max_force": (0.0, 200.0),
                  "rot_stiffness": (0.0, 1e3), "rot_damping": (0.0, 1e2), "max_torque": (0.0, 50.0),
                  "tolerance": (1e-4, 0.5), "settle_speed": (1e-4, 1.0), "arrive_timeout": (0.0, 60.0),
                  "settle": (0.0, 60.0), "min_segment_time": (1e-3, 60.0)}
        for name, (lo, hi) in limits.items():
            object.__setattr__(self, name, _finite(name, getattr(self, name), lo=lo, hi=hi))

    def to_dict(self) -> dict:
        d = {name: getattr(self, name) for name in self.__dataclass_fields__ if name != "waypoints"}
        d["waypoints"] = [w.to_dict() for w in self.waypoints]
        return d

    @classmethod
    def from_dict(cls, d: Any) -> "OperatorSpec":
        if not isinstance(d, dict):
            raise ValueError(f"operator spec must be a map, got {d!r}")
        unknown = set(d) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown operator option(s): {', '.join(sorted(unknown))}; "
                             f"known: {', '.join(sorted(cls.__dataclass_fields__))}")
        if "waypoints" not in d or not isinstance(d["waypoints"], (list, tuple)):
            raise ValueError("operator spec needs a list of waypoints")
        return cls(**{**d, "waypoints": tuple(Waypoint.from_dict(w) for w in d["waypoints"])})


class OperatorOutput(NamedTuple):
    """One step of the operator.

    Attributes:
        force: force on the gripper (N, world, (3,)).
        torque: torque on the hand (N·m, world, (3,)).
        action: ``"grasp"`` / ``"release"`` when the operator acts at this step, else ``""``.
        phase: one of moving, arriving, dwell, settling, done.
        waypoint: index of the waypoint being approached or held.
        target: where the pulling point is (m, (3,)).
    """

    force: np.ndarray
    torque: np.ndarray
    action: str
    phase: str
    waypoint: int
    target: np.ndarray


def _min_jerk(tau: float) -> tuple[float, float]:
    """s(τ) and ds/dτ of the minimum-jerk profile, τ clipped to [0, 1]."""
    t = min(max(tau, 0.0), 1.0)
    return t**3 * (10.0 + t * (-15.0 + 6.0 * t)), 30.0 * t * t * (1.0 - t) ** 2


def _clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v * (limit / n) if n > limit else v


@dataclass
class Operator:
    """The operator's state machine; call :meth:`step` once per physics step.

    Args:
        spec: the guidance plan.
    """

    spec: OperatorSpec
    _i: int = 0
    _phase: str = MOVING
    _t_phase: float = 0.0
    _seg_start: np.ndarray | None = None
    _seg_time: float = 1.0
    _prev: tuple[float, np.ndarray, np.ndarray] | None = None
    _target: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def done(self) -> bool:
        """True once the sequence is over and the operator has let go."""
        return self._phase == DONE

    def _begin_segment(self, t: float, x: np.ndarray) -> None:
        wp = self.spec.waypoints[self._i]
        goal = np.array(wp.position)
        self._seg_start = x.copy()
        speed = wp.speed or self.spec.speed
        self._seg_time = max(float(np.linalg.norm(goal - x)) / speed, self.spec.min_segment_time)
        self._phase, self._t_phase = MOVING, t

    def step(self, t: float, position: np.ndarray, rotation: np.ndarray) -> OperatorOutput:
        """Wrench on the hand for the gripper pose at time ``t``.

        Args:
            t: simulated time (s), increasing from call to call.
            position: gripper position (m, world, (3,)).
            rotation: gripper orientation as a rotation matrix (world ← gripper, (3, 3)).

        Returns:
            The force and torque to apply and any grasp/release decision.
        """
        sp = self.spec
        x = np.asarray(position, dtype=float)
        rot = np.asarray(rotation, dtype=float)
        if self._prev is None or t <= self._prev[0]:
            v = np.zeros(3)
            omega = np.zeros(3)
        else:
            dt = t - self._prev[0]
            v = (x - self._prev[1]) / dt
            w = (rot @ self._prev[2].T - np.eye(3)) / dt  # ≈ [ω]×
            omega = 0.5 * np.array([w[2, 1] - w[1, 2], w[0, 2] - w[2, 0], w[1, 0] - w[0, 1]])
        self._prev = (t, x.copy(), rot.copy())
        if self._seg_start is None:
            self._begin_segment(t, x)
        action = ""
        goal = np.array(sp.waypoints[min(self._i, len(sp.waypoints) - 1)].position)
        v_target = np.zeros(3)
        if self._phase == MOVING:
            s, ds = _min_jerk((t - self._t_phase) / self._seg_time)
            self._target = self._seg_start + (goal - self._seg_start) * s
            v_target = (goal - self._seg_start) * ds / self._seg_time
            if t - self._t_phase >= self._seg_time:
                self._phase, self._t_phase = ARRIVING, t
        elif self._phase == ARRIVING:
            self._target = goal
            arrived = float(np.linalg.norm(x - goal)) <= sp.tolerance and float(np.linalg.norm(v)) <= sp.settle_speed
            if arrived or t - self._t_phase >= sp.arrive_timeout:
                action = sp.waypoints[self._i].action
                self._phase, self._t_phase = DWELL, t
        elif self._phase == DWELL:
            self._target = goal
            if t - self._t_phase >= sp.waypoints[self._i].dwell:
                self._i += 1
                if self._i < len(sp.waypoints):
                    self._begin_segment(t, x)
                else:
                    self._phase, self._t_phase = SETTLING, t
        elif self._phase == SETTLING:
            self._target = goal
            if t - self._t_phase >= sp.settle:
                self._phase = DONE
        if self._phase == DONE:
            zero = np.zeros(3)
            return OperatorOutput(zero, zero.copy(), action, DONE, len(sp.waypoints) - 1, self._target.copy())
        force = _clip_norm(sp.stiffness * (self._target - x) + sp.damping * (v_target - v), sp.max_force)
        z = rot[:, 2]
        torque = _clip_norm(sp.rot_stiffness * np.cross(z, np.array([0.0, 0.0, -1.0])) - sp.rot_damping * omega,
                            sp.max_torque)
        return OperatorOutput(force, torque, action, self._phase, min(self._i, len(sp.waypoints) - 1),
                              self._target.copy())

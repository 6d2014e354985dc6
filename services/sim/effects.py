"""Physical effects of the real arm that the plain twin leaves out, each behind a switch.

All are OFF by default (the defaults keep the twin's URDF numbers); their sizes are
priors (services/sim/priors.py). Pure numpy, vectorised over the 7 joints: one call per
control tick, no per-joint Python loop.

* **Joint-side Coulomb friction and stiction** on the link joints. Dry friction up to
  max(Coulomb, stiction) is MuJoCo's ``frictionloss`` on each link joint (a soft
  constraint, stiffened to a 2 ms time constant in services/sim/model.py: it holds a
  joint at rest up to a creep of ≈0.4 % of the free travel under 60 % of the friction
  torque, measured on w2); a smooth Stribeck term
  (F_s − F_c)·sign(q̇)·(1 − exp(−|q̇|/v_s)) then gives the moving joint back the
  difference, so a joint breaks away at F_s and slides at F_c.
* **SEA hysteresis**: the torsion spring's torque is k_s·δ + h, with h a Dahl-model
  hysteresis torque, ḣ = σ·δ̇·(1 − sign(δ̇)·h/H), |h| ≤ H. It acts on the link (+h)
  and the rotor (−h) like the spring, and the SEA's deflection sensor does not see it
  (the torque loop and ``effort`` read k_s·δ only), so the delivered torque differs from
  the measured one by up to ±H.
* **S1 gravity-assist spring**: Rethink documents springs on the S1 joint that carry part
  of the arm's weight, compensated by an internal spring model beside the gravity model.
  Modelled as a passive torque on s1 that depends on q_s1 only,
  τ_spring = share · A·cos(q_s1 + φ), where A·cos(q_s1 + φ) is s1's gravity holding torque
  with the rest of the arm at the paper's start pose (fitted exactly from the nominal
  gravity model at two angles). The firmware subtracts (1 + model_error)·τ_spring from its
  gravity compensation (the robot's spring model), so a real Baxter's ``actual_effort`` on
  s1 (the SEA deflection torque) would carry only the rest.

* **Link viscous damping**: each link joint's MuJoCo ``damping`` (N·m·s/rad), by default
  the URDF's 0.7 on every joint (a uniform placeholder in baxter_description, not a
  measurement). It is always on; the option only changes its size per joint.
* **Motor torque–speed limit**: the drive's available joint torque falls linearly with
  speed, the DC-motor line through the effort limit E at rest and zero at the no-load
  speed ω₀ = ``no_load_speed_ratio`` × the URDF velocity limit. While torque and motion
  agree, τ ≤ E·(1 − |q̇|/ω₀) (and ≥ 0: past ω₀ the motor delivers nothing in that
  direction); a braking torque keeps E. It bounds the torque the joint is asked for (the
  firmware's output: the SEA torque loop's reference, or the rigid actuator's torque), at
  the link speed, before the actuator acts on it. Off by default.

Joint order [s0 … w2]; rad, rad/s, N·m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from of2 import vocab
from of2.robot import EFFORT_LIMIT, N_JOINTS, PAPER_Q0, VELOCITY_LIMIT

from .actuator import joint_tuple
from .priors import prior

S1 = 1  # index of s1 in the joint order


@dataclass(frozen=True)
class EffectParams:
    """Switches and sizes of the physical effects (all off by default; link damping at the URDF's).

    Attributes:
        coulomb: link-side Coulomb friction per joint (N·m, ≥ 0).
        stiction: breakaway friction per joint (N·m, ≥ 0); below ``coulomb`` it is ignored.
        stribeck_velocity: speed over which stiction drops to Coulomb (rad/s, > 0).
        sea_hysteresis: half-width H of the SEA spring's hysteresis per joint (N·m, ≥ 0;
            SEA only).
        sea_hysteresis_stiffness: σ, the Dahl branch's initial slope (N·m/rad, > 0).
        s1_spring: put the S1 gravity-assist spring in the arm (and its model in the firmware).
        s1_spring_share: fraction of s1's gravity torque the spring carries (0–1).
        s1_spring_model_error: relative error of the robot's spring model (−0.5 … 0.5).
        link_damping: viscous damping of each link joint (N·m·s/rad, ≥ 0); the URDF's 0.7
            by default.
        torque_speed_limit: limit each joint's torque by the motor's torque–speed line.
        no_load_speed_ratio: the no-load speed ω₀ as a multiple of the URDF velocity limit
            (> 0; used when ``torque_speed_limit`` is on).
    """

    # A size's default is the nominal of its prior (services/sim/priors.py), declared there with
    # its plausible range and reason; a switch's is its term's (of2/vocab.py).
    coulomb: tuple[float, ...] = prior("effects.coulomb").nominal
    stiction: tuple[float, ...] = prior("effects.stiction").nominal
    stribeck_velocity: float = prior("effects.stribeck_velocity").nominal
    sea_hysteresis: tuple[float, ...] = prior("sea.hysteresis").nominal
    sea_hysteresis_stiffness: tuple[float, ...] = prior("sea.hysteresis_stiffness").nominal
    s1_spring: bool = vocab.switch(vocab.S1_SPRING)
    # the spring's size and the torque–speed line reach a trial through its effects map only
    s1_spring_share: float = vocab.switch(vocab.S1_SPRING_SHARE, trial_option=False)
    s1_spring_model_error: float = vocab.switch(vocab.S1_SPRING_MODEL_ERROR, trial_option=False)
    link_damping: tuple[float, ...] = prior("effects.link_damping").nominal
    torque_speed_limit: bool = vocab.switch(vocab.TORQUE_SPEED_LIMIT, trial_option=False)
    no_load_speed_ratio: float = prior("effects.no_load_speed_ratio").nominal

    def __post_init__(self) -> None:
        vocab.check_fields(self)  # the switches and ranges declared in of2/vocab.py
        declared = vocab.terms(EffectParams)
        for f in fields(self):
            if f.name in declared:
                continue
            v = getattr(self, f.name)
            if f.type == "tuple[float, ...]" or isinstance(v, (tuple, list)):
                arr = joint_tuple("EffectParams", f.name, v)
                if min(arr) < 0.0 or (f.name == "sea_hysteresis_stiffness" and min(arr) <= 0.0):
                    raise ValueError(f"EffectParams.{f.name} must be >= 0 (stiffness > 0), got {arr}")
                object.__setattr__(self, f.name, arr)
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"EffectParams.{f.name} must be a finite number, not {v!r}")
            object.__setattr__(self, f.name, float(v))
        if self.stribeck_velocity <= 0.0:
            raise ValueError(f"EffectParams.stribeck_velocity must be > 0 rad/s, not {self.stribeck_velocity}")
        if self.no_load_speed_ratio <= 0.0:
            raise ValueError(f"EffectParams.no_load_speed_ratio must be > 0, not {self.no_load_speed_ratio}")

    @property
    def no_load_speed(self) -> np.ndarray | None:
        """ω₀ of each joint (rad/s, (7,)) when the torque–speed limit is on, else None."""
        return self.no_load_speed_ratio * VELOCITY_LIMIT if self.torque_speed_limit else None

    @property
    def frictionloss(self) -> tuple[float, ...]:
        """MuJoCo ``frictionloss`` of each link joint: max(coulomb, stiction) (N·m)."""
        return tuple(max(c, s) for c, s in zip(self.coulomb, self.stiction))

    @property
    def active(self) -> bool:
        """True when any effect that needs a per-tick torque is switched on."""
        return (self.s1_spring or any(s > c for s, c in zip(self.stiction, self.coulomb))
                or any(h > 0.0 for h in self.sea_hysteresis))


def torque_speed_envelope(tau: np.ndarray, qd: np.ndarray, no_load_speed: np.ndarray,
                          peak: np.ndarray = EFFORT_LIMIT) -> np.ndarray:
    """``tau`` (N·m, (7,)) clipped to the motor's torque–speed line at speeds ``qd`` (rad/s).

    The bounds are peak·(1 − q̇/ω₀) clipped to [0, peak] above and peak·(−1 − q̇/ω₀)
    clipped to [−peak, 0] below (ω₀ = ``no_load_speed``, peak = the effort limit): the
    torque that pushes along the motion shrinks to zero at ω₀, a braking one keeps the peak.
    """
    s = qd / no_load_speed
    hi = np.clip(peak * (1.0 - s), 0.0, peak)
    lo = np.clip(peak * (-1.0 - s), -peak, 0.0)
    return np.clip(tau, lo, hi)


class S1Spring:
    """The S1 gravity-assist spring's torque on s1 as a function of q_s1 (N·m, (7,) arrays).

    Args:
        share: fraction of s1's gravity holding torque carried.
        gravity_torque: the nominal gravity model's ``torque(q)`` (services.sim.firmware.GravityModel).
    """

    def __init__(self, share: float, gravity_torque):
        q = PAPER_Q0.copy()
        q[S1] = 0.0
        g0 = float(gravity_torque(q)[S1])
        q[S1] = math.pi / 2
        g90 = float(gravity_torque(q)[S1])
        # g_s1(x) = A cos(x + φ) = a cos x − b sin x with a = g(0), b = −g(π/2)
        self._a = share * g0
        self._b = -share * g90
        self.share = float(share)

    def torque(self, q: np.ndarray) -> np.ndarray:
        """Spring torque on each joint (only s1 non-zero) at angles ``q`` (rad)."""
        out = np.zeros(N_JOINTS)
        x = float(q[S1])
        out[S1] = self._a * math.cos(x) - self._b * math.sin(x)
        return out


class JointEffects:
    """Per-tick torques of the switched-on effects.

    Args:
        params: the switches and sizes.
        dt: control period (s).
        sea: the arm has series-elastic actuators (hysteresis applies only then).
        spring: the S1 spring, or None.
    """

    def __init__(self, params: EffectParams, dt: float, sea: bool, spring: S1Spring | None):
        self.params = params
        self._dt = float(dt)
        fc, fs = np.array(params.coulomb), np.array(params.stiction)
        self._drop = np.maximum(fs - fc, 0.0)  # stiction above Coulomb, given back in motion
        self._stribeck = float(params.stribeck_velocity)
        self._friction = bool(np.any(self._drop > 0.0))
        self._h_max = np.array(params.sea_hysteresis) if sea else np.zeros(N_JOINTS)
        self._sigma = np.array(params.sea_hysteresis_stiffness)
        self._hysteresis = bool(np.any(self._h_max > 0.0))
        self._h_safe = np.where(self._h_max > 0.0, self._h_max, 1.0)
        self.spring = spring
        self.h = np.zeros(N_JOINTS)  # hysteresis torque (N·m)
        self._delta_prev = np.zeros(N_JOINTS)

    def reset(self, deflection: np.ndarray) -> None:
        """Start at rest: no hysteresis torque, the loop's memory at ``deflection`` (rad)."""
        self.h = np.zeros(N_JOINTS)
        self._delta_prev = np.array(deflection, dtype=float)

    def torques(self, q: np.ndarray, qd: np.ndarray, deflection: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(link torque, rotor torque) to add this tick (N·m, (7,) each).

        Args:
            q, qd: link angles (rad) and velocities (rad/s).
            deflection: SEA spring deflection θ − q (rad); zeros for rigid actuators.
        """
        link = np.zeros(N_JOINTS)
        rotor = np.zeros(N_JOINTS)
        if self._friction:
            link += self._drop * np.sign(qd) * (1.0 - np.exp(-np.abs(qd) / self._stribeck))
        if self._hysteresis:
            dd = deflection - self._delta_prev
            self._delta_prev = np.array(deflection, dtype=float)
            h = self.h + self._sigma * dd * (1.0 - np.sign(dd) * self.h / self._h_safe)
            self.h = np.where(self._h_max > 0.0, np.clip(h, -self._h_max, self._h_max), 0.0)
            link += self.h
            rotor -= self.h
        if self.spring is not None:
            link += self.spring.torque(q)
        return link, rotor

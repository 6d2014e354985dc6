"""Series-elastic actuator parameters and the SEA torque loop (pure numpy).

Baxter's joints are series elastic actuators: motor and gearbox → torsion spring → link.
Torque mode is realised by a loop on the spring's deflection. Nothing here is published by
Rethink Robotics in usable detail, so every number in :class:`SeaParams` is an ASSUMPTION,
with its source or reasoning in the field's comment. All are configurable.

Joint order [s0, s1, e0, e1, w0, w1, w2]; angles in rad, torques in N·m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from of2.robot import N_JOINTS

from .priors import prior

# Bandwidth estimate helpers below use the locked-link torque-loop model:
#   J_m δ̈ + (b_m + b_s + K_d) δ̇ + (1 + K_p) k_s δ = (1 + K_p) τ_des ,  δ = θ − q.


def joint_tuple(owner: str, name: str, value) -> tuple[float, ...]:
    """``value`` as a tuple of N_JOINTS finite floats, or a ValueError naming ``owner.name``."""
    try:
        arr = tuple(float(v) for v in value)
    except TypeError as exc:
        raise ValueError(f"{owner}.{name} must be a sequence of {N_JOINTS} numbers") from exc
    if len(arr) != N_JOINTS:
        raise ValueError(f"{owner}.{name} needs {N_JOINTS} values, got {len(arr)}")
    if not all(math.isfinite(v) for v in arr):
        raise ValueError(f"{owner}.{name} must be finite, got {arr}")
    return arr


@dataclass(frozen=True)
class SeaParams:
    """Series-elastic actuator parameters, per joint [s0, s1, e0, e1, w0, w1, w2].

    Every value is an assumption (Baxter's drive-train data are not published):

    * ``spring_stiffness`` (N·m/rad): 843 for s0–e1 is the figure usually quoted for
      Baxter's large SEA torsion springs; 250 for the wrists is our recollection of the
      wrist springs and is NOT verified. It is consistent with a similar full-scale
      deflection (≈0.06 rad at the 50 N·m / 15 N·m effort limits). If in doubt, treat
      the wrist value as a guess within a factor of ~3.
    * ``spring_damping`` (N·m·s/rad): internal damping of the steel torsion spring, small
      by nature; chosen, not measured.
    * ``motor_inertia`` (kg·m²): motor rotor inertia reflected through the gearbox
      (rotor inertia × ratio²). Order-of-magnitude estimate: comparable 7-DOF arms in
      MuJoCo Menagerie use ≈0.1 kg·m² armature on large joints; smaller motors on the
      wrists.
    * ``motor_damping`` (N·m·s/rad): viscous loss of motor and gearbox, reflected.
    * ``motor_friction`` (N·m): Coulomb friction of motor and gearbox, reflected
      (MuJoCo ``frictionloss`` on the rotor joint). It acts inside the torque loop,
      which rejects it by 1/(1 + K_p).
    * ``torque_kp`` (dimensionless): torque-loop proportional gain on the spring-torque
      error, τ_m = τ_des + K_p (τ_des − k_s δ) − K_d δ̇. A design choice: 8 puts the
      locked-link loop at ω h ≈ 0.3 for the 1 ms period; of the settings compared in a
      per-joint linear design (K_p 3 or 8, damping ratio 0.7 or 1.0) it let the
      link-position PID keep the highest gains.
    * ``torque_kd`` (N·m·s/rad): torque-loop damping on the deflection rate δ̇, chosen for
      a locked-link damping ratio of 1.0 (see :func:`torque_loop_damping_ratio`).

    With the defaults the locked-link torque loop has its natural frequency at ≈44 Hz
    (s0–e1) and ≈53 Hz (wrists), critically damped; on the free arm at PAPER_Q0 a torque
    step reaches the spring with a 10–90 % rise of 12–17 ms (s0–e1) and 20–22 ms (wrists,
    whose motors must follow the moving link) and settles within 2–4 %. The loop runs
    at the 1 kHz physics rate.
    """

    # Each default is the nominal of the prior ``sea.<field>`` (services/sim/priors.py), where
    # its plausible range and reason are declared with it.
    spring_stiffness: tuple[float, ...] = prior("sea.spring_stiffness").nominal
    spring_damping: tuple[float, ...] = prior("sea.spring_damping").nominal
    motor_inertia: tuple[float, ...] = prior("sea.motor_inertia").nominal
    motor_damping: tuple[float, ...] = prior("sea.motor_damping").nominal
    motor_friction: tuple[float, ...] = prior("sea.motor_friction").nominal
    torque_kp: tuple[float, ...] = prior("sea.torque_kp").nominal
    torque_kd: tuple[float, ...] = prior("sea.torque_kd").nominal

    def __post_init__(self) -> None:
        for f in fields(self):
            arr = joint_tuple("SeaParams", f.name, getattr(self, f.name))
            positive = f.name in ("spring_stiffness", "motor_inertia")
            if positive and min(arr) <= 0.0:
                raise ValueError(f"SeaParams.{f.name} must be > 0, got {arr}")
            if not positive and min(arr) < 0.0:
                raise ValueError(f"SeaParams.{f.name} must be >= 0, got {arr}")
            object.__setattr__(self, f.name, arr)

    def as_arrays(self) -> dict[str, np.ndarray]:
        """The parameters as float64 arrays of shape (7,), keyed by field name."""
        return {f.name: np.array(getattr(self, f.name), dtype=float) for f in fields(self)}


def torque_loop_bandwidth_hz(params: SeaParams) -> np.ndarray:
    """Locked-link natural frequency of the torque loop (Hz), shape (7,)."""
    p = params.as_arrays()
    return np.sqrt((1.0 + p["torque_kp"]) * p["spring_stiffness"] / p["motor_inertia"]) / (2.0 * np.pi)


def torque_loop_damping_ratio(params: SeaParams) -> np.ndarray:
    """Locked-link damping ratio of the torque loop, shape (7,)."""
    p = params.as_arrays()
    c = p["motor_damping"] + p["spring_damping"] + p["torque_kd"]
    return c / (2.0 * np.sqrt((1.0 + p["torque_kp"]) * p["spring_stiffness"] * p["motor_inertia"]))


def sea_motor_torque(tau_des, k_s, k_p, k_d, deflection, deflection_rate):
    """The torque-loop law τ_m = τ_des + K_p (τ_des − k_s δ) − K_d δ̇ (N·m).

    Plain arithmetic, so it applies to floats or to (7,) arrays alike; the sim compiles it
    for one joint inside its step kernel (services/sim/physics.py). τ_des (N·m), k_s (N·m/rad),
    K_p (1), K_d (N·m·s/rad), δ (rad), δ̇ (rad/s).
    """
    return tau_des + k_p * (tau_des - k_s * deflection) - k_d * deflection_rate

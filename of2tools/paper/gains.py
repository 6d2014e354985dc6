"""The gain condition Eq. (20), K₁ᵢ > ‖Y_dᵢ‖∞ + ‖Ẏ_dᵢ‖∞, along a desired trajectory.

Y(q, q̇) = M(q) q̈_d + V(q, q̇) q̇ + F(q̇) + G(q) (Eq. 10); Y_d = Y(q_d, q̇_d). We evaluate
it with MuJoCo's inverse dynamics (``mj_inverse``) on the project's *rigid* model (ideal
actuators, the motors' reflected inertia as joint armature, the URDF's 0.7 N·m·s/rad
viscous damping as F, the payload when the experiment has one), at (q_d, q̇_d, q̈_d)
sampled at 1 kHz. The robot adds its own gravity compensation g_nom(q) (the firmware's
nominal model, without payload) to whatever the controller commands, so what the
controller has to supply — and what the paper's Y_d stands for on Baxter — is
Y_d − g_nom(q_d): that is what is checked. Ẏ_d is the central difference of those samples
(np.gradient at 1 ms). For a sampled (demonstrated) trajectory q̈_d steps at every knot of
the cubic Hermite interpolant, so a 1 ms difference would measure those steps (the
derivative of a step is unbounded); there Ẏ_d is differenced at the knot spacing instead,
which measures the demonstrated motion. Both are stated wherever the margin is printed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from of2 import robot
from services.controller.trajectories import Trajectory, from_spec
from services.sim.firmware import GravityModel
from services.sim.model import build_mjcf

DT = 0.001  # s, the control period the trajectories are sampled at


@dataclass(frozen=True)
class GainCheck:
    """Eq. (20) along one desired trajectory; arrays (7,) in joint order, N·m and N·m/s.

    Attributes:
        name: what trajectory this is.
        yd_inf: ‖Y_dᵢ‖∞ with the robot's gravity compensation subtracted.
        yd_dot_inf: ‖Ẏ_dᵢ‖∞.
        k1: K₁ᵢ.
        sampled: the trajectory is a sampled (demonstrated) one.
    """

    name: str
    yd_inf: np.ndarray
    yd_dot_inf: np.ndarray
    k1: np.ndarray
    sampled: bool = False

    @property
    def bound(self) -> np.ndarray:
        """‖Y_dᵢ‖∞ + ‖Ẏ_dᵢ‖∞."""
        return self.yd_inf + self.yd_dot_inf

    @property
    def margin(self) -> np.ndarray:
        """K₁ᵢ − (‖Y_dᵢ‖∞ + ‖Ẏ_dᵢ‖∞): positive where Eq. (20) holds."""
        return self.k1 - self.bound

    @property
    def holds(self) -> np.ndarray:
        return self.margin > 0.0

    def as_dict(self) -> dict[str, Any]:
        joints = list(robot.JOINTS)
        return {"name": self.name, "sampled": self.sampled, "joints": joints, "k1": self.k1.tolist(),
                "yd_inf": self.yd_inf.tolist(), "yd_dot_inf": self.yd_dot_inf.tolist(),
                "bound": self.bound.tolist(), "margin": self.margin.tolist(), "holds": self.holds.tolist(),
                "all_hold": bool(self.holds.all())}


def desired_torques(traj: Trajectory, duration: float, payload_kg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Y_d − g_nom(q_d) at 1 kHz over [0, duration]: (times (N,), torques (N, 7) N·m)."""
    # here, not at the top: importing this module (sweep workers, the CLI) does not load MuJoCo
    import mujoco


    m = mujoco.MjModel.from_xml_string(build_mjcf("rigid", payload_kg=payload_kg, table=False))
    d = mujoco.MjData(m)
    qadr = np.array([m.joint(f"right_{j}").qposadr[0] for j in robot.JOINTS])
    vadr = np.array([m.joint(f"right_{j}").dofadr[0] for j in robot.JOINTS])
    t = np.arange(0.0, duration + DT / 2, DT)
    s = traj.sample(t)
    grav = GravityModel()
    out = np.empty((t.shape[0], robot.N_JOINTS))
    for k in range(t.shape[0]):
        d.qpos[qadr] = s.q[k]
        d.qvel[vadr] = s.qd[k]
        d.qacc[vadr] = s.qdd[k]
        mujoco.mj_inverse(m, d)
        out[k] = d.qfrc_inverse[vadr] - grav.torque(s.q[k])
    return t, out


def check(name: str, trajectory: Trajectory | dict, duration: float, payload_kg: float = 0.0,
          k1: np.ndarray = robot.PAPER_K1) -> GainCheck:
    """Eq. (20) for one trajectory (a Trajectory or its spec) over [0, duration] s."""
    traj = from_spec(trajectory) if isinstance(trajectory, dict) else trajectory
    if not duration > 2 * DT:
        raise ValueError(f"duration must exceed {2 * DT} s, got {duration!r}")
    _t, y = desired_torques(traj, duration, payload_kg)
    spec = traj.to_spec()
    sampled = spec["kind"] == "sampled"
    if sampled:
        # Differentiate at the knot spacing: the interpolant's q̈_d steps at every knot, and a
        # 1 ms difference across a step measures the interpolation, not the demonstrated motion.
        stride = max(1, int(round(float(np.median(np.diff(spec["times"]))) / DT)))
        y_dot = np.gradient(y[::stride], stride * DT, axis=0) if y[::stride].shape[0] > 1 else np.zeros_like(y[:1])
    else:
        y_dot = np.gradient(y, DT, axis=0)
    return GainCheck(name, np.max(np.abs(y), axis=0), np.max(np.abs(y_dot), axis=0),
                     np.asarray(k1, dtype=float), sampled)


def check_recording(name: str, trial: dict) -> GainCheck:
    """Eq. (20) for the desired trajectory of a recorded trial, from its ``of2.trial``
    metadata (the trajectory spec, duration, payload and K₁ stored at recording time)."""
    spec = trial.get("spec") or {}
    if not isinstance(trial.get("trajectory"), dict):
        raise ValueError(f"{name}: the recording stores no desired trajectory")
    k1 = np.asarray((trial.get("gains") or {}).get("k1", robot.PAPER_K1), dtype=float)
    return check(name, trial["trajectory"], float(spec.get("duration", 20.0)), float(spec.get("payload_kg", 0.0)), k1)

"""PD + gravity: τ = K_p e + K_d (q̇_d − v̂), the gravity term being the robot's own.

The classic baseline (Takegaki & Arimoto's PD plus gravity compensation). Baxter adds its
gravity model to every torque command, so this law commands the PD part only. v̂ is the
joint velocity estimated from the encoder positions (:class:`of2.controllers.VelocityEstimator`).
Joint order [s0 … w2]; e = q_d − q (rad).
"""

from __future__ import annotations

import numpy as np

from of2.controllers import ControllerContext, Param
from of2.wire import TORQUE_MODE

from .common import EstimatedVelocityLaw, as_vec, pd_gains

# Frozen by the tuning sweep of docs/controllers.md (tracking ω = 1 rad/s, no payload, SEA):
# ω_n that minimised Eq. (33) among those without saturation.
OMEGA_N = 10.0
VELOCITY_CUTOFF_HZ = 20.0
_KP, _KD = pd_gains(OMEGA_N)


class PDGravity(EstimatedVelocityLaw):
    """PD on the tracking error, on top of the robot's gravity compensation."""

    SUMMARY = "PD + gravity (the robot's own gravity model); velocity by filtered differences of encoder positions"
    READS_VELOCITY = True
    NEEDS_MODEL = False
    COMMANDS = "torque"
    READS = "joint positions; velocity estimated from them (filtered backward difference)"
    PARAMS = (
        Param("kp", _KP, "N·m/rad", "proportional gain per joint", lo=0.0, hi=1e5, per_joint=True),
        Param("kd", _KD, "N·m·s/rad", "derivative gain per joint", lo=0.0, hi=1e4, per_joint=True),
        Param("velocity_cutoff_hz", VELOCITY_CUTOFF_HZ, "Hz", "corner of the velocity estimate's low-pass",
              lo=0.1, hi=500.0),
    )
    mode = TORQUE_MODE

    def __init__(self, params: dict, context: ControllerContext) -> None:
        super().__init__(context.dt, params["velocity_cutoff_hz"])
        self.kp = as_vec(params["kp"])
        self.kd = as_vec(params["kd"])

    def step(self, t: float, q: np.ndarray, ref) -> np.ndarray:
        v, qd_d, _ = self._track(q, ref)
        tau = self.kp * self._e
        tau += self.kd * (qd_d - v)
        self._tau = tau
        return tau.copy()

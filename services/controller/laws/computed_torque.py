"""Computed torque with the nominal model: τ = M̂(q)(q̈_d + K_d ė + K_p e) + ĥ(q, v̂).

M̂ and ĥ (Coriolis, centrifugal, joint damping) come from the nominal model's inverse
dynamics (:class:`.nominal.NominalModel`: the rigid arm, no payload, motors' reflected
inertia, handed over by the orchestrator); gravity is the robot's own compensation, added
by the robot. What the model does not know (the series-elastic joints, a payload) is what
the paper says degrades such controllers. ė uses v̂, the velocity estimated from the
encoder positions. K_p = ω_n², K_d = 2ζω_n (the same for every joint: M̂ scales them).
"""

from __future__ import annotations

import numpy as np

from of2.controllers import ControllerContext, ControllerError, Param
from of2.wire import TORQUE_MODE

from .common import EstimatedVelocityLaw
from .nominal import NominalModel

OMEGA_N = 40.0  # rad/s, frozen by the tuning sweep (docs/controllers.md)
VELOCITY_CUTOFF_HZ = 20.0


class ComputedTorque(EstimatedVelocityLaw):
    """Inverse-dynamics (computed-torque) control on the nominal model."""

    SUMMARY = "computed torque on the nominal rigid model (MuJoCo inverse dynamics); estimated velocity"
    READS_VELOCITY = True
    NEEDS_MODEL = True
    COMMANDS = "torque"
    READS = "joint positions; velocity estimated from them; the nominal model (rigid, no payload)"
    PARAMS = (
        Param("omega_n", OMEGA_N, "rad/s", "closed-loop bandwidth: K_p = ω_n², K_d = 2ζω_n", lo=0.0, hi=1000.0),
        Param("zeta", 1.0, "", "closed-loop damping ratio", lo=0.0, hi=10.0),
        Param("velocity_cutoff_hz", VELOCITY_CUTOFF_HZ, "Hz", "corner of the velocity estimate's low-pass",
              lo=0.1, hi=500.0),
    )
    mode = TORQUE_MODE

    def __init__(self, params: dict, context: ControllerContext) -> None:
        if context.model_mjcf is None:
            raise ControllerError("controller 'computed-torque' needs the nominal model (model_mjcf); "
                                  "the orchestrator passes it as the configure parameter 'model'")
        super().__init__(context.dt, params["velocity_cutoff_hz"])
        self.model = NominalModel(context.model_mjcf)
        w, z = params["omega_n"], params["zeta"]
        self.kp, self.kd = w * w, 2.0 * z * w

    def step(self, t: float, q: np.ndarray, ref) -> np.ndarray:
        v, qd_d, qdd_d = self._track(q, ref)
        a = qdd_d + self.kd * (qd_d - v) + self.kp * self._e
        self._tau = self.model.inverse(q, v, a)
        return self._tau.copy()

"""RISE: the continuous Robust Integral of the Sign of the Error (Xian, Dawson, de Queiroz,
Chen, IEEE TAC 2004; the paper's ref. [20], OF²'s nearest relative).

Per joint, with e₁ = q_d − q and e₂ = ė₁ + α₁ e₁::

    τ(t) = (k_s + 1) e₂(t) − (k_s + 1) e₂(0) + ν(t),
    ν̇   = (k_s + 1) α₂ e₂ + β sgn(e₂),        ν(0) = 0.

The integral is advanced by the rectangle rule at the control period. RISE is full-state
feedback: ė₁ needs the velocity, here v̂ estimated from the encoder positions (OF² avoids
exactly this). On top of the robot's own gravity compensation, like every torque law here.

Gain shape (docs/controllers.md): k_s = 2 J ω_n and α₁ = ω_n / 2, so that the
proportional and derivative parts are the PD baseline's at the same ω_n (plus the 1 of
k_s + 1); α₂ = 1 s⁻¹;
β = the paper's K₁ (N·m/s): the sign gain of OF², here the slope of the integral.
"""

from __future__ import annotations

import numpy as np

from of2.controllers import ControllerContext, Param, VelocityEstimator
from of2.robot import PAPER_K1
from of2.wire import TORQUE_MODE

from .common import NOMINAL_INERTIA_Q0, as_vec, rates

OMEGA_N = 10.0  # rad/s, frozen by the tuning sweep (docs/controllers.md)
VELOCITY_CUTOFF_HZ = 20.0


def shaped(omega_n: float) -> dict:
    """The gains of the RISE gain shape at bandwidth ``omega_n`` (rad/s)."""
    j = np.asarray(NOMINAL_INERTIA_Q0)
    return {"ks": tuple(float(f"{v:.4g}") for v in 2.0 * j * omega_n), "alpha1": omega_n / 2.0}


_SHAPE = shaped(OMEGA_N)


class RISE:
    """Robust integral of the sign of the error (continuous, asymptotic tracking)."""

    SUMMARY = "RISE (Xian et al. 2004): robust integral of the sign of the error; estimated velocity"
    READS_VELOCITY = True
    NEEDS_MODEL = False
    COMMANDS = "torque"
    READS = "joint positions; velocity estimated from them (filtered backward difference)"
    PARAMS = (
        Param("ks", _SHAPE["ks"], "N·m·s/rad", "k_s per joint (the gain on e2 is k_s + 1)", lo=0.0, hi=1e4,
              per_joint=True),
        Param("alpha1", _SHAPE["alpha1"], "1/s", "α1 of e2 = de1/dt + α1 e1", lo=0.0, hi=1e3),
        Param("alpha2", 1.0, "1/s", "α2, the integral gain on e2", lo=0.0, hi=1e3),
        Param("beta", tuple(PAPER_K1.tolist()), "N·m/s", "β per joint, the sign gain inside the integral",
              lo=0.0, hi=1e4, per_joint=True),
        Param("velocity_cutoff_hz", VELOCITY_CUTOFF_HZ, "Hz", "corner of the velocity estimate's low-pass",
              lo=0.1, hi=500.0),
    )
    mode = TORQUE_MODE

    def __init__(self, params: dict, context: ControllerContext) -> None:
        self.k = as_vec(np.asarray(params["ks"]) + 1.0)
        self.alpha1 = params["alpha1"]
        self.alpha2 = params["alpha2"]
        self.beta = as_vec(params["beta"])
        self.dt = context.dt
        self.vel = VelocityEstimator(context.dt, params["velocity_cutoff_hz"])
        self.nu = np.zeros(7)
        self.e2_0 = np.zeros(7)
        self._e = np.zeros(7)
        self._tau = np.zeros(7)
        self._sgn = np.zeros(7)
        self._first = True

    def reset(self, q0: np.ndarray, q_d0: np.ndarray) -> None:
        self.vel.reset(q0)
        self.nu[:] = 0.0
        self._first = True

    def step(self, t: float, q: np.ndarray, ref) -> np.ndarray:
        v = self.vel.update(q)
        qd_d, _ = rates(ref)
        e1 = self._e
        np.subtract(ref.q, q, out=e1)
        e2 = (qd_d - v) + self.alpha1 * e1
        if self._first:
            self.e2_0[:] = e2
            self._first = False
        tau = self.k * (e2 - self.e2_0) + self.nu
        np.sign(e2, out=self._sgn)
        self._sgn *= self.beta
        # ν̇ = (k_s+1) α2 e2 + β sgn(e2): advanced after τ, so τ(0) = 0 as in the paper's ν(0) = 0
        self.nu += self.dt * (self.alpha2 * self.k * e2 + self._sgn)
        self._tau = tau
        return tau.copy()

    def telemetry(self) -> dict[str, list[float]]:
        return {"e": self._e.tolist(), "sgn": self._sgn.tolist(), "tau_d_hat": self.nu.tolist(),
                "tau": self._tau.tolist()}

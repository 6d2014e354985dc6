"""What the baselines share: the nominal inertia that shapes their gains, and small helpers.

Gain shaping (docs/controllers.md, "How the baselines' gains were chosen"): every
baseline's per-joint gains are one scalar bandwidth ω_n (rad/s) times the joint's nominal
inertia, so a single number is swept per law. J below is the diagonal of the nominal
model's joint-space inertia M(q₀) at the paper's start pose (rigid MJCF with the motors'
reflected inertia as armature, no payload), rounded to 3 significant digits;
``tests/test_controllers.py`` recomputes it from the model.

Joint order [s0, s1, e0, e1, w0, w1, w2].
"""

from __future__ import annotations

import numpy as np

from of2.controllers import VelocityEstimator
from of2.robot import N_JOINTS

# kg·m², diag M(q0) of services.sim.model.build_mjcf("rigid", 0.0) at of2.robot.PAPER_Q0
NOMINAL_INERTIA_Q0 = (3.13, 2.92, 0.708, 0.728, 0.0289, 0.0471, 0.0206)
_ZERO = np.zeros(N_JOINTS)
_ZERO.setflags(write=False)


def pd_gains(omega_n: float, zeta: float = 1.0) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(K_p N·m/rad, K_d N·m·s/rad) per joint: J ω_n² and 2 ζ J ω_n, rounded to 4 significant digits."""
    j = np.asarray(NOMINAL_INERTIA_Q0)
    kp = [float(f"{v:.4g}") for v in j * omega_n**2]
    kd = [float(f"{v:.4g}") for v in 2.0 * zeta * j * omega_n]
    return tuple(kp), tuple(kd)


def rates(ref) -> tuple[np.ndarray, np.ndarray]:
    """(q̇_d, q̈_d) of a reference, zeros where it does not provide them."""
    qd = getattr(ref, "qd", None)
    qdd = getattr(ref, "qdd", None)
    return (_ZERO if qd is None else qd), (_ZERO if qdd is None else qdd)


def as_vec(values) -> np.ndarray:
    """A read-only float64 (7,) copy."""
    a = np.array(values, dtype=np.float64)
    a.setflags(write=False)
    return a


class EstimatedVelocityLaw:
    """What the PD-type baselines share: a velocity v̂ estimated from encoder positions
    (:class:`of2.controllers.VelocityEstimator`, corner ``velocity_cutoff_hz``), the
    tracking error e = q_d − q (rad) and the last torque (N·m), both reported as telemetry."""

    def __init__(self, dt: float, velocity_cutoff_hz: float) -> None:
        self.vel = VelocityEstimator(dt, velocity_cutoff_hz)
        self._e = np.zeros(N_JOINTS)
        self._tau = np.zeros(N_JOINTS)

    def reset(self, q0: np.ndarray, q_d0: np.ndarray) -> None:
        self.vel.reset(q0)

    def _track(self, q: np.ndarray, ref) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Update v̂ and e for this step; (v̂, q̇_d, q̈_d)."""
        v = self.vel.update(q)
        qd_d, qdd_d = rates(ref)
        np.subtract(ref.q, q, out=self._e)
        return v, qd_d, qdd_d

    def telemetry(self) -> dict[str, list[float]]:
        return {"e": self._e.tolist(), "tau": self._tau.tolist()}

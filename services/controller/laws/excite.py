"""System-identification excitation: torque steps on one joint in zero-G, the others held.

The experiment of ``of2 identify`` (docs/real-robot.md). The robot is in torque mode, so
its own gravity compensation is added to every command (Baxter's "zero-G" torque mode).
One joint, the *tested* joint, gets a virtual spring of known stiffness ``k`` toward its
start angle q_c plus a schedule of small torque steps u(t):

    τ_j = k (q_c − q_j) + u(t)

and no damping from this side, so every bit of damping and friction in its response is
the robot's own. Each step of u moves the joint to a new equilibrium u/k (a step
response); each return of u to zero releases it (a free decay back to q_c). The schedule:
a hold of ``lead_in`` s, then for each level i = 1 … ``levels`` the four segments
+A·i/levels, 0, −A·i/levels, 0 of ``segment`` s each, then a hold to the end. Two levels
separate viscous damping (its torque grows with the amplitude) from dry friction (it
does not).

Every other joint (and the tested joint outside the schedule) is held at its start angle
by a PD on the position error with the velocity estimated from encoder positions, the
``pd-gravity`` baseline's frozen gains. The estimate is the baselines' (backward
difference, first-order low-pass) on the states' own time stamps rather than a fixed
period, because a robot over ROS delivers its states at the rate and with the jitter it
has (the SDK's default is 100 Hz).

Guards (the controller side of the safety rules of torque trials): ``check_params``
refuses a step larger than :data:`MAX_STEP_SHARE` of a joint's effort limit; ``reset``
refuses a start angle whose planned excursion (2A/k, the overshoot of an undamped spring)
comes within ``limit_margin`` of a joint limit; during the run, a tested joint that moves
more than ``max_excursion`` from q_c or faster than ``max_speed`` (a share of its URDF
velocity limit, measured with the velocity estimate) ends the excitation for good: from
then on every joint is held (the fit sees where the schedule stopped).

Joint order [s0, s1, e0, e1, w0, w1, w2]; rad, rad/s, N·m, N·m/rad, s.
"""

from __future__ import annotations

import math

import numpy as np

from of2.controllers import ControllerContext, ControllerError, Param
from of2.robot import EFFORT_LIMIT, JOINTS, N_JOINTS, POSITION_LOWER, POSITION_UPPER, VELOCITY_LIMIT
from of2.wire import TORQUE_MODE

from .common import as_vec, pd_gains
from .pd_gravity import OMEGA_N as HOLD_OMEGA_N

# Virtual spring of the tested joint: Rethink's joint-springs example caps its stiffness at
# these values (baxter_examples cfg/JointSpringsExample.cfg), i.e. springs known to be safe on
# the robot in torque mode at 1 kHz.
SPRING = (30.0, 30.0, 15.0, 15.0, 9.0, 4.0, 4.0)
# Step amplitude A: ≈ 0.1 rad of spring travel at the documented stiffness (A = k · 0.1), at
# least 0.5 N·m so that a wrist moves through a plausible dry friction.
AMPLITUDE = (3.0, 3.0, 1.5, 1.5, 0.9, 0.5, 0.5)
MAX_STEP_SHARE = 0.2  # the largest step: this share of the joint's effort limit
_HOLD_KP, _HOLD_KD = pd_gains(HOLD_OMEGA_N)


def schedule_times(lead_in: float, segment: float, levels: int) -> np.ndarray:
    """Start times (s) of the schedule's segments, and its end: (4·levels + 1,)."""
    return lead_in + segment * np.arange(4 * levels + 1)


def step_torque(t: float | np.ndarray, amplitude: float, lead_in: float, segment: float,
                levels: int) -> np.ndarray:
    """u(t) of the tested joint (N·m) at times ``t`` (s since the trial started): zero
    before ``lead_in`` and after the schedule, else +a, 0, −a, 0 per level, a = A·i/levels."""
    t = np.asarray(t, dtype=float)
    k = np.floor((t - lead_in) / segment).astype(int)
    inside = (t >= lead_in) & (k < 4 * levels)
    level = np.clip(k // 4 + 1, 1, levels)
    sign = np.choose(np.clip(k % 4, 0, 3), [1.0, 0.0, -1.0, 0.0])
    return np.where(inside, amplitude * level / levels * sign, 0.0)


class Excitation:
    """Torque steps on one joint against a virtual spring; the other joints held."""

    SUMMARY = ("system identification: torque steps on one joint against a virtual spring, in zero-G, the "
               "others held (of2 identify)")
    READS_VELOCITY = True
    NEEDS_MODEL = False
    COMMANDS = "torque"
    READS = ("joint positions; velocity estimated from them (the hold's damping and the speed guard; the tested "
             "joint's command uses positions only)")
    PARAMS = (
        Param("joint", "w1", "", "the tested joint", choices=JOINTS),
        Param("stiffness", SPRING, "N·m/rad", "virtual spring k of the tested joint toward its start angle",
              lo=0.5, hi=100.0, per_joint=True),
        Param("amplitude", AMPLITUDE, "N·m", f"largest torque step A (≤ {MAX_STEP_SHARE:g} × effort limit)",
              lo=0.0, hi=20.0, per_joint=True),
        Param("levels", 2, "", "amplitude levels A·i/levels, i = 1 … levels", lo=1, hi=4, integer=True),
        Param("segment", 2.0, "s", "length of each step and each release", lo=0.2, hi=10.0),
        Param("lead_in", 0.5, "s", "hold before the first step", lo=0.0, hi=5.0),
        Param("hold_kp", _HOLD_KP, "N·m/rad", "hold of the other joints: proportional gain", lo=0.0, hi=1e4,
              per_joint=True),
        Param("hold_kd", _HOLD_KD, "N·m·s/rad", "hold of the other joints: derivative gain", lo=0.0, hi=1e3,
              per_joint=True),
        Param("max_excursion", 0.3, "rad", "guard: end the excitation when the tested joint is this far from its "
              "start angle", lo=0.01, hi=1.0),
        Param("max_speed", 0.5, "", "guard: end the excitation above this share of the joint's velocity limit",
              lo=0.05, hi=1.0),
        Param("limit_margin", 0.1, "rad", "planned excursion must stay this far inside the joint limits",
              lo=0.0, hi=1.0),
        Param("velocity_cutoff_hz", 20.0, "Hz", "corner of the velocity estimate's low-pass", lo=0.1, hi=500.0),
    )
    mode = TORQUE_MODE

    @classmethod
    def check_params(cls, params: dict) -> None:
        j = JOINTS.index(params["joint"])
        a = params["amplitude"][j]
        cap = MAX_STEP_SHARE * float(EFFORT_LIMIT[j])
        if a > cap:
            raise ValueError(f"amplitude {a:g} N·m on {params['joint']} exceeds {MAX_STEP_SHARE:g} × its effort "
                             f"limit ({cap:g} N·m): identification uses small steps")

    def __init__(self, params: dict, context: ControllerContext) -> None:
        self.j = JOINTS.index(params["joint"])
        self.k = float(params["stiffness"][self.j])
        self.a = float(params["amplitude"][self.j])
        self.levels = int(params["levels"])
        self.segment = float(params["segment"])
        self.lead_in = float(params["lead_in"])
        self.t_end = float(schedule_times(self.lead_in, self.segment, self.levels)[-1])
        self.kp = as_vec(params["hold_kp"])
        self.kd = as_vec(params["hold_kd"])
        self.max_excursion = float(params["max_excursion"])
        self.v_max = float(params["max_speed"]) * float(VELOCITY_LIMIT[self.j])
        self.margin = float(params["limit_margin"])
        self.cutoff_hz = float(params["velocity_cutoff_hz"])
        self.dt = float(context.dt)
        self.v = np.zeros(N_JOINTS)
        self._q_prev = np.zeros(N_JOINTS)
        self._t_prev: float | None = None
        self.q_c = np.zeros(N_JOINTS)
        self.stopped_at: float | None = None  # sim time at which a guard ended the excitation
        self._e = np.zeros(N_JOINTS)
        self._tau = np.zeros(N_JOINTS)

    def reset(self, q0: np.ndarray, q_d0: np.ndarray) -> None:
        travel = 2.0 * self.a / self.k
        qc = float(q0[self.j])
        lo, hi = float(POSITION_LOWER[self.j]) + self.margin, float(POSITION_UPPER[self.j]) - self.margin
        if qc - travel < lo or qc + travel > hi:
            raise ControllerError(
                f"identification of {JOINTS[self.j]} from {qc:.3f} rad plans ±{travel:.3f} rad of travel "
                f"(2 × amplitude / stiffness), which comes within {self.margin:g} rad of its limits "
                f"[{POSITION_LOWER[self.j]:.3f}, {POSITION_UPPER[self.j]:.3f}]: start nearer the middle "
                "(of2 identify --pose) or use a smaller amplitude")
        self.q_c = np.array(q_d0, dtype=float)
        self._q_prev[:] = q0
        self.v[:] = 0.0
        self._t_prev = None
        self.stopped_at = None

    def _velocity(self, t: float, q: np.ndarray) -> np.ndarray:
        """v̂ (rad/s): v ← a v + (1 − a)(q − q_prev)/h, h the time since the previous state
        (the nominal period for the first), a = exp(−2π f_c h)."""
        h = self.dt if self._t_prev is None or not t > self._t_prev else t - self._t_prev
        a = math.exp(-2.0 * math.pi * self.cutoff_hz * h)
        self.v *= a
        self.v += (1.0 - a) / h * (q - self._q_prev)
        self._q_prev[:] = q
        self._t_prev = float(t)
        return self.v

    def step(self, t: float, q: np.ndarray, ref) -> np.ndarray:
        v = self._velocity(t, q)
        np.subtract(ref.q, q, out=self._e)
        tau = self.kp * self._e
        tau -= self.kd * v
        j = self.j
        if self.stopped_at is None and self.lead_in <= t < self.t_end:
            if abs(q[j] - self.q_c[j]) > self.max_excursion or abs(v[j]) > self.v_max:
                self.stopped_at = float(t)
            else:
                u = float(step_torque(t, self.a, self.lead_in, self.segment, self.levels))
                tau[j] = self.k * (self.q_c[j] - q[j]) + u
        self._tau = tau
        return tau.copy()

    def telemetry(self) -> dict[str, list[float]]:
        return {"e": self._e.tolist(), "tau": self._tau.tolist()}


def planned_excursion(amplitude: float, stiffness: float) -> float:
    """The tested joint's largest planned travel from its start angle (rad): the overshoot
    2A/k of an undamped spring released from a step of A."""
    if not (math.isfinite(amplitude) and math.isfinite(stiffness) and stiffness > 0):
        raise ValueError("amplitude and stiffness must be finite, stiffness > 0")
    return 2.0 * amplitude / stiffness

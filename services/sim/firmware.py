"""Emulated Baxter joint firmware: per-joint arithmetic compiled with numba (of2/jit.py).

What runs "inside the robot" every 1 ms control tick, between the JointCommand and the
actuators:

* mode handling as baxter_core_msgs/JointCommand: position (1), torque (3), raw position (4);
* position mode: the speed-ratio rate limiter (baxter_interface ``set_joint_position_speed``)
  moving the PID setpoint toward the commanded angles at most ``speed_ratio`` × the joint's
  velocity limit, then the factory position PID; raw position mode skips the limiter;
* torque mode passes the commanded torque through;
* effort clipping of the controller's torque to :data:`of2.robot.EFFORT_LIMIT`;
* a joint-velocity watch against :data:`of2.robot.VELOCITY_LIMIT`: every tick with a joint
  over its limit is counted (``overspeed_steps``, ``overspeed_peak``); with
  ``velocity_guard="damp"`` the firmware also, in torque mode, drops the part of the
  controller's torque that would speed such a joint up further and brakes it in proportion
  to the excess (:meth:`Firmware._watch_velocity`);
* Baxter-style gravity compensation from the robot's own NOMINAL model (the URDF arm,
  no payload, gravity only) at the measured angles, added to the controller's torque
  in every mode unless switched off; the sum is clipped to the effort limit as well.

Realism switches (:class:`FirmwareOptions`; the defaults are the nominal twin's):

* ``pid_velocity="encoder"``: the PID's derivative uses a first-order low-passed finite
  difference of the (quantised, noisy) encoder positions, as a joint board has, instead
  of the simulator's true velocity;
* ``limiter_feedforward=False``: the speed-ratio limiter's setpoint rate no longer feeds
  the derivative (derivative on the measurement only, as in raw position mode);
* ``velocity_limits="paper"``: e1's limit is the paper's 2 rad/s instead of the URDF's
  1.5 rad/s (limiter and velocity watch); the limits in force are ``Firmware.velocity_limit``;
* ``gravity_payload=True``: the robot's gravity model includes the payload at the
  gripper (Baxter's URDF configuration allows it);
* the S1 spring model (services/sim/effects.py): gravity compensation minus the robot's
  model of the S1 gravity-assist spring.

The speed ratio is Baxter's "proportion of maximum controllable velocity"
(baxter_interface ``set_joint_position_speed``): each joint's setpoint moves toward the
command at most at ``speed_ratio`` × its own velocity limit, independently per joint.

The SEA torque loop that turns the resulting joint-torque demand into motor torque lives
in :mod:`services.sim.actuator`. Joint order [s0, s1, e0, e1, w0, w1, w2]; rad, rad/s, N·m.

A tick's arithmetic is one compiled call (:func:`_firmware_tick`, a loop over the joints,
~1 µs) instead of some twenty numpy calls on 7-element arrays (~20 µs); the numbers are
the same IEEE operations in the same order (docs/performance.md). Mode logic
that is not per-joint arithmetic, validation and the gravity model stay in Python.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from of2.robot import (
    DEFAULT_SPEED_RATIO,
    EFFORT_LIMIT,
    FACTORY_PID_D,
    FACTORY_PID_I,
    FACTORY_PID_P,
    N_JOINTS,
    POSITION_LOWER,
    POSITION_UPPER,
    VELOCITY_LIMIT,
)
from of2 import vocab
from of2.jit import BOOL, F64, I64, MAT, VEC, VOID, kernel
from of2.wire import ACCEPTED_MODES, MODE_NAMES, POSITION_MODE, RAW_POSITION_MODE, TORQUE_MODE

from .actuator import joint_tuple
from .firmware_options import FirmwareOptions
from .model import ARM_LINKS, GRAVITY, rpy_to_quat

VELOCITY_GUARDS = vocab.VELOCITY_GUARD.values
VELOCITY_LIMIT_SOURCES = vocab.VELOCITY_LIMITS.values  # ("urdf", "paper")
E1 = 3  # index of e1 in the joint order
PAPER_E1_VELOCITY_LIMIT = 2.0  # rad/s, what the paper states for e1 (the URDF says 1.5)


def velocity_limits(source: str) -> np.ndarray:
    """Per-joint velocity limits (rad/s, (7,) copy): the URDF's, or with the paper's e1 limit."""
    if source not in VELOCITY_LIMIT_SOURCES:
        raise ValueError(f"velocity_limits must be one of {VELOCITY_LIMIT_SOURCES}, not {source!r}")
    v = VELOCITY_LIMIT.copy()
    if source == "paper":
        v[E1] = PAPER_E1_VELOCITY_LIMIT
    return v


@dataclass(frozen=True)
class PidGains:
    """Joint position PID gains, per joint [s0 … w2].

    u = P·e + I·∫e dt + D·(ṡ − q̇), e = s − q, with s the setpoint. In position mode ṡ is the
    rate limiter's own setpoint rate; in raw position mode ṡ = 0 (derivative on the
    measured velocity, as ros_control's JointPositionController with no velocity target,
    so a step command gives no derivative kick). A low-pass on the derivative term was
    tried (15–30 Hz) and left out: its lag lowered the damping of the SEA loops.

    Attributes:
        p: N·m/rad.
        i: N·m/(rad·s).
        d: N·m·s/rad.
        i_limit: anti-windup bound on the integral term |I·∫e| (N·m); integration also
            stops while the output is saturated in the direction of the error.
    """

    p: tuple[float, ...]
    i: tuple[float, ...]
    d: tuple[float, ...]
    i_limit: tuple[float, ...] = tuple(float(v) for v in 0.5 * EFFORT_LIMIT)

    def __post_init__(self) -> None:
        for f in fields(self):
            arr = joint_tuple("PidGains", f.name, getattr(self, f.name))
            if min(arr) < 0.0:
                raise ValueError(f"PidGains.{f.name} must be finite and >= 0, got {arr}")
            object.__setattr__(self, f.name, arr)


def _t(a: np.ndarray) -> tuple[float, ...]:
    return tuple(float(v) for v in a)


# baxter_simulator's right-arm position-controller gains: the public stand-in for the
# unpublished firmware gains (of2.robot).
PUBLIC_PID_GAINS = PidGains(_t(FACTORY_PID_P), _t(FACTORY_PID_I), _t(FACTORY_PID_D))


PAYLOAD_LINK = "right_gripper"  # the payload body sits at this frame's origin (services/sim/model.py)


class GravityModel:
    """Nominal gravity torques g(q) of the right arm from the URDF numbers (optionally with a
    payload point mass at the gripper frame, ``payload_kg``).

    g(q) is the joint torque that holds the arm still against gravity (MuJoCo's
    ``qfrc_bias`` at zero velocity). Fixed helper links are merged into their moving
    parent (mass and first moment), which is exact for gravity.
    """

    def __init__(self, gravity: tuple[float, float, float] = GRAVITY, payload_kg: float = 0.0):
        if not (math.isfinite(payload_kg) and payload_kg >= 0.0):
            raise ValueError(f"payload_kg must be finite and >= 0, not {payload_kg!r}")
        self.payload_kg = float(payload_kg)
        by_name = {link.name: link for link in ARM_LINKS}

        def moving_ancestor(name: str) -> str | None:
            while name in by_name and by_name[name].joint is None:
                name = by_name[name].parent
            return name if name in by_name else None

        def fixed_chain(name: str, stop: str | None) -> tuple[np.ndarray, np.ndarray]:
            """Rotation and position of link ``name`` in the frame of ``stop`` (fixed joints only)."""
            rot, pos = np.eye(3), np.zeros(3)
            while name != stop and name in by_name:
                link = by_name[name]
                r = _quat_to_mat(rpy_to_quat(*link.rpy))
                rot, pos = r @ rot, r @ pos + np.array(link.xyz)
                name = link.parent
            return rot, pos

        moving = [link for link in ARM_LINKS if link.joint is not None]
        index = {link.name: k for k, link in enumerate(moving)}
        self._mass = np.zeros(N_JOINTS)
        self._moment = np.zeros((N_JOINTS, 3))  # Σ m·c in the moving link's frame (kg·m)
        for link in ARM_LINKS:
            owner = moving_ancestor(link.name)
            if owner is None:
                continue  # the arm mount is welded to the torso: no torque on any joint
            rot, pos = fixed_chain(link.name, owner)
            k = index[owner]
            self._mass[k] += link.inertial.mass
            self._moment[k] += link.inertial.mass * (rot @ np.array(link.inertial.com) + pos)
            if link.name == PAYLOAD_LINK and payload_kg > 0.0:  # a point mass at the gripper frame
                self._mass[k] += payload_kg
                self._moment[k] += payload_kg * pos
        # Joint origins: each moving link's frame in its moving parent's frame (or the torso for s0).
        self._rot0 = np.zeros((N_JOINTS, 3, 3))
        self._pos0 = np.zeros((N_JOINTS, 3))
        for k, link in enumerate(moving):
            parent = moving_ancestor(link.parent)
            rot_p, pos_p = fixed_chain(link.parent, parent)  # parent frame in the moving ancestor (or torso)
            r = _quat_to_mat(rpy_to_quat(*link.rpy))
            self._rot0[k] = rot_p @ r
            self._pos0[k] = rot_p @ np.array(link.xyz) + pos_p
        # Plain float64 arrays for the compiled torque() (_gravity_torque): rotation rows, origins,
        # first moments, masses, −g.
        self._neg_g = -np.array(gravity, dtype=float)
        self._rot0_rows = np.ascontiguousarray(self._rot0.reshape(N_JOINTS, 9))
        self._work = np.empty((N_JOINTS, 9))  # scratch of _gravity_torque (one caller at a time)

    def torque(self, q: np.ndarray) -> np.ndarray:
        """Holding torque g(q) (N·m, new (7,) array) at joint angles ``q`` (rad, shape (7,)).

        Forward pass: joint origins p_j, axes z_j and link first moments m_j·c_j in the
        torso frame. Backward pass: τ_j = (−g) · (z_j × Σ_{i≥j} m_i (c_i − p_j)).
        """
        out = np.empty(N_JOINTS)
        _gravity_torque(_vector("q", q), self._rot0_rows, self._pos0, self._moment, self._mass, self._neg_g,
                        self._work, out)
        return out


def _gravity_torque(q, rot0, pos0, moment, mass, neg_g, work, out):
    """:meth:`GravityModel.torque` in scalar arithmetic: out (N·m, (7,)) at q (rad, (7,)).

    rot0 (7, 9): each joint's fixed rotation A_k (row-major); pos0, moment (7, 3): its origin
    in the parent frame and the link's first moment Σ m·c (kg·m) in its own frame; mass (7,)
    kg; neg_g (3,) −gravity (m/s²); work (7, 9) scratch for the axes, origins, moments.
    """
    r00 = r11 = r22 = 1.0
    r01 = r02 = r10 = r12 = r20 = r21 = 0.0
    px = py = pz = 0.0
    n = q.shape[0]
    for k in range(n):
        m = mass[k]
        px += r00 * pos0[k, 0] + r01 * pos0[k, 1] + r02 * pos0[k, 2]
        py += r10 * pos0[k, 0] + r11 * pos0[k, 1] + r12 * pos0[k, 2]
        pz += r20 * pos0[k, 0] + r21 * pos0[k, 1] + r22 * pos0[k, 2]
        c, sn = math.cos(q[k]), math.sin(q[k])
        # local rotation A_k · Rz(q_k)
        a0, a1, a2, a3, a4, a5, a6, a7, a8 = (rot0[k, 0], rot0[k, 1], rot0[k, 2], rot0[k, 3], rot0[k, 4],
                                              rot0[k, 5], rot0[k, 6], rot0[k, 7], rot0[k, 8])
        l00, l01, l02 = c * a0 + sn * a1, c * a1 - sn * a0, a2
        l10, l11, l12 = c * a3 + sn * a4, c * a4 - sn * a3, a5
        l20, l21, l22 = c * a6 + sn * a7, c * a7 - sn * a6, a8
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = (
            r00 * l00 + r01 * l10 + r02 * l20, r00 * l01 + r01 * l11 + r02 * l21, r00 * l02 + r01 * l12 + r02 * l22,
            r10 * l00 + r11 * l10 + r12 * l20, r10 * l01 + r11 * l11 + r12 * l21, r10 * l02 + r11 * l12 + r12 * l22,
            r20 * l00 + r21 * l10 + r22 * l20, r20 * l01 + r21 * l11 + r22 * l21, r20 * l02 + r21 * l12 + r22 * l22)
        work[k, 0], work[k, 1], work[k, 2] = r02, r12, r22  # axis z_k
        work[k, 3], work[k, 4], work[k, 5] = px, py, pz  # origin p_k
        s0, s1, s2 = moment[k, 0], moment[k, 1], moment[k, 2]
        work[k, 6] = m * px + r00 * s0 + r01 * s1 + r02 * s2  # first moment m_k c_k
        work[k, 7] = m * py + r10 * s0 + r11 * s1 + r12 * s2
        work[k, 8] = m * pz + r20 * s0 + r21 * s1 + r22 * s2
    gx, gy, gz = neg_g[0], neg_g[1], neg_g[2]
    sx = sy = sz = smass = 0.0
    for k in range(n - 1, -1, -1):
        sx, sy, sz = sx + work[k, 6], sy + work[k, 7], sz + work[k, 8]
        smass += mass[k]
        z0, z1, z2 = work[k, 0], work[k, 1], work[k, 2]
        lx, ly, lz = sx - smass * work[k, 3], sy - smass * work[k, 4], sz - smass * work[k, 5]
        out[k] = gx * (z1 * lz - z2 * ly) + gy * (z2 * lx - z0 * lz) + gz * (z0 * ly - z1 * lx)


_gravity_torque = kernel(VOID(VEC, MAT, MAT, MAT, VEC, VEC, MAT, VEC))(_gravity_torque)


def _quat_to_mat(q: tuple[float, float, float, float]) -> np.ndarray:
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


@dataclass(frozen=True)
class FirmwareOutput:
    """One control tick's torques (N·m, shape (7,) each).

    Attributes:
        commanded_effort: the controller's torque after clipping: the command in torque
            mode, the PID output in position modes.
        gravity_effort: gravity compensation added (zeros when switched off).
        joint_torque: the joint-torque demand sent to the actuators,
            clip(commanded_effort + gravity_effort).
        setpoint: the PID setpoint after the rate limiter (rad); the measured angles in
            torque mode.
    """

    commanded_effort: np.ndarray
    gravity_effort: np.ndarray
    joint_torque: np.ndarray
    setpoint: np.ndarray


# --- the compiled tick -------------------------------------------------------------------
# Rows of the parameter block ``par`` (9, 7), fixed at construction, and of the state block
# ``st`` (5, 7) that a tick updates in place; Firmware's private arrays are views of them.
_P, _I, _D, _I_BOUND, _VMAX, _GUARD_GAIN, _EFFORT, _POS_LO, _POS_HI = range(9)
_CMD, _SETPOINT, _INTEGRAL, _Q_PREV, _V_EST = range(5)
# Rows of a tick's output block (4, 7): the fields of FirmwareOutput.
_OUT_TAU, _OUT_GRAV, _OUT_TOTAL, _OUT_SETPOINT = range(4)
# What _firmware_tick returns.
TICK_OK, TICK_OVERSPEED, TICK_NONFINITE = 0, 1, -1


def _clip(x, lo, hi):
    """np.minimum(np.maximum(x, lo), hi) for one finite float."""
    if x < lo:
        x = lo
    if x > hi:
        x = hi
    return x


_clip = kernel(F64(F64, F64, F64))(_clip)


def _pid_joint(e, e_dot, j, par, st, dt):
    """One joint's PID torque (N·m, clipped); updates the joint's integral st[_INTEGRAL, j].

    u = P·e + I·∫e dt + D·ė with conditional integration (the integral is held while the
    output is saturated and the error would push it further) and the integral bounded so
    that |I·∫e| ≤ i_limit (anti-windup). e in rad, ė in rad/s.
    """
    limit = par[_EFFORT, j]
    i_gain = par[_I, j]
    pd = par[_P, j] * e + par[_D, j] * e_dot
    integral = st[_INTEGRAL, j]
    unclipped = pd + i_gain * integral
    if not (abs(unclipped) >= limit and unclipped * e > 0.0):
        integral = integral + e * dt
    bound = par[_I_BOUND, j]
    integral = _clip(integral, -bound, bound)
    st[_INTEGRAL, j] = integral
    return _clip(pd + i_gain * integral, -limit, limit)


_pid_joint = kernel(F64(F64, F64, I64, MAT, MAT, F64))(_pid_joint)


def _firmware_tick(mode, prev_mode, command, q, qd, grav, par, st, peak, out,
                   speed_ratio, dt, alpha, encoder_velocity, feedforward, damp, primed):
    """One firmware tick over the 7 joints (see :meth:`Firmware.step`), in place.

    Args:
        mode, prev_mode: this tick's and the previous tick's mode (of2.wire codes).
        command: (7,) rad (position modes) or N·m (torque mode), not yet validated.
        q, qd: (7,) measured angles (rad) and velocities (rad/s).
        grav: (7,) gravity compensation to add (N·m; zeros when switched off).
        par: (9, 7) parameter rows ``_P … _POS_HI``; st: (5, 7) state rows ``_CMD … _V_EST``.
        peak: (7,) ``Firmware.overspeed_peak``, raised in place.
        out: (4, 7) written with the rows of FirmwareOutput.
        speed_ratio, dt (s), alpha: limiter ratio, period, velocity-filter coefficient.
        encoder_velocity, feedforward, damp, primed: FirmwareOptions.pid_velocity ==
            "encoder", .limiter_feedforward, velocity_guard == "damp", and whether the
            velocity filter has a previous sample.

    Returns:
        TICK_NONFINITE (nothing changed) if the command is not finite, else TICK_OVERSPEED
        when some |q̇_j| exceeds its limit, else TICK_OK.
    """
    n = command.shape[0]
    for j in range(n):
        if not math.isfinite(command[j]):
            return TICK_NONFINITE
    tau = out[_OUT_TAU]
    # The velocity the PID's derivative sees: the true one, or the encoder's filtered Δq/dt
    # (v ← v + α (Δq/dt − v)); the filter runs in every mode for a bumpless return.
    v = qd
    if encoder_velocity:
        for j in range(n):
            if not primed:  # first tick after a reset: no difference yet, at rest
                st[_Q_PREV, j] = q[j]
            raw = (q[j] - st[_Q_PREV, j]) / dt
            st[_Q_PREV, j] = q[j]
            st[_V_EST, j] = st[_V_EST, j] + alpha * (raw - st[_V_EST, j])
        v = st[_V_EST]
    if mode == TORQUE_MODE:
        for j in range(n):
            st[_SETPOINT, j] = q[j]
            st[_INTEGRAL, j] = 0.0
            limit = par[_EFFORT, j]
            tau[j] = _clip(command[j], -limit, limit)
    else:
        for j in range(n):
            if prev_mode == TORQUE_MODE:  # bumpless entry into position control
                st[_SETPOINT, j] = q[j]
                st[_INTEGRAL, j] = 0.0
            target = _clip(command[j], par[_POS_LO, j], par[_POS_HI, j])
            st[_CMD, j] = target
            if mode == RAW_POSITION_MODE:
                # Raw: the command is the setpoint; derivative on the measurement only (as
                # ros_control's JointPositionController), so a step command gives no kick.
                st[_SETPOINT, j] = target
                rate = 0.0
            else:
                # Position: the limiter is the setpoint interpolator; its own rate (at most
                # speed_ratio × velocity limit) feeds the derivative term, so a ramp is
                # tracked without the lag D·q̇/P of a derivative on the measurement.
                max_step = speed_ratio * par[_VMAX, j] * dt
                step = _clip(target - st[_SETPOINT, j], -max_step, max_step)
                st[_SETPOINT, j] = st[_SETPOINT, j] + step
                rate = step / dt if feedforward else 0.0
            tau[j] = _pid_joint(st[_SETPOINT, j] - q[j], rate - v[j], j, par, st, dt)
    # Velocity watch (Firmware.step): count; in torque mode with the "damp" guard keep only
    # the part of τ_j opposing the motion and brake −sign(q̇_j)·(τ_max,j / v_j)·(|q̇_j| − v_j).
    result = TICK_OK
    for j in range(n):
        speed = abs(qd[j])
        vmax = par[_VMAX, j]
        if speed > vmax:
            result = TICK_OVERSPEED
            ratio = speed / vmax
            if ratio > peak[j]:
                peak[j] = ratio
            if damp and mode == TORQUE_MODE:
                direction = 1.0 if qd[j] > 0.0 else -1.0
                kept = 0.0 if tau[j] * direction > 0.0 else tau[j]
                limit = par[_EFFORT, j]
                tau[j] = _clip(kept - direction * par[_GUARD_GAIN, j] * (speed - vmax), -limit, limit)
    for j in range(n):
        limit = par[_EFFORT, j]
        out[_OUT_GRAV, j] = grav[j]
        out[_OUT_TOTAL, j] = _clip(tau[j] + grav[j], -limit, limit)
        out[_OUT_SETPOINT, j] = st[_SETPOINT, j]
    return result


_firmware_tick = kernel(I64(I64, I64, VEC, VEC, VEC, VEC, MAT, MAT, VEC, MAT,
                                 F64, F64, F64, BOOL, BOOL, BOOL, BOOL))(_firmware_tick)


_SHAPE = (N_JOINTS,)


def _vector(name: str, value) -> np.ndarray:
    """``value`` as a writable C-contiguous float64 (7,) array (itself when it already is one)."""
    a = np.ascontiguousarray(value, dtype=float)
    if a.shape != _SHAPE:
        raise ValueError(f"{name} must have shape ({N_JOINTS},), not {a.shape}")
    return a if a.flags.writeable else a.copy()


def frozen_record(cls, **fields):
    """An instance of the frozen dataclass ``cls`` with ``fields`` (all of them), set directly.

    The generated ``__init__`` of a frozen dataclass sets each field through
    ``object.__setattr__`` (~1.2 µs for 4 fields, ~1.9 µs for 7, measured); the 1 kHz path
    builds its result records (FirmwareOutput, physics.SimState) this way instead. The
    object is the same: same fields, and still frozen to its users. Only for dataclasses
    without ``__post_init__``, ``__slots__`` or defaults that matter.
    """
    obj = object.__new__(cls)
    obj.__dict__.update(fields)
    return obj


class Firmware:
    """Baxter's joint-level firmware for one arm; call :meth:`step` once per control tick.

    Args:
        gains: position PID gains.
        speed_ratio: position-mode speed ratio in [0, 1] (fraction of VELOCITY_LIMIT).
        gravity_comp: add nominal gravity compensation.
        dt: control period (s).
        velocity_guard: ``"monitor"`` (count joints over VELOCITY_LIMIT) or ``"damp"``
            (count, and limit the torque-mode torque on them); see :meth:`step`.
        options: realism switches (:class:`FirmwareOptions`); default all at their defaults.
        payload_kg: payload the robot's gravity model includes when ``options.gravity_payload``.
        spring_model: the robot's model of the S1 spring, q (rad, (7,)) → torque (N·m, (7,)),
            subtracted from the gravity compensation; None = no S1 spring.
    """

    def __init__(self, gains: PidGains, speed_ratio: float = DEFAULT_SPEED_RATIO, gravity_comp: bool = True,
                 dt: float = 0.001, velocity_guard: str = "monitor", options: FirmwareOptions | None = None,
                 payload_kg: float = 0.0, spring_model=None):
        self.options = FirmwareOptions() if options is None else options
        if not isinstance(self.options, FirmwareOptions):
            raise ValueError(f"options must be a FirmwareOptions, not {type(self.options).__name__}")
        # The robot's own model of the S1 spring (a callable q → (7,) N·m), subtracted from
        # the gravity compensation; None = no spring in the robot.
        self.spring_model = spring_model
        if velocity_guard not in VELOCITY_GUARDS:
            raise ValueError(f"velocity_guard must be one of {VELOCITY_GUARDS}, not {velocity_guard!r}")
        self.velocity_guard = velocity_guard
        self.overspeed_steps = 0  # ticks with some |q̇_j| > VELOCITY_LIMIT_j since the last reset
        self.overspeed_peak = np.zeros(N_JOINTS)  # max |q̇_j| / VELOCITY_LIMIT_j seen over the limit
        if not (0.0 <= speed_ratio <= 1.0):
            raise ValueError(f"speed_ratio must be in [0, 1], not {speed_ratio!r}")
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be > 0 s, not {dt!r}")
        self.gains = gains
        self.speed_ratio = float(speed_ratio)
        self.gravity_comp = bool(gravity_comp)
        self.dt = float(dt)
        self.gravity_model = GravityModel(payload_kg=payload_kg if self.options.gravity_payload else 0.0)
        self._use_encoder_velocity = self.options.pid_velocity == "encoder"
        # first-order low-pass on the finite difference: v ← v + α (Δq/dt − v)
        self._alpha = 1.0 - math.exp(-2.0 * math.pi * self.options.velocity_filter_hz * self.dt)
        self._v_primed = False
        # Parameters of the compiled tick, one row each (see _P … _POS_HI).
        par = np.zeros((9, N_JOINTS))
        par[_P], par[_I], par[_D] = gains.p, gains.i, gains.d
        # bound on ∫e dt (rad·s) so that |I·∫e| ≤ i_limit; joints without I keep no integral
        np.divide(np.array(gains.i_limit), par[_I], out=par[_I_BOUND], where=par[_I] > 0.0)
        par[_VMAX] = velocity_limits(self.options.velocity_limits)
        par[_GUARD_GAIN] = EFFORT_LIMIT / par[_VMAX]  # the damp guard's brake (N·m·s/rad): full effort at 2× the limit
        par[_EFFORT], par[_POS_LO], par[_POS_HI] = EFFORT_LIMIT, POSITION_LOWER, POSITION_UPPER
        self._par = par
        self.velocity_limit = par[_VMAX]  # rad/s, (7,): the limits in force (limiter, velocity watch)
        self.velocity_limit.flags.writeable = False
        # The tick's state (rows _CMD … _V_EST), updated in place; the attributes are views.
        self._st = np.zeros((5, N_JOINTS))
        self._command, self._setpoint, self._integral, self._q_prev, self._v_est = self._st
        self._damp = velocity_guard == "damp"
        self.mode = POSITION_MODE

    def reset(self, q: np.ndarray) -> None:
        """Enable the arm at rest holding angles ``q`` (rad) in position mode, counters cleared."""
        self.overspeed_steps = 0
        self.overspeed_peak = np.zeros(N_JOINTS)
        self._v_est[:] = 0.0
        self._v_primed = False
        self.hold(q)

    def set_model_payload(self, kg: float) -> None:
        """Tell the robot's gravity model the payload (kg); ignored unless ``gravity_payload``."""
        if self.options.gravity_payload:
            self.gravity_model = GravityModel(payload_kg=float(kg))

    @property
    def velocity_estimate(self) -> np.ndarray:
        """The encoder-derived velocity the PID uses with ``pid_velocity="encoder"`` (rad/s, copy)."""
        return self._v_est.copy()

    def gravity_compensation(self, q: np.ndarray) -> np.ndarray:
        """What the robot adds (N·m, (7,)): its gravity model minus its S1 spring model."""
        g = self.gravity_model.torque(q)
        if self.spring_model is not None:
            g = g - self.spring_model(q)
        return g

    def hold(self, q: np.ndarray) -> np.ndarray:
        """Switch to position mode holding ``q`` (rad, (7,)); returns the held angles (copy)."""
        q = np.clip(np.asarray(q, dtype=float), POSITION_LOWER, POSITION_UPPER)
        self.mode = POSITION_MODE
        self._command[:] = q
        self._setpoint[:] = q
        self._integral[:] = 0.0
        return q.copy()

    def set_speed_ratio(self, ratio: float) -> None:
        """Position-mode speed ratio in [0, 1]."""
        if not (math.isfinite(ratio) and 0.0 <= ratio <= 1.0):
            raise ValueError(f"speed_ratio must be in [0, 1], not {ratio!r}")
        self.speed_ratio = float(ratio)

    @property
    def setpoint(self) -> np.ndarray:
        """Current PID setpoint (rad, copy)."""
        return self._setpoint.copy()

    def step(self, mode: int, command: np.ndarray, q: np.ndarray, qd: np.ndarray) -> FirmwareOutput:
        """One control tick.

        Torque mode clips the command to the effort limit; position mode moves the setpoint
        toward the (position-limited) command by at most ``speed_ratio`` × the velocity
        limit × dt and runs the PID (u = P·e + I·∫e dt + D·(ṡ − q̇), conditional integration,
        |I·∫e| ≤ i_limit); raw position mode takes the command as the setpoint (ṡ = 0).
        Then the velocity watch: every tick with some |q̇_j| > v_j is counted
        (``overspeed_steps``, ``overspeed_peak``); with ``velocity_guard="damp"``, in torque
        mode, each such joint keeps only the part of τ_j that opposes the motion plus a brake
        −sign(q̇_j)·(τ_max,j / v_j)·(|q̇_j| − v_j) (full effort at twice the limit), clipped to
        the effort limit. Position modes are left alone there: their setpoints already move
        at most at the limit (speed ratio ≤ 1). Finally the gravity compensation is added
        and the sum clipped to the effort limit.

        Args:
            mode: POSITION_MODE, TORQUE_MODE or RAW_POSITION_MODE (of2.wire).
            command: joint angles (rad) in position modes, joint torques (N·m) in torque mode; (7,).
            q: measured joint angles (rad), (7,).
            qd: measured joint velocities (rad/s), (7,).

        Returns:
            This tick's torques (fresh arrays).

        Raises:
            ValueError: unknown mode, wrong shape or non-finite command (state unchanged).
        """
        if mode not in ACCEPTED_MODES:
            raise ValueError(f"mode must be one of {ACCEPTED_MODES} ({MODE_NAMES}), not {mode!r}")
        # The 1 kHz path takes (7,) float64 arrays as they are; anything else is converted or
        # refused by _vector, here for the shape and below (TypeError) for what the compiled
        # tick does not take as it is: another dtype or layout, a read-only array.
        if type(command) is not np.ndarray or command.shape != _SHAPE:
            command = _vector("command", command)
        if type(q) is not np.ndarray or q.shape != _SHAPE:
            q = _vector("q", q)
        if type(qd) is not np.ndarray or qd.shape != _SHAPE:
            qd = _vector("qd", qd)
        grav = self.gravity_compensation(q) if self.gravity_comp else _ZEROS
        out = np.empty((4, N_JOINTS))
        try:
            result = _firmware_tick(int(mode), self.mode, command, q, qd, grav, self._par, self._st,
                                    self.overspeed_peak, out, self.speed_ratio, self.dt, self._alpha,
                                    self._use_encoder_velocity, self.options.limiter_feedforward, self._damp,
                                    self._v_primed)
        except TypeError:
            command, q, qd = _vector("command", command), _vector("q", q), _vector("qd", qd)
            grav = _vector("gravity compensation", grav)
            result = _firmware_tick(int(mode), self.mode, command, q, qd, grav, self._par, self._st,
                                    self.overspeed_peak, out, self.speed_ratio, self.dt, self._alpha,
                                    self._use_encoder_velocity, self.options.limiter_feedforward, self._damp,
                                    self._v_primed)
        if result == TICK_NONFINITE:
            raise ValueError(f"command must be finite, got {command.tolist()}")
        self.mode = mode
        self._v_primed = self._use_encoder_velocity
        if result == TICK_OVERSPEED:
            self.overspeed_steps += 1
        return frozen_record(FirmwareOutput, commanded_effort=out[_OUT_TAU], gravity_effort=out[_OUT_GRAV],
                             joint_torque=out[_OUT_TOTAL], setpoint=out[_OUT_SETPOINT])


_ZEROS = np.zeros(N_JOINTS)  # the gravity compensation when switched off (never written)

# --- Openly retuned gains -------------------------------------------------------------
# The public gains ring or go unstable in our model at 1 kHz, so the emulated factory PID
# uses the gains below. Measured with BaxterSim (raw 0.02 rad step per joint
# at PAPER_Q0, encoder quantisation off) and with the eigenvalues of the linearised
# closed loop (one-step map of BaxterSim, 25 configurations within the limits):
#
# Rigid actuators (with reflected motor inertia): the public D gains are 1–2 orders too
# small for the link inertias: overshoot s1 70 %, e0 56 %, e1 26 %, w0 78 %, w1 67 %,
# w2 76 %; least-damped closed-loop mode ζ = 0.02 (13 Hz). Without the motor inertia
# (bare URDF links) e0 is unstable outright at some configurations (P·h/2 > D + 0.7).
# Retune: every P and I kept; D raised to the value minimising the 2 % settling time
# with ≤ 5 % overshoot over the joint's inertia range (s0 keeps its public 100; s1 and
# e1 higher still, so that 0.2 rad steps that saturate the effort limit against gravity
# overshoot ≤ 4 % instead of 74 % / 30 %). Result: overshoot ≤ 2 % (0.02 rad) and
# ≤ 4 % (0.2 rad) at PAPER_Q0 and a second pose, least-damped mode ζ ≥ 0.76.
TUNED_PID_GAINS_RIGID = PidGains(_t(FACTORY_PID_P), _t(FACTORY_PID_I), (100.0, 600.0, 97.0, 150.0, 10.9, 9.4, 7.0))

# Series-elastic actuators: with the public gains every joint goes into a limit cycle
# (0.02 rad step: 60–900 % overshoot, 0.02–0.4 rad peak-to-peak ringing; linearised
# spectral radius 1.04, an unstable 36 Hz mode). A link-position PID acts through the
# torque loop and the 843 / 250 N·m/rad springs; stiffness gains of 5–40× the spring
# rate (s1 10000, e1 5500, w2 1000 N·m/rad) destabilise the motor–spring modes, and
# no D rescues them. Retune: P and D lowered to the largest values found (Nelder–Mead on
# the linearised closed loop at PAPER_Q0 and 5 random configurations) for which every
# mode below 10 Hz has ζ ≥ 0.5 and every mode ζ ≥ 0.2; checked at 24 further
# configurations (all stable, slow modes ζ ≥ 0.5, motor–spring modes ζ ≥ 0.09). Then
# wrist D raised (w0 1.8 → 3.5, w1 2.7 → 4.5) and w2 P lowered 862 → 500 (its 0.02 rad
# step saturated the 15 N·m limit), until 0.02 rad steps overshoot ≤ 3 %. Result:
# overshoot ≤ 6.5 % for 0.02 and 0.2 rad steps, 2 % settling 0.01 s (w2) to 0.64 s (e0).
# I kept public. These gains assume the default SeaParams; retune if you change them.
TUNED_PID_GAINS_SEA = PidGains((305.0, 1350.0, 191.0, 923.0, 314.0, 322.0, 500.0), _t(FACTORY_PID_I),
                               (44.4, 109.0, 17.7, 40.0, 3.5, 4.5, 2.0))


def tuned_pid_gains(actuator: str) -> PidGains:
    """The emulated factory PID gains for an actuator model (``"rigid"`` or ``"sea"``)."""
    if actuator == "rigid":
        return TUNED_PID_GAINS_RIGID
    if actuator == "sea":
        return TUNED_PID_GAINS_SEA
    raise ValueError(f"actuator must be 'rigid' or 'sea', not {actuator!r}")

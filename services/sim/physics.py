"""MuJoCo simulation of Baxter's right arm behind its emulated firmware.

:class:`BaxterSim` owns one MuJoCo model built by :func:`services.sim.model.build_mjcf`,
the :class:`services.sim.firmware.Firmware` and, for series-elastic actuators, the SEA torque
loop (:func:`services.sim.actuator.sea_motor_torque`). One :meth:`BaxterSim.step` is one
control tick and one physics step (1 ms by default).

Joint order [s0, s1, e0, e1, w0, w1, w2]; angles rad, velocities rad/s, torques N·m,
forces N, positions m, quaternions (w, x, y, z), all in the torso (world) frame.

Measurement model: reported and controlled-on positions are the true link angles plus
optional Gaussian noise, then quantised to the encoder resolution. Velocities are the
true link velocities (Baxter reports a filtered estimate; we do not model its error).
The SEA torque loop reads the true spring deflection.

The per-joint arithmetic around ``mj_step`` (torque loop, finite checks, encoder
measurement, joint effort) is compiled with numba (of2/jit.py) and works in place
on MuJoCo's MjData arrays, which are numpy views: bit-identical to the numpy it replaced.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from of2.errors import OF2Error
from of2.jit import F64, I64, MAT, VEC, VOID, kernel, types
from of2.robot import DEFAULT_SPEED_RATIO, ENCODER_RESOLUTION, JOINTS, N_JOINTS, POSITION_LOWER, POSITION_UPPER

from .actuator import SeaParams, sea_motor_torque
from .effects import EffectParams, JointEffects, S1Spring, torque_speed_envelope
from .firmware import (VELOCITY_GUARDS, Firmware, FirmwareOptions, GravityModel, PidGains, frozen_record,
                       tuned_pid_gains)
from .model import ACTUATORS, INTEGRATOR, LINK_NAMES, build_mjcf, payload_inertia


class SimError(OF2Error):
    """Base of errors raised by the simulator."""


class InvalidPhysicsState(SimError):
    """MuJoCo flagged the state (bad qacc, contact/constraint overflow, …) or it is not finite."""


# MuJoCo warnings that mean the state can no longer be trusted (dm_control raises on the same).
_FATAL_WARNINGS = np.array([
    int(mujoco.mjtWarning.mjWARN_BADQACC),
    int(mujoco.mjtWarning.mjWARN_BADQVEL),
    int(mujoco.mjtWarning.mjWARN_BADQPOS),
    int(mujoco.mjtWarning.mjWARN_BADCTRL),
    int(mujoco.mjtWarning.mjWARN_CONTACTFULL),
    int(mujoco.mjtWarning.mjWARN_CNSTRFULL),
])


# --- compiled per-joint arithmetic (of2/jit.py) ------------------------------------
# Rows of BaxterSim._adr (int64 (5, 7)): MjData addresses of each joint's link angle, motor
# angle, link velocity, motor velocity and actuator. Rows of BaxterSim._sea_par (4, 7):
# spring stiffness k_s, torque-loop K_p and K_d, spring damping b_s (services/sim/actuator.py).
_LINK_Q, _MOTOR_Q, _LINK_V, _MOTOR_V, _ACT = range(5)
_K_S, _K_P, _K_D, _B_S = range(4)
_STRIDED = types.Array(types.float64, 1, "A")  # a strided MjData view such as qpos[1::2]
_WARNINGS = types.Array(types.int32, 1, "A")  # MjData.warning.number (a field of a record array)
_MASK = types.Array(types.int32, 1, "C")
_ADR = types.Array(types.int64, 2, "C")
_CHECK_OK, _CHECK_WARNING, _CHECK_NONFINITE = 0, 1, 2

_NO_NOISE = np.zeros(N_JOINTS)  # never written
_STATE_SHAPE = (5, N_JOINTS)  # BaxterSim.state_into: position, velocity, effort, commanded, gravity
_sea_torque = kernel(F64(F64, F64, F64, F64, F64, F64))(sea_motor_torque)


def _drive_sea(tau, qpos, qvel, qd, adr, sea, ctrl):
    """SEA torque loop of every joint into ``ctrl``: τ_m,j from τ_des = ``tau`` (N·m, (7,)), the
    spring deflection θ − q from ``qpos`` and its rate θ̇ − q̇ from ``qvel`` minus ``qd``."""
    for j in range(tau.shape[0]):
        deflection = qpos[adr[_MOTOR_Q, j]] - qpos[adr[_LINK_Q, j]]
        rate = qvel[adr[_MOTOR_V, j]] - qd[j]
        ctrl[adr[_ACT, j]] = _sea_torque(tau[j], sea[_K_S, j], sea[_K_P, j], sea[_K_D, j], deflection, rate)


_drive_sea = kernel(VOID(VEC, VEC, VEC, VEC, _ADR, MAT, VEC))(_drive_sea)


def _spring_torque_into(qpos, qvel, adr, sea, out):
    """Actual SEA joint torque k_s (θ − q) + b_s (θ̇ − q̇) (N·m) of every joint into ``out`` (7,)."""
    for j in range(out.shape[0]):
        out[j] = (sea[_K_S, j] * (qpos[adr[_MOTOR_Q, j]] - qpos[adr[_LINK_Q, j]])
                  + sea[_B_S, j] * (qvel[adr[_MOTOR_V, j]] - qvel[adr[_LINK_V, j]]))


_spring_torque_into = kernel(VOID(VEC, VEC, _ADR, MAT, VEC))(_spring_torque_into)


def _check_state(warnings, fatal, qpos, qvel):
    """_CHECK_WARNING if a fatal MuJoCo warning was counted, _CHECK_NONFINITE if qpos/qvel hold
    NaN/inf (their sum of squares is then not finite), else _CHECK_OK."""
    for i in range(warnings.shape[0]):
        if warnings[i] * fatal[i] != 0:
            return _CHECK_WARNING
    total = 0.0
    for i in range(qpos.shape[0]):
        total += qpos[i] * qpos[i]
    for i in range(qvel.shape[0]):
        total += qvel[i] * qvel[i]
    if not math.isfinite(total):
        return _CHECK_NONFINITE
    return _CHECK_OK


_check_state = kernel(I64(_WARNINGS, _MASK, VEC, VEC))(_check_state)


def _measure_into(q, noise, add_noise, quantum, out):
    """Encoder reading of true angles ``q`` (rad): plus ``noise`` (rad) if ``add_noise``, then
    round(q / quantum) · quantum (half to even, as np.round) if ``quantum`` > 0; into ``out``."""
    for j in range(out.shape[0]):
        x = q[j]
        if add_noise:
            x = x + noise[j]
        if quantum > 0.0:
            x = np.rint(x / quantum) * quantum
        out[j] = x


_measure_into = kernel(VOID(_STRIDED, VEC, types.boolean, F64, VEC))(_measure_into)


def _check_and_measure(warnings, fatal, qpos, qvel, q, noise, add_noise, quantum, out):
    """The end of a step in one call: :func:`_check_state` of the new state, and only when
    it is _CHECK_OK the encoder reading of the link angles ``q`` into ``out``
    (:func:`_measure_into`). Returns the check's code."""
    code = _check_state(warnings, fatal, qpos, qvel)
    if code == _CHECK_OK:
        _measure_into(q, noise, add_noise, quantum, out)
    return code


_check_and_measure = kernel(I64(_WARNINGS, _MASK, VEC, VEC, _STRIDED, VEC, types.boolean, F64, VEC)
                            )(_check_and_measure)


def _state_into(meas_q, link_v, qpos, qvel, adr, sea, is_sea, applied, cmd, grav, out):
    """The joint state's rows into ``out`` (5, 7): measured angles ``meas_q``, link velocities
    ``link_v`` (a strided MjData view), the actual joint torque (the SEA spring torque of
    :func:`_spring_torque_into` when ``is_sea``, else the applied torque ``applied``), the
    commanded effort ``cmd`` and the gravity compensation ``grav``."""
    n = out.shape[1]
    for j in range(n):
        out[0, j] = meas_q[j]
        out[1, j] = link_v[j]
        out[3, j] = cmd[j]
        out[4, j] = grav[j]
    if is_sea:
        for j in range(n):
            out[2, j] = (sea[_K_S, j] * (qpos[adr[_MOTOR_Q, j]] - qpos[adr[_LINK_Q, j]])
                         + sea[_B_S, j] * (qvel[adr[_MOTOR_V, j]] - qvel[adr[_LINK_V, j]]))
    else:
        for j in range(n):
            out[2, j] = applied[j]


_state_into = kernel(VOID(VEC, _STRIDED, VEC, VEC, _ADR, MAT, types.boolean, VEC, VEC, VEC, MAT))(_state_into)


def _addresses(m: mujoco.MjModel, prefix: str, kind: str) -> np.ndarray:
    """``qposadr`` or ``dofadr`` of the joints ``{prefix}_{s0 … w2}``, (7,) int."""
    return np.array([getattr(m.joint(f"{prefix}_{j}"), kind)[0] for j in JOINTS])


def view_of(a: np.ndarray, index: slice | np.ndarray) -> np.ndarray:
    """``a[index]`` as a view that follows ``a`` (``index`` must be a slice: our MJCF's
    joints always sit at evenly spaced addresses, :func:`as_index`)."""
    if not isinstance(index, slice):
        raise SimError(f"joint addresses {index.tolist()} are not evenly spaced; the step path needs views")
    return a[index]


def as_index(adr: np.ndarray) -> slice | np.ndarray:
    """A slice for evenly spaced addresses (indexing then gives a view, not a gathered
    copy: ~0.1 µs instead of ~0.5 µs per access on the step path), else the array."""
    adr = np.asarray(adr, dtype=int)
    if adr.size >= 2:
        stride = int(adr[1] - adr[0])
        if stride > 0 and np.array_equal(adr, adr[0] + stride * np.arange(adr.size)):
            return slice(int(adr[0]), int(adr[-1]) + 1, stride)
    return adr


@dataclass(frozen=True)
class SimConfig:
    """Simulation settings, validated at construction.

    Attributes:
        actuator: ``"sea"`` (series elastic, default) or ``"rigid"`` (ideal torque source).
        payload_kg: mass at the hand (kg, ≥ 0), outside the firmware's gravity model.
        timestep: physics and control period (s), > 0 and ≤ 0.01.
        speed_ratio: position-mode speed ratio in [0, 1].
        gravity_comp: the firmware adds nominal gravity compensation.
        encoder_resolution: position quantum (rad, ≥ 0; 0 = no quantisation).
        encoder_noise_std: standard deviation of Gaussian position noise (rad, ≥ 0).
        seed: seed of the encoder-noise generator.
        sea: series-elastic actuator parameters (used when ``actuator == "sea"``).
        pid: firmware position PID gains; None (default) picks the openly retuned factory
            gains for the actuator model (services.sim.firmware.TUNED_PID_GAINS_RIGID / _SEA).
        table: put the table in front of the robot.
        pick_object: put the free pick-and-place box on the table (needs ``table``).
        rigid_armature: rigid actuators carry the motor's reflected inertia
            (``sea.motor_inertia``) as joint armature; False = bare URDF links.
        integrator: MuJoCo integrator (``implicitfast``, ``implicit``, ``RK4``, ``Euler``).
        velocity_guard: the firmware's joint-velocity limit handling, ``"monitor"`` (count
            ticks over of2.robot.VELOCITY_LIMIT) or ``"damp"`` (also limit torque-mode torque
            on those joints); see services/sim/firmware.py.
        firmware: the firmware's realism switches (encoder-derived PID velocity, limiter
            feed-forward, velocity limits, payload in the gravity model); see
            services/sim/firmware.py FirmwareOptions.
        effects: joint friction/stiction, SEA hysteresis, the S1 gravity-assist spring; see
            services/sim/effects.py EffectParams. All off by default.
    """

    actuator: str = "sea"
    payload_kg: float = 0.0
    timestep: float = 0.001
    speed_ratio: float = DEFAULT_SPEED_RATIO
    gravity_comp: bool = True
    encoder_resolution: float = float(ENCODER_RESOLUTION)
    encoder_noise_std: float = 0.0
    seed: int = 0
    sea: SeaParams = field(default_factory=SeaParams)
    pid: PidGains | None = None
    table: bool = True
    pick_object: bool = False
    rigid_armature: bool = True
    integrator: str = INTEGRATOR
    velocity_guard: str = "monitor"
    firmware: FirmwareOptions = field(default_factory=FirmwareOptions)
    effects: EffectParams = field(default_factory=EffectParams)

    def __post_init__(self) -> None:
        if self.actuator not in ACTUATORS:
            raise ValueError(f"actuator must be one of {ACTUATORS}, not {self.actuator!r}")
        for name in ("payload_kg", "timestep", "speed_ratio", "encoder_resolution", "encoder_noise_std"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"{name} must be a finite number, not {value!r}")
            object.__setattr__(self, name, float(value))
        if self.payload_kg < 0.0:
            raise ValueError(f"payload_kg must be >= 0 kg, not {self.payload_kg}")
        if not (0.0 < self.timestep <= 0.01):
            raise ValueError(f"timestep must be in (0, 0.01] s, not {self.timestep}")
        if not (0.0 <= self.speed_ratio <= 1.0):
            raise ValueError(f"speed_ratio must be in [0, 1], not {self.speed_ratio}")
        if self.encoder_resolution < 0.0 or self.encoder_resolution > 0.1:
            raise ValueError(f"encoder_resolution must be in [0, 0.1] rad, not {self.encoder_resolution}")
        if self.encoder_noise_std < 0.0 or self.encoder_noise_std > 0.1:
            raise ValueError(f"encoder_noise_std must be in [0, 0.1] rad, not {self.encoder_noise_std}")
        for name in ("gravity_comp", "table", "pick_object", "rigid_armature"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be a bool, not {getattr(self, name)!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative int, not {self.seed!r}")
        if not isinstance(self.sea, SeaParams):
            raise ValueError(f"sea must be a SeaParams, not {type(self.sea).__name__}")
        if self.pid is None:
            object.__setattr__(self, "pid", tuned_pid_gains(self.actuator))
        if not isinstance(self.pid, PidGains):
            raise ValueError(f"pid must be a PidGains or None, not {type(self.pid).__name__}")
        if self.pick_object and not self.table:
            raise ValueError("pick_object needs table=True")
        if self.velocity_guard not in VELOCITY_GUARDS:
            raise ValueError(f"velocity_guard must be one of {VELOCITY_GUARDS}, not {self.velocity_guard!r}")
        if not isinstance(self.firmware, FirmwareOptions):
            raise ValueError(f"firmware must be a FirmwareOptions, not {type(self.firmware).__name__}")
        if not isinstance(self.effects, EffectParams):
            raise ValueError(f"effects must be an EffectParams, not {type(self.effects).__name__}")
        if self.integrator not in ("implicitfast", "implicit", "RK4", "Euler"):
            raise ValueError(f"integrator must be implicitfast, implicit, RK4 or Euler, not {self.integrator!r}")


@dataclass(frozen=True)
class SimState:
    """Joint state after the latest step; every array is a float64 copy of shape (7,).

    Attributes:
        t: simulated time (s).
        position: measured joint angles (rad): noise and quantisation as configured.
        velocity: joint velocities (rad/s).
        effort: actual joint torque (N·m): spring torque k_s(θ − q) + b_s(θ̇ − q̇) for SEA,
            the applied joint torque for rigid actuators.
        commanded_effort: the controller's torque after clipping (N·m): the torque command
            in torque mode, the PID output in position modes.
        gravity_model_effort: gravity compensation the firmware added (N·m).
        mode: the firmware's mode (of2.wire POSITION_MODE, TORQUE_MODE, RAW_POSITION_MODE).
    """

    t: float
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    commanded_effort: np.ndarray
    gravity_model_effort: np.ndarray
    mode: int


@dataclass(frozen=True)
class ContactSummary:
    """Total normal contact force magnitudes of the latest step (N).

    Attributes:
        arm_table: arm (any link) on the table.
        object_table: pick object on the table.
        arm_object: arm on the pick object.
        arm_floor: arm on the floor.
        count: number of active contacts.
    """

    arm_table: float
    object_table: float
    arm_object: float
    arm_floor: float
    count: int


class BaxterSim:
    """Baxter's right arm: MuJoCo physics + emulated firmware, stepped at ``config.timestep``.

    Args:
        config: simulation settings.
    """

    def __init__(self, config: SimConfig | None = None):
        self.config = SimConfig() if config is None else config
        cfg = self.config
        self.xml = build_mjcf(cfg.actuator, payload_kg=cfg.payload_kg, table=cfg.table, pick_object=cfg.pick_object,
                              sea=cfg.sea, rigid_armature=cfg.rigid_armature, integrator=cfg.integrator,
                              timestep=cfg.timestep, joint_frictionloss=cfg.effects.frictionloss,
                              joint_damping=cfg.effects.link_damping)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        self._warnings = self.data.warning.number  # live view of MuJoCo's warning counters
        m = self.model
        self._sea = cfg.actuator == "sea"
        # Addresses as slices where they are evenly spaced (always, for our MJCF): views, not gathers.
        self._qadr = as_index([m.joint(f"right_{j}").qposadr[0] for j in JOINTS])
        self._vadr = as_index([m.joint(f"right_{j}").dofadr[0] for j in JOINTS])
        if self._sea:
            self._mqadr = as_index([m.joint(f"motor_{j}").qposadr[0] for j in JOINTS])
            self._mvadr = as_index([m.joint(f"motor_{j}").dofadr[0] for j in JOINTS])
            sp = cfg.sea.as_arrays()
            self._k_s = sp["spring_stiffness"]
            self._b_s = sp["spring_damping"]
            self._sea_par = np.array([sp["spring_stiffness"], sp["torque_kp"], sp["torque_kd"], sp["spring_damping"]])
        else:
            self._sea_par = np.zeros((4, N_JOINTS))  # never read: the kernels' SEA rows run for SEA only
        self._act = as_index([m.actuator(f"act_{j}").id for j in JOINTS])
        # MjData's arrays are numpy views of buffers fixed for the data's life (mj_resetData and
        # mj_step write into them): taken once here, as attributes they cost ~0.15 µs per access
        # and a sliced view ~0.3 µs, a dozen times a step (docs/performance.md).
        d = self.data
        self._qpos, self._qvel, self._ctrl = d.qpos, d.qvel, d.ctrl
        self._link_q = view_of(d.qpos, self._qadr)  # true link angles (strided view)
        self._link_v = view_of(d.qvel, self._vadr)  # link velocities (strided view)
        # The same addresses as integer rows for the kernels (motor rows repeat the link rows
        # for rigid actuators; the kernels that read them run for SEA only).
        rows = [_addresses(m, "right", "qposadr"), _addresses(m, "motor" if self._sea else "right", "qposadr"),
                _addresses(m, "right", "dofadr"), _addresses(m, "motor" if self._sea else "right", "dofadr"),
                np.array([m.actuator(f"act_{j}").id for j in JOINTS])]
        self._adr = np.array(rows, dtype=np.int64)
        self._payload_body = m.body("payload").id
        self._pose_bodies = list(LINK_NAMES) + ["payload"] + (["pick_object"] if cfg.pick_object else [])
        self._pose_ids = np.array([m.body(b).id for b in self._pose_bodies])
        self._arm_bodies = {m.body(b).id for b in LINK_NAMES} | {self._payload_body}
        self._table_geom = m.geom("table_top").id if cfg.table else -1
        self._floor_geom = m.geom("floor").id
        self._object_body = m.body("pick_object").id if cfg.pick_object else -1
        self._grasp_eq = m.equality("grasp").id if cfg.pick_object else -1
        # The S1 spring effect: the spring in the arm, its (possibly wrong) model in the firmware.
        spring = S1Spring(cfg.effects.s1_spring_share, GravityModel().torque) if cfg.effects.s1_spring else None
        spring_model = None
        if spring is not None:
            scale = 1.0 + cfg.effects.s1_spring_model_error
            spring_model = lambda q: scale * spring.torque(q)  # noqa: E731
        self._effects = JointEffects(cfg.effects, cfg.timestep, self._sea, spring) if cfg.effects.active else None
        self._no_load_speed = cfg.effects.no_load_speed  # None: no torque–speed limit
        self.firmware = Firmware(cfg.pid, cfg.speed_ratio, cfg.gravity_comp, cfg.timestep,
                                 velocity_guard=cfg.velocity_guard, options=cfg.firmware,
                                 payload_kg=cfg.payload_kg, spring_model=spring_model)
        self._fatal_mask = np.zeros(len(self._warnings), dtype=self._warnings.dtype)
        self._fatal_mask[_FATAL_WARNINGS] = 1
        self._quantum = cfg.encoder_resolution
        self._noise = cfg.encoder_noise_std
        self._external: dict[int, tuple[np.ndarray, np.ndarray | None]] = {}
        self._payload_kg = cfg.payload_kg
        self._rng = np.random.default_rng(cfg.seed)
        self._meas_q = np.zeros(N_JOINTS)
        self._last_cmd = np.zeros(N_JOINTS)
        self._last_grav = np.zeros(N_JOINTS)
        self._last_applied = np.zeros(N_JOINTS)
        self.reset(np.zeros(N_JOINTS))

    # --- lifecycle -----------------------------------------------------------------
    def reset(self, q0: np.ndarray) -> None:
        """Put the arm at rest at ``q0`` (rad, (7,)), in position mode holding ``q0``.

        Velocities are zero; SEA motors sit at the spring deflection that delivers the
        firmware's initial torque demand (its gravity compensation), so neither the
        actuators nor, without payload, the arm move at the start. The encoder-noise
        generator is re-seeded, the pick object (if any) put back on the table, the grasp
        released and external forces cleared. The payload keeps its current mass.

        Raises:
            ValueError: ``q0`` of the wrong shape, non-finite or outside the joint limits.
        """
        q0 = np.asarray(q0, dtype=float)
        if q0.shape != (N_JOINTS,) or not np.all(np.isfinite(q0)):
            raise ValueError(f"q0 must be {N_JOINTS} finite angles, got {q0!r}")
        if np.any(q0 < POSITION_LOWER) or np.any(q0 > POSITION_UPPER):
            raise ValueError(f"q0 {q0.tolist()} is outside the joint limits")
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        if self._grasp_eq >= 0:
            d.eq_active[self._grasp_eq] = 0
        self._external.clear()
        self._rng = np.random.default_rng(self.config.seed)
        d.qpos[self._qadr] = q0
        self._meas_q = self._measure(d.qpos[self._qadr])
        self.firmware.reset(self._meas_q)
        out = self.firmware.step(self.firmware.mode, self._meas_q, self._meas_q, np.zeros(N_JOINTS))
        self.firmware.reset(self._meas_q)  # the probe above must not advance the integrator
        if self._sea:
            d.qpos[self._mqadr] = q0 + out.joint_torque / self._k_s
        if self._effects is not None:
            self._effects.reset(d.qpos[self._mqadr] - q0 if self._sea else np.zeros(N_JOINTS))
            d.qfrc_applied[:] = 0.0
        mujoco.mj_forward(m, d)
        self._last_cmd = out.commanded_effort.copy()
        self._last_grav = out.gravity_effort.copy()
        self._last_applied = out.joint_torque.copy()
        self.check_invalid_state()

    def hold(self) -> np.ndarray:
        """Command watchdog: position mode holding the current measured angles (returned, rad)."""
        return self.firmware.hold(self._meas_q)

    # --- stepping ------------------------------------------------------------------
    def step(self, mode: int, command: np.ndarray) -> None:
        """Apply one command through the firmware and advance physics by one timestep.

        Args:
            mode: of2.wire POSITION_MODE (1), TORQUE_MODE (3) or RAW_POSITION_MODE (4).
            command: (7,) joint angles (rad) in position modes, joint torques (N·m) in torque mode.

        Raises:
            ValueError: unknown mode, wrong shape or non-finite command (state unchanged).
            InvalidPhysicsState: MuJoCo warned or the new state is not finite.
        """
        qd = self._link_v.copy()
        # Firmware.step validates mode, shape and finiteness before it changes any state.
        out = self.firmware.step(mode, command, self._meas_q, qd)
        tau = out.joint_torque
        if self._no_load_speed is not None:
            tau = torque_speed_envelope(tau, qd, self._no_load_speed)
        if self._sea:
            _drive_sea(tau, self._qpos, self._qvel, qd, self._adr, self._sea_par, self._ctrl)
        else:
            self._ctrl[self._act] = tau
        if self._effects is not None:
            self._apply_effects(qd)
        if self._external:
            self._apply_external()
        mujoco.mj_step(self.model, self.data)
        # check_invalid_state and _measure in one kernel call (the noise is drawn first: the
        # same draws in the same order as long as the state is valid; an invalid one raises)
        noisy = self._noise > 0.0
        noise = self._rng.normal(0.0, self._noise, N_JOINTS) if noisy else _NO_NOISE
        meas = np.empty(N_JOINTS)
        code = _check_and_measure(self._warnings, self._fatal_mask, self._qpos, self._qvel, self._link_q, noise,
                                  noisy, self._quantum, meas)
        if code != _CHECK_OK:
            self._raise_invalid(code)
        self._last_cmd = out.commanded_effort
        self._last_grav = out.gravity_effort
        self._last_applied = tau
        self._meas_q = meas

    def _apply_effects(self, qd: np.ndarray) -> None:
        """Friction, hysteresis and S1-spring torques of this tick (services/sim/effects.py)."""
        d = self.data
        q = d.qpos[self._qadr]
        deflection = d.qpos[self._mqadr] - q if self._sea else np.zeros(N_JOINTS)
        link, rotor = self._effects.torques(q, qd, deflection)
        d.qfrc_applied[self._vadr] = link
        if self._sea:
            d.qfrc_applied[self._mvadr] = rotor

    def check_invalid_state(self) -> None:
        """Raise :class:`InvalidPhysicsState` on MuJoCo warnings or non-finite qpos/qvel."""
        code = _check_state(self._warnings, self._fatal_mask, self._qpos, self._qvel)
        if code != _CHECK_OK:
            self._raise_invalid(code)

    def _raise_invalid(self, code: int) -> None:
        """Raise the :class:`InvalidPhysicsState` that a _check_state ``code`` other than _CHECK_OK means."""
        d = self.data
        if code == _CHECK_WARNING:
            for w in _FATAL_WARNINGS:
                if d.warning[w].number > 0:
                    raise InvalidPhysicsState(
                        f"MuJoCo warning {mujoco.mjtWarning(w).name} at t={d.time:.4f} s "
                        f"(info {d.warning[w].lastinfo}); the state is no longer valid, reset the sim")
        raise InvalidPhysicsState(f"non-finite qpos/qvel at t={d.time:.4f} s")

    def _measure(self, q: np.ndarray) -> np.ndarray:
        """Encoder angles (rad, new (7,) array) for true link angles ``q`` (rad, (7,), may be a
        strided view): Gaussian noise if configured, then quantised to the resolution."""
        noisy = self._noise > 0.0
        noise = self._rng.normal(0.0, self._noise, N_JOINTS) if noisy else _NO_NOISE
        out = np.empty(N_JOINTS)
        _measure_into(q, noise, noisy, self._quantum, out)
        return out

    # --- state -----------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Simulated time (s)."""
        return float(self.data.time)

    def joint_effort(self) -> np.ndarray:
        """Actual joint torque (N·m, (7,) copy): spring torque (SEA) or applied torque (rigid)."""
        if self._sea:
            out = np.empty(N_JOINTS)
            _spring_torque_into(self._qpos, self._qvel, self._adr, self._sea_par, out)
            return out
        return np.array(self._last_applied, dtype=float)

    def state_into(self, out: np.ndarray) -> None:
        """Write the joint state after the latest step into ``out``, a writable C-contiguous
        float64 (5, 7) array: rows position, velocity, effort, commanded_effort and
        gravity_model_effort as in :class:`SimState` (t and mode: :attr:`time`, ``firmware.mode``).
        One compiled call and no record: the services' state message and the in-process
        engine's arrays are built from it.

        Raises:
            ValueError: ``out`` is not such an array.
        """
        if type(out) is not np.ndarray or out.shape != _STATE_SHAPE or out.dtype != np.float64 \
                or not out.flags.c_contiguous or not out.flags.writeable:
            raise ValueError(f"out must be a writable C-contiguous float64 array of shape {_STATE_SHAPE}")
        _state_into(self._meas_q, self._link_v, self._qpos, self._qvel, self._adr, self._sea_par, self._sea,
                    self._last_applied, self._last_cmd, self._last_grav, out)

    def state(self) -> SimState:
        """The joint state after the latest step (copies: rows of one fresh (5, 7) array)."""
        rows = np.empty(_STATE_SHAPE)
        _state_into(self._meas_q, self._link_v, self._qpos, self._qvel, self._adr, self._sea_par, self._sea,
                    self._last_applied, self._last_cmd, self._last_grav, rows)
        return frozen_record(
            SimState,
            t=float(self.data.time),
            position=rows[0],
            velocity=rows[1],
            effort=rows[2],
            commanded_effort=rows[3],
            gravity_model_effort=rows[4],
            mode=int(self.firmware.mode),
        )

    def true_position(self) -> np.ndarray:
        """Exact link angles (rad, (7,) copy), without encoder noise or quantisation."""
        return np.array(self.data.qpos[self._qadr], dtype=float)

    # --- configuration at run time ---------------------------------------------------
    @property
    def payload_kg(self) -> float:
        """Current payload mass at the hand (kg)."""
        return self._payload_kg

    def set_payload(self, kg: float) -> None:
        """Set the payload mass at the hand (kg, ≥ 0); the firmware's gravity model is unchanged."""
        if isinstance(kg, bool) or not isinstance(kg, (int, float)) or not math.isfinite(kg) or kg < 0.0:
            raise ValueError(f"payload mass must be a finite number >= 0 kg, not {kg!r}")
        m = self.model
        b = self._payload_body
        m.body_mass[b] = float(kg)
        m.body_inertia[b] = payload_inertia(float(kg))
        m.body_ipos[b] = 0.0
        m.body_iquat[b] = (1.0, 0.0, 0.0, 0.0)
        mujoco.mj_setConst(m, mujoco.MjData(m))  # scratch data: leaves the running state alone
        self._payload_kg = float(kg)
        self.firmware.set_model_payload(float(kg))  # only with FirmwareOptions.gravity_payload

    def set_gravity_comp(self, enabled: bool) -> None:
        """Switch the firmware's gravity compensation on or off (Baxter's suppress message)."""
        self.firmware.gravity_comp = bool(enabled)

    def set_speed_ratio(self, ratio: float) -> None:
        """Position-mode speed ratio in [0, 1]."""
        self.firmware.set_speed_ratio(ratio)

    # --- external forces, poses, contacts ----------------------------------------------
    def apply_external_force(self, body: str, force_xyz, point_xyz=None) -> None:
        """Push on a body until :meth:`clear_external_force`.

        Args:
            body: body name (an arm link, ``payload`` or ``pick_object``).
            force_xyz: force (N) in the world frame, (3,).
            point_xyz: application point in the body's own frame (m), (3,); default its
                centre of mass. The point moves with the body; the force keeps its direction.

        Raises:
            ValueError: unknown body or non-finite vectors.
        """
        b = self._body_id(body)
        if b == 0:
            raise ValueError("cannot push the world body")
        f = np.asarray(force_xyz, dtype=float)
        if f.shape != (3,) or not np.all(np.isfinite(f)):
            raise ValueError(f"force_xyz must be 3 finite numbers (N), got {force_xyz!r}")
        p = None
        if point_xyz is not None:
            p = np.asarray(point_xyz, dtype=float)
            if p.shape != (3,) or not np.all(np.isfinite(p)):
                raise ValueError(f"point_xyz must be 3 finite numbers (m), got {point_xyz!r}")
        self._external[b] = (f.copy(), None if p is None else p.copy())

    def clear_external_force(self, body: str | None = None) -> None:
        """Remove the external force on ``body``, or all of them when ``body`` is None."""
        if body is None:
            self._external.clear()
        else:
            self._external.pop(self._body_id(body), None)
        self.data.xfrc_applied[:] = 0.0  # forces still listed are re-applied on the next step

    def _body_id(self, body: str) -> int:
        try:
            return int(self.model.body(body).id)
        except KeyError as exc:
            raise ValueError(f"no body named {body!r}") from exc

    def _apply_external(self) -> None:
        m, d = self.model, self.data
        mujoco.mj_kinematics(m, d)  # poses of the state about to be integrated
        d.xfrc_applied[:] = 0.0
        for b, (f, p) in self._external.items():
            d.xfrc_applied[b, :3] += f
            if p is not None:
                point = d.xpos[b] + d.xmat[b].reshape(3, 3) @ p
                d.xfrc_applied[b, 3:] += np.cross(point - d.xipos[b], f)

    def body_poses(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """World pose of every arm link, the payload and the pick object (if any).

        Returns:
            name → (position (3,) m, quaternion (4,) w x y z), copies, at the current state.
        """
        m, d = self.model, self.data
        mujoco.mj_kinematics(m, d)
        return {name: (d.xpos[b].copy(), d.xquat[b].copy()) for name, b in zip(self._pose_bodies, self._pose_ids)}

    def contact_forces(self) -> ContactSummary:
        """Normal contact forces of the latest step, summed per pair class (N)."""
        m, d = self.model, self.data
        arm_table = object_table = arm_object = arm_floor = 0.0
        wrench = np.zeros(6)
        for i in range(d.ncon):
            con = d.contact[i]
            g1, g2 = int(con.geom[0]), int(con.geom[1])
            b1, b2 = int(m.geom_bodyid[g1]), int(m.geom_bodyid[g2])
            mujoco.mj_contactForce(m, d, i, wrench)
            fn = abs(float(wrench[0]))
            arm1, arm2 = b1 in self._arm_bodies, b2 in self._arm_bodies
            obj1, obj2 = b1 == self._object_body, b2 == self._object_body
            table = self._table_geom in (g1, g2)
            floor = self._floor_geom in (g1, g2)
            if (arm1 or arm2) and table:
                arm_table += fn
            elif (obj1 or obj2) and table:
                object_table += fn
            elif (arm1 and obj2) or (arm2 and obj1):
                arm_object += fn
            elif (arm1 or arm2) and floor:
                arm_floor += fn
        return ContactSummary(arm_table, object_table, arm_object, arm_floor, int(d.ncon))

    def set_grasp(self, active: bool) -> None:
        """Weld the pick object to the gripper at their current relative pose, or release it.

        Raises:
            ValueError: the model has no pick object.
        """
        if self._grasp_eq < 0:
            raise ValueError("set_grasp needs SimConfig(pick_object=True)")
        m, d = self.model, self.data
        e = self._grasp_eq
        if active:
            mujoco.mj_kinematics(m, d)
            b1, b2 = m.eq_obj1id[e], m.eq_obj2id[e]
            r1 = d.xmat[b1].reshape(3, 3)
            rel_pos = r1.T @ (d.xpos[b2] - d.xpos[b1])
            q1_inv = np.zeros(4)
            mujoco.mju_negQuat(q1_inv, d.xquat[b1])
            rel_quat = np.zeros(4)
            mujoco.mju_mulQuat(rel_quat, q1_inv, d.xquat[b2])
            m.eq_data[e, 0:3] = 0.0  # anchor at body2's origin
            m.eq_data[e, 3:6] = rel_pos
            m.eq_data[e, 6:10] = rel_quat
            m.eq_data[e, 10] = 1.0  # torquescale
        d.eq_active[e] = 1 if active else 0

    @property
    def grasping(self) -> bool:
        """True while the pick object is welded to the gripper."""
        return self._grasp_eq >= 0 and bool(self.data.eq_active[self._grasp_eq])

"""Behaviour of the simulated Baxter arm: firmware, actuators, physics guard.

Figures asserted here are the emulated factory PID's measured step response (raw position
mode, 0.02 rad step per joint, encoder quantisation off): overshoot ≤ 10 %, 2 % settling
≤ 0.8 s, no sustained ringing. See services/sim/firmware.py for the retuning record.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from of2.robot import (
    EFFORT_LIMIT,
    ENCODER_RESOLUTION,
    PAPER_Q0,
    POSITION_LOWER,
    POSITION_UPPER,
    VELOCITY_LIMIT,
)
from of2.wire import POSITION_MODE, RAW_POSITION_MODE, TORQUE_MODE
from services.sim.actuator import SeaParams, torque_loop_bandwidth_hz, torque_loop_damping_ratio
from services.sim.firmware import (
    PUBLIC_PID_GAINS,
    TUNED_PID_GAINS_RIGID,
    TUNED_PID_GAINS_SEA,
    Firmware,
    GravityModel,
    PidGains,
)
from services.sim.model import LINK_NAMES, build_mjcf
from services.sim.physics import BaxterSim, InvalidPhysicsState, SimConfig

ACTUATORS = ("rigid", "sea")
Q1 = np.array([0.3, -0.6, 0.2, 1.2, -0.3, 0.8, 0.2])
DT = 0.001


def _run(sim: BaxterSim, mode: int, command, seconds: float) -> tuple[np.ndarray, np.ndarray]:
    """Step ``seconds`` with a constant command; returns (true positions (n,7), efforts (n,7))."""
    n = int(round(seconds / sim.config.timestep))
    q = np.zeros((n, 7))
    eff = np.zeros((n, 7))
    for k in range(n):
        sim.step(mode, command)
        q[k] = sim.true_position()
        eff[k] = sim.state().effort
    return q, eff


@pytest.fixture(scope="module", params=ACTUATORS)
def exact_sim(request) -> BaxterSim:
    """A sim per actuator model with encoder quantisation off."""
    return BaxterSim(SimConfig(actuator=request.param, encoder_resolution=0.0))


# --- at rest -----------------------------------------------------------------------------
@pytest.mark.parametrize("q0", [PAPER_Q0, Q1], ids=["paper_q0", "q1"])
def test_gravity_comp_and_zero_torque_keeps_the_arm_still(exact_sim, q0):
    exact_sim.reset(q0)
    q, _ = _run(exact_sim, TORQUE_MODE, np.zeros(7), 2.0)
    assert np.abs(q - q0).max() < 1e-6
    assert np.abs(exact_sim.state().velocity).max() < 1e-6


@pytest.mark.parametrize("actuator", ACTUATORS)
def test_quantised_encoders_leave_only_sub_quantum_drift(actuator):
    sim = BaxterSim(SimConfig(actuator=actuator))
    sim.reset(PAPER_Q0)
    q, _ = _run(sim, TORQUE_MODE, np.zeros(7), 1.0)
    assert np.abs(q - PAPER_Q0).max() < 2 * ENCODER_RESOLUTION


def test_reset_starts_sea_motors_at_spring_equilibrium():
    sim = BaxterSim(SimConfig(actuator="sea", encoder_resolution=0.0))
    sim.reset(PAPER_Q0)
    st0 = sim.state()
    g = GravityModel().torque(PAPER_Q0)
    np.testing.assert_allclose(st0.effort, g, atol=1e-9)
    np.testing.assert_allclose(st0.gravity_model_effort, g, atol=1e-12)
    np.testing.assert_allclose(st0.commanded_effort, 0.0, atol=1e-12)
    assert st0.t == 0.0 and st0.mode == POSITION_MODE
    np.testing.assert_array_equal(st0.velocity, 0.0)


def test_position_mode_holds_a_pose(exact_sim):
    exact_sim.reset(Q1)
    q, _ = _run(exact_sim, POSITION_MODE, Q1, 1.5)
    assert np.abs(q - Q1).max() < 1e-6


# --- factory PID: step response --------------------------------------------------------
def _step_metrics(q: np.ndarray, y0: float, y1: float) -> tuple[float, float, float]:
    """(overshoot %, 2 % settling time s, peak-to-peak of the last 0.2 s in rad)."""
    e = (q - y0) / (y1 - y0)
    overshoot = max(0.0, (e.max() - 1.0) * 100.0)
    outside = np.nonzero(np.abs(e - 1.0) > 0.02)[0]
    settle = 0.0 if outside.size == 0 else (outside[-1] + 1) * DT
    if outside.size and outside[-1] == len(e) - 1:
        settle = math.inf
    tail = float(np.ptp(q[-200:]))
    return overshoot, settle, tail


@pytest.mark.parametrize("q0", [PAPER_Q0, Q1], ids=["paper_q0", "q1"])
@pytest.mark.parametrize("joint", range(7))
def test_factory_pid_step_is_well_damped(exact_sim, joint, q0):
    target = q0.copy()
    step = 0.02 if q0[joint] + 0.02 < POSITION_UPPER[joint] else -0.02
    target[joint] += step
    exact_sim.reset(q0)
    q, _ = _run(exact_sim, RAW_POSITION_MODE, target, 1.0)
    overshoot, settle, tail = _step_metrics(q[:, joint], q0[joint], target[joint])
    assert overshoot <= 10.0, f"overshoot {overshoot:.1f} %"
    assert settle <= 0.8, f"2 % settling {settle:.3f} s"
    assert tail < 1e-4, f"still ringing: {tail:.2e} rad peak-to-peak"
    assert np.abs(q[-1] - target).max() < 2e-3


@pytest.mark.parametrize("actuator", ACTUATORS)
def test_large_step_saturating_the_effort_limit_stays_well_damped(actuator):
    sim = BaxterSim(SimConfig(actuator=actuator, encoder_resolution=0.0))
    target = PAPER_Q0.copy()
    target[1] += 0.2  # s1: 0.2 rad needs far more than the 100 N·m limit at factory stiffness
    sim.reset(PAPER_Q0)
    q, _ = _run(sim, RAW_POSITION_MODE, target, 1.0)
    overshoot, settle, tail = _step_metrics(q[:, 1], PAPER_Q0[1], target[1])
    assert overshoot <= 10.0 and settle <= 0.8 and tail < 1e-4


@pytest.mark.parametrize("actuator", ACTUATORS)
def test_public_gains_ring_in_this_model(actuator):
    """The reason for retuning, kept as a test: the public gains are poorly damped here."""
    sim = BaxterSim(SimConfig(actuator=actuator, encoder_resolution=0.0, pid=PUBLIC_PID_GAINS))
    target = PAPER_Q0.copy()
    target[4] += 0.02  # w0
    sim.reset(PAPER_Q0)
    q, _ = _run(sim, RAW_POSITION_MODE, target, 0.5)
    overshoot, _, _ = _step_metrics(q[:, 4], PAPER_Q0[4], target[4])
    assert overshoot > 40.0


def test_tuned_gains_keep_public_p_and_i_for_rigid_actuators():
    assert TUNED_PID_GAINS_RIGID.p == PUBLIC_PID_GAINS.p
    assert TUNED_PID_GAINS_RIGID.i == PUBLIC_PID_GAINS.i
    assert all(t >= p for t, p in zip(TUNED_PID_GAINS_RIGID.d, PUBLIC_PID_GAINS.d))
    assert TUNED_PID_GAINS_SEA.i == PUBLIC_PID_GAINS.i
    assert SimConfig(actuator="rigid").pid == TUNED_PID_GAINS_RIGID
    assert SimConfig(actuator="sea").pid == TUNED_PID_GAINS_SEA


def test_sea_torque_loop_is_stable_and_fast():
    params = SeaParams()
    assert np.all(torque_loop_bandwidth_hz(params) > 20.0)
    assert np.all((torque_loop_damping_ratio(params) > 0.6) & (torque_loop_damping_ratio(params) < 1.5))
    # torque mode: a torque step reaches the spring within tens of milliseconds
    sim = BaxterSim(SimConfig(actuator="sea", encoder_resolution=0.0))
    sim.reset(PAPER_Q0)
    tau = np.zeros(7)
    tau[1] = 10.0
    _, eff = _run(sim, TORQUE_MODE, tau, 0.05)
    grav = GravityModel().torque(sim.true_position())
    assert eff[-1, 1] - grav[1] == pytest.approx(10.0, rel=0.1)


# --- speed ratio limiter, raw mode, clipping, hold -----------------------------------------
def test_speed_ratio_limits_the_setpoint_rate():
    fw = Firmware(TUNED_PID_GAINS_RIGID, speed_ratio=0.3)
    fw.reset(PAPER_Q0)
    target = np.clip(PAPER_Q0 + 1.0, POSITION_LOWER, POSITION_UPPER)
    previous = fw.setpoint
    for _ in range(100):
        fw.step(POSITION_MODE, target, PAPER_Q0, np.zeros(7))
        rate = (fw.setpoint - previous) / DT
        previous = fw.setpoint
        assert np.all(np.abs(rate) <= 0.3 * VELOCITY_LIMIT + 1e-9)
    moving = np.abs(target - PAPER_Q0) > 0.2
    np.testing.assert_allclose(np.abs(fw.setpoint - PAPER_Q0)[moving], (0.3 * VELOCITY_LIMIT * 0.1)[moving])


@pytest.mark.parametrize("ratio", [0.0, 0.3, 1.0])
def test_speed_ratio_bounds_joint_speed_in_the_sim(ratio):
    sim = BaxterSim(SimConfig(actuator="rigid", speed_ratio=ratio))
    target = PAPER_Q0.copy()
    target[3] = 2.0  # e1: 1.13 rad away
    sim.reset(PAPER_Q0)
    peak = 0.0
    for _ in range(1500):
        sim.step(POSITION_MODE, target)
        peak = max(peak, abs(sim.state().velocity[3]))
    # The setpoint ramp starts with a velocity step; the joint lags, then catches up slightly faster.
    assert peak <= ratio * VELOCITY_LIMIT[3] * 1.3 + 1e-3
    if ratio == 0.0:
        assert abs(sim.true_position()[3] - PAPER_Q0[3]) < 1e-3


def test_raw_mode_bypasses_the_limiter():
    fw = Firmware(TUNED_PID_GAINS_RIGID, speed_ratio=0.3)
    fw.reset(PAPER_Q0)
    target = PAPER_Q0.copy()
    target[3] += 0.5
    fw.step(RAW_POSITION_MODE, target, PAPER_Q0, np.zeros(7))
    np.testing.assert_array_equal(fw.setpoint, target)
    sim = BaxterSim(SimConfig(actuator="rigid"))
    sim.reset(PAPER_Q0)
    peak = 0.0
    for _ in range(500):
        sim.step(RAW_POSITION_MODE, target)
        peak = max(peak, abs(sim.state().velocity[3]))
    assert peak > 2.0 * 0.3 * VELOCITY_LIMIT[3]


def test_position_commands_are_clipped_to_the_joint_limits():
    fw = Firmware(TUNED_PID_GAINS_RIGID)
    fw.reset(PAPER_Q0)
    fw.step(RAW_POSITION_MODE, np.full(7, 10.0), PAPER_Q0, np.zeros(7))
    np.testing.assert_array_equal(fw.setpoint, POSITION_UPPER)


@pytest.mark.parametrize("actuator", ACTUATORS)
def test_effort_is_clipped_to_the_limits(actuator):
    sim = BaxterSim(SimConfig(actuator=actuator, gravity_comp=False))
    sim.reset(PAPER_Q0)
    command = np.array([1e3, -1e3, 1e3, -1e3, 1e3, -1e3, 1e3])
    sim.step(TORQUE_MODE, command)
    st0 = sim.state()
    np.testing.assert_array_equal(st0.commanded_effort, np.sign(command) * EFFORT_LIMIT)
    _, eff = _run(sim, TORQUE_MODE, command, 0.05)
    assert np.all(np.abs(eff) <= EFFORT_LIMIT * 1.02 + 1e-9)
    # position mode: the PID output is clipped as well
    sim.reset(PAPER_Q0)
    far = PAPER_Q0.copy()
    far[1] = POSITION_LOWER[1]
    sim.step(RAW_POSITION_MODE, far)
    assert abs(sim.state().commanded_effort[1]) == EFFORT_LIMIT[1]


def test_gravity_comp_plus_command_is_clipped_too():
    fw = Firmware(TUNED_PID_GAINS_RIGID)
    fw.reset(PAPER_Q0)
    grav = fw.gravity_model.torque(PAPER_Q0)
    out = fw.step(TORQUE_MODE, -np.sign(grav) * EFFORT_LIMIT, PAPER_Q0, np.zeros(7))
    assert np.all(np.abs(out.joint_torque) <= EFFORT_LIMIT)
    np.testing.assert_allclose(out.gravity_effort, grav)


HOLD_PUSH = np.array([3.0, -5.0, 0.0, 5.0, 0.0, 1.0, 0.0])  # N·m for 0.15 s: the arm moving at > 0.5 rad/s
HOLD_S, HOLD_WINDOW_S = 1.5, 0.5


def hold_measurement(actuator: str, *, check: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Set the arm moving in torque mode, hold it, and measure the last ``HOLD_WINDOW_S`` of
    ``HOLD_S`` s of hold: per joint, max |q − held| (rad) and max |q̇| (rad/s) over that window.

    The peak over a window, not a value at one instant: the held arm hunts within about one
    encoder count (the position loop's integral against a quantised encoder), and a sample of
    that dither at one instant depends on its phase, which any change of floating-point
    rounding moves (scripts/known_answers.py measures this under each install)."""
    sim = BaxterSim(SimConfig(actuator=actuator))
    sim.reset(PAPER_Q0)
    _run(sim, TORQUE_MODE, HOLD_PUSH, 0.15)
    moving = np.abs(sim.state().velocity).max()
    held = sim.hold()
    if check:
        assert moving > 0.5
        assert sim.state().mode == POSITION_MODE
        np.testing.assert_allclose(held, np.clip(sim.state().position, POSITION_LOWER, POSITION_UPPER))
    n, last = int(round(HOLD_S / DT)), int(round(HOLD_WINDOW_S / DT))
    drift, speed = np.zeros(7), np.zeros(7)
    for k in range(n):
        sim.step(POSITION_MODE, held)
        if k >= n - last:
            drift = np.maximum(drift, np.abs(sim.true_position() - held))
            speed = np.maximum(speed, np.abs(sim.state().velocity))
    return drift, speed


# Peaks over t = 1.0–1.5 s of hold, measured with scripts/known_answers.py (mujoco 4.1.0 / 4.2.0,
# the same on both CPUs of docs/reproducibility.md): |q̇| sea 0.0304 / 0.0277 rad/s (w1), rigid
# 4.54e-5 / 4.54e-5 rad/s (e1); |q − held| sea 2.09e-4 / 2.04e-4 rad (e1), rigid 1.75e-4 rad (w1),
# about half an encoder count (2π/2¹⁴ = 3.8e-4 rad). Bounds: the larger velocity × 2.3 (sea 0.07,
# rigid 1e-4 rad/s) and one encoder count for the position. The arm was moving at > 0.5 rad/s
# when the hold began; without the hold it falls, failing both by orders of magnitude.
HOLD_SPEED_BOUND = {"sea": 0.07, "rigid": 1e-4}
HOLD_DRIFT_BOUND = ENCODER_RESOLUTION


@pytest.mark.parametrize("actuator", ACTUATORS)
def test_hold_stops_the_arm_at_its_current_angles(actuator):
    drift, speed = hold_measurement(actuator, check=True)
    assert drift.max() < HOLD_DRIFT_BOUND, drift
    assert speed.max() < HOLD_SPEED_BOUND[actuator], speed


def test_leaving_torque_mode_is_bumpless():
    sim = BaxterSim(SimConfig(actuator="rigid", encoder_resolution=0.0))
    sim.reset(PAPER_Q0)
    sim.step(TORQUE_MODE, np.zeros(7))
    sim.step(POSITION_MODE, PAPER_Q0)
    assert np.abs(sim.state().commanded_effort).max() < 1e-6


# --- payload -----------------------------------------------------------------------------
@pytest.mark.parametrize("q", [PAPER_Q0, Q1, np.zeros(7)], ids=["paper_q0", "q1", "zero"])
def test_payload_adds_m_g_lever_to_the_gravity_torque(q):
    mass = 1.0
    m0 = mujoco.MjModel.from_xml_string(build_mjcf("rigid", table=False))
    m1 = mujoco.MjModel.from_xml_string(build_mjcf("rigid", table=False, payload_kg=mass))
    bias = []
    for m in (m0, m1):
        d = mujoco.MjData(m)
        d.qpos[:7] = q
        mujoco.mj_forward(m, d)
        bias.append(d.qfrc_bias[:7].copy())
    # lever arms: τ_j = m g · (z_j × (p − o_j))_z with p the payload point, o_j/z_j joint origin/axis
    d = mujoco.MjData(m1)
    d.qpos[:7] = q
    mujoco.mj_forward(m1, d)
    p = d.site("payload").xpos
    expected = np.zeros(7)
    for j, name in enumerate(("right_s0", "right_s1", "right_e0", "right_e1", "right_w0", "right_w1", "right_w2")):
        jid = m1.joint(name).id
        lever = np.cross(d.xaxis[jid], p - d.xanchor[jid])
        expected[j] = mass * 9.81 * lever[2]
    np.testing.assert_allclose(bias[1] - bias[0], expected, atol=1e-9)
    assert np.abs(expected[1]) > 0.1 or np.abs(expected[3]) > 0.1


def test_set_payload_matches_a_built_payload_and_stays_out_of_the_gravity_model():
    built = BaxterSim(SimConfig(actuator="rigid", payload_kg=1.0, encoder_resolution=0.0))
    runtime = BaxterSim(SimConfig(actuator="rigid", encoder_resolution=0.0))
    runtime.set_payload(1.0)
    assert runtime.payload_kg == 1.0
    for sim in (built, runtime):
        sim.reset(PAPER_Q0)
    q_b, _ = _run(built, TORQUE_MODE, np.zeros(7), 0.3)
    q_r, _ = _run(runtime, TORQUE_MODE, np.zeros(7), 0.3)
    np.testing.assert_allclose(q_r, q_b, atol=1e-12)
    assert np.abs(q_b[-1] - PAPER_Q0).max() > 1e-3  # the payload is not compensated: the arm sags
    measured = built.state().position  # what the firmware compensates on the next tick
    built.step(TORQUE_MODE, np.zeros(7))
    np.testing.assert_allclose(built.state().gravity_model_effort, GravityModel().torque(measured), atol=1e-12)
    runtime.set_payload(0.0)
    runtime.reset(PAPER_Q0)
    q0, _ = _run(runtime, TORQUE_MODE, np.zeros(7), 0.3)
    assert np.abs(q0 - PAPER_Q0).max() < 1e-6
    with pytest.raises(ValueError):
        runtime.set_payload(-1.0)


def test_zero_payload_changes_nothing():
    a = mujoco.MjModel.from_xml_string(build_mjcf("rigid", table=False, payload_kg=0.0))
    assert a.body_mass[a.body("payload").id] == 0.0
    np.testing.assert_array_equal(a.body_inertia[a.body("payload").id], 0.0)


# --- encoders and determinism --------------------------------------------------------------
def test_encoder_quantisation():
    sim = BaxterSim(SimConfig(actuator="rigid", encoder_resolution=ENCODER_RESOLUTION))
    sim.reset(PAPER_Q0)
    for _ in range(20):
        sim.step(TORQUE_MODE, np.array([0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0]))
        pos = sim.state().position
        ticks = pos / ENCODER_RESOLUTION
        np.testing.assert_allclose(ticks, np.round(ticks), atol=1e-9)
        assert np.abs(pos - sim.true_position()).max() <= ENCODER_RESOLUTION / 2 + 1e-12
    exact = BaxterSim(SimConfig(actuator="rigid", encoder_resolution=0.0))
    exact.reset(PAPER_Q0)
    exact.step(TORQUE_MODE, np.zeros(7))
    np.testing.assert_array_equal(exact.state().position, exact.true_position())


def _trace(seed: int, actuator: str = "sea") -> np.ndarray:
    sim = BaxterSim(SimConfig(actuator=actuator, encoder_noise_std=1e-3, seed=seed))
    sim.reset(PAPER_Q0)
    out = []
    for k in range(300):
        q = PAPER_Q0.copy()
        q[3] += 0.2 * math.sin(2.0 * k * DT)
        sim.step(POSITION_MODE, q)
        s = sim.state()
        out.append(np.concatenate([s.position, s.velocity, s.effort, s.commanded_effort, [s.t]]))
    return np.array(out)


def test_same_seed_gives_an_identical_trace():
    np.testing.assert_array_equal(_trace(3), _trace(3))
    assert not np.array_equal(_trace(3), _trace(4))


def test_reset_reseeds_the_noise():
    sim = BaxterSim(SimConfig(actuator="rigid", encoder_noise_std=1e-3, seed=1))
    first, second = [], []
    for trace in (first, second):
        sim.reset(PAPER_Q0)
        for _ in range(50):
            sim.step(POSITION_MODE, PAPER_Q0)
            trace.append(sim.state().position)
    np.testing.assert_array_equal(np.array(first), np.array(second))


def test_state_returns_copies():
    sim = BaxterSim(SimConfig(actuator="sea"))
    sim.reset(PAPER_Q0)
    s = sim.state()
    for arr in (s.position, s.velocity, s.effort, s.commanded_effort, s.gravity_model_effort):
        assert arr.dtype == np.float64 and arr.shape == (7,)
        arr[:] = 123.0
    s2 = sim.state()
    assert not np.any(s2.position == 123.0) and not np.any(s2.gravity_model_effort == 123.0)


# --- configuration -------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs", [
    {"actuator": "hydraulic"},
    {"payload_kg": -0.1},
    {"payload_kg": float("nan")},
    {"timestep": 0.0},
    {"timestep": 0.1},
    {"speed_ratio": 1.5},
    {"speed_ratio": -0.1},
    {"encoder_resolution": -1e-4},
    {"encoder_noise_std": -1.0},
    {"seed": -1},
    {"seed": 1.5},
    {"gravity_comp": "yes"},
    {"integrator": "leapfrog"},
    {"pick_object": True, "table": False},
    {"sea": "stiff"},
    {"pid": (1, 2, 3)},
])
def test_sim_config_rejects_bad_values(kwargs):
    with pytest.raises(ValueError):
        SimConfig(**kwargs)


def test_sea_params_and_gains_reject_bad_values():
    with pytest.raises(ValueError):
        SeaParams(spring_stiffness=(843.0,) * 6)
    with pytest.raises(ValueError):
        SeaParams(motor_inertia=(0.0,) * 7)
    with pytest.raises(ValueError):
        PidGains((1.0,) * 7, (0.0,) * 7, (-1.0,) * 7)


def test_configs_compare_by_value():
    assert SimConfig(actuator="sea", seed=2) == SimConfig(actuator="sea", seed=2)
    assert SimConfig(actuator="sea") != SimConfig(actuator="rigid")


def test_reset_and_step_reject_bad_input():
    sim = BaxterSim(SimConfig(actuator="rigid"))
    with pytest.raises(ValueError):
        sim.reset(np.zeros(6))
    with pytest.raises(ValueError):
        sim.reset(POSITION_UPPER + 0.1)
    sim.reset(PAPER_Q0)
    before = sim.data.qpos.copy()
    for mode, cmd in ((TORQUE_MODE, np.full(7, np.nan)), (2, PAPER_Q0), (POSITION_MODE, np.zeros(5)),
                      (TORQUE_MODE, np.array([np.inf] + [0.0] * 6))):
        with pytest.raises(ValueError):
            sim.step(mode, cmd)
    np.testing.assert_array_equal(sim.data.qpos, before)
    assert sim.time == 0.0


# --- physics guard -------------------------------------------------------------------------
def test_invalid_state_raises():
    sim = BaxterSim(SimConfig(actuator="rigid"))
    sim.reset(PAPER_Q0)
    sim.data.qvel[2] = np.nan
    with pytest.raises(InvalidPhysicsState):
        sim.check_invalid_state()
    sim.reset(PAPER_Q0)
    sim.data.qvel[2] = 1e12  # MuJoCo flags it (mjWARN_BADQVEL) and resets its data
    with pytest.raises(InvalidPhysicsState, match="BADQVEL|non-finite"):
        sim.step(TORQUE_MODE, np.zeros(7))


@pytest.mark.parametrize("integrator", ["implicitfast", "Euler", "RK4"])
def test_integrators_agree_on_a_raw_step(integrator):
    ref = BaxterSim(SimConfig(actuator="sea", encoder_resolution=0.0))
    sim = BaxterSim(SimConfig(actuator="sea", encoder_resolution=0.0, integrator=integrator))
    target = PAPER_Q0.copy()
    target[3] += 0.05
    out = []
    for s in (ref, sim):
        s.reset(PAPER_Q0)
        q, _ = _run(s, RAW_POSITION_MODE, target, 0.5)
        out.append(q)
    np.testing.assert_allclose(out[1], out[0], atol=1e-3)
    np.testing.assert_allclose(out[1][-1], out[0][-1], atol=1e-5)


# --- forces, poses, contacts, grasp ----------------------------------------------------------
def test_external_push_deflects_the_arm_and_it_returns():
    sim = BaxterSim(SimConfig(actuator="sea", encoder_resolution=0.0))
    sim.reset(PAPER_Q0)
    sim.apply_external_force("right_hand", [0.0, 30.0, 0.0])
    q, _ = _run(sim, POSITION_MODE, PAPER_Q0, 0.3)
    deviation = np.abs(q - PAPER_Q0).max()
    assert deviation > 1e-3
    sim.clear_external_force()
    assert not sim.data.xfrc_applied.any()
    q, _ = _run(sim, POSITION_MODE, PAPER_Q0, 2.0)
    assert np.abs(q[-1] - PAPER_Q0).max() < 0.1 * deviation
    with pytest.raises(ValueError):
        sim.apply_external_force("no_such_body", [1.0, 0.0, 0.0])
    with pytest.raises(ValueError):
        sim.apply_external_force("right_hand", [np.nan, 0.0, 0.0])


def test_force_at_a_point_adds_its_moment():
    sim = BaxterSim(SimConfig(actuator="rigid", encoder_resolution=0.0))
    sim.reset(PAPER_Q0)
    sim.apply_external_force("right_wrist", [0.0, 0.0, -10.0], point_xyz=[0.0, 0.1, 0.0])
    sim.step(POSITION_MODE, PAPER_Q0)
    b = sim.model.body("right_wrist").id
    assert np.abs(sim.data.xfrc_applied[b, 3:]).max() > 0.1


def test_body_poses_cover_every_link():
    sim = BaxterSim(SimConfig(actuator="sea", pick_object=True))
    sim.reset(PAPER_Q0)
    poses = sim.body_poses()
    assert set(LINK_NAMES) | {"payload", "pick_object"} <= set(poses)
    for pos, quat in poses.values():
        assert pos.shape == (3,) and quat.shape == (4,)
        assert np.linalg.norm(quat) == pytest.approx(1.0)
    np.testing.assert_allclose(poses["right_hand"][0], sim.data.site("right_hand").xpos)
    poses["right_hand"][0][:] = 0.0
    assert np.any(sim.body_poses()["right_hand"][0] != 0.0)


def test_contact_forces_see_the_object_on_the_table():
    sim = BaxterSim(SimConfig(actuator="rigid", pick_object=True))
    sim.reset(PAPER_Q0)
    _run(sim, POSITION_MODE, PAPER_Q0, 0.5)
    c = sim.contact_forces()
    assert c.object_table == pytest.approx(0.2 * 9.81, rel=0.05)
    assert c.arm_table == 0.0 and c.arm_object == 0.0


def test_arm_collides_with_the_table_but_not_with_itself():
    sim = BaxterSim(SimConfig(actuator="rigid"))
    m = sim.model
    arm = [g for g in range(m.ngeom) if m.geom_bodyid[g] in sim._arm_bodies and m.geom_contype[g]]
    table = m.geom("table_top").id
    for a in arm:
        assert (m.geom_contype[a] & m.geom_conaffinity[table]) or (m.geom_contype[table] & m.geom_conaffinity[a])
        for b in arm:
            assert not (m.geom_contype[a] & m.geom_conaffinity[b])
    # gripper 8 cm above the table top, pointing down (IK on this model); press it down
    q = np.array([0.738, -0.324, -0.026, 1.302, 0.043, 0.593, 0.662])
    sim.reset(q)
    assert sim.contact_forces().count == 0
    sim.apply_external_force("right_hand", [0.0, 0.0, -40.0])
    _run(sim, TORQUE_MODE, np.zeros(7), 1.0)
    assert sim.contact_forces().arm_table > 5.0


def test_grasp_carries_the_object():
    sim = BaxterSim(SimConfig(actuator="rigid", pick_object=True))
    sim.reset(PAPER_Q0)
    _run(sim, POSITION_MODE, PAPER_Q0, 0.2)
    sim.set_grasp(True)
    assert sim.grasping
    start = sim.body_poses()["pick_object"][0]
    target = PAPER_Q0.copy()
    target[0] += 0.3
    _run(sim, POSITION_MODE, target, 1.5)
    moved = np.linalg.norm(sim.body_poses()["pick_object"][0] - start)
    assert moved > 0.05
    sim.set_grasp(False)
    assert not sim.grasping
    with pytest.raises(ValueError):
        BaxterSim(SimConfig(actuator="rigid")).set_grasp(True)


# --- property: the firmware's torques are finite and within limits ----------------------------
angles = st.lists(st.floats(-3.0, 3.0), min_size=7, max_size=7)
speeds = st.lists(st.floats(-10.0, 10.0), min_size=7, max_size=7)
torques = st.lists(st.floats(-1e4, 1e4), min_size=7, max_size=7)


@settings(max_examples=200, deadline=None)
@given(mode=st.sampled_from([POSITION_MODE, TORQUE_MODE, RAW_POSITION_MODE]), cmd_angles=angles,
       cmd_torques=torques, q=angles, qd=speeds, ticks=st.integers(1, 5))
def test_firmware_output_is_finite_and_within_limits(mode, cmd_angles, cmd_torques, q, qd, ticks):
    fw = Firmware(TUNED_PID_GAINS_SEA)
    q = np.clip(np.array(q), POSITION_LOWER, POSITION_UPPER)
    fw.reset(q)
    cmd = np.array(cmd_torques if mode == TORQUE_MODE else cmd_angles)
    for _ in range(ticks):
        out = fw.step(mode, cmd, q, np.array(qd))
        for arr in (out.commanded_effort, out.joint_torque, out.gravity_effort, out.setpoint):
            assert np.all(np.isfinite(arr))
        assert np.all(np.abs(out.commanded_effort) <= EFFORT_LIMIT)
        assert np.all(np.abs(out.joint_torque) <= EFFORT_LIMIT)
        assert np.all((out.setpoint >= POSITION_LOWER) & (out.setpoint <= POSITION_UPPER))


def test_gravity_model_matches_our_mjcf():
    m = mujoco.MjModel.from_xml_string(build_mjcf("rigid", table=False))
    d = mujoco.MjData(m)
    model = GravityModel()
    for q in np.random.default_rng(2).uniform(POSITION_LOWER, POSITION_UPPER, (20, 7)):
        d.qpos[:7] = q
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        np.testing.assert_allclose(model.torque(q), d.qfrc_bias[:7], rtol=1e-9, atol=1e-10)


def test_set_payload_mid_trial_leaves_the_state_alone():
    sim = BaxterSim(SimConfig(actuator="sea"))
    sim.reset(PAPER_Q0)
    _run(sim, TORQUE_MODE, np.array([0.0, 0.0, 0.0, 3.0, 0.0, 0.0, 0.0]), 0.1)
    qpos, qvel, t = sim.data.qpos.copy(), sim.data.qvel.copy(), sim.time
    sim.set_payload(1.0)
    np.testing.assert_array_equal(sim.data.qpos, qpos)
    np.testing.assert_array_equal(sim.data.qvel, qvel)
    assert sim.time == t

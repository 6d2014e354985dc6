"""services.sim.firmware on its own (no MuJoCo): known answers for one tick of the PID,
its anti-windup, the velocity watch and its "damp" guard, the gravity-compensation sum and
clip, the mode changes, and the refusals. The firmware inside the arm:
tests/test_sim_physics.py and tests/test_limiter.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from of2.robot import EFFORT_LIMIT, PAPER_Q0, POSITION_LOWER, POSITION_UPPER, VELOCITY_LIMIT
from of2.wire import POSITION_MODE, RAW_POSITION_MODE, TORQUE_MODE
from services.sim.firmware import (
    TUNED_PID_GAINS_RIGID,
    TUNED_PID_GAINS_SEA,
    Firmware,
    FirmwareOptions,
    PidGains,
    tuned_pid_gains,
    velocity_limits,
)

DT = 0.001
E1 = 3
ZERO = np.zeros(7)
Q0 = PAPER_Q0.copy()
Q0[2] = 2.5  # e0 away from its limit (3.054): a command of q + a few mrad is not clipped
GAINS = PidGains(p=(100.0, 200.0, 300.0, 400.0, 50.0, 60.0, 70.0), i=(0.0, 10.0, 20.0, 30.0, 40.0, 0.0, 5.0),
                 d=(1.0, 2.0, 3.0, 4.0, 0.5, 0.6, 0.7))


def _fw(**kw) -> Firmware:
    fw = Firmware(GAINS, gravity_comp=False, **kw)
    fw.reset(Q0)
    return fw


def test_one_raw_position_tick_is_p_e_plus_i_e_dt_minus_d_qd():
    fw = _fw()
    e = np.array([0.01, -0.02, 0.005, 0.03, -0.01, 0.02, 0.0])
    qd = np.array([0.1, -0.2, 0.0, 0.3, 0.05, -0.1, 0.2])
    out = fw.step(RAW_POSITION_MODE, Q0 + e, Q0, qd)
    p, i, d = (np.array(v) for v in (GAINS.p, GAINS.i, GAINS.d))
    np.testing.assert_allclose(out.commanded_effort, p * e + i * e * DT - d * qd, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(out.gravity_effort, ZERO)
    np.testing.assert_allclose(out.joint_torque, out.commanded_effort, rtol=0, atol=0)
    np.testing.assert_allclose(out.setpoint, Q0 + e, atol=1e-15)
    # the integral keeps adding e·dt: on the second tick I·2·e·dt
    out2 = fw.step(RAW_POSITION_MODE, Q0 + e, Q0, ZERO)
    np.testing.assert_allclose(out2.commanded_effort, p * e + i * 2 * e * DT, rtol=1e-12, atol=1e-15)


def test_the_integral_term_is_bounded_by_i_limit():
    """|I·∫e| ≤ i_limit (default half the effort limit); P = D = 0 to see the integral alone."""
    gains = PidGains(p=(0.0,) * 7, i=(1000.0,) * 7, d=(0.0,) * 7)
    fw = Firmware(gains, gravity_comp=False)
    fw.reset(Q0)
    e = np.full(7, 0.02)  # I·e·dt = 0.02 N·m a tick: s1's bound of 50 N·m after 2.5 s
    for k in range(1, 3001):
        out = fw.step(RAW_POSITION_MODE, Q0 + e, Q0, ZERO)
        if k == 100:
            np.testing.assert_allclose(out.commanded_effort[[0, 1, 3]], 2.0, rtol=1e-9)  # 100 × 0.02
    np.testing.assert_allclose(out.commanded_effort[[0, 1, 3, 4]], 0.5 * EFFORT_LIMIT[[0, 1, 3, 4]], rtol=1e-12)


def test_integration_stops_while_the_output_is_saturated_along_the_error():
    """A big error saturates P·e: the integral stays at 0, so it does not wind up and the
    output leaves saturation as soon as P·e does."""
    gains = PidGains(p=(1e5,) * 7, i=(100.0,) * 7, d=(0.0,) * 7)
    fw = Firmware(gains, gravity_comp=False)
    fw.reset(Q0)
    big = Q0.copy()
    big[E1] += 0.1  # P·e = 10,000 N·m ≫ 50
    for _ in range(500):
        out = fw.step(RAW_POSITION_MODE, big, Q0, ZERO)
    assert out.commanded_effort[E1] == EFFORT_LIMIT[E1]
    small = Q0.copy()
    small[E1] += 1e-5  # P·e = 1 N·m: unsaturated, and no stored integral on top
    out = fw.step(RAW_POSITION_MODE, small, Q0, ZERO)
    assert out.commanded_effort[E1] == pytest.approx(1e5 * 1e-5 + 100.0 * 1e-5 * DT, rel=1e-9)


def test_joints_without_an_integral_gain_keep_none():
    fw = _fw()
    e = np.full(7, 0.001)
    for _ in range(200):
        out = fw.step(RAW_POSITION_MODE, Q0 + e, Q0, ZERO)
    # s0 and w1 have I = 0: their torque is P·e only
    np.testing.assert_allclose(out.commanded_effort[[0, 5]], np.array(GAINS.p)[[0, 5]] * 0.001, rtol=1e-12)


def test_torque_mode_clips_to_the_effort_limit_and_adds_gravity_then_clips_again():
    fw = Firmware(GAINS)  # gravity compensation on
    fw.reset(Q0)
    cmd = np.array([80.0, -200.0, 10.0, -10.0, 20.0, 0.0, -3.0])
    out = fw.step(TORQUE_MODE, cmd, Q0, ZERO)
    np.testing.assert_array_equal(out.commanded_effort, np.clip(cmd, -EFFORT_LIMIT, EFFORT_LIMIT))
    grav = fw.gravity_model.torque(Q0)
    np.testing.assert_array_equal(out.gravity_effort, grav)
    np.testing.assert_allclose(out.joint_torque, np.clip(out.commanded_effort + grav, -EFFORT_LIMIT, EFFORT_LIMIT),
                               rtol=1e-15)
    assert np.any(np.abs(grav) > 1.0)  # the pose loads some joints: the sum is not the command
    np.testing.assert_array_equal(out.setpoint, Q0)  # torque mode: the setpoint is the measurement


def test_without_gravity_compensation_nothing_is_added():
    fw = _fw()
    out = fw.step(TORQUE_MODE, np.full(7, 1.0), Q0, ZERO)
    np.testing.assert_array_equal(out.gravity_effort, ZERO)
    np.testing.assert_array_equal(out.joint_torque, np.full(7, 1.0))


def test_the_spring_model_is_subtracted_from_the_gravity_compensation():
    spring = np.array([0.0, 12.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    fw = Firmware(GAINS, spring_model=lambda q: spring)
    np.testing.assert_allclose(fw.gravity_compensation(Q0), fw.gravity_model.torque(Q0) - spring,
                               rtol=1e-15)


def test_returning_from_torque_mode_is_bumpless():
    fw = _fw()
    fw.step(RAW_POSITION_MODE, Q0 + 0.01, Q0, ZERO)  # some integral stored
    q_now = Q0 + 0.2 * np.sign(np.arange(7) % 2 - 0.5) * 0.1
    fw.step(TORQUE_MODE, ZERO, q_now, ZERO)
    out = fw.step(POSITION_MODE, Q0, q_now, ZERO)
    # the setpoint starts at the measured angles and moves toward the command by one limited step
    max_step = fw.speed_ratio * VELOCITY_LIMIT * DT
    np.testing.assert_allclose(out.setpoint, q_now + np.clip(Q0 - q_now, -max_step, max_step), atol=1e-15)
    assert fw.mode == POSITION_MODE


def test_hold_clips_to_the_joint_limits_and_clears_the_integral():
    fw = _fw()
    for _ in range(10):
        fw.step(RAW_POSITION_MODE, Q0 + 0.01, Q0, ZERO)
    fw.step(TORQUE_MODE, ZERO, Q0, ZERO)
    np.testing.assert_array_equal(fw.hold(POSITION_LOWER - 1.0), POSITION_LOWER)
    held = fw.hold(POSITION_UPPER + 1.0)
    np.testing.assert_array_equal(held, POSITION_UPPER)
    np.testing.assert_array_equal(fw.setpoint, POSITION_UPPER)
    assert fw.mode == POSITION_MODE
    out = fw.step(RAW_POSITION_MODE, POSITION_UPPER, POSITION_UPPER, ZERO)
    np.testing.assert_array_equal(out.commanded_effort, ZERO)  # e = 0 and no integral left


# ----------------------------------------------------------------------------- velocity watch


def _overspeed(e1_speed: float) -> np.ndarray:
    qd = np.zeros(7)
    qd[E1] = e1_speed
    return qd


def test_the_watch_counts_ticks_and_the_peak_ratio():
    fw = _fw()
    for speed in (1.0, 1.5, 3.0, 2.25, 0.0):  # e1's limit: 1.5 rad/s
        fw.step(TORQUE_MODE, ZERO, Q0, _overspeed(speed))
    assert fw.overspeed_steps == 2  # 1.5 is at the limit, not over it
    np.testing.assert_allclose(fw.overspeed_peak, np.where(np.arange(7) == E1, 2.0, 0.0))
    fw.reset(Q0)
    assert fw.overspeed_steps == 0 and not fw.overspeed_peak.any()


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_the_damp_guard_drops_the_push_and_brakes_by_the_excess(sign):
    """e1 at 2 rad/s (limit 1.5): brake −sign·(50/1.5)·0.5 = −16.67 N·m; a torque along the
    motion is dropped, one against it kept; at 4.5 rad/s the brake is clipped to 50 N·m."""
    fw = _fw(velocity_guard="damp")
    gain = EFFORT_LIMIT[E1] / VELOCITY_LIMIT[E1]
    push = np.zeros(7)
    push[E1] = sign * 10.0
    out = fw.step(TORQUE_MODE, push, Q0, _overspeed(sign * 2.0))
    assert out.commanded_effort[E1] == pytest.approx(-sign * gain * 0.5, rel=1e-12)
    out = fw.step(TORQUE_MODE, -push, Q0, _overspeed(sign * 2.0))
    assert out.commanded_effort[E1] == pytest.approx(-sign * 10.0 - sign * gain * 0.5, rel=1e-12)
    out = fw.step(TORQUE_MODE, push, Q0, _overspeed(sign * 4.5))
    assert out.commanded_effort[E1] == -sign * EFFORT_LIMIT[E1]
    others = np.arange(7) != E1
    np.testing.assert_array_equal(out.commanded_effort[others], 0.0)  # joints within their limits untouched
    assert fw.overspeed_steps == 3


def test_the_guard_leaves_monitor_and_position_modes_alone():
    push = np.zeros(7)
    push[E1] = 10.0
    monitor = _fw()
    assert monitor.step(TORQUE_MODE, push, Q0, _overspeed(2.0)).commanded_effort[E1] == 10.0
    damp = _fw(velocity_guard="damp")
    plain = _fw()
    a = damp.step(RAW_POSITION_MODE, Q0 + 0.001, Q0, _overspeed(2.0))
    b = plain.step(RAW_POSITION_MODE, Q0 + 0.001, Q0, _overspeed(2.0))
    np.testing.assert_array_equal(a.commanded_effort, b.commanded_effort)
    assert damp.overspeed_steps == 1


# ----------------------------------------------------------------------------- settings and refusals


def test_velocity_limits_by_source():
    np.testing.assert_array_equal(velocity_limits("urdf"), VELOCITY_LIMIT)
    paper = velocity_limits("paper")
    assert paper[E1] == 2.0 and np.array_equal(np.delete(paper, E1), np.delete(VELOCITY_LIMIT, E1))
    velocity_limits("paper")[0] = 99.0  # a copy each time
    assert velocity_limits("urdf")[0] == VELOCITY_LIMIT[0]
    np.testing.assert_array_equal(Firmware(GAINS, options=FirmwareOptions(velocity_limits="paper")).velocity_limit,
                                  paper)
    with pytest.raises(ValueError, match=r"velocity_limits must be one of \('urdf', 'paper'\), not 'x'"):
        velocity_limits("x")


def test_tuned_gains_by_actuator():
    assert tuned_pid_gains("rigid") is TUNED_PID_GAINS_RIGID and tuned_pid_gains("sea") is TUNED_PID_GAINS_SEA
    with pytest.raises(ValueError, match="actuator must be 'rigid' or 'sea', not 'x'"):
        tuned_pid_gains("x")


@pytest.mark.parametrize("kwargs, match", [
    ({"pid_velocity": "fast"}, r"FirmwareOptions.pid_velocity must be one of true, encoder, not 'fast'"),
    ({"velocity_filter_hz": 0.05}, r"FirmwareOptions.velocity_filter_hz = 0.05 must be a number in \[0.1, 1000\] Hz"),
    ({"velocity_filter_hz": 1000.5}, "velocity_filter_hz"),
    ({"velocity_filter_hz": True}, "velocity_filter_hz"),
    ({"velocity_filter_hz": math.nan}, "velocity_filter_hz"),
    ({"velocity_filter_hz": "50"}, "velocity_filter_hz"),
    ({"limiter_feedforward": 1}, "FirmwareOptions.limiter_feedforward must be true or false, not 1"),
    ({"gravity_payload": "yes"}, "FirmwareOptions.gravity_payload must be true or false, not 'yes'"),
    ({"velocity_limits": "ros"}, "velocity_limits must be one of"),
])
def test_firmware_options_refusals(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FirmwareOptions(**kwargs)


def test_firmware_options_bounds_and_types():
    assert FirmwareOptions(velocity_filter_hz=0.1).velocity_filter_hz == 0.1
    assert FirmwareOptions(velocity_filter_hz=1000).velocity_filter_hz == 1000.0
    assert type(FirmwareOptions(velocity_filter_hz=20).velocity_filter_hz) is float


@pytest.mark.parametrize("kwargs, match", [
    ({"speed_ratio": 1.01}, r"speed_ratio must be in \[0, 1\], not 1.01"),
    ({"speed_ratio": -0.1}, "speed_ratio"),
    ({"dt": 0.0}, r"dt must be > 0 s, not 0.0"),
    ({"dt": math.inf}, "dt must be > 0 s"),
    ({"velocity_guard": "brake"}, r"velocity_guard must be one of \('monitor', 'damp'\), not 'brake'"),
    ({"options": {"pid_velocity": "true"}}, "options must be a FirmwareOptions, not dict"),
])
def test_firmware_refusals(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Firmware(GAINS, **kwargs)


def test_speed_ratio_bounds_are_inclusive_and_settable():
    assert Firmware(GAINS, speed_ratio=0.0).speed_ratio == 0.0
    fw = Firmware(GAINS, speed_ratio=1.0)
    fw.set_speed_ratio(0.5)
    assert fw.speed_ratio == 0.5
    for bad in (1.5, -0.01, math.nan):
        with pytest.raises(ValueError, match="speed_ratio must be in"):
            fw.set_speed_ratio(bad)
    assert fw.speed_ratio == 0.5


def test_pid_gains_refuse_negative_values_naming_the_field():
    with pytest.raises(ValueError, match=r"^PidGains\.d must be finite and >= 0, got \(-1\.0,"):
        PidGains(p=(1.0,) * 7, i=(0.0,) * 7, d=(-1.0,) + (0.0,) * 6)
    with pytest.raises(ValueError, match=r"^PidGains\.i_limit needs 7 values"):
        PidGains(p=(1.0,) * 7, i=(0.0,) * 7, d=(0.0,) * 7, i_limit=(1.0,) * 3)
    assert PidGains(p=(0,) * 7, i=(0,) * 7, d=(0,) * 7).p == (0.0,) * 7


def test_step_refusals_leave_the_state_alone():
    fw = _fw()
    fw.step(POSITION_MODE, Q0 + 0.01, Q0, ZERO)
    before = fw.setpoint
    with pytest.raises(ValueError, match=r"mode must be one of \(1, 3, 4\)"):
        fw.step(2, Q0, Q0, ZERO)
    bad = Q0.copy()
    bad[2] = math.nan
    with pytest.raises(ValueError, match="command must be finite"):
        fw.step(POSITION_MODE, bad, Q0, ZERO)
    with pytest.raises(ValueError, match=r"command must have shape \(7,\), not \(6,\)"):
        fw.step(POSITION_MODE, Q0[:6], Q0, ZERO)
    with pytest.raises(ValueError, match=r"^q must have shape \(7,\), not \(5,\)$"):
        fw.step(POSITION_MODE, Q0, Q0[:5], ZERO)
    with pytest.raises(ValueError, match=r"^qd must have shape \(7,\), not \(4,\)$"):
        fw.step(POSITION_MODE, Q0, Q0, ZERO[:4])
    np.testing.assert_array_equal(fw.setpoint, before)
    assert fw.mode == POSITION_MODE


def test_lists_and_other_dtypes_are_taken_as_float64():
    a, b = _fw(), _fw()
    x = a.step(RAW_POSITION_MODE, (Q0 + 0.01).tolist(), Q0.tolist(), [0] * 7)
    y = b.step(RAW_POSITION_MODE, (Q0 + 0.01).astype(np.float32).astype(np.float64), Q0, ZERO)
    np.testing.assert_allclose(x.commanded_effort, (np.array(GAINS.p) + np.array(GAINS.i) * DT) * 0.01, rtol=1e-9)
    ro = Q0.copy()
    ro.flags.writeable = False
    z = _fw().step(RAW_POSITION_MODE, ro, ro, ZERO)  # a read-only array is copied, not refused
    np.testing.assert_array_equal(z.commanded_effort, ZERO)
    assert y.commanded_effort.shape == (7,)


def test_the_gravity_model_holds_for_any_direction_of_gravity():
    """Along −z (the robot's case) the z-coordinates of the joint origins never enter g(q);
    a tilted gravity vector makes every coordinate count. Against MuJoCo with the same gravity."""
    import mujoco

    from services.sim.firmware import GravityModel
    from services.sim.model import build_mjcf

    tilted = (3.0, -2.0, -9.0)
    m = mujoco.MjModel.from_xml_string(build_mjcf("rigid", table=False))
    m.opt.gravity[:] = tilted
    d = mujoco.MjData(m)
    model = GravityModel(gravity=tilted)
    for q in np.random.default_rng(5).uniform(-1.0, 1.0, (8, 7)):
        d.qpos[:7] = np.clip(q, -1.0, 1.0)
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        np.testing.assert_allclose(model.torque(d.qpos[:7].copy()), d.qfrc_bias[:7], rtol=1e-9, atol=1e-10)
    with pytest.raises(ValueError, match=r"^q must have shape \(7,\), not \(6,\)$"):
        model.torque(np.zeros(6))


def test_the_payload_reaches_the_gravity_model_only_with_the_switch():
    from services.sim.firmware import GravityModel

    on = Firmware(GAINS, options=FirmwareOptions(gravity_payload=True))
    on.set_model_payload(1.5)
    assert on.gravity_model.payload_kg == 1.5
    np.testing.assert_allclose(on.gravity_compensation(Q0), GravityModel(payload_kg=1.5).torque(Q0), rtol=1e-15)
    assert np.any(np.abs(on.gravity_compensation(Q0) - GravityModel().torque(Q0)) > 0.1)
    off = Firmware(GAINS)
    before = off.gravity_model
    off.set_model_payload(1.5)
    assert off.gravity_model is before


def test_set_speed_ratio_accepts_both_ends():
    fw = Firmware(GAINS)
    fw.set_speed_ratio(0.0)
    assert fw.speed_ratio == 0.0
    fw.set_speed_ratio(1.0)
    assert fw.speed_ratio == 1.0


# ----------------------------------------------------------------------------- mutation-review cases
# Known answers for the boundaries the mutation run of services/sim/firmware.py found
# untested (docs/testing.md, "Surviving mutants, reviewed"). Each number below is a hand
# computation from the documented law, not a recorded output.


def _one_joint(j: int, value: float, base: np.ndarray | None = None) -> np.ndarray:
    v = np.zeros(7) if base is None else base.copy()
    v[j] += value
    return v


def test_the_integral_stops_at_exact_saturation_along_the_error():
    """|P·e| equal to the effort limit is saturated (``>=``): e1, P = 200, e = 0.25 rad gives
    P·e = 50.0 N·m exactly (both binary-exact), so nothing is integrated; the next tick at
    e = 0 therefore has no integral torque. Just below the limit (e = 0.249) the tick
    integrates e·dt and the next tick shows I·e·dt = 100 · 0.249 · 0.001 N·m."""
    gains = PidGains(p=(200.0,) * 7, i=(100.0,) * 7, d=(0.0,) * 7)
    q = np.zeros(7)  # inside every joint's limits, so a command of ±0.25 rad is not clipped
    assert POSITION_UPPER[E1] > 0.25
    for e, held_integral in ((0.25, 0.0), (0.249, 0.249 * DT)):
        fw = Firmware(gains, gravity_comp=False)
        fw.reset(q)
        out = fw.step(RAW_POSITION_MODE, _one_joint(E1, e), q, ZERO)
        assert out.commanded_effort[E1] == pytest.approx(min(200.0 * e + 100.0 * held_integral, 50.0), rel=1e-12)
        out = fw.step(RAW_POSITION_MODE, q, q, ZERO)  # e = 0: only the stored integral acts
        assert out.commanded_effort[E1] == pytest.approx(100.0 * held_integral, rel=1e-12, abs=0.0)


def test_the_integral_stops_when_saturated_by_a_small_error():
    """Saturation along the error stops the integration whatever the size of u·e: with
    P = 1e6 N·m/rad an error of 1e-4 rad saturates (P·e = 100 ≥ 50) while u·e = 0.01 < 1."""
    gains = PidGains(p=(1e6,) * 7, i=(100.0,) * 7, d=(0.0,) * 7)
    q = np.zeros(7)
    fw = Firmware(gains, gravity_comp=False)
    fw.reset(q)
    for _ in range(10):
        out = fw.step(RAW_POSITION_MODE, _one_joint(E1, 1e-4), q, ZERO)
    assert out.commanded_effort[E1] == EFFORT_LIMIT[E1]
    out = fw.step(RAW_POSITION_MODE, q, q, ZERO)
    assert out.commanded_effort[E1] == 0.0  # no integral was stored


def test_the_stored_integral_counts_toward_saturation():
    """The saturation that stops the integration is that of the whole output P·e + I·∫e:
    e1 at e = 0.04 rad with P = 1000, I = 1000 (P·e = 40 N·m, limit 50) integrates until
    I·∫e reaches 10 N·m (250 ticks of I·e·dt = 0.04 N·m) and then holds, although P·e alone
    never saturates and the bound i_limit (25 N·m) is not reached."""
    gains = PidGains(p=(1000.0,) * 7, i=(1000.0,) * 7, d=(0.0,) * 7)
    q = np.zeros(7)
    fw = Firmware(gains, gravity_comp=False)
    fw.reset(q)
    for _ in range(400):
        out = fw.step(RAW_POSITION_MODE, _one_joint(E1, 0.04), q, ZERO)
    assert out.commanded_effort[E1] == EFFORT_LIMIT[E1]
    held = fw.step(RAW_POSITION_MODE, q, q, ZERO).commanded_effort[E1]  # e = 0: I·∫e alone
    assert 10.0 <= held <= 10.0 + 1000.0 * 0.04 * DT + 1e-9, held


def test_the_integral_of_a_joint_with_a_small_integral_gain_accumulates():
    """0 < I ≤ 1 (the factory s0, w1, w2 have 0.01 and 0.1) still integrates: P = D = 0,
    I = 0.5, e = 0.02 rad: after k ticks u = I·k·e·dt (bound i_limit/I = 50–100 rad·s, far)."""
    gains = PidGains(p=(0.0,) * 7, i=(0.5,) * 7, d=(0.0,) * 7)
    fw = Firmware(gains, gravity_comp=False)
    fw.reset(Q0)
    for _ in range(40):
        out = fw.step(RAW_POSITION_MODE, Q0 + 0.02, Q0, ZERO)
    np.testing.assert_allclose(out.commanded_effort, 0.5 * 40 * 0.02 * DT, rtol=1e-9)


def test_position_mode_feeds_the_limiter_rate_to_the_derivative_only_with_the_switch():
    """One position tick toward a far command: the setpoint moves by s = ratio·v·dt, so
    e = s (q at the old setpoint). u = P·s + I·s·dt + D·(s/dt − q̇) with the feed-forward,
    u = P·s + I·s·dt − D·q̇ without it (the rate term is 0, not some other constant)."""
    qd = np.array([0.1, -0.2, 0.05, 0.3, -0.4, 0.2, 0.0])
    p, i, d = (np.array(v) for v in (GAINS.p, GAINS.i, GAINS.d))
    for feedforward in (True, False):
        fw = _fw(options=FirmwareOptions(limiter_feedforward=feedforward))
        far = np.clip(Q0 + 1.0, None, POSITION_UPPER - 1e-3)
        out = fw.step(POSITION_MODE, far, Q0, qd)
        s = fw.speed_ratio * VELOCITY_LIMIT * DT
        np.testing.assert_allclose(out.setpoint, Q0 + s, rtol=0, atol=1e-15)
        rate = s / DT if feedforward else 0.0
        np.testing.assert_allclose(out.commanded_effort, p * s + i * s * DT + d * (rate - qd), rtol=1e-9, atol=1e-12)


def test_the_return_from_torque_mode_starts_with_no_integral():
    """Bumpless entry: the first position tick after torque mode holds the measured angles
    with a cleared integral, so its torque is the PID's of one limited step from q."""
    fw = _fw()
    for _ in range(20):
        fw.step(RAW_POSITION_MODE, Q0 + 0.01, Q0, ZERO)  # an integral stored
    fw.step(TORQUE_MODE, ZERO, Q0, ZERO)
    out = fw.step(RAW_POSITION_MODE, Q0 + 0.001, Q0, ZERO)
    p, i = np.array(GAINS.p), np.array(GAINS.i)
    np.testing.assert_allclose(out.commanded_effort, (p + i * DT) * 0.001, rtol=1e-9)


def test_the_return_from_torque_mode_starts_at_this_ticks_measurement():
    """The arm moved between the last torque tick (at q_a) and the first position tick (at
    q_b): the limiter starts from q_b, not from q_a. One step s = min(|c − q_b|, ratio·v·dt)
    toward the command c = q_b + 0.001; the PID then sees e = s and the setpoint rate s/dt."""
    fw = _fw()
    q_a, q_b = Q0 + 0.05, Q0.copy()
    fw.step(TORQUE_MODE, ZERO, q_a, ZERO)
    out = fw.step(POSITION_MODE, q_b + 0.001, q_b, ZERO)
    s = np.minimum(0.001, fw.speed_ratio * VELOCITY_LIMIT * DT)  # 0.45 mrad (s0–e1), 1 mrad (wrist)
    np.testing.assert_allclose(out.setpoint, q_b + s, rtol=0, atol=1e-15)
    p, i, d = (np.array(v) for v in (GAINS.p, GAINS.i, GAINS.d))
    np.testing.assert_allclose(out.commanded_effort, p * s + i * s * DT + d * s / DT, rtol=1e-9)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_the_damp_guard_drops_even_a_small_push_along_the_motion(sign):
    """Any torque along the motion of an overspeeding joint is dropped, however small:
    0.5 N·m along e1 at 2 rad/s leaves the brake alone, −sign·(50/1.5)·0.5 N·m."""
    fw = _fw(velocity_guard="damp")
    out = fw.step(TORQUE_MODE, _one_joint(E1, sign * 0.5), Q0, _overspeed(sign * 2.0))
    assert out.commanded_effort[E1] == pytest.approx(-sign * (EFFORT_LIMIT[E1] / VELOCITY_LIMIT[E1]) * 0.5,
                                                     rel=1e-12)


def _alpha(hz: float) -> float:
    return 1.0 - math.exp(-2.0 * math.pi * hz * DT)


@pytest.mark.parametrize("hz, mode", [(50.0, RAW_POSITION_MODE), (20.0, RAW_POSITION_MODE), (50.0, POSITION_MODE)])
def test_the_encoder_velocity_filter_by_hand(hz, mode):
    """pid_velocity="encoder": v ← v + α (Δq/dt − v), α = 1 − exp(−2π f dt), starting at
    rest on the first tick after a reset (no difference yet). A ramp of δ a tick from
    the second tick on gives v_k = (δ/dt)·(1 − (1 − α)^k) after k differences, and in raw
    position mode at e = 0 the PID's torque is −D·v. In position mode (limiter feed-forward
    off) the same: the ramp, 0.4 mrad a tick, is within every joint's limited step (≥ 0.45 mrad),
    so the setpoint stays on q."""
    options = FirmwareOptions(pid_velocity="encoder", velocity_filter_hz=hz, limiter_feedforward=False)
    fw = Firmware(GAINS, gravity_comp=False, options=options)
    fw.reset(Q0 + 0.3)  # a stale previous sample must not count
    fw.step(RAW_POSITION_MODE, Q0 + 0.3, Q0 + 0.3, ZERO)
    fw.reset(Q0)
    out = fw.step(RAW_POSITION_MODE, Q0, Q0, ZERO)
    np.testing.assert_array_equal(fw.velocity_estimate, ZERO)
    np.testing.assert_array_equal(out.commanded_effort, ZERO)
    a, delta = _alpha(hz), -0.0004  # rad a tick (−0.4 rad/s), away from e0's upper limit
    for k in range(1, 6):
        q = Q0 + k * delta
        out = fw.step(mode, q, q, np.full(7, 0.5))  # the true q̇ is not used
        v = delta / DT * (1.0 - (1.0 - a) ** k)
        np.testing.assert_allclose(fw.velocity_estimate, v, rtol=1e-9)
        np.testing.assert_allclose(out.commanded_effort, -np.array(GAINS.d) * v, rtol=1e-9, atol=1e-9)


def test_a_fresh_firmware_starts_at_rest_with_no_counts():
    """Before any reset: no overspeed counted, no velocity estimate, the filter unprimed
    (its first tick has no difference), position mode, read-only velocity limits."""
    fw = Firmware(GAINS, gravity_comp=False, velocity_guard="damp", options=FirmwareOptions(pid_velocity="encoder"))
    assert fw.overspeed_steps == 0 and fw.mode == POSITION_MODE
    assert fw.gains is GAINS and fw.velocity_guard == "damp"  # as given (the sim service reports the guard)
    np.testing.assert_array_equal(fw.overspeed_peak, ZERO)
    fw.step(TORQUE_MODE, ZERO, Q0, _overspeed(-3.0))
    np.testing.assert_array_equal(fw.velocity_estimate, ZERO)  # q_prev was never set: no Δq yet
    assert fw.overspeed_steps == 1
    with pytest.raises(ValueError):
        fw.velocity_limit[0] = 99.0


def test_the_payload_reaches_the_firmware_model_only_with_the_switch_and_defaults_to_none():
    from services.sim.firmware import GravityModel

    plain = GravityModel().torque(Q0)
    np.testing.assert_array_equal(Firmware(GAINS, payload_kg=2.0).gravity_compensation(Q0), plain)
    switched = Firmware(GAINS, options=FirmwareOptions(gravity_payload=True))  # no payload given: none
    assert switched.gravity_model.payload_kg == 0.0
    np.testing.assert_array_equal(switched.gravity_compensation(Q0), plain)
    loaded = Firmware(GAINS, options=FirmwareOptions(gravity_payload=True), payload_kg=0.5)
    np.testing.assert_array_equal(loaded.gravity_compensation(Q0), GravityModel(payload_kg=0.5).torque(Q0))


@pytest.mark.parametrize("payload", [0.0, 0.4, 2.5])
def test_the_gravity_model_with_a_payload_matches_mujoco(payload):
    """The robot's own model with a payload point mass at the gripper frame (below and above
    1 kg) against MuJoCo's qfrc_bias of the MJCF with that payload body, at rest."""
    import mujoco

    from services.sim.firmware import GravityModel
    from services.sim.model import build_mjcf

    m = mujoco.MjModel.from_xml_string(build_mjcf("rigid", payload_kg=payload, table=False))
    d = mujoco.MjData(m)
    model = GravityModel(payload_kg=payload)
    assert model.payload_kg == payload
    for q in np.random.default_rng(11).uniform(-1.0, 1.0, (4, 7)):
        d.qpos[:7] = q
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        np.testing.assert_allclose(model.torque(q), d.qfrc_bias[:7], rtol=1e-9, atol=1e-10)
    with pytest.raises(ValueError, match=r"payload_kg must be finite and >= 0, not -0\.1"):
        GravityModel(payload_kg=-0.1)

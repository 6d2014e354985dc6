"""Issue 11 realism switches: each one changes what it says it changes (and nothing when off).

Every test compares the switch on against off on the same inputs, so a switch that does
nothing fails it. Figures: bounds from the physics stated in each test, with margins.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from of2.robot import EFFORT_LIMIT, PAPER_Q0, VELOCITY_LIMIT
from of2.wire import POSITION_MODE, TORQUE_MODE
from services.sim.effects import EffectParams, JointEffects, S1Spring
from services.sim.firmware import (
    PAPER_E1_VELOCITY_LIMIT,
    TUNED_PID_GAINS_SEA,
    Firmware,
    FirmwareOptions,
    GravityModel,
)
from services.sim.physics import BaxterSim, SimConfig
from services.sim.service import sim_config_params

DT = 0.001
E1, S1, W2 = 3, 1, 6


def _drift(sim: BaxterSim, mode: int, command, seconds: float) -> np.ndarray:
    """Largest |q − q(0)| per joint over ``seconds`` of a constant command (rad, (7,))."""
    q0 = sim.true_position()
    worst = np.zeros(7)
    for _ in range(int(round(seconds / DT))):
        sim.step(mode, command)
        worst = np.maximum(worst, np.abs(sim.true_position() - q0))
    return worst


# --- PID derivative from the encoder ----------------------------------------------------------
def test_encoder_velocity_estimate_follows_a_ramp_and_feeds_the_derivative():
    fw = Firmware(TUNED_PID_GAINS_SEA, options=FirmwareOptions(pid_velocity="encoder", velocity_filter_hz=50.0))
    fw.reset(PAPER_Q0)
    v = np.full(7, -0.5)  # away from e0's upper limit (PAPER_Q0 e0 = 3.05)
    for k in range(200):  # 10 time constants of the 50 Hz filter
        q = PAPER_Q0 + v * k * DT
        out = fw.step(4, q, q, np.zeros(7))  # raw position: setpoint = q, so u = −D·v̂ (+ I·0)
    np.testing.assert_allclose(fw.velocity_estimate, v, rtol=1e-3)
    np.testing.assert_allclose(out.commanded_effort, -np.array(TUNED_PID_GAINS_SEA.d) * v, rtol=2e-3)
    # the true-velocity firmware, told q̇ = 0, has no derivative torque at all
    true = Firmware(TUNED_PID_GAINS_SEA)
    true.reset(PAPER_Q0)
    for k in range(200):
        q = PAPER_Q0 + v * k * DT
        out_true = true.step(4, q, q, np.zeros(7))
    np.testing.assert_allclose(out_true.commanded_effort, 0.0, atol=1e-12)


def test_noisy_encoder_changes_the_pid_torque_through_the_d_term():
    def torque_sd(pid_velocity: str) -> float:
        sim = BaxterSim(SimConfig(encoder_noise_std=2e-4, encoder_resolution=0.0, seed=3,
                                  firmware=FirmwareOptions(pid_velocity=pid_velocity)))
        sim.reset(PAPER_Q0)
        tau = []
        for _ in range(500):
            sim.step(POSITION_MODE, PAPER_Q0)
            tau.append(sim.state().commanded_effort[E1])
        return float(np.std(tau[100:]))

    # D·(noise difference)/dt, low-passed, adds to the P-term noise (P·σ = 923·2e-4 ≈ 0.18 N·m)
    assert torque_sd("encoder") > 1.5 * torque_sd("true")


# --- the speed-ratio limiter ------------------------------------------------------------------
def test_limiter_feedforward_switch_removes_the_setpoint_rate_from_the_derivative():
    target = PAPER_Q0 + 0.5
    outs = {}
    for ff in (True, False):
        fw = Firmware(TUNED_PID_GAINS_SEA, speed_ratio=0.3, options=FirmwareOptions(limiter_feedforward=ff))
        fw.reset(PAPER_Q0)
        outs[ff] = fw.step(POSITION_MODE, target, PAPER_Q0, np.zeros(7))
    rate = 0.3 * VELOCITY_LIMIT  # the setpoint moved one tick at the limit
    p, d, i = (np.array(g) for g in (TUNED_PID_GAINS_SEA.p, TUNED_PID_GAINS_SEA.d, TUNED_PID_GAINS_SEA.i))
    step = rate * DT
    expect_off = np.clip(p * step + i * step * DT, -EFFORT_LIMIT, EFFORT_LIMIT)
    np.testing.assert_allclose(outs[False].commanded_effort, expect_off, rtol=1e-9)
    np.testing.assert_allclose(outs[True].commanded_effort, np.clip(expect_off + d * rate, -EFFORT_LIMIT,
                                                                    EFFORT_LIMIT), rtol=1e-9)


def test_paper_e1_velocity_limit_is_a_visible_setting():
    urdf = Firmware(TUNED_PID_GAINS_SEA, speed_ratio=1.0)
    paper = Firmware(TUNED_PID_GAINS_SEA, speed_ratio=1.0, options=FirmwareOptions(velocity_limits="paper"))
    assert urdf.velocity_limit[E1] == 1.5 and paper.velocity_limit[E1] == PAPER_E1_VELOCITY_LIMIT
    np.testing.assert_array_equal(np.delete(paper.velocity_limit, E1), np.delete(VELOCITY_LIMIT, E1))
    for fw in (urdf, paper):
        fw.reset(PAPER_Q0)
        fw.step(POSITION_MODE, PAPER_Q0 + 1.0, PAPER_Q0, np.zeros(7))
    assert (urdf.setpoint - PAPER_Q0)[E1] == pytest.approx(1.5 * DT)
    assert (paper.setpoint - PAPER_Q0)[E1] == pytest.approx(2.0 * DT)
    # the velocity watch uses the same limits: 1.8 rad/s on e1 is over the URDF's, not the paper's
    qd = np.zeros(7)
    qd[E1] = 1.8
    for fw in (urdf, paper):
        fw.step(TORQUE_MODE, np.zeros(7), PAPER_Q0, qd)
    assert urdf.overspeed_steps == 1 and paper.overspeed_steps == 0


# --- payload in the robot's gravity model -------------------------------------------------------
def test_payload_in_the_gravity_model_holds_the_loaded_arm():
    drifts = {}
    for inside in (False, True):
        sim = BaxterSim(SimConfig(actuator="rigid", payload_kg=1.0, encoder_resolution=0.0,
                                  firmware=FirmwareOptions(gravity_payload=inside)))
        sim.reset(PAPER_Q0)
        g_expected = GravityModel(payload_kg=1.0 if inside else 0.0).torque(PAPER_Q0)
        np.testing.assert_allclose(sim.state().gravity_model_effort, g_expected, atol=1e-9)
        drifts[inside] = _drift(sim, TORQUE_MODE, np.zeros(7), 0.3).max()
    assert drifts[False] > 0.02  # 1 kg at ~0.5 m outside the model: the arm falls
    assert drifts[True] < 1e-3  # inside the model: gravity fully compensated (URDF-exact model)


def test_set_payload_updates_the_model_only_with_the_switch():
    for inside in (False, True):
        sim = BaxterSim(SimConfig(firmware=FirmwareOptions(gravity_payload=inside)))
        sim.set_payload(2.0)
        assert sim.firmware.gravity_model.payload_kg == (2.0 if inside else 0.0)


# --- S1 gravity-assist spring -------------------------------------------------------------------
def test_s1_spring_carries_its_share_and_the_robot_compensates_it():
    g = GravityModel()
    share = 0.5
    spring = S1Spring(share, g.torque)
    assert spring.torque(PAPER_Q0)[S1] == pytest.approx(share * g.torque(PAPER_Q0)[S1], rel=1e-9)
    q = PAPER_Q0.copy()
    q[S1] = -0.7
    assert spring.torque(q)[S1] == pytest.approx(share * g.torque(q)[S1], rel=1e-9)  # depends on q_s1 only

    base = BaxterSim(SimConfig(encoder_resolution=0.0))
    sprung = BaxterSim(SimConfig(encoder_resolution=0.0, effects=EffectParams(s1_spring=True)))
    for sim in (base, sprung):
        sim.reset(PAPER_Q0)
    g_s1 = g.torque(PAPER_Q0)[S1]
    assert sprung.state().gravity_model_effort[S1] == pytest.approx((1 - share) * g_s1, rel=1e-9)
    # the SEA deflection sensor (a real Baxter's actual_effort) carries only the motor's part
    assert sprung.state().effort[S1] == pytest.approx((1 - share) * g_s1, rel=1e-6)
    assert base.state().effort[S1] == pytest.approx(g_s1, rel=1e-6)
    # with the exact spring model the arm stays put under zero torque
    assert _drift(sprung, TORQUE_MODE, np.zeros(7), 0.3).max() < 1e-4


def test_a_wrong_spring_model_moves_the_arm():
    sim = BaxterSim(SimConfig(encoder_resolution=0.0, effects=EffectParams(s1_spring=True, s1_spring_model_error=0.2)))
    sim.reset(PAPER_Q0)
    assert _drift(sim, TORQUE_MODE, np.zeros(7), 0.3)[S1] > 5e-3


# --- joint friction ---------------------------------------------------------------------------------
def _w2_travel(effects: EffectParams, torque: float, seconds: float = 0.3, kick: float = 0.0) -> float:
    sim = BaxterSim(SimConfig(actuator="rigid", encoder_resolution=0.0, table=False, effects=effects))
    sim.reset(PAPER_Q0)
    sim.data.qvel[np.arange(sim.model.nv)[sim._vadr][W2]] = kick  # _vadr may be a slice or an index array
    cmd = np.zeros(7)
    cmd[W2] = torque
    q0 = sim.true_position()[W2]
    for _ in range(int(round(seconds / DT))):
        sim.step(TORQUE_MODE, cmd)
    return abs(sim.true_position()[W2] - q0)


def test_coulomb_friction_holds_a_joint_against_a_small_torque():
    free = _w2_travel(EffectParams(), 0.3)
    held = _w2_travel(EffectParams(coulomb=(0.0,) * 6 + (0.5,)), 0.3)
    # MuJoCo's dry friction is a soft constraint: it creeps a little under load (measured
    # 0.46 mm against 116 mm free over 0.3 s), so "held" means under a tenth of the free travel.
    assert free > 0.05 and held < 0.1 * free


def test_stiction_breaks_away_higher_and_slides_at_coulomb():
    coulomb_only = EffectParams(coulomb=(0.0,) * 6 + (0.2,))
    with_stiction = EffectParams(coulomb=(0.0,) * 6 + (0.2,), stiction=(0.0,) * 6 + (0.5,))
    sliding = _w2_travel(coulomb_only, 0.4)
    assert sliding > 0.05
    assert _w2_travel(with_stiction, 0.4) < 0.1 * sliding  # 0.4 N·m is below the 0.5 N·m breakaway
    # once moving, the Stribeck drop gives back F_s − F_c: faster than a flat 0.5 N·m friction
    flat = EffectParams(coulomb=(0.0,) * 6 + (0.5,))
    assert _w2_travel(with_stiction, 0.6) > 1.5 * _w2_travel(flat, 0.6)


# --- SEA hysteresis -----------------------------------------------------------------------------------
def test_dahl_hysteresis_saturates_and_reverses():
    h_max = 0.5
    eff = JointEffects(EffectParams(sea_hysteresis=(h_max,) * 7), DT, sea=True, spring=None)
    eff.reset(np.zeros(7))
    zero = np.zeros(7)
    for k in range(1, 101):  # deflection up by 0.01 rad: σ·δ ≫ H, so h reaches +H
        eff.torques(PAPER_Q0, zero, np.full(7, 1e-4 * k))
    np.testing.assert_allclose(eff.h, h_max, rtol=1e-6)
    for k in range(99, -101, -1):  # back down past zero: h reverses to −H
        eff.torques(PAPER_Q0, zero, np.full(7, 1e-4 * k))
    np.testing.assert_allclose(eff.h, -h_max, rtol=1e-6)


def test_sea_hysteresis_changes_the_delivered_torque():
    def trace(h: float) -> np.ndarray:
        sim = BaxterSim(SimConfig(encoder_resolution=0.0, table=False,
                                  effects=EffectParams(sea_hysteresis=(h,) * 7)))
        sim.reset(PAPER_Q0)
        out = []
        for k in range(600):
            cmd = np.zeros(7)
            cmd[5] = 2.0 * math.sin(2 * math.pi * 2.0 * k * DT)
            sim.step(TORQUE_MODE, cmd)
            out.append(sim.true_position())
        return np.array(out)

    assert np.abs(trace(0.3) - trace(0.0)).max() > 2e-3


def test_switches_are_refused_when_misspelled_or_out_of_range():
    with pytest.raises(ValueError, match="pid_velocity"):
        FirmwareOptions(pid_velocity="estimated")
    with pytest.raises(ValueError, match="velocity_limits"):
        FirmwareOptions(velocity_limits="spec")
    with pytest.raises(ValueError, match="s1_spring_share"):
        EffectParams(s1_spring_share=1.5)
    with pytest.raises(ValueError, match="coulomb"):
        EffectParams(coulomb=(-1.0,) * 7)


@pytest.mark.parametrize("config, match", [
    ({"firmware": {"pid_velocty": "encoder"}}, "config.firmware must be a map of"),
    ({"firmware": {"pid_velocity": "guess"}}, "pid_velocity"),
    ({"effects": {"coulomb": [0.1] * 6}}, "coulomb needs 7 values"),
    ({"sea": "stiff"}, "config.sea must be a map of"),
])
def test_the_sim_refuses_bad_switch_maps_at_its_boundary(config, match):
    with pytest.raises(ValueError, match=match):
        sim_config_params({"config": config})


def test_the_sim_builds_the_switches_from_maps():
    cfg = SimConfig(**sim_config_params({"config": {"firmware": {"pid_velocity": "encoder"},
                                                     "effects": {"s1_spring": True},
                                                     "sea": {"spring_stiffness": [843.0] * 4 + [750.0] * 3}}}))
    assert cfg.firmware.pid_velocity == "encoder" and cfg.effects.s1_spring and cfg.sea.spring_stiffness[6] == 750.0

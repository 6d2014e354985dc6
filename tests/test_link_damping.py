"""Link viscous damping per joint and the motor torque–speed limit (services/sim/effects.py).

Free decay: with gravity off and no torque, M q̈ = −B q̇ (B = diag(b), Coriolis negligible at
the small speed used), which MuJoCo's implicit-in-damping step integrates as
(M + h B) q̇ₖ₊₁ = M q̇ₖ; for w2 alone that is close to q̇(t) = q̇₀·exp(−b t / J). Torque–speed: a joint driven with its full
effort limit E against damping b settles where E(1 − q̇/ω₀) = b q̇.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from of2.robot import DAMPING, EFFORT_LIMIT, PAPER_Q0, VELOCITY_LIMIT
from of2.wire import TORQUE_MODE
from of2tools.run.inprocess import engine_sim_config
from of2tools.studies.params import apply, resolve
from of2tools.run.trial import TrialSpec
from services.sim.effects import EffectParams, torque_speed_envelope
from services.sim.model import build_mjcf
from services.sim.physics import BaxterSim, SimConfig

W2 = 6
DT = 0.001


def _free_decay(damping_w2: float, time_constants: float = 2.0) -> tuple[float, float, float]:
    """(measured q̇(T)/q̇(0) of w2, the damped equation's prediction, exp(−bT/J)) with gravity
    off and no torque, over ``time_constants`` × J/b."""
    damping = list(DAMPING)
    damping[W2] = damping_w2
    sim = BaxterSim(SimConfig(actuator="rigid", gravity_comp=False, table=False,
                              effects=EffectParams(link_damping=tuple(damping))))
    sim.model.opt.gravity[:] = 0.0
    q0 = PAPER_Q0.copy()
    q0[W2] = 0.0
    sim.reset(q0)
    sim.data.qvel[sim.model.joint("right_w2").dofadr[0]] = 0.5
    mujoco.mj_forward(sim.model, sim.data)
    nv = sim.model.nv
    mass = np.zeros((nv, nv))
    mujoco.mj_fullM(sim.model, sim.data, mass)
    dof = sim.model.joint("right_w2").dofadr[0]
    inertia = 1.0 / np.linalg.inv(mass)[dof, dof]
    steps = max(1, int(round(time_constants * inertia / damping_w2 / DT)))
    step = np.linalg.solve(mass + DT * np.diag(damping), mass)  # the damping asked for
    predicted = np.linalg.matrix_power(step, steps) @ sim.data.qvel
    for _ in range(steps):
        sim.step(TORQUE_MODE, np.zeros(7))
    return (float(sim.state().velocity[W2]) / 0.5, float(predicted[dof]) / 0.5,
            math.exp(-damping_w2 * steps * DT / inertia))


@pytest.mark.parametrize("b", [0.7, 3.0, 10.0])
def test_link_damping_sets_the_free_decay_of_a_joint(b):
    ratio, expected, continuous = _free_decay(b)
    assert ratio == pytest.approx(expected, rel=0.01)
    if b <= 3.0:  # h b/J ≤ 0.15: the continuous-time decay, to the step's first-order error
        assert ratio == pytest.approx(continuous, rel=0.15)


def test_more_damping_decays_faster_and_the_default_is_the_urdf():
    slow, fast = _free_decay(0.7, 1.0), _free_decay(5.0, 5.0 / 0.7)  # the same 29 ms
    assert fast[0] < 0.5 * slow[0]
    assert EffectParams().link_damping == tuple(float(v) for v in DAMPING)
    sim = BaxterSim(SimConfig(effects=EffectParams(link_damping=(1, 2, 3, 4, 5, 6, 7))))
    damp = [float(sim.model.dof_damping[sim.model.joint(f"right_{j}").dofadr[0]])
            for j in ("s0", "s1", "e0", "e1", "w0", "w1", "w2")]
    assert damp == [1, 2, 3, 4, 5, 6, 7]


def test_default_options_write_the_same_model():
    assert build_mjcf() == build_mjcf(joint_damping=EffectParams().link_damping)
    assert BaxterSim(SimConfig()).xml == build_mjcf(joint_frictionloss=(0.0,) * 7)
    with pytest.raises(ValueError, match="joint_damping"):
        build_mjcf(joint_damping=(0.7,) * 6)
    with pytest.raises(ValueError, match="link_damping"):
        EffectParams(link_damping=(0.7,) * 6 + (-1.0,))
    with pytest.raises(ValueError, match="no_load_speed_ratio"):
        EffectParams(no_load_speed_ratio=0.0)
    with pytest.raises(ValueError, match="torque_speed_limit"):
        EffectParams(torque_speed_limit=1)


def test_the_envelope_is_the_dc_motor_line():
    w0 = 1.5 * VELOCITY_LIMIT
    big = np.full(7, 1e3)
    # at rest: ±E
    np.testing.assert_allclose(torque_speed_envelope(big, np.zeros(7), w0), EFFORT_LIMIT)
    np.testing.assert_allclose(torque_speed_envelope(-big, np.zeros(7), w0), -EFFORT_LIMIT)
    # at half the no-load speed, pushing along the motion: E/2; braking: E
    np.testing.assert_allclose(torque_speed_envelope(big, 0.5 * w0, w0), 0.5 * EFFORT_LIMIT)
    np.testing.assert_allclose(torque_speed_envelope(-big, 0.5 * w0, w0), -EFFORT_LIMIT)
    # at and past ω₀ nothing along the motion
    np.testing.assert_allclose(torque_speed_envelope(big, 1.2 * w0, w0), 0.0)
    # small torques pass unchanged
    small = 0.1 * EFFORT_LIMIT
    np.testing.assert_array_equal(torque_speed_envelope(small, 0.5 * w0, w0), small)


def _spin_up(limit: bool, ratio: float = 1.5, seconds: float = 0.3) -> tuple[float, float]:
    """(w2 speed, applied w2 torque) after driving w2 at +E in torque mode, gravity off."""
    sim = BaxterSim(SimConfig(actuator="rigid", gravity_comp=False, table=False,
                              effects=EffectParams(torque_speed_limit=limit, no_load_speed_ratio=ratio)))
    sim.model.opt.gravity[:] = 0.0
    q0 = PAPER_Q0.copy()
    q0[W2] = -3.0  # room to spin up towards +3.059
    sim.reset(q0)
    tau = np.zeros(7)
    tau[W2] = EFFORT_LIMIT[W2]
    for _ in range(int(round(seconds / DT))):
        sim.step(TORQUE_MODE, tau)
    st = sim.state()
    return float(st.velocity[W2]), float(st.effort[W2])


@pytest.mark.parametrize("ratio", [1.0, 2.0])
def test_the_speed_limit_caps_the_motor(ratio):
    e, w0, b = EFFORT_LIMIT[W2], ratio * VELOCITY_LIMIT[W2], DAMPING[W2]
    speed, torque = _spin_up(True, ratio)
    terminal = e / (b + e / w0)  # E(1 − v/ω₀) = b v
    assert speed == pytest.approx(terminal, rel=0.02)
    assert torque == pytest.approx(e * (1.0 - speed / w0), rel=0.02)
    free_speed, free_torque = _spin_up(False)
    assert free_torque == e and free_speed > 2.0 * terminal


def test_the_options_reach_the_sim_through_specs_and_sweep_names():
    assert resolve("effects.link_damping[wrist]").joints == (4, 5, 6)
    assert resolve("effects.no_load_speed_ratio").joints == ()
    with pytest.raises(ValueError, match="no effect"):
        resolve("effects.torque_speed_limit")
    spec, sim = apply({"effects": {"torque_speed_limit": True}},
                      {"effects.link_damping[wrist]": 3.0, "effects.no_load_speed_ratio": 1.2})
    cfg = engine_sim_config(spec, sim)
    assert cfg.effects.link_damping == (0.7,) * 4 + (3.0,) * 3
    assert cfg.effects.torque_speed_limit and cfg.effects.no_load_speed_ratio == 1.2
    assert engine_sim_config(TrialSpec()).effects == EffectParams()

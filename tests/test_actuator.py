"""services.sim.actuator on its own (pure numpy, no MuJoCo): the SEA torque loop's law
(:func:`sea_motor_torque`, the function the sim compiles into its step), its locked-link
dynamics against the bandwidth and damping helpers, and the validation of SeaParams. The
loop inside the simulated arm: tests/test_sim_physics.py."""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np
import pytest

from services.sim.actuator import (SeaParams, joint_tuple, sea_motor_torque, torque_loop_bandwidth_hz,
                                   torque_loop_damping_ratio)


def test_the_torque_loop_law_term_by_term():
    """τ_m = τ_des + K_p (τ_des − k_s δ) − K_d δ̇, per joint, with the defaults' numbers."""
    p = SeaParams()
    k, kp, kd = (np.array(getattr(p, n)) for n in ("spring_stiffness", "torque_kp", "torque_kd"))
    tau = np.array([5.0, -10.0, 2.0, 0.0, 1.0, -1.5, 0.5])
    delta = np.array([0.001, 0.002, -0.003, 0.0, 0.004, -0.001, 0.0])
    rate = np.array([0.1, -0.2, 0.0, 0.3, -0.1, 0.05, 0.0])
    np.testing.assert_allclose(sea_motor_torque(tau, k, kp, kd, delta, rate), tau + kp * (tau - k * delta) - kd * rate,
                               rtol=1e-14)
    # s0: 5 + 8·(5 − 843·0.001) − 53.6·0.1 = 32.896 N·m, by hand, with scalars as the sim's kernel uses it
    assert sea_motor_torque(5.0, 843.0, 8.0, 53.6, 0.001, 0.1) == pytest.approx(5.0 + 8.0 * (5.0 - 0.843) - 5.36,
                                                                                  rel=1e-14)
    # at the spring deflection that delivers τ_des, at rest, the motor torque is τ_des
    np.testing.assert_allclose(sea_motor_torque(tau, k, kp, kd, tau / k, np.zeros(7)), tau, atol=1e-12)


def _locked_link_poles(p: SeaParams) -> np.ndarray:
    """Poles of the motor with the link held (δ = θ), closed through sea_motor_torque:
    J_m δ̈ = τ_m(δ, δ̇) − b_m δ̇ − (k_s δ + b_s δ̇); the loop's gains are read by probing it."""
    a = p.as_arrays()
    zero, one = np.zeros(7), np.ones(7)
    args = (a["spring_stiffness"], a["torque_kp"], a["torque_kd"])
    d_delta = sea_motor_torque(zero, *args, one, zero)  # ∂τ_m/∂δ
    d_rate = sea_motor_torque(zero, *args, zero, one)  # ∂τ_m/∂δ̇
    poles = []
    for j in range(7):
        stiff = (d_delta[j] - a["spring_stiffness"][j]) / a["motor_inertia"][j]
        damp = (d_rate[j] - a["motor_damping"][j] - a["spring_damping"][j]) / a["motor_inertia"][j]
        poles.append(np.linalg.eigvals(np.array([[0.0, 1.0], [stiff, damp]])))
    return np.array(poles)


@pytest.mark.parametrize("params", [
    SeaParams(),
    SeaParams(spring_stiffness=(500.0, 900.0, 843.0, 300.0, 250.0, 100.0, 400.0),
              motor_inertia=(0.2, 0.05, 0.1, 0.1, 0.01, 0.03, 0.02), torque_kp=(3.0, 8.0, 5.0, 8.0, 2.0, 8.0, 1.0),
              torque_kd=(10.0, 20.0, 53.6, 5.0, 1.0, 13.2, 0.5), motor_damping=(0.0,) * 7, spring_damping=(0.2,) * 7),
])
def test_bandwidth_and_damping_are_those_of_the_locked_link_loop(params):
    poles = _locked_link_poles(params)
    wn = np.abs(poles).prod(axis=1) ** 0.5  # √(λ₁λ₂) = ω_n for either a real or a complex pair
    zeta = -poles.sum(axis=1).real / (2.0 * wn)
    np.testing.assert_allclose(torque_loop_bandwidth_hz(params), wn / (2.0 * math.pi), rtol=1e-12)
    np.testing.assert_allclose(torque_loop_damping_ratio(params), zeta, rtol=1e-12)


def test_the_defaults_are_the_documented_loop():
    """The SeaParams docstring: ≈44 Hz (s0–e1), ≈53 Hz (wrists), critically damped."""
    p = SeaParams()
    np.testing.assert_allclose(torque_loop_bandwidth_hz(p), [43.8] * 4 + [53.4] * 3, atol=0.05)
    np.testing.assert_allclose(torque_loop_damping_ratio(p), 1.0, atol=0.002)


def test_as_arrays_gives_every_field_as_float64():
    p = SeaParams(motor_friction=(0, 0, 0, 0, 1, 1, 1))
    arrays = p.as_arrays()
    assert set(arrays) == {f.name for f in fields(SeaParams)}
    for name, arr in arrays.items():
        assert arr.dtype == np.float64 and arr.shape == (7,)
        np.testing.assert_array_equal(arr, getattr(p, name))
    assert p.motor_friction == (0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0) and type(p.motor_friction[0]) is float


@pytest.mark.parametrize("field", ["spring_stiffness", "motor_inertia"])
def test_stiffness_and_inertia_must_be_positive(field):
    with pytest.raises(ValueError, match=rf"^SeaParams\.{field} must be > 0, got \(0\.0, 1\.0"):
        SeaParams(**{field: (0.0,) + (1.0,) * 6})
    assert getattr(SeaParams(**{field: (1e-6,) * 7}), field) == (1e-6,) * 7


@pytest.mark.parametrize("field", ["spring_damping", "motor_damping", "motor_friction", "torque_kp", "torque_kd"])
def test_the_other_fields_may_be_zero_but_not_negative(field):
    assert getattr(SeaParams(**{field: (0.0,) * 7}), field) == (0.0,) * 7
    with pytest.raises(ValueError, match=rf"^SeaParams\.{field} must be >= 0, got \(-0\.1, 0\.0"):
        SeaParams(**{field: (-0.1,) + (0.0,) * 6})


def test_joint_tuple_refusals_name_the_field():
    assert joint_tuple("X", "y", np.arange(7)) == (0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    with pytest.raises(ValueError, match=r"^X\.y needs 7 values, got 6$"):
        joint_tuple("X", "y", [1.0] * 6)
    with pytest.raises(ValueError, match=r"^X\.y must be a sequence of 7 numbers$"):
        joint_tuple("X", "y", 3.0)
    with pytest.raises(ValueError, match=r"^X\.y must be finite, got \(nan, 1\.0"):
        joint_tuple("X", "y", [math.nan] + [1.0] * 6)
    with pytest.raises(ValueError, match="finite"):
        joint_tuple("X", "y", [1.0] * 6 + [math.inf])


def test_seaparams_refusals_name_the_field():
    with pytest.raises(ValueError, match=r"^SeaParams\.spring_stiffness needs 7 values, got 6$"):
        SeaParams(spring_stiffness=(843.0,) * 6)
    with pytest.raises(ValueError, match=r"^SeaParams\.torque_kd must be finite, got \(nan,"):
        SeaParams(torque_kd=(math.nan,) + (1.0,) * 6)
    with pytest.raises(ValueError, match=r"^SeaParams\.motor_inertia must be a sequence of 7 numbers$"):
        SeaParams(motor_inertia=0.1)

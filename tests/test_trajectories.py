"""Trajectories: known values, continuity, interpolation, validation, spec round trips."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.interpolate import PchipInterpolator

from of2.robot import PAPER_Q0, POSITION_LOWER, POSITION_UPPER
from services.controller.trajectories import (
    ElbowSine,
    Hold,
    SampledTrajectory,
    StepTo,
    Trajectory,
    from_spec,
)

# --------------------------------------------------------------------------- ElbowSine


def test_elbow_sine_values():
    traj = ElbowSine(omega=2.0)
    a = np.pi / 6
    for t in (0.0, 0.3, 1.7, 12.0):
        q, qd, qdd = traj.sample(t)
        want = PAPER_Q0.copy()
        want[3] = 0.872 + a * np.sin(2.0 * t)
        np.testing.assert_allclose(q, want, atol=1e-15)
        np.testing.assert_allclose(qd, np.eye(7)[3] * a * 2.0 * np.cos(2.0 * t), atol=1e-15)
        np.testing.assert_allclose(qdd, -np.eye(7)[3] * a * 4.0 * np.sin(2.0 * t), atol=1e-15)
        assert q.shape == qd.shape == qdd.shape == (7,)


def test_elbow_sine_vectorised_matches_scalar():
    traj = ElbowSine(omega=1.0)
    ts = np.linspace(0, 20, 101)
    q, qd, qdd = traj.sample(ts)
    assert q.shape == (101, 7)
    for i in (0, 37, 100):
        np.testing.assert_array_equal(q[i], traj.q_d(ts[i]))
        np.testing.assert_array_equal(qd[i], traj.qd_d(ts[i]))
        np.testing.assert_array_equal(qdd[i], traj.qdd_d(ts[i]))


def test_elbow_sine_derivatives_match_finite_differences():
    traj = ElbowSine(omega=2.0, amplitude=0.4, joint=1, q0=np.zeros(7))
    t, h = 1.234, 1e-5
    np.testing.assert_allclose(traj.qd_d(t), (traj.q_d(t + h) - traj.q_d(t - h)) / (2 * h), atol=1e-8)
    np.testing.assert_allclose(
        traj.qdd_d(t), (traj.qd_d(t + h) - traj.qd_d(t - h)) / (2 * h), atol=1e-6
    )


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"amplitude": 2.0}, "limits"),  # e1 0.872 − 2 < −0.05
        ({"amplitude": -0.1}, "non-negative"),
        ({"omega": 0.0}, "positive"),
        ({"omega": float("nan")}, "finite"),
        ({"joint": 7}, "joint"),
        ({"joint": True}, "joint"),
        ({"q0": np.zeros(6)}, "shape"),
        ({"q0": np.r_[0, 0, 3.14, 0.872, 0, 0, 0]}, "e0"),  # the paper's e0 = 3.14 is past the limit
    ],
)
def test_elbow_sine_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ElbowSine(**kwargs)


# --------------------------------------------------------------------------- Hold


def test_hold():
    q = PAPER_Q0 - 0.01
    traj = Hold(q)
    q_t, qd, qdd = traj.sample(np.array([0.0, 5.0]))
    np.testing.assert_array_equal(q_t, np.vstack([q, q]))
    assert np.all(qd == 0) and np.all(qdd == 0)
    q[0] = 9.0  # the trajectory keeps its own copy
    assert traj.q_d(0.0)[0] == pytest.approx(-0.01)
    with pytest.raises(ValueError, match="limits"):
        Hold(POSITION_UPPER + 0.1)
    with pytest.raises(ValueError, match="finite"):
        Hold(np.full(7, np.nan))


# --------------------------------------------------------------------------- StepTo


def _s0_step(duration=2.0, start_time=1.0) -> StepTo:
    goal = PAPER_Q0.copy()
    goal[0] = -np.pi / 6
    return StepTo(PAPER_Q0, goal, duration=duration, start_time=start_time)


def test_step_to_endpoints_and_holds():
    traj = _s0_step()
    for t in (0.0, 0.5, 1.0):
        q, qd, qdd = traj.sample(t)
        np.testing.assert_allclose(q, PAPER_Q0, atol=1e-15)
        assert np.all(qd == 0) and np.all(qdd == 0)
    for t in (3.0, 4.0, 100.0):
        q, qd, qdd = traj.sample(t)
        assert q[0] == pytest.approx(-np.pi / 6, abs=1e-15)
        np.testing.assert_allclose(q[1:], PAPER_Q0[1:])
        assert np.all(qd == 0) and np.all(qdd == 0)
    # midpoint: s(1/2) = 1/2, peak velocity 15/8 · Δ/T
    q, qd, _ = traj.sample(2.0)
    assert q[0] == pytest.approx(-np.pi / 12)
    assert qd[0] == pytest.approx(15 / 8 * (-np.pi / 6) / 2.0)


def test_step_to_is_smooth():
    traj = _s0_step()
    ts = np.linspace(0.0, 4.0, 40001)
    q, qd, qdd = traj.sample(ts)
    dt = ts[1] - ts[0]
    # derivatives are consistent with the positions and continuous (no jumps)
    np.testing.assert_allclose(np.gradient(q[:, 0], dt)[1:-1], qd[1:-1, 0], atol=1e-6)
    np.testing.assert_allclose(np.gradient(qd[:, 0], dt)[1:-1], qdd[1:-1, 0], atol=1e-3)
    assert np.max(np.abs(np.diff(qd[:, 0]))) < 1e-3
    assert np.max(np.abs(np.diff(qdd[:, 0]))) < 1e-2
    # monotone, no overshoot
    assert np.all(np.diff(q[:, 0]) <= 0) and np.min(q[:, 0]) >= -np.pi / 6 - 1e-15


def test_step_to_validation():
    with pytest.raises(ValueError, match="duration"):
        StepTo(PAPER_Q0, PAPER_Q0, duration=0.0)
    with pytest.raises(ValueError, match="start_time"):
        StepTo(PAPER_Q0, PAPER_Q0, duration=1.0, start_time=-1.0)
    with pytest.raises(ValueError, match="limits"):
        StepTo(PAPER_Q0, np.r_[-2.0, PAPER_Q0[1:]], duration=1.0)


# --------------------------------------------------------------------------- SampledTrajectory


def _demo(n=41, seed=0):
    rng = np.random.default_rng(seed)
    times = np.cumsum(rng.uniform(0.05, 0.15, n))
    mid = 0.5 * (POSITION_LOWER + POSITION_UPPER)
    half = 0.3 * (POSITION_UPPER - POSITION_LOWER)
    positions = mid + half * np.sin(times[:, None] * rng.uniform(0.5, 2.0, 7) + rng.uniform(0, 6, 7))
    return times, positions


def test_sampled_passes_through_samples():
    times, positions = _demo()
    traj = SampledTrajectory(times, positions)
    np.testing.assert_allclose(traj.q_d(times), positions, atol=1e-14)


def test_sampled_matches_scipy_pchip_in_the_interior():
    times, positions = _demo()
    traj = SampledTrajectory(times, positions)
    ref = PchipInterpolator(times, positions, axis=0)
    # segments not touching the first or last sample share scipy's slopes
    ts = np.linspace(times[1], times[-2], 2001)
    np.testing.assert_allclose(traj.q_d(ts), ref(ts), atol=1e-12)
    np.testing.assert_allclose(traj.qd_d(ts), ref(ts, 1), atol=1e-9)
    inner = ts[(ts > times[1]) & (ts < times[-2])]
    inner = inner[np.min(np.abs(inner[:, None] - times[None, :]), axis=1) > 1e-9]  # away from knots
    np.testing.assert_allclose(traj.qdd_d(inner), ref(inner, 2), atol=1e-7)


def test_sampled_holds_endpoints_and_is_c1():
    times, positions = _demo()
    traj = SampledTrajectory(times, positions)
    for t in (times[0] - 5.0, times[0]):
        np.testing.assert_allclose(traj.q_d(t), positions[0], atol=1e-15)
        assert np.all(traj.qd_d(t) == 0)
    for t in (times[-1], times[-1] + 5.0):
        np.testing.assert_allclose(traj.q_d(t), positions[-1], atol=1e-15)
        assert np.all(traj.qd_d(t) == 0) and np.all(traj.qdd_d(t) == 0)
    # velocity continuous at every knot (and at the ends, where it is 0)
    eps = 1e-9
    left = traj.qd_d(times - eps)
    right = traj.qd_d(times + eps)
    np.testing.assert_allclose(left, right, atol=1e-5)


def test_sampled_derivatives_match_finite_differences():
    times, positions = _demo()
    traj = SampledTrajectory(times, positions)
    ts = np.linspace(times[0] + 0.01, times[-1] - 0.01, 777)
    h = 1e-6
    np.testing.assert_allclose(
        traj.qd_d(ts), (traj.q_d(ts + h) - traj.q_d(ts - h)) / (2 * h), atol=1e-5
    )


@settings(max_examples=100, deadline=None)
@given(
    values=st.lists(st.floats(0.0, 1.0), min_size=2, max_size=30),
    steps=st.lists(st.floats(1e-3, 1.0), min_size=30, max_size=30),
)
def test_sampled_never_overshoots_the_samples(values, steps):
    """Monotone interpolation stays within the range of the neighbouring samples: limits hold."""
    n = len(values)
    times = np.concatenate([[0.0], np.cumsum(steps[: n - 1])])
    u = np.asarray(values)
    positions = np.clip(POSITION_LOWER + np.outer(u, POSITION_UPPER - POSITION_LOWER), POSITION_LOWER, POSITION_UPPER)
    traj = SampledTrajectory(times, positions)
    ts = np.linspace(times[0] - 0.1, times[-1] + 0.1, 500)
    q = traj.q_d(ts)
    k = np.clip(np.searchsorted(times, ts, side="right") - 1, 0, n - 2)
    lo = np.minimum(positions[k], positions[k + 1]) - 1e-12
    hi = np.maximum(positions[k], positions[k + 1]) + 1e-12
    assert np.all((q >= lo) & (q <= hi))
    assert np.all(np.isfinite(traj.qdd_d(ts)))


@pytest.mark.parametrize(
    "times, positions, match",
    [
        (np.array([0.0]), np.zeros((1, 7)), "N >= 2"),
        (np.array([0.0, 1.0]), np.zeros((3, 7)), "shape"),
        (np.array([0.0, 1.0]), np.zeros((2, 6)), "shape"),
        (np.array([0.0, 1.0, 1.0]), np.zeros((3, 7)), "strictly increasing"),
        (np.array([0.0, 2.0, 1.0]), np.zeros((3, 7)), "strictly increasing"),
        (np.array([0.0, np.nan]), np.zeros((2, 7)), "finite"),
        (np.array([0.0, 1.0]), np.vstack([np.zeros(7), np.r_[0, 0, 0, 3.0, 0, 0, 0]]), "e1"),
        (np.array([0.0, 1.0]), np.vstack([np.zeros(7), np.full(7, np.inf)]), "finite"),
    ],
)
def test_sampled_validation(times, positions, match):
    with pytest.raises(ValueError, match=match):
        SampledTrajectory(times, positions)


def test_time_input_validation():
    traj = Hold(PAPER_Q0)
    with pytest.raises(ValueError, match="finite"):
        traj.q_d(float("nan"))
    with pytest.raises(ValueError, match="1-D"):
        traj.q_d(np.zeros((2, 2)))


# --------------------------------------------------------------------------- specs


def _all_trajectories() -> list[Trajectory]:
    times, positions = _demo(n=12)
    return [
        ElbowSine(),
        ElbowSine(omega=2.0, amplitude=0.3, joint=1, q0=np.zeros(7)),
        Hold(PAPER_Q0),
        _s0_step(),
        SampledTrajectory(times, positions),
    ]


@pytest.mark.parametrize("traj", _all_trajectories(), ids=lambda t: type(t).__name__)
def test_spec_round_trip_through_json(traj):
    spec = traj.to_spec()
    rebuilt = from_spec(json.loads(json.dumps(spec)))
    assert type(rebuilt) is type(traj)
    assert rebuilt == traj
    assert rebuilt.to_spec() == spec
    ts = np.linspace(-1.0, 25.0, 313)
    for a, b in zip(traj.sample(ts), rebuilt.sample(ts)):
        np.testing.assert_array_equal(a, b)


def test_default_elbow_sine_spec_is_the_papers_reading():
    spec = ElbowSine().to_spec()
    assert spec == {
        "kind": "elbow_sine",
        "q0": [0.0, 0.0, 3.05, 0.872, 0.0, 0.0, 0.0],
        "amplitude": math.pi / 6,
        "omega": 1.0,
        "joint": 3,
    }
    assert from_spec({"kind": "elbow_sine", "omega": 2.0}) == ElbowSine(omega=2.0)


@pytest.mark.parametrize(
    "spec, match",
    [
        ({"kind": "spline"}, "unknown trajectory kind"),
        ({}, "unknown trajectory kind"),
        ({"kind": "hold"}, "missing"),
        ({"kind": "hold", "q": [0.0] * 7, "speed": 1}, "unknown keys"),
        ({"kind": "step_to", "q_start": [0.0] * 7, "q_goal": [0.0] * 7}, "missing"),
        ({"kind": "elbow_sine", "omega": -1.0}, "positive"),
        ([1, 2], "mapping"),
    ],
)
def test_bad_specs(spec, match):
    with pytest.raises(ValueError, match=match):
        from_spec(spec)  # type: ignore[arg-type]

"""OF² law: discrete filter vs the continuous equations, observer-freeness, properties."""

from __future__ import annotations

import dataclasses
import inspect
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.integrate import solve_ivp
from scipy.linalg import expm as scipy_expm

from of2.robot import DAMPING, PAPER_K1, PAPER_K2, PAPER_KD, PAPER_Q0, POSITION_LOWER, POSITION_UPPER
from services.controller.of2_equations import OF2Gains, OF2Law, discretise, expm
from services.controller.trajectories import ElbowSine

# --------------------------------------------------------------------------- (a) filter vs ODE

T_END = 5.0  # s
_rng = np.random.default_rng(20240601)
_AMP = _rng.uniform(0.05, 0.3, (3, 7))  # rad
_OMEGA = _rng.uniform(0.5, 6.0, (3, 7))  # rad/s
_PHASE = _rng.uniform(0.0, 2 * np.pi, (3, 7))


def e_of_t(t: float) -> np.ndarray:
    """A smooth known error signal: three sines per joint, e(0) != 0."""
    return np.sum(_AMP * np.sin(_OMEGA * t + _PHASE), axis=0)


@pytest.fixture(scope="module")
def reference_solution():
    """Eqs. (3)–(5) and the integral of (15), written out from the paper, solved to rtol 1e-10."""
    k2 = PAPER_K2

    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        e_f, p, integral = x.reshape(3, 7)
        e = e_of_t(t)
        r_f = p - (k2 + 1) * e  # (4)
        de_f = -e_f + r_f  # (3)
        dp = -r_f - (k2 + 1) * (e + r_f) + e - e_f  # (5)
        dintegral = e + r_f  # integrand of (15)
        return np.concatenate([de_f, dp, dintegral])

    e0 = e_of_t(0.0)
    x0 = np.concatenate([np.zeros(7), (k2 + 1) * e0, np.zeros(7)])  # e_f(0)=0, r_f(0)=0, ∫=0
    sol = solve_ivp(rhs, (0.0, T_END), x0, method="DOP853", rtol=1e-10, atol=1e-12, dense_output=True)
    assert sol.success
    return sol


def _max_errors(sol, dt: float) -> dict[str, float]:
    """Max |law − reference| over every sample of [0, T_END] at sample period dt."""
    k2, kd = PAPER_K2, PAPER_KD
    law = OF2Law(OF2Gains(), dt=dt)
    e0 = e_of_t(0.0)
    n = int(round(T_END / dt)) + 1
    worst = dict.fromkeys(("e_f", "p", "r_f", "tau_d_hat", "tau_linear"), 0.0)
    for k in range(n):
        t = k * dt
        e = e_of_t(t)
        q = PAPER_Q0 - 0.5 * e  # any q, q_d with q_d − q = e
        law.step(q, q + e)
        tel = law.telemetry()
        e_f, p, integral = sol.sol(t).reshape(3, 7)
        r_f = p - (k2 + 1) * e
        tau_d_hat = kd * (e - e0 + integral)
        tau_linear = -(k2 + 1) * r_f + e + tau_d_hat
        for name, got, want in (
            ("e_f", tel.e_f, e_f),
            ("p", tel.p, p),
            ("r_f", tel.r_f, r_f),
            ("tau_d_hat", tel.tau_d_hat, tau_d_hat),
            ("tau_linear", tel.tau - tel.sgn, tau_linear),
        ):
            worst[name] = max(worst[name], float(np.max(np.abs(got - want))))
    return worst


# Bounds at dt = 1 ms for this e(t) (|e| ≤ 0.65 rad, |ë| ≤ 9.4 rad/s², |r_f| ≤ 2 rad);
# measured maxima over the 5 s are about 2.7x smaller: e_f 7.4e-7 rad, p and r_f
# 2.3e-5 rad, τ̂_d 7.1e-7 N·m, τ − K1 sgn(·) 7.2e-4 N·m. The error comes only from the
# first-order hold of e between samples, hence the second order checked below.
BOUNDS_1MS = {"e_f": 2e-6, "p": 6e-5, "r_f": 6e-5, "tau_d_hat": 2e-6, "tau_linear": 2e-3}


def test_discrete_filter_matches_ode_at_1ms(reference_solution):
    errors = _max_errors(reference_solution, 1e-3)
    for name, bound in BOUNDS_1MS.items():
        assert errors[name] < bound, (name, errors[name], bound)


def test_discrete_filter_converges_at_second_order(reference_solution):
    err = {dt: _max_errors(reference_solution, dt) for dt in (2e-3, 1e-3, 5e-4)}
    for name in BOUNDS_1MS:
        for coarse, fine in ((2e-3, 1e-3), (1e-3, 5e-4)):
            order = math.log2(err[coarse][name] / err[fine][name])
            assert 1.9 < order < 2.1, (name, coarse, fine, order)


def test_expm_matches_scipy():
    rng = np.random.default_rng(3)
    for scale in (1e-3, 0.3, 3.0, 40.0):
        a = rng.normal(size=(5, 5)) * scale
        want = scipy_expm(a)
        np.testing.assert_allclose(expm(a), want, rtol=1e-12, atol=1e-12 * np.max(np.abs(want)))


def test_discretisation_of_constant_and_ramp_inputs_is_exact():
    """For e linear in t the first-order hold is exact: compare with a fine ODE solution."""
    dt = 0.01
    phi, g_prev, g_cur = discretise(PAPER_K2, dt)
    k2 = PAPER_K2
    x = np.array([0.2, -0.4, 0.1])
    e_a, e_b = 0.3, -0.7

    def rhs(t, y):
        e = e_a + (e_b - e_a) * t / dt
        e_f, p, _ = y
        r_f = p - (k2 + 1) * e
        return [-e_f + r_f, -r_f - (k2 + 1) * (e + r_f) + e - e_f, e + r_f]

    sol = solve_ivp(rhs, (0, dt), x, method="DOP853", rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(phi @ x + g_prev * e_a + g_cur * e_b, sol.y[:, -1], rtol=1e-10, atol=1e-12)


# --------------------------------------------------------------------------- initial conditions, eqs


def test_first_step_initial_conditions():
    law = OF2Law()
    e0 = np.array([0.1, -0.2, 0.0, 0.3, -0.05, 0.0, 0.02])
    tau = law.step(PAPER_Q0, PAPER_Q0 + e0)
    tel = law.telemetry()
    np.testing.assert_array_equal(tel.e_f, 0.0)
    np.testing.assert_allclose(tel.r_f, 0.0, atol=1e-15)
    np.testing.assert_allclose(tel.p, (PAPER_K2 + 1) * e0)
    np.testing.assert_allclose(tel.tau_d_hat, 0.0, atol=1e-15)
    # τ(0) = K1 sgn(e(0)) + e(0), with sgn(0) = 0
    np.testing.assert_allclose(tau, PAPER_K1 * np.sign(e0) + e0, atol=1e-13)
    assert tel.sgn[2] == 0.0 and tel.sgn[5] == 0.0


def test_zero_error_gives_zero_torque():
    law = OF2Law()
    for _ in range(100):
        tau = law.step(PAPER_Q0, PAPER_Q0)
        assert np.all(tau == 0.0)


def test_telemetry_satisfies_eqs_4_13_15():
    law = OF2Law()
    traj = ElbowSine(omega=2.0)
    rng = np.random.default_rng(5)
    e0 = None
    for k in range(300):
        q_d = traj.q_d(k * 1e-3)
        q = q_d + rng.normal(0, 0.01, 7)
        tau = law.step(q, q_d)
        tel = law.telemetry()
        if e0 is None:
            e0 = tel.e
        np.testing.assert_array_equal(tel.tau, tau)
        np.testing.assert_allclose(tel.e, q_d - q, atol=1e-15)
        np.testing.assert_allclose(tel.r_f, tel.p - (PAPER_K2 + 1) * tel.e, atol=1e-12)
        np.testing.assert_allclose(tel.sgn, PAPER_K1 * np.sign(tel.e + tel.e_f))
        np.testing.assert_allclose(
            tel.tau_d_hat, PAPER_KD * (tel.e - e0 + law.state.integral), atol=1e-12
        )
        np.testing.assert_allclose(
            tau, tel.sgn - (PAPER_K2 + 1) * tel.r_f + tel.e + tel.tau_d_hat, atol=1e-11
        )


def test_telemetry_is_a_copy():
    law = OF2Law()
    law.step(PAPER_Q0, PAPER_Q0 + 0.1)
    tel = law.telemetry()
    tau = law.step(PAPER_Q0, PAPER_Q0 + 0.2)
    assert not np.allclose(tel.e, law.telemetry().e)
    tau[:] = 99.0
    assert not np.any(law.telemetry().tau == 99.0)
    assert set(tel.as_dict()) == {"e", "e_f", "r_f", "p", "tau_d_hat", "sgn", "tau"}
    assert all(v.dtype == np.float64 and v.shape == (7,) for v in tel)


def test_reset_restarts_from_new_e0():
    rng = np.random.default_rng(9)
    seq = [(PAPER_Q0 + rng.normal(0, 0.05, 7), PAPER_Q0 + rng.normal(0, 0.05, 7)) for _ in range(50)]
    fresh = OF2Law()
    used = OF2Law()
    for q, q_d in seq[::-1]:
        used.step(q, q_d)
    used.reset()
    for q, q_d in seq:
        np.testing.assert_array_equal(used.step(q, q_d), fresh.step(q, q_d))


def test_bad_input_raises_and_leaves_state_unchanged():
    law = OF2Law()
    law.step(PAPER_Q0, PAPER_Q0 + 0.1)
    before = law.state.z.copy()
    n = law.state.n_steps
    bad_q = PAPER_Q0.copy()
    bad_q[3] = np.nan
    for args in ((bad_q, PAPER_Q0), (PAPER_Q0, np.full(7, np.inf)), (PAPER_Q0[:6], PAPER_Q0[:6]), (PAPER_Q0, 0.0)):
        with pytest.raises(ValueError):
            law.step(*args)
    np.testing.assert_array_equal(law.state.z, before)
    assert law.state.n_steps == n


# --------------------------------------------------------------------------- (b) observer-free


def test_step_signature_has_no_velocity_input():
    params = list(inspect.signature(OF2Law.step).parameters)
    assert params == ["self", "q", "q_d"]
    # The running service's observer-free property: tests/test_controller_service.py.


# --------------------------------------------------------------------------- (c) properties

_in_range_q = arrays(
    np.float64,
    7,
    elements=st.floats(0.0, 1.0, allow_nan=False, allow_infinity=False),
).map(lambda u: POSITION_LOWER + u * (POSITION_UPPER - POSITION_LOWER))
_sequences = st.lists(st.tuples(_in_range_q, _in_range_q), min_size=1, max_size=60)


@settings(max_examples=200, deadline=None)
@given(seq=_sequences, k2=st.floats(0.1, 100.0), kd=st.floats(0.01, 10.0))
def test_output_finite_for_any_in_range_sequence(seq, k2, kd):
    law = OF2Law(OF2Gains(k2=k2, kd=kd))
    for q, q_d in seq:
        tau = law.step(q, q_d)
        assert tau.shape == (7,) and tau.dtype == np.float64
        assert np.all(np.isfinite(tau))
        assert all(np.all(np.isfinite(v)) for v in law.telemetry())


@settings(max_examples=50, deadline=None)
@given(seq=_sequences)
def test_same_inputs_give_same_trace(seq):
    a, b = OF2Law(), OF2Law()
    for q, q_d in seq:
        np.testing.assert_array_equal(a.step(q, q_d), b.step(q.copy(), q_d.copy()))


# --------------------------------------------------------------------------- (d) gains validation


def test_default_gains_are_the_papers():
    g = OF2Gains()
    assert g.k2 == PAPER_K2 == 30.0 and g.kd == PAPER_KD == 1.0
    np.testing.assert_array_equal(g.k1, PAPER_K1)
    assert g.k1 is not PAPER_K1 and not g.k1.flags.writeable
    assert OF2Gains.from_dict(g.to_dict()) == g
    assert hash(OF2Gains.from_dict(g.to_dict())) == hash(g)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"k2": 0.0}, "k2"),
        ({"k2": -1.0}, "k2"),
        ({"k2": float("nan")}, "k2"),
        ({"k2": float("inf")}, "k2"),
        ({"k2": True}, "k2"),
        ({"k2": "30"}, "k2"),
        ({"kd": 0.0}, "kd"),
        ({"kd": -0.5}, "kd"),
        ({"kd": float("nan")}, "kd"),
        ({"k1": np.ones(6)}, "shape"),
        ({"k1": np.ones((7, 1))}, "shape"),
        ({"k1": -PAPER_K1}, "positive"),
        ({"k1": np.r_[PAPER_K1[:6], 0.0]}, "positive"),
        ({"k1": np.r_[PAPER_K1[:6], np.nan]}, "finite"),
        ({"k1": ["a"] * 7}, "k1"),
    ],
)
def test_invalid_gains_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        OF2Gains(**kwargs)


def test_gains_are_frozen_and_dt_validated():
    g = OF2Gains()
    with pytest.raises(dataclasses.FrozenInstanceError):
        g.k2 = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        g.k1[0] = 5.0
    with pytest.raises(ValueError, match="unknown"):
        OF2Gains.from_dict({"k2": 30.0, "kp": 1.0})
    for dt in (0.0, -1e-3, float("nan"), float("inf"), "0.001", True):
        with pytest.raises(ValueError, match="dt"):
            OF2Law(g, dt=dt)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="OF2Gains"):
        OF2Law({"k2": 30.0})  # type: ignore[arg-type]


# --------------------------------------------------------------------------- (e) closed loop

# Decoupled per-joint plant J q̈ = τ − b q̇ − d: rough Baxter-like link inertias (kg·m²),
# the URDF's 0.7 N·m·s/rad damping, a constant disturbance d unknown to the law.
_J = np.array([1.0, 1.0, 0.5, 0.5, 0.1, 0.1, 0.05])


def _closed_loop(omega: float, disturbance: np.ndarray, t_end: float, dt: float = 1e-3, offset: float = 0.1):
    law = OF2Law(OF2Gains(), dt=dt)
    traj = ElbowSine(omega=omega)
    q = PAPER_Q0 - offset  # start 0.1 rad off the reference on every joint
    v = np.zeros(7)

    def acc(q, v, tau):
        return (tau - DAMPING * v - disturbance) / _J

    n = int(round(t_end / dt))
    e = np.empty((n, 7))
    taus = np.empty((n, 7))
    for k in range(n):
        q_d = traj.q_d(k * dt)
        tau = law.step(q, q_d)  # zero-order hold over the physics step, as in the sim
        e[k], taus[k] = q_d - q, tau
        a1 = acc(q, v, tau)
        a2 = acc(q + dt / 2 * v, v + dt / 2 * a1, tau)
        a3 = acc(q + dt / 2 * (v + dt / 2 * a1), v + dt / 2 * a2, tau)
        a4 = acc(q + dt * (v + dt / 2 * a2), v + dt * a3, tau)
        q = q + dt * v + dt * dt / 6 * (a1 + a2 + a3)
        v = v + dt / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
    return e, taus


@pytest.mark.parametrize("omega", [1.0, 2.0])
def test_closed_loop_tracks_sine_and_error_decreases(omega):
    e, tau = _closed_loop(omega, np.zeros(7), t_end=15.0)
    amplitude = np.pi / 6
    windows = [np.max(np.abs(e[a:b]), axis=0) for a, b in ((0, 1000), (1000, 5000), (5000, 10000), (10000, 15000))]
    # the initial 0.1 rad offset decays on every joint, window after window
    for earlier, later in zip(windows, windows[1:]):
        assert np.all(later <= earlier + 1e-12)
    # last 5 s: the holding joints are within 1 mrad, e1 tracks to < 2.5 % of A at ω = 1, 2
    assert np.all(np.delete(windows[-1], 3) < 1e-3)
    assert windows[-1][3] < 0.025 * amplitude
    assert np.all(np.isfinite(tau))


def test_closed_loop_rejects_a_constant_disturbance_below_k1():
    disturbance = 0.5 * PAPER_K1  # N·m, within what the sign term can cancel
    e, _ = _closed_loop(1.0, disturbance, t_end=15.0)
    last = np.max(np.abs(e[10000:]), axis=0)
    assert np.all(np.delete(last, 3) < 5e-3)
    assert last[3] < 0.03 * np.pi / 6


# --------------------------------------------------------------------------- (f) state and bookkeeping
# (from the mutation run of docs/testing.md: what the filter tests above do not look at)


def test_telemetry_is_zero_before_the_first_step_and_after_a_reset():
    """"Zeros before any" step, and again after reset(): nothing of the last trial shows."""
    law = OF2Law()
    assert all(np.all(v == 0.0) for v in law.telemetry())
    for k in range(20):
        law.step(PAPER_Q0, PAPER_Q0 + 0.05 * (k + 1))
    assert any(np.any(v != 0.0) for v in law.telemetry())
    law.reset()
    assert all(np.all(v == 0.0) for v in law.telemetry())
    np.testing.assert_array_equal(law.state.z, 0.0)
    assert law.state.n_steps == 0


def test_state_rows_hold_the_error_samples_and_count_the_steps():
    law = OF2Law()
    errors = [np.full(7, 0.01 * (k + 1)) * np.arange(1, 8) for k in range(5)]
    for k, e in enumerate(errors):
        law.step(PAPER_Q0, PAPER_Q0 + e)
        assert law.state.n_steps == k + 1
    np.testing.assert_allclose(law.state.e0, errors[0], atol=1e-15)
    np.testing.assert_allclose(law.state.e, errors[-1], atol=1e-15)
    np.testing.assert_allclose(law.state.e_prev, errors[-2], atol=1e-15)
    # the row attributes are views of z, a (6, 7) array in the order [e_f, p, I, e_prev, e, e0]
    assert law.state.z.shape == (6, 7) and law.state.z.dtype == np.float64
    for row, name in enumerate(("e_f", "p", "integral", "e_prev", "e", "e0")):
        assert np.shares_memory(getattr(law.state, name), law.state.z[row])
        np.testing.assert_array_equal(getattr(law.state, name), law.state.z[row])


def test_the_law_keeps_its_gains_and_period_and_defaults_to_1khz():
    gains = OF2Gains(k2=12.0, kd=0.5)
    law = OF2Law(gains, dt=0.002)
    assert law.gains is gains and law.dt == 0.002
    default = OF2Law()
    assert default.dt == 0.001 and default.gains == OF2Gains()
    e = np.linspace(-0.1, 0.1, 7)
    explicit = OF2Law(OF2Gains(), dt=1e-3)
    for k in range(50):
        np.testing.assert_array_equal(default.step(PAPER_Q0, PAPER_Q0 + e * k), explicit.step(PAPER_Q0, PAPER_Q0 + e * k))


def test_gains_are_stored_as_plain_floats_for_the_trial_metadata():
    import json

    g = OF2Gains(k2=np.int64(30), kd=np.float32(0.5), k1=[1, 1, 1, 1, 1, 1, 1])
    assert type(g.k2) is float and type(g.kd) is float and g.k2 == 30.0 and g.kd == 0.5
    assert json.loads(json.dumps(g.to_dict())) == {"k2": 30.0, "kd": 0.5, "k1": [1.0] * 7}


def test_gains_equality_compares_every_gain():
    base = OF2Gains()
    assert base == OF2Gains()
    assert base != OF2Gains(k2=31.0)
    assert base != OF2Gains(kd=2.0)
    assert base != OF2Gains(k1=np.r_[PAPER_K1[:6], 0.3])
    assert base != OF2Gains(k2=31.0, kd=2.0) and OF2Gains(k2=31.0) != OF2Gains(kd=2.0)
    assert base.__eq__("k2=30") is NotImplemented


@pytest.mark.parametrize("kwargs, message", [
    ({"k2": "30"}, r"^OF2Gains\.k2 must be a real number, got str '30'$"),
    ({"kd": None}, r"^OF2Gains\.kd must be a real number, got NoneType None$"),
    ({"k2": -1.0}, r"^OF2Gains\.k2 must be positive and finite, got -1\.0$"),
    ({"kd": float("inf")}, r"^OF2Gains\.kd must be positive and finite, got inf$"),
])
def test_gain_errors_name_the_gain_and_what_was_given(kwargs, message):
    with pytest.raises(ValueError, match=message):
        OF2Gains(**kwargs)


def test_step_errors_say_what_is_wrong():
    law = OF2Law()
    with pytest.raises(ValueError, match=r"shape \(7,\), got \(6,\) and \(7,\)"):
        law.step(PAPER_Q0[:6], PAPER_Q0)
    with pytest.raises(ValueError, match="q and q_d must be finite"):
        law.step(np.full(7, np.nan), PAPER_Q0)
    with pytest.raises(ValueError, match="gains must be an OF2Gains, got dict"):
        OF2Law({"k2": 30.0})  # type: ignore[arg-type]


def test_expm_known_answers_and_refusals():
    np.testing.assert_array_equal(expm(np.zeros((3, 3))), np.eye(3))  # exp(0) = I, no scaling
    assert expm(np.zeros((0, 0))).shape == (0, 0)
    np.testing.assert_allclose(expm(np.diag([1.0, -2.0, 0.25])), np.diag(np.exp([1.0, -2.0, 0.25])), rtol=1e-14)
    # a nilpotent matrix: exp = I + N exactly
    np.testing.assert_allclose(expm(np.array([[0.0, 3.0], [0.0, 0.0]])), [[1.0, 3.0], [0.0, 1.0]], rtol=1e-15)
    for bad in (np.ones((2, 3)), np.ones(4), np.ones((3, 2))):
        with pytest.raises(ValueError, match=r"expm needs a square matrix, got shape"):
            expm(bad)
    with pytest.raises(ValueError, match="expm needs a finite matrix"):
        expm(np.array([[0.0, np.inf], [0.0, 0.0]]))


def test_step_takes_lists_other_dtypes_and_read_only_arrays_alike():
    """The compiled step takes writable float64 arrays; anything else is converted (the
    retry on TypeError in OF2Law.step). Under mutmut the kernels run as plain Python
    (NUMBA_DISABLE_JIT), which takes any of these as they are: this test guards the
    conversions in the ordinary, compiled runs."""
    rng = np.random.default_rng(11)
    seq = [(PAPER_Q0 + rng.normal(0, 0.02, 7), PAPER_Q0 + rng.normal(0, 0.02, 7)) for _ in range(30)]
    ref, law = OF2Law(), OF2Law()
    for k, (q, q_d) in enumerate(seq):
        want = ref.step(q, q_d)
        if k % 4 == 0:
            got = law.step(q.tolist(), q_d.tolist())
        elif k % 4 == 1:
            ro_q, ro_qd = q.copy(), q_d.copy()
            ro_q.flags.writeable = ro_qd.flags.writeable = False
            got = law.step(ro_q, ro_qd)
        elif k % 4 == 2:
            got = law.step(np.stack([q, q])[:, ::1][0], np.ascontiguousarray(q_d))
        else:
            wide = np.zeros(14)
            wide[::2] = q  # a strided (non-contiguous) view
            got = law.step(wide[::2], q_d.astype(np.longdouble).astype(np.float64))
        np.testing.assert_array_equal(got, want)
    f32 = OF2Law().step(PAPER_Q0.astype(np.float32), (PAPER_Q0 + 0.1).astype(np.float32))
    np.testing.assert_allclose(f32, OF2Law().step(PAPER_Q0.astype(np.float32).astype(np.float64),
                                                  (PAPER_Q0 + 0.1).astype(np.float32).astype(np.float64)), rtol=1e-15)

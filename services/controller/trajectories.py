"""Desired joint trajectories q_d(t), q̇_d(t), q̈_d(t) for the experiments.

Every trajectory maps a time t (s, since the start of the trial) to (7,) arrays in joint
order ``[s0, s1, e0, e1, w0, w1, w2]`` (rad, rad/s, rad/s²); an array of N times gives
(N, 7). They are pure functions of t: no clock, no transport.

- :class:`ElbowSine`: q_d,e1 = q0_e1 + A sin(ωt), the other joints hold q0 (experiments 1, 2).
- :class:`Hold`: constant q.
- :class:`StepTo`: hold, quintic move with zero end velocity and acceleration, hold
  (experiment 4: s0 driven to −π/6).
- :class:`SampledTrajectory`: a recorded demonstration, replayed by monotone piecewise
  cubic Hermite interpolation (experiment 3).

Evaluate with ``q_d(t)``, ``qd_d(t)``, ``qdd_d(t)`` or all three at once with
``sample(t)``. Each has ``to_spec()`` giving a JSON-able dict with a ``"kind"`` key, and
:func:`from_spec` rebuilds it; specs go into trial metadata. All constructors check
that positions are finite and within ``of2.robot.POSITION_LOWER/UPPER`` (inclusive) and
raise ``ValueError`` otherwise.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import numpy as np

from of2.robot import JOINTS, N_JOINTS, PAPER_Q0, POSITION_LOWER, POSITION_UPPER

__all__ = [
    "TrajectorySample",
    "Trajectory",
    "ElbowSine",
    "Hold",
    "StepTo",
    "SampledTrajectory",
    "from_spec",
]

_ELBOW_E1 = JOINTS.index("e1")


class TrajectorySample(NamedTuple):
    """q_d (rad), q̇_d (rad/s), q̈_d (rad/s²): each (7,) for a scalar t, (N, 7) for N times."""

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray


# --------------------------------------------------------------------------- validation


def _finite_scalar(name: str, value: object, *, positive: bool = False, nonnegative: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name} must be a real number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v!r}")
    if positive and v <= 0.0:
        raise ValueError(f"{name} must be positive, got {v!r}")
    if nonnegative and v < 0.0:
        raise ValueError(f"{name} must be non-negative, got {v!r}")
    return v


def _joint_vector(name: str, value: object) -> np.ndarray:
    """A read-only float64 (7,) copy of ``value``, finite and within the joint limits."""
    try:
        q = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be {N_JOINTS} numbers (rad), got {value!r}") from exc
    if q.shape != (N_JOINTS,):
        raise ValueError(f"{name} must have shape ({N_JOINTS},), got {q.shape}")
    _check_in_limits(name, q)
    q.setflags(write=False)
    return q


def _check_in_limits(name: str, q: np.ndarray) -> None:
    """``q`` (..., 7): finite and within [POSITION_LOWER, POSITION_UPPER]."""
    if not np.all(np.isfinite(q)):
        raise ValueError(f"{name} must be finite")
    low = q < POSITION_LOWER
    high = q > POSITION_UPPER
    if np.any(low) or np.any(high):
        bad = np.nonzero(np.any(low | high, axis=tuple(range(q.ndim - 1))))[0]
        details = ", ".join(
            f"{JOINTS[j]} in [{np.min(q[..., j]):.4f}, {np.max(q[..., j]):.4f}] "
            f"vs limits [{POSITION_LOWER[j]:.4f}, {POSITION_UPPER[j]:.4f}]"
            for j in bad
        )
        raise ValueError(f"{name} outside the joint limits: {details}")


def as_times(t: object) -> tuple[np.ndarray, bool]:
    """(N,) float64 times and whether the input was a scalar."""
    arr = np.asarray(t, dtype=np.float64)
    if arr.ndim > 1:
        raise ValueError(f"t must be a scalar or a 1-D array of times (s), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("t must be finite")
    return np.atleast_1d(arr), arr.ndim == 0


def shaped_sample(sample: TrajectorySample, scalar: bool) -> TrajectorySample:
    if scalar:
        return TrajectorySample(sample.q[0], sample.qd[0], sample.qdd[0])
    return sample


# --------------------------------------------------------------------------- trajectories


class Trajectory:
    """Base class: subclasses implement :meth:`_evaluate` on a (N,) float64 time array."""

    def sample(self, t: float | np.ndarray) -> TrajectorySample:
        """q_d, q̇_d, q̈_d at time(s) t (s): (7,) arrays for a scalar t, (N, 7) for (N,) times."""
        if type(t) is float:  # the 1 kHz loop's case: the same evaluation, without as_times' array checks
            if not math.isfinite(t):
                raise ValueError("t must be finite")
            return self._evaluate_at(t)
        ts, scalar = as_times(t)
        return shaped_sample(self._evaluate(ts), scalar)

    def q_d(self, t: float | np.ndarray) -> np.ndarray:
        """q_d(t), rad: (7,) or (N, 7)."""
        return self.sample(t).q

    def qd_d(self, t: float | np.ndarray) -> np.ndarray:
        """q̇_d(t), rad/s: (7,) or (N, 7)."""
        return self.sample(t).qd

    def qdd_d(self, t: float | np.ndarray) -> np.ndarray:
        """q̈_d(t), rad/s²: (7,) or (N, 7)."""
        return self.sample(t).qdd

    def __call__(self, t: float | np.ndarray) -> np.ndarray:
        return self.q_d(t)

    def _evaluate(self, t: np.ndarray) -> TrajectorySample:  # pragma: no cover - abstract
        raise NotImplementedError

    def _evaluate_at(self, t: float) -> TrajectorySample:
        """:meth:`_evaluate` at one finite time (s): (7,) arrays. Subclasses may do it cheaper,
        with the same numbers (tests/test_perf_paths.py compares the two paths bit for bit)."""
        s = self._evaluate(np.array((t,)))
        return TrajectorySample(s.q[0], s.qd[0], s.qdd[0])

    def to_spec(self) -> dict[str, Any]:  # pragma: no cover - abstract
        raise NotImplementedError

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return _spec_equal(self.to_spec(), other.to_spec())  # type: ignore[attr-defined]

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        spec = self.to_spec()
        spec.pop("kind")
        inner = ", ".join(f"{k}={v!r}" for k, v in spec.items() if k not in ("times", "positions"))
        return f"{type(self).__name__}({inner})"


def _spec_equal(a: Any, b: Any) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_spec_equal(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_spec_equal(x, y) for x, y in zip(a, b))
    return a == b


class ElbowSine(Trajectory):
    """q_d,j(t) = q0_j + A sin(ωt) on one joint (default e1), the others hold q0.

    Args:
        q0: start pose, (7,) rad (default ``of2.robot.PAPER_Q0``).
        amplitude: A (rad), ≥ 0 (default π/6, the paper's).
        omega: ω (rad/s), > 0 (the paper's "speed" 1 or 2).
        joint: index of the moving joint, 0–6 (default 3, e1).

    Raises:
        ValueError: invalid numbers, or q0_j ± A leaves the joint's limits.
    """

    def __init__(
        self,
        q0: np.ndarray = PAPER_Q0,
        amplitude: float = math.pi / 6,
        omega: float = 1.0,
        joint: int = _ELBOW_E1,
    ) -> None:
        self.q0 = _joint_vector("ElbowSine q0", q0)
        self.amplitude = _finite_scalar("ElbowSine amplitude", amplitude, nonnegative=True)
        self.omega = _finite_scalar("ElbowSine omega", omega, positive=True)
        if isinstance(joint, bool) or not isinstance(joint, (int, np.integer)) or not 0 <= joint < N_JOINTS:
            raise ValueError(f"ElbowSine joint must be an index 0..{N_JOINTS - 1}, got {joint!r}")
        self.joint = int(joint)
        extremes = np.vstack([self.q0, self.q0])
        extremes[0, self.joint] -= self.amplitude
        extremes[1, self.joint] += self.amplitude
        _check_in_limits("ElbowSine q0 ± amplitude", extremes)

    def _evaluate(self, t: np.ndarray) -> TrajectorySample:
        n = t.shape[0]
        q = np.empty((n, N_JOINTS))
        q[:] = self.q0  # np.tile(q0, (n, 1)) without tile's Python overhead (~3 µs)
        qd = np.zeros((n, N_JOINTS))
        qdd = np.zeros((n, N_JOINTS))
        a, w = self.amplitude, self.omega
        s = np.sin(w * t)
        q[:, self.joint] += a * s
        qd[:, self.joint] = a * w * np.cos(w * t)
        qdd[:, self.joint] = -a * w * w * s
        return TrajectorySample(q, qd, qdd)

    def _evaluate_at(self, t: float) -> TrajectorySample:
        # The 1 kHz loop's case in plain floats (~1.5 µs instead of ~6 µs of 1-element array
        # calls): the same operations in the same order. math.sin/cos are the C library's,
        # which numpy's float64 sin/cos also call here (tests/test_perf_paths.py checks).
        a, w, j = self.amplitude, self.omega, self.joint
        s = math.sin(w * t)
        q = self.q0.copy()
        q[j] += a * s
        qd = np.zeros(N_JOINTS)
        qd[j] = a * w * math.cos(w * t)
        qdd = np.zeros(N_JOINTS)
        qdd[j] = -a * w * w * s
        return TrajectorySample(q, qd, qdd)

    def to_spec(self) -> dict[str, Any]:
        return {
            "kind": "elbow_sine",
            "q0": self.q0.tolist(),
            "amplitude": self.amplitude,
            "omega": self.omega,
            "joint": self.joint,
        }


class Hold(Trajectory):
    """q_d(t) = q for all t; zero velocity and acceleration.

    Args:
        q: (7,) rad, within the joint limits.
    """

    def __init__(self, q: np.ndarray) -> None:
        self.q = _joint_vector("Hold q", q)

    def _evaluate(self, t: np.ndarray) -> TrajectorySample:
        n = t.shape[0]
        return TrajectorySample(np.tile(self.q, (n, 1)), np.zeros((n, N_JOINTS)), np.zeros((n, N_JOINTS)))

    def to_spec(self) -> dict[str, Any]:
        return {"kind": "hold", "q": self.q.tolist()}


class StepTo(Trajectory):
    """Hold ``q_start``, move to ``q_goal`` along a quintic, then hold ``q_goal``.

    With τ = (t − start_time)/duration ∈ [0, 1] and s(τ) = 10τ³ − 15τ⁴ + 6τ⁵,
    q_d = q_start + (q_goal − q_start) s(τ): position, velocity and acceleration are
    continuous, and velocity and acceleration are zero at both ends. The path is a
    straight line in joint space, so it stays within the limits if both ends do.

    Args:
        q_start: (7,) rad.
        q_goal: (7,) rad.
        duration: length of the move (s), > 0.
        start_time: time at which the move begins (s), ≥ 0 (default 0).
    """

    def __init__(self, q_start: np.ndarray, q_goal: np.ndarray, duration: float, start_time: float = 0.0) -> None:
        self.q_start = _joint_vector("StepTo q_start", q_start)
        self.q_goal = _joint_vector("StepTo q_goal", q_goal)
        self.duration = _finite_scalar("StepTo duration", duration, positive=True)
        self.start_time = _finite_scalar("StepTo start_time", start_time, nonnegative=True)

    def _evaluate(self, t: np.ndarray) -> TrajectorySample:
        T = self.duration
        tau = np.clip((t - self.start_time) / T, 0.0, 1.0)[:, None]
        moving = ((t > self.start_time) & (t < self.start_time + T))[:, None]
        s = tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau))
        ds = 30.0 * tau**2 * (1.0 - tau) ** 2 / T
        dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / (T * T)
        delta = self.q_goal - self.q_start
        q = self.q_start + delta * s
        qd = np.where(moving, delta * ds, 0.0)
        qdd = np.where(moving, delta * dds, 0.0)
        return TrajectorySample(q, qd, qdd)

    def to_spec(self) -> dict[str, Any]:
        return {
            "kind": "step_to",
            "q_start": self.q_start.tolist(),
            "q_goal": self.q_goal.tolist(),
            "duration": self.duration,
            "start_time": self.start_time,
        }


class SampledTrajectory(Trajectory):
    """A recorded trajectory, replayed by monotone piecewise cubic Hermite interpolation.

    Node slopes are Fritsch–Carlson / Fritsch–Butland (the weighted harmonic mean of the
    neighbouring secant slopes, zero at local extrema, as ``scipy``'s PCHIP in the
    interior), and zero at the first and last sample. The interpolant therefore passes
    through every sample, never leaves the range of neighbouring samples (so it cannot
    overshoot a joint limit the recording respected), and is C¹ on the whole time axis:
    before ``times[0]`` and after ``times[-1]`` it holds the end samples with zero
    velocity. q̈_d is piecewise linear and may jump at samples (PCHIP is C¹, not C²).

    Args:
        times: (N,) s, strictly increasing, finite, N ≥ 2.
        positions: (N, 7) rad, finite, within the joint limits.

    Raises:
        ValueError: wrong shapes, non-increasing or non-finite times, positions out of limits.
    """

    def __init__(self, times: np.ndarray, positions: np.ndarray) -> None:
        try:
            t = np.array(times, dtype=np.float64)
            y = np.array(positions, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError("SampledTrajectory times and positions must be numeric arrays") from exc
        if t.ndim != 1 or t.shape[0] < 2:
            raise ValueError(f"SampledTrajectory times must have shape (N,) with N >= 2, got {t.shape}")
        if y.shape != (t.shape[0], N_JOINTS):
            raise ValueError(f"SampledTrajectory positions must have shape ({t.shape[0]}, {N_JOINTS}), got {y.shape}")
        if not np.all(np.isfinite(t)):
            raise ValueError("SampledTrajectory times must be finite")
        dt = np.diff(t)
        if np.any(dt <= 0.0):
            k = int(np.argmax(dt <= 0.0))
            raise ValueError(
                "SampledTrajectory times must be strictly increasing: "
                f"times[{k}] = {float(t[k])!r}, times[{k + 1}] = {float(t[k + 1])!r}"
            )
        _check_in_limits("SampledTrajectory positions", y)
        t.setflags(write=False)
        y.setflags(write=False)
        self.times = t
        self.positions = y
        self._h = dt
        self._slopes = _pchip_slopes(t, y)

    @property
    def start_time(self) -> float:
        """First sample time (s)."""
        return float(self.times[0])

    @property
    def end_time(self) -> float:
        """Last sample time (s)."""
        return float(self.times[-1])

    def _evaluate(self, t: np.ndarray) -> TrajectorySample:
        ts, y, d, h = self.times, self.positions, self._slopes, self._h
        # segment index k with ts[k] <= t < ts[k+1], clamped to the valid segments
        k = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, ts.shape[0] - 2)
        hk = h[k][:, None]
        u = np.clip((t - ts[k]) / h[k], 0.0, 1.0)[:, None]  # clip holds the ends
        inside = ((t > ts[0]) & (t < ts[-1]))[:, None]
        y0, y1, d0, d1 = y[k], y[k + 1], d[k], d[k + 1]
        u2 = u * u
        u3 = u2 * u
        h00 = 2 * u3 - 3 * u2 + 1
        h10 = u3 - 2 * u2 + u
        h01 = -2 * u3 + 3 * u2
        h11 = u3 - u2
        q = h00 * y0 + h10 * hk * d0 + h01 * y1 + h11 * hk * d1
        # derivatives with respect to t (du/dt = 1/h)
        dh00 = (6 * u2 - 6 * u) / hk
        dh10 = 3 * u2 - 4 * u + 1
        dh01 = -dh00
        dh11 = 3 * u2 - 2 * u
        qd = dh00 * y0 + dh10 * d0 + dh01 * y1 + dh11 * d1
        ddh00 = (12 * u - 6) / (hk * hk)
        ddh10 = (6 * u - 4) / hk
        ddh11 = (6 * u - 2) / hk
        qdd = ddh00 * (y0 - y1) + ddh10 * d0 + ddh11 * d1
        return TrajectorySample(q, np.where(inside, qd, 0.0), np.where(inside, qdd, 0.0))

    def to_spec(self) -> dict[str, Any]:
        """``{"kind": "sampled", "times": [N floats], "positions": [N lists of 7]}`` (can be large)."""
        return {"kind": "sampled", "times": self.times.tolist(), "positions": self.positions.tolist()}


def _pchip_slopes(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Node slopes (N, 7) of the monotone cubic Hermite interpolant, zero at both ends."""
    h = np.diff(t)[:, None]  # (N-1, 1)
    m = np.diff(y, axis=0) / h  # secant slopes (N-1, 7)
    d = np.zeros_like(y)
    if y.shape[0] > 2:
        m0, m1 = m[:-1], m[1:]
        h0, h1 = h[:-1], h[1:]
        w1 = 2.0 * h1 + h0
        w2 = h1 + 2.0 * h0
        same_sign = (np.sign(m0) * np.sign(m1)) > 0.0
        with np.errstate(divide="ignore", invalid="ignore"):
            harmonic = (w1 + w2) / (w1 / m0 + w2 / m1)
        d[1:-1] = np.where(same_sign, harmonic, 0.0)
    return d


# --------------------------------------------------------------------------- specs

_SPEC_KEYS: dict[str, tuple[type[Trajectory], set[str], set[str]]] = {
    # kind: (class, required keys, optional keys)
    "elbow_sine": (ElbowSine, set(), {"q0", "amplitude", "omega", "joint"}),
    "hold": (Hold, {"q"}, set()),
    "step_to": (StepTo, {"q_start", "q_goal", "duration"}, {"start_time"}),
    "sampled": (SampledTrajectory, {"times", "positions"}, set()),
}


def from_spec(spec: Mapping[str, Any]) -> Trajectory:
    """Rebuild a trajectory from its ``to_spec()`` dict.

    Args:
        spec: mapping with ``"kind"`` one of ``elbow_sine``, ``hold``, ``step_to``,
            ``sampled`` and that class's constructor arguments (lists for arrays).

    Returns:
        The trajectory.

    Raises:
        ValueError: not a mapping, unknown type, missing or unknown keys, invalid values.
    """
    if not isinstance(spec, Mapping):
        raise ValueError(f"trajectory spec must be a mapping, got {type(spec).__name__}")
    kind = spec.get("kind")
    if kind not in _SPEC_KEYS:
        raise ValueError(f"unknown trajectory kind {kind!r}; expected one of {sorted(_SPEC_KEYS)}")
    cls, required, optional = _SPEC_KEYS[kind]
    args = {k: v for k, v in spec.items() if k != "kind"}
    missing = required - set(args)
    if missing:
        raise ValueError(f"trajectory spec {kind!r} is missing {sorted(missing)}")
    unknown = set(args) - required - optional
    if unknown:
        raise ValueError(f"trajectory spec {kind!r} has unknown keys {sorted(unknown)}")
    return cls(**args)

"""The OF² (Observer-Free Output Feedback) control law, Eqs. (2)–(15) of the paper.

Per joint (all vectors are (7,), joint order ``[s0, s1, e0, e1, w0, w1, w2]``; rad, N·m)::

    e     = q_d − q                                              (2)
    ė_f   = −e_f + r_f                                           (3)
    r_f   = p − (k2+1) e                                         (4)
    ṗ     = −r_f − (k2+1)(e + r_f) + e − e_f                     (5)
    τ     = K1 sgn(e + e_f) − (k2+1) r_f + e + τ̂_d               (13)
    τ̂_d   = Kd [e(t) − e(0) + ∫₀ᵗ (e + r_f) dσ]                  (15)

η = ė + e + r_f (6) contains the velocity error, so it is never formed: it enters only
through its integral, Eq. (15), which is why the law needs joint positions only. The law
reads joint positions and the desired positions, nothing else; :meth:`OF2Law.step` has
no velocity argument, and the controller service passes it ``position`` only
(tests/test_controller_service.py drives the running service to show it).

Discretisation
--------------
Substituting (4) into (3), (5) and writing I = ∫₀ᵗ (e + r_f) dσ (so İ = p − k2 e), the
filter is a linear time-invariant ODE driven by e, the same for every joint::

    x = [e_f, p, I]ᵀ,   ẋ = A x + b e,
    A = [[−1, 1, 0], [−1, −(k2+2), 0], [0, 1, 0]],
    b = [−(k2+1), (k2+1)² + 1, −k2]ᵀ.

Samples arrive every ``dt`` seconds (1 kHz on Baxter). At step k the law knows e_{k−1}
and e_k; it assumes e is linear in between (first-order hold) and propagates x from
t_{k−1} to t_k *exactly* for that input::

    x_k = Φ x_{k−1} + Γ_a e_{k−1} + Γ_b (e_k − e_{k−1}) / dt,

with Φ, Γ_a, Γ_b the blocks of expm([[A, b, 0], [0, 0, 1], [0, 0, 0]]·dt) (the input and
its constant slope appended to the state). The integral in (15) is part of x, so it is
exact for the same interpolated e, consistent with e_f and p. The only discretisation
error is the first-order-hold interpolation of e, so the samples agree with the
continuous filter to O(dt²) (see ``tests/test_of2_equations.py``). The matrix exponential is
computed once, at construction, by scaling and squaring of a Taylor series
(:func:`expm`). r_f,k, τ̂_d,k and τ_k then follow from (4), (15), (13) at t_k: their
linear parts are one product with the rows of :func:`output_matrix` (written out there
equation by equation), then the sign term is added. The step itself (:func:`_advance`:
the two 3×6 / 4×6 by 6×7 products and the sign term) is a loop compiled with numba
(of2/jit.py), ~1 µs instead of ~5 µs of numpy calls on a 2-core machine; its sums run
in index order, without the fused multiply-adds of the BLAS numpy calls for ``@``, so
τ differs from that in the last bits (docs/performance.md, issue 13).

Initial conditions (taken at the first :meth:`OF2Law.step` after construction or
:meth:`OF2Law.reset`, where e(0) is the first sample of e)::

    e_f(0) = 0,   p(0) = (k2+1) e(0)  (so r_f(0) = 0),   ∫ = 0,   τ̂_d(0) = 0,

hence τ(0) = K1 sgn(e(0)) + e(0). sgn(0) = 0 (numpy's sign).

The law assumes one call per ``dt``; a caller that skips samples must reset it or
accept that the filter runs on a stretched time axis.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from of2.jit import BOOL, F64, MAT, VEC, kernel
from of2.robot import N_JOINTS, PAPER_K1, PAPER_K2, PAPER_KD

__all__ = [
    "OF2Gains",
    "OF2State",
    "OF2Telemetry",
    "OF2Law",
    "filter_matrices",
    "discretise",
    "output_matrix",
    "expm",
]

_SHAPE = (N_JOINTS,)


def _positive_finite_scalar(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"OF2Gains.{name} must be a real number, got {type(value).__name__} {value!r}")
    v = float(value)
    if not math.isfinite(v) or v <= 0.0:
        raise ValueError(f"OF2Gains.{name} must be positive and finite, got {v!r}")
    return v


@dataclass(frozen=True)
class OF2Gains:
    """OF² gains, validated once at construction. Defaults are the paper's (Section III).

    Attributes:
        k2: filter / feedback gain k₂ of Eqs. (4), (5), (13) (dimensionless, > 0).
        kd: disturbance-estimate gain K_d of Eq. (15) (N·m/rad, > 0).
        k1: diagonal of K₁, the signum gain of Eq. (13), shape (7,) (N·m, each > 0).
            Stored as a read-only float64 copy.

    Raises:
        ValueError: a gain is not a real number, not finite, not positive, or ``k1`` is
            not of shape (7,).
    """

    k2: float = PAPER_K2
    kd: float = PAPER_KD
    k1: np.ndarray = field(default_factory=lambda: PAPER_K1.copy())

    def __post_init__(self) -> None:
        object.__setattr__(self, "k2", _positive_finite_scalar("k2", self.k2))
        object.__setattr__(self, "kd", _positive_finite_scalar("kd", self.kd))
        try:
            k1 = np.array(self.k1, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"OF2Gains.k1 must be {N_JOINTS} real numbers, got {self.k1!r}") from exc
        if k1.shape != _SHAPE:
            raise ValueError(f"OF2Gains.k1 must have shape {_SHAPE}, got {k1.shape}")
        if not np.all(np.isfinite(k1)) or np.any(k1 <= 0.0):
            raise ValueError(f"OF2Gains.k1 must be positive and finite, got {k1.tolist()}")
        k1.setflags(write=False)
        object.__setattr__(self, "k1", k1)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, OF2Gains):
            return NotImplemented
        return self.k2 == other.k2 and self.kd == other.kd and bool(np.array_equal(self.k1, other.k1))

    def __hash__(self) -> int:
        return hash((self.k2, self.kd, tuple(self.k1.tolist())))

    def to_dict(self) -> dict[str, object]:
        """JSON-able form for trial metadata: ``{"k2": float, "kd": float, "k1": [7 floats]}``."""
        return {"k2": self.k2, "kd": self.kd, "k1": self.k1.tolist()}

    @classmethod
    def from_dict(cls, d: Mapping[str, object]) -> OF2Gains:
        """Inverse of :meth:`to_dict`; missing keys take the paper's values.

        Raises:
            ValueError: unknown keys, or invalid gains.
        """
        unknown = set(d) - {"k2", "kd", "k1"}
        if unknown:
            raise ValueError(f"unknown OF2Gains keys: {sorted(unknown)}")
        return cls(**d)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- discretisation


def expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential of a small square matrix (scaling and squaring of a Taylor series).

    Used once per law construction on the 5×5 augmented filter matrix; accurate to a
    few ulps there (checked against ``scipy.linalg.expm`` in the tests).

    Args:
        a: (n, n) float array.

    Returns:
        (n, n) float64 array, exp(a).
    """
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ValueError(f"expm needs a square matrix, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("expm needs a finite matrix")
    norm = float(np.max(np.sum(np.abs(a), axis=0))) if a.size else 0.0
    # scale so that the 1-norm is ≤ 1/2: 24 Taylor terms then leave < 1e-30 truncation
    s = max(0, int(math.ceil(math.log2(norm / 0.5)))) if norm > 0.5 else 0
    x = a / (2.0**s)
    term = np.eye(a.shape[0])
    out = term.copy()
    for j in range(1, 25):
        term = term @ x / j
        out = out + term
    for _ in range(s):
        out = out @ out
    return out


def filter_matrices(k2: float) -> tuple[np.ndarray, np.ndarray]:
    """Continuous filter ẋ = A x + b e for x = [e_f, p, ∫(e + r_f)], from Eqs. (3)–(5), (15).

    Args:
        k2: the gain k₂.

    Returns:
        ``(A, b)``: A (3, 3), b (3,), float64.
    """
    k = k2 + 1.0
    # ė_f = −e_f + r_f,                      r_f = p − k e
    # ṗ   = −r_f − k(e + r_f) + e − e_f = −e_f − (k+1) p + (k² + 1) e
    # İ   = e + r_f                     = p − k2 e
    a = np.array(
        [
            [-1.0, 1.0, 0.0],
            [-1.0, -(k + 1.0), 0.0],
            [0.0, 1.0, 0.0],
        ]
    )
    b = np.array([-k, k * k + 1.0, -k2])
    return a, b


def discretise(k2: float, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact first-order-hold discretisation of the filter over one sample period.

    Args:
        k2: the gain k₂.
        dt: sample period (s).

    Returns:
        ``(Phi, g_prev, g_cur)`` with x_k = Phi x_{k−1} + g_prev e_{k−1} + g_cur e_k,
        Phi (3, 3), g_prev (3,), g_cur (3,).
    """
    a, b = filter_matrices(k2)
    f = np.zeros((5, 5))
    f[:3, :3] = a
    f[:3, 3] = b
    f[3, 4] = 1.0  # d(e)/dt = slope, held constant over the interval
    big = expm(f * dt)
    phi = big[:3, :3]
    gamma_a = big[:3, 3]
    gamma_b = big[:3, 4] / dt  # slope = (e_k − e_{k−1}) / dt
    return phi, gamma_a - gamma_b, gamma_b


# --------------------------------------------------------------------------- state and law


class OF2State:
    """The law's memory between samples: the filter state and the e samples it needs.

    Held in one (6, 7) float64 array ``z`` whose rows are
    ``[e_f, p, integral, e_prev, e, e0]`` so that one matrix product propagates the
    filter and one more forms the outputs. ``integral`` is ∫₀ᵗ (e + r_f) dσ of
    Eq. (15) (rad·s); ``e_prev`` and ``e`` are e at the previous and the current
    sample (rad); ``e0`` is e(0) (rad); ``n_steps`` counts samples since the last reset.
    The row attributes are views of ``z``.
    """

    __slots__ = ("z", "n_steps", "e_f", "p", "integral", "e_prev", "e", "e0")

    def __init__(self) -> None:
        self.z = np.zeros((6, N_JOINTS))
        self.n_steps = 0
        # views (rows of z), bound once so the hot path does not slice
        self.e_f = self.z[0]
        self.p = self.z[1]
        self.integral = self.z[2]
        self.e_prev = self.z[3]
        self.e = self.z[4]
        self.e0 = self.z[5]

    def clear(self) -> None:
        self.z[:] = 0.0
        self.n_steps = 0


class OF2Telemetry(NamedTuple):
    """One sample of the law's signals, float64 (7,) copies, at the time of the last step.

    Fields: ``e`` (rad), ``e_f`` (rad), ``r_f`` (rad), ``p`` (rad), ``tau_d_hat`` (N·m),
    ``sgn`` = K₁ sgn(e + e_f), the signum term of (13) (N·m), ``tau`` (N·m). The names
    are the keys of ``schemas/ControllerTelemetry.json``.
    """

    e: np.ndarray
    e_f: np.ndarray
    r_f: np.ndarray
    p: np.ndarray
    tau_d_hat: np.ndarray
    sgn: np.ndarray
    tau: np.ndarray

    def as_dict(self) -> dict[str, list[float]]:
        """Plain lists, keyed like the telemetry message."""
        return {name: getattr(self, name).tolist() for name in self._fields}


def output_matrix(gains: OF2Gains) -> np.ndarray:
    """The linear outputs of the law as rows over the state rows [e_f, p, I, e_prev, e, e0].

    Returns:
        (4, 6) float64 C with ``C @ z`` = [r_f, τ̂_d, e + e_f, τ − K₁ sgn(e + e_f)].
    """
    k = gains.k2 + 1.0
    kd = gains.kd
    # substituting (4) and (15) into (13):
    # τ − K1 sgn = −k (p − k e) + e + kd (e − e0 + I) = −k p + kd I + (k² + 1 + kd) e − kd e0
    return np.array(
        [
            # e_f   p     I    e_prev  e                 e0
            [0.0, 1.0, 0.0, 0.0, -k, 0.0],  # r_f = p − (k2+1) e                 (4)
            [0.0, 0.0, kd, 0.0, kd, -kd],  # τ̂_d = Kd [e − e(0) + ∫(e + r_f)]   (15)
            [1.0, 0.0, 0.0, 0.0, 1.0, 0.0],  # e + e_f, argument of sgn          (13)
            [0.0, -k, kd, 0.0, k * k + 1.0 + kd, -kd],  # −(k2+1) r_f + e + τ̂_d   (13)
        ]
    )


def _advance(q, q_d, g, c, k, k1, first, z, x_next, y):
    """One sample of the law, in place: e = q_d − q (2), the filter z ← (G z) when not
    ``first`` (else the initial conditions), then y = C z with row 2 replaced by K₁ sgn(e + e_f)
    and row 3 by τ (13).

    Args:
        q, q_d: (7,) rad. g: (3, 6) filter rows; c: (4, 6) :func:`output_matrix`; k: k₂ + 1;
        k1: (7,) N·m. first: the first sample since a reset. z: (6, 7) :class:`OF2State`
        rows; x_next: (3, 7) scratch; y: (4, 7) outputs r_f, τ̂_d, K₁ sgn(e + e_f), τ.

    Returns:
        False, with nothing changed, if e is not finite (its sum of squares is not: a NaN,
        an inf, or absurdly large), else True.
    """
    n = q.shape[0]
    total = 0.0
    for j in range(n):
        e = q_d[j] - q[j]
        total += e * e
    if not math.isfinite(total):
        return False
    for j in range(n):
        e = q_d[j] - q[j]  # (2)
        if first:
            # e(0) = e; e_f(0) = 0, p(0) = (k2+1) e(0) so r_f(0) = 0; ∫ = 0
            z[3, j] = e
            z[4, j] = e
            z[5, j] = e
            z[0, j] = 0.0
            z[1, j] = e * k
            z[2, j] = 0.0
        else:
            z[3, j] = z[4, j]
            z[4, j] = e
    if not first:
        # (3)–(5) and the integral of (15), exact from t_{k−1} to t_k for linear e
        for r in range(3):
            for j in range(n):
                acc = 0.0
                for i in range(6):
                    acc += g[r, i] * z[i, j]
                x_next[r, j] = acc
        for r in range(3):
            for j in range(n):
                z[r, j] = x_next[r, j]
    # r_f (4), τ̂_d (15), e + e_f, τ − K1 sgn(e + e_f)
    for r in range(4):
        for j in range(n):
            acc = 0.0
            for i in range(6):
                acc += c[r, i] * z[i, j]
            y[r, j] = acc
    for j in range(n):
        s = y[2, j]
        sgn = 1.0 if s > 0.0 else (-1.0 if s < 0.0 else 0.0)  # sgn(0) = 0, as numpy's sign
        y[2, j] = sgn * k1[j]  # K1 sgn(e + e_f)
        y[3, j] += y[2, j]  # (13)  τ = K1 sgn(e + e_f) − (k2+1) r_f + e + τ̂_d
    return True


_advance = kernel(BOOL(VEC, VEC, MAT, MAT, F64, VEC, BOOL, MAT, MAT, MAT))(_advance)


class OF2Law:
    """OF² torque law over joint positions only.

    Args:
        gains: :class:`OF2Gains` (default: the paper's).
        dt: sample period (s), > 0 and finite; 0.001 for the 1 kHz loop.

    Raises:
        ValueError: invalid ``dt`` or ``gains`` not an :class:`OF2Gains`.
    """

    def __init__(self, gains: OF2Gains | None = None, dt: float = 0.001) -> None:
        if gains is None:
            gains = OF2Gains()
        if not isinstance(gains, OF2Gains):
            raise ValueError(f"gains must be an OF2Gains, got {type(gains).__name__}")
        if isinstance(dt, bool) or not isinstance(dt, (int, float, np.integer, np.floating)):
            raise ValueError(f"dt must be a real number of seconds, got {dt!r}")
        dt = float(dt)
        if not math.isfinite(dt) or dt <= 0.0:
            raise ValueError(f"dt must be positive and finite (s), got {dt!r}")
        self.gains = gains
        self.dt = dt
        phi, g_prev, g_cur = discretise(gains.k2, dt)
        # x_k = G @ z, z = [e_f, p, I, e_prev, e, e0] after e_prev, e are shifted in
        self._G = np.ascontiguousarray(np.column_stack([phi, g_prev, g_cur, np.zeros(3)]))
        self._C = output_matrix(gains)
        self._k = gains.k2 + 1.0
        self._k1 = gains.k1.copy()  # writable for the compiled step (OF2Gains keeps its read-only one)
        self.state = OF2State()
        self._x_next = np.empty((3, N_JOINTS))
        # rows r_f, τ̂_d, sgn term, τ (the last two hold e + e_f and τ − sgn term until
        # step() finishes); overwritten in place every step
        self._y = np.zeros((4, N_JOINTS))
        self._r_f, self._tau_d_hat, self._sgn_term, self._tau = self._y

    def reset(self) -> None:
        """Forget the filter state; the next :meth:`step` takes its e as e(0)."""
        self.state.clear()
        self._y[:] = 0.0

    def step(self, q: np.ndarray, q_d: np.ndarray) -> np.ndarray:
        """Advance the filter by one sample and return the torque command.

        Args:
            q: measured joint positions, (7,) rad.
            q_d: desired joint positions at the same instant, (7,) rad.

        Returns:
            τ of Eq. (13), (7,) float64 N·m (a fresh array, the caller may keep it).

        Raises:
            ValueError: wrong shape or non-finite input; the state is left unchanged.
        """
        if type(q) is not np.ndarray or type(q_d) is not np.ndarray or q.dtype != np.float64 \
                or q_d.dtype != np.float64:
            q, q_d = np.asarray(q, dtype=np.float64), np.asarray(q_d, dtype=np.float64)
        if q.shape != _SHAPE or q_d.shape != _SHAPE:
            raise ValueError(f"q and q_d must have shape {_SHAPE}, got {q.shape} and {q_d.shape}")
        st = self.state
        args = (self._G, self._C, self._k, self._k1, st.n_steps == 0, st.z, self._x_next, self._y)
        try:
            ok = _advance(q, q_d, *args)
        except TypeError:  # a read-only or non-contiguous array: the compiled step takes writable C arrays
            ok = _advance(np.array(q), np.array(q_d), *args)
        if not ok:
            raise ValueError("q and q_d must be finite")
        st.n_steps += 1
        return self._tau.copy()

    def telemetry(self) -> OF2Telemetry:
        """Copies of e, e_f, r_f, p, τ̂_d, K₁ sgn(e + e_f) and τ at the last step (zeros before any)."""
        st = self.state
        return OF2Telemetry(
            e=st.e.copy(),
            e_f=st.e_f.copy(),
            r_f=self._r_f.copy(),
            p=st.p.copy(),
            tau_d_hat=self._tau_d_hat.copy(),
            sgn=self._sgn_term.copy(),
            tau=self._tau.copy(),
        )

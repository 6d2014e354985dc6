"""A neuroadaptive controller: a two-layer neural network tuned online, after Lewis,
Yeşildirek and Liu (IEEE TNN 1996), the family of the paper's refs. [14]–[17].

With e = q_d − q, ė = q̇_d − v̂ (v̂ estimated from encoder positions), the filtered error
r = ė + λ e and the network input x = [e, ė, q_d, q̇_d, q̈_d, 1] (36,)::

    τ   = Ŵᵀ σ̄(V̂ᵀ x) + K_v r,            σ̄ = [1, σ(V̂ᵀx)] (L + 1,), σ the logistic sigmoid
    dŴ/dt = F σ̄ rᵀ − F σ̄' V̂ᵀx rᵀ − κ F ‖r‖ Ŵ
    dV̂/dt = G x (σ̄'ᵀ Ŵ r)ᵀ − κ G ‖r‖ V̂

σ̄' is the sigmoid's derivative (0 for the bias unit); F, G scalar learning rates; κ the
e-modification that keeps the weights bounded. Ŵ (L+1, 7) starts at zero, V̂ (36, L) at
seeded uniform values in ±``init_scale`` (the paper's family needs no off-line training).
Updates by the forward-Euler rule at the control period. L, the hidden size, is a
parameter: its cost per step is what the paper's "high performance computing" claim is
about (``of2 bench``, docs/controllers.md). On top of the robot's gravity compensation.

K_v r = 2Jω_n ė + Jω_n² e with λ = ω_n / 2: the outer loop is the PD baseline's.
"""

from __future__ import annotations

import math

import numpy as np

from of2.controllers import ControllerContext, Param, VelocityEstimator
from of2.wire import TORQUE_MODE

from . import pd_gravity
from .common import NOMINAL_INERTIA_Q0, as_vec, rates

N_IN = 36
LEARNING_RATE = 30.0  # F = G, frozen by the tuning sweep (docs/controllers.md)
_KV = tuple(float(f"{v:.4g}") for v in 2.0 * np.asarray(NOMINAL_INERTIA_Q0) * pd_gravity.OMEGA_N)


class NeuroAdaptive:
    """Two-layer NN with online weight tuning plus a PD outer loop."""

    SUMMARY = "two-layer NN tuned online (Lewis et al. 1996) + PD outer loop; estimated velocity"
    READS_VELOCITY = True
    NEEDS_MODEL = False
    COMMANDS = "torque"
    READS = "joint positions; velocity estimated from them (filtered backward difference)"
    PARAMS = (
        Param("hidden", 10, "", "hidden-layer size L", lo=1, hi=4096, integer=True),
        Param("lam", pd_gravity.OMEGA_N / 2.0, "1/s", "λ of r = de/dt + λ e", lo=0.0, hi=1e3),
        Param("kv", _KV, "N·m·s/rad", "K_v per joint, the gain on r", lo=0.0, hi=1e4, per_joint=True),
        Param("lr_w", LEARNING_RATE, "", "F, learning rate of the output weights W", lo=0.0, hi=1e5),
        Param("lr_v", LEARNING_RATE, "", "G, learning rate of the input weights V", lo=0.0, hi=1e5),
        Param("kappa", 0.01, "", "κ, e-modification", lo=0.0, hi=1e3),
        Param("init_scale", 0.1, "", "V starts uniform in ±init_scale", lo=0.0, hi=10.0),
        Param("seed", 0, "", "seed of V's initial values", lo=0, hi=2**32 - 1, integer=True),
        Param("velocity_cutoff_hz", pd_gravity.VELOCITY_CUTOFF_HZ, "Hz",
              "corner of the velocity estimate's low-pass", lo=0.1, hi=500.0),
    )
    mode = TORQUE_MODE

    def __init__(self, params: dict, context: ControllerContext) -> None:
        self.hidden = int(params["hidden"])
        self.lam = params["lam"]
        self.kv = as_vec(params["kv"])
        self.f = params["lr_w"]
        self.g = params["lr_v"]
        self.kappa = params["kappa"]
        self.init_scale = params["init_scale"]
        self.seed = int(params["seed"])
        self.dt = context.dt
        self.vel = VelocityEstimator(context.dt, params["velocity_cutoff_hz"])
        L = self.hidden
        self.W = np.zeros((L + 1, 7))
        self.V = np.zeros((N_IN, L))
        self.x = np.zeros(N_IN)
        self.x[-1] = 1.0
        self.sig = np.ones(L + 1)  # [1, σ]
        self._e = np.zeros(7)
        self._tau = np.zeros(7)
        self._nn = np.zeros(7)
        self.reset_weights()

    def reset_weights(self) -> None:
        rng = np.random.default_rng(self.seed)
        self.W[:] = 0.0
        self.V[:] = rng.uniform(-self.init_scale, self.init_scale, size=self.V.shape)

    def reset(self, q0: np.ndarray, q_d0: np.ndarray) -> None:
        self.vel.reset(q0)
        self.reset_weights()

    def step(self, t: float, q: np.ndarray, ref) -> np.ndarray:
        v = self.vel.update(q)
        qd_d, qdd_d = rates(ref)
        e = self._e
        np.subtract(ref.q, q, out=e)
        ed = qd_d - v
        r = ed + self.lam * e
        x = self.x
        x[0:7] = e
        x[7:14] = ed
        x[14:21] = ref.q
        x[21:28] = qd_d
        x[28:35] = qdd_d
        z = x @ self.V  # (L,)
        s = self.sig[1:]
        np.negative(z, out=s)
        np.clip(s, -60.0, 60.0, out=s)  # σ is 0 or 1 to double precision beyond; keeps exp finite
        np.exp(s, out=s)
        s += 1.0
        np.reciprocal(s, out=s)  # σ(z)
        nn = self.sig @ self.W  # (7,)
        tau = nn + self.kv * r
        # weight tuning (forward Euler), after τ is formed from the current weights
        ds = s * (1.0 - s)  # σ'(z), (L,)
        rn = math.sqrt(float(r @ r))
        a = self.sig.copy()
        a[1:] -= ds * z  # σ̄ − σ̄' V̂ᵀx
        back = ds * (self.W[1:] @ r)  # σ̄'ᵀ Ŵ r, (L,)
        kr = self.dt * self.kappa * rn
        self.W *= 1.0 - kr * self.f
        self.W += (self.dt * self.f) * np.outer(a, r)
        self.V *= 1.0 - kr * self.g
        self.V += (self.dt * self.g) * np.outer(x, back)
        self._nn = nn
        self._tau = tau
        return tau.copy()

    def telemetry(self) -> dict[str, list[float]]:
        return {"e": self._e.tolist(), "tau_d_hat": self._nn.tolist(), "tau": self._tau.tolist()}

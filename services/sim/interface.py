"""Robot interface profiles: how states leave the robot and commands reach its joints.

* ``ideal`` (default, the paper's 1 kHz): a state every physics step, each command applied
  in the very step it answers. The sim's ordinary lockstep loop (services/sim/loops.py)
  runs it; nothing here is involved.
* ``baxter-sdk``: the path Rethink documents for the Baxter SDK (Arm Control Overview,
  sdk.rethinkrobotics.com): joint states published and commands accepted at a
  configurable rate (100 Hz by default, "reliably" up to 800 Hz; here any divisor of the
  1 kHz physics rate up to 1 kHz), a command taking effect ≈1.6 ms (ROS) + 3 × 1 ms
  (listener → motor controller → joint board) after the state it answers, plus jitter,
  and the joints holding the newest command (zero-order hold) between commands while the
  firmware (PID, limiter, gravity compensation) keeps running at 1 kHz. Lockstep timing
  only: the delay is simulated time, so a trial stays deterministic for a seed.

The delay lumps the whole loop (state out, controller, command in) into the command's
path: with a controller that answers at once, a command answering the state of step k
takes effect at step k + ⌈(latency + u)/dt⌉, u ~ U(0, jitter), on the robot's 1 ms tick.
A command that arrives after a newer one is dropped (Baxter's listener keeps the newest)
and counted as ``superseded``.

The profile's numbers are priors (services/sim/priors.py, ``interface.*``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from of2 import vocab

INTERFACES = vocab.INTERFACE.values  # ("ideal", "baxter-sdk")
SDK_DEFAULT_RATE_HZ = 100.0  # Rethink SDK wiki: default of the SDK's joint publishers/subscribers
SDK_LATENCY_S = 0.0046  # ≈1.6 ms over ROS + 3 × 1 ms cycles inside the robot (documented, approximate)
SDK_JITTER_S = 0.001  # the listener is polled once per 1 ms asynchronously; ROS jitter unpublished


@dataclass(frozen=True)
class InterfaceProfile:
    """One robot interface, validated at construction.

    Attributes:
        name: ``"ideal"`` or ``"baxter-sdk"``.
        state_rate_hz: joint-state publication and command-acceptance rate (Hz); must divide
            the physics rate (1 kHz: 1000, 500, 250, 200, 125, 100, … Hz).
        latency_s: state → command-effective delay (s), ≥ 0.
        jitter_s: spread of that delay (s, uniform 0 … jitter), ≥ 0.
    """

    name: str = "ideal"
    state_rate_hz: float = 1000.0
    latency_s: float = 0.0
    jitter_s: float = 0.0

    def __post_init__(self) -> None:
        vocab.INTERFACE.check(self.name)
        vocab.STATE_RATE.check(self.state_rate_hz, "interface")
        for field, lo, hi in (("state_rate_hz", vocab.STATE_RATE.lo, vocab.STATE_RATE.hi), ("latency_s", 0.0, 0.1),
                              ("jitter_s", 0.0, 0.05)):
            v = getattr(self, field)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
                raise ValueError(f"interface {field} must be a number in [{lo:g}, {hi:g}], not {v!r}")
            object.__setattr__(self, field, float(v))
        if self.name == "ideal" and (self.state_rate_hz != 1000.0 or self.latency_s or self.jitter_s):
            raise ValueError("the ideal interface is 1 kHz with no delay; use interface baxter-sdk to change "
                             "the state rate, latency or jitter")

    @classmethod
    def named(cls, name: str, state_rate_hz: float | None = None, latency_s: float | None = None,
              jitter_s: float | None = None) -> "InterfaceProfile":
        """A profile by name with its documented defaults, any of them overridden."""
        if name == "baxter-sdk":
            return cls(name, SDK_DEFAULT_RATE_HZ if state_rate_hz is None else state_rate_hz,
                       SDK_LATENCY_S if latency_s is None else latency_s,
                       SDK_JITTER_S if jitter_s is None else jitter_s)
        return cls(name, 1000.0 if state_rate_hz is None else state_rate_hz, latency_s or 0.0, jitter_s or 0.0)

    @classmethod
    def from_dict(cls, d: dict | None) -> "InterfaceProfile":
        """From a control request's ``interface`` map (``{"name": …, …}``); None = ideal."""
        if d is None:
            return cls()
        if not isinstance(d, dict):
            raise ValueError(f"interface must be a map such as {{'name': 'baxter-sdk'}}, not {d!r}")
        unknown = set(d) - {"name", "state_rate_hz", "latency_s", "jitter_s"}
        if unknown:
            raise ValueError(f"unknown interface option(s): {', '.join(sorted(unknown))}")
        return cls.named(d.get("name", "ideal"), d.get("state_rate_hz"), d.get("latency_s"), d.get("jitter_s"))

    def to_dict(self) -> dict:
        return asdict(self)

    def period_steps(self, dt: float) -> int:
        """Physics steps per state (the rate must divide 1/dt)."""
        ratio = 1.0 / (self.state_rate_hz * dt)
        n = int(round(ratio))
        if n < 1 or abs(ratio - n) > 1e-9 * ratio:
            raise ValueError(f"interface state_rate_hz {self.state_rate_hz:g} does not divide the "
                             f"{1.0 / dt:g} Hz physics rate; use {1.0 / dt:g}/n Hz (e.g. 1000, 500, 250, 200, 100)")
        return n

    def control_dt(self, dt: float) -> float:
        """The controller's period (s) under this profile."""
        return self.period_steps(dt) * dt


class InterfaceLink:
    """The command path of one trial under a non-ideal profile: delays and holds commands.

    Args:
        profile: the interface.
        dt: physics timestep (s).
        seed: seed of the jitter generator.
    """

    def __init__(self, profile: InterfaceProfile, dt: float, seed: int):
        self.profile = profile
        self.dt = float(dt)
        self.period = profile.period_steps(dt)
        self._rng = np.random.default_rng([int(seed), 11])  # independent of the encoder-noise stream
        self._pending: list[tuple[int, int, int, dict]] = []  # (effective step, seq, state step, command)
        self.current: dict | None = None
        self.delays: list[int] = []  # steps from each command's state to its effect
        self.superseded = 0
        self.pre_command_steps = 0

    def delivers(self, k: int) -> bool:
        """True when step k publishes a state (and a command answering it is awaited)."""
        return k % self.period == 0

    def submit(self, cmd: dict, k: int) -> None:
        """A command answering the state of step k: schedule it ⌈(latency + u)/dt⌉ steps on."""
        p = self.profile
        delay = p.latency_s + (float(self._rng.uniform(0.0, p.jitter_s)) if p.jitter_s > 0.0 else 0.0)
        steps = int(math.ceil(delay / self.dt - 1e-9))
        self._pending.append((k + steps, int(cmd["seq"]), k, cmd))

    def due(self, k: int) -> dict | None:
        """The command in force at step k (newest arrived; None before the first)."""
        if self._pending:
            keep = []
            for item in self._pending:
                eff, seq, k_state, cmd = item
                if eff <= k:
                    if self.current is not None and seq <= self.current["seq"]:
                        self.superseded += 1
                        continue
                    self.current = cmd
                    self.delays.append(k - k_state)
                else:
                    keep.append(item)
            self._pending = keep
        return self.current

    def summary(self) -> dict:
        """What the recording's metadata gets: the profile and the measured delays."""
        d = np.asarray(self.delays, dtype=float) * self.dt * 1e3
        lat = ({"p50": float(np.percentile(d, 50)), "p99": float(np.percentile(d, 99)), "min": float(d.min()),
                "max": float(d.max()), "n": int(d.size)} if d.size else {"n": 0})
        hist: dict[str, int] = {}
        for s in self.delays:
            hist[str(s)] = hist.get(str(s), 0) + 1
        return {**self.profile.to_dict(), "period_steps": self.period, "control_dt": self.period * self.dt,
                "command_latency_ms": lat, "latency_steps_histogram": hist, "superseded": self.superseded,
                "pre_command_steps": self.pre_command_steps}

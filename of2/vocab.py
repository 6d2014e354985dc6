"""The project's vocabulary: every choice and numeric range, defined once.

A trial option that appears in several places (a CLI flag, a :class:`TrialSpec` field,
a service's check of its control request) is declared here as a :class:`Choice` or a
:class:`Range`, and each place derives what it needs from that one declaration: the CLI
its typer enum, bounds and help text (:mod:`of2tools.commands.options`), ``TrialSpec`` and the
services their checks (:meth:`Choice.check`, :meth:`Range.check`). So a bound cannot
drift between the command line and the service that enforces it.

Units are in each range's ``unit``; ``help`` is the text users see in ``--help``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from functools import cached_property
from typing import Any

from . import robot


@dataclass(frozen=True)
class Choice:
    """A closed set of string values.

    Attributes:
        name: the field name (TrialSpec field, control-request parameter).
        values: the allowed values, the first being no more special than the rest.
        default: one of ``values``.
        help: one line for ``--help`` (the values are appended by the CLI).
    """

    name: str
    values: tuple[str, ...]
    default: str
    help: str

    def __post_init__(self) -> None:
        if self.default not in self.values:
            raise ValueError(f"{self.name}: default {self.default!r} is not one of {self.values}")

    def check(self, value: Any, owner: str = "") -> str:
        """``value`` if it is one of the choices, else a ValueError naming the field."""
        if not isinstance(value, str) or value not in self.values:
            where = f"{owner}." if owner else ""
            raise ValueError(f"{where}{self.name} must be one of {', '.join(self.values)}, not {value!r}")
        return value

    @cached_property
    def enum(self) -> type[Enum]:
        """A ``str`` Enum of the values (what typer shows as ``[a|b]``)."""
        return Enum(self.name.title().replace("_", ""), {v.replace("-", "_"): v for v in self.values}, type=str)


@dataclass(frozen=True)
class Range:
    """A closed interval of numbers.

    Attributes:
        name: the field name.
        lo, hi: inclusive bounds, in ``unit``.
        default: the default value, inside [lo, hi].
        unit: the unit, for messages ("" when dimensionless).
        help: one line for ``--help``.
        integer: only integers are allowed.
    """

    name: str
    lo: float
    hi: float
    default: float
    unit: str
    help: str
    integer: bool = False

    def __post_init__(self) -> None:
        if not (self.lo <= self.default <= self.hi):
            raise ValueError(f"{self.name}: default {self.default} is outside [{self.lo}, {self.hi}]")

    def check(self, value: Any, owner: str = "") -> float:
        """``value`` as a float (int when ``integer``) if it is a finite number in range."""
        where = f"{owner}." if owner else ""
        ok_type = isinstance(value, int) if self.integer else isinstance(value, (int, float))
        if isinstance(value, bool) or not ok_type or not math.isfinite(value) or not self.lo <= value <= self.hi:
            unit = f" {self.unit}" if self.unit else ""
            kind = "an integer" if self.integer else "a number"
            raise ValueError(f"{where}{self.name} = {value!r} must be {kind} in [{self.lo:g}, {self.hi:g}]{unit}")
        return int(value) if self.integer else float(value)


# --- choices -------------------------------------------------------------------
CONTROLLER = Choice("controller", ("of2", "pid"), "of2",  # the paper's two; plug-ins add more (of2.controllers)
                    "of2: the paper's law in torque mode; pid: the factory position controller.")
ACTUATOR = Choice("actuator", ("sea", "rigid"), "sea",
                  "sea: series-elastic actuators (default); rigid: ideal torque sources.")
PID_MODE = Choice("pid_mode", ("position", "raw"), "position",
                  "PID: position mode (1, Baxter's speed-ratio limiter) or raw position mode (4, no limiter).")
TIMING = Choice("timing", ("lockstep", "realtime"), "lockstep",
                "lockstep (deterministic, fast) or realtime (1 kHz wall clock).")
SPAWN = Choice("spawn", ("auto", "always", "never"), "auto",
               "auto: use running services if found, else start our own; always; never.")
VELOCITY_GUARD = Choice("velocity_guard", ("monitor", "damp"), "monitor",
                        "What the sim does past a joint's velocity limit: monitor (count it) or damp.")

# Issue 11: the robot interface and the firmware's realism switches (services/sim/interface.py,
# services/sim/firmware.py FirmwareOptions). Defaults are the earlier twin's.
INTERFACE = Choice("interface", ("ideal", "baxter-sdk"), "ideal",
                   "Robot interface: ideal (1 kHz, no delay, the paper's loop) or baxter-sdk (the documented SDK "
                   "path: states and commands at --state-rate, ≈4.6 ms latency plus jitter, zero-order hold).")
PID_VELOCITY = Choice("pid_velocity", ("true", "encoder"), "true",
                      "Velocity in the PID's derivative: true (the simulator's) or encoder (a low-passed finite "
                      "difference of the encoder positions, as a joint board has).")
VELOCITY_LIMITS = Choice("velocity_limits", ("urdf", "paper"), "urdf",
                         "Joint velocity limits of the speed-ratio limiter and the velocity watch: urdf (e1 1.5 "
                         "rad/s) or paper (e1 2 rad/s).")

# --- ranges --------------------------------------------------------------------
OMEGA = Range("omega", 1e-3, 10.0, 1.0, "rad/s",
              "ω (rad/s) of q_d,e1 = 0.872 + (π/6) sin(ωt); the paper uses 1 and 2.")
PAYLOAD = Range("payload_kg", 0.0, 10.0, 0.0, "kg", "Payload at the hand (kg), outside the robot's gravity model.")
DURATION = Range("duration", 1e-2, 3600.0, 20.0, "s", "Trial length in simulated seconds.")
SPEED_RATIO = Range("speed_ratio", 0.0, 1.0, robot.DEFAULT_SPEED_RATIO, "",
                    "PID position mode: Baxter's joint speed ratio (proportion of maximum velocity).")
ENCODER_NOISE = Range("encoder_noise_std", 0.0, 0.1, 0.0, "rad", "Encoder noise σ (rad); 0 = off.")
COMMAND_TIMEOUT = Range("command_timeout", 1e-3, 60.0, robot.DEFAULT_COMMAND_TIMEOUT, "s",
                        "Realtime timing: seconds without a command before the robot's watchdog holds the arm "
                        "(Baxter: 0.2).")
HEALTH_LIMIT = Range("health_limit", 0.5, 3600.0, 10.0, "s",
                     "Lockstep timing: the sim waits for each command as long as the controller is alive and answers "
                     "its health probes (status within 1 s); silent this many wall seconds (or its process gone) "
                     "fails the trial, the arm held. Never changes a result.")
SEED = Range("seed", 0, 2**63 - 1, 0, "", "Seed for encoder noise.", integer=True)
STATE_RATE = Range("state_rate_hz", 1.0, 1000.0, 100.0, "Hz",
                   "baxter-sdk interface: joint-state and command rate (Hz; a divisor of 1000; Baxter's SDK "
                   "default 100, reliable up to ~800). The controller runs at this rate.")
VELOCITY_FILTER = Range("velocity_filter_hz", 0.1, 1000.0, 50.0, "Hz",
                        "--pid-velocity encoder: cut-off of the first-order low-pass on the encoder difference.")
WRIST_STIFFNESS = Range("wrist_stiffness", 10.0, 5000.0, 250.0, "N·m/rad",
                        "SEA spring stiffness of the wrists w0–w2 (a prior, unpublished; nominal 250).")

#: Every TrialSpec field declared here, by name.
# The controller is not a closed choice: any registered plug-in (of2.controllers) is valid, so
# TrialSpec and the controller service check it against the registry; CONTROLLER names the paper's two.
TRIAL_CHOICES = {c.name: c for c in (ACTUATOR, PID_MODE, TIMING, INTERFACE, PID_VELOCITY, VELOCITY_LIMITS,
                                          VELOCITY_GUARD)}
TRIAL_RANGES = {r.name: r for r in (OMEGA, PAYLOAD, DURATION, SPEED_RATIO, ENCODER_NOISE, COMMAND_TIMEOUT, HEALTH_LIMIT,
                                    SEED, STATE_RATE, VELOCITY_FILTER, WRIST_STIFFNESS)}

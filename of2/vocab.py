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
import dataclasses
from dataclasses import dataclass
from enum import Enum
from functools import cached_property
from typing import Any, Callable

from . import robot


@dataclass(frozen=True)
class Choice:
    """A closed set of string values.

    Attributes:
        name: the field name (TrialSpec field, control-request parameter).
        values: the allowed values, the first being no more special than the rest.
        default: one of ``values``.
        help: one line for ``--help`` (the values are appended by the CLI).
        option: the command-line option, when it is not :func:`option_name`'s default.
    """

    name: str
    values: tuple[str, ...]
    default: str
    help: str
    option: str = ""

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
        option: the command-line option, when it is not :func:`option_name`'s default.
    """

    name: str
    lo: float
    hi: float
    default: float
    unit: str
    help: str
    integer: bool = False
    option: str = ""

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



@dataclass(frozen=True)
class Flag:
    """An on/off switch.

    Attributes:
        name: the field name.
        default: True or False.
        help: one line for ``--help``.
        option: the command-line option, when it is not :func:`option_name`'s default.
    """

    name: str
    default: bool
    help: str
    option: str = ""

    def check(self, value: Any, owner: str = "") -> bool:
        """``value`` if it is True or False, else a ValueError naming the field."""
        if not isinstance(value, bool):
            where = f"{owner}." if owner else ""
            raise ValueError(f"{where}{self.name} must be true or false, not {value!r}")
        return value


Term = Choice | Range | Flag


def switch(term: Term, *, trial_option: bool = True) -> Any:
    """A dataclass field declared by its vocabulary term: the term's default, and the term
    in the field's metadata (``"vocab"``), where :func:`check_fields`, the CLI, TrialSpec
    and the sweeps find its range, choices, default and help. The one declaration of a sim
    switch is its option dataclass's field (docs/architecture.md, "Adding a sim switch").

    ``trial_option=False`` keeps a sim switch off :func:`trial_terms`: a trial then sets it
    through its ``effects`` map only, with no TrialSpec field and no ``of2 trial`` option."""
    return dataclasses.field(default=term.default, metadata={"vocab": term, "trial_option": trial_option})


def terms(cls: type) -> dict[str, Term]:
    """Field name → vocabulary term of every field of dataclass ``cls`` declared by :func:`switch`."""
    return {f.name: f.metadata["vocab"] for f in dataclasses.fields(cls) if "vocab" in f.metadata}


def trial_terms(*classes: type) -> dict[str, Term]:
    """Field name → term of every :func:`switch` field of the dataclasses ``classes`` (in their
    order) that a trial carries as a field of its own (``trial_option``, the default)."""
    return {f.name: f.metadata["vocab"] for cls in classes for f in dataclasses.fields(cls)
            if "vocab" in f.metadata and f.metadata["trial_option"]}


def value_type(term: Term) -> type:
    """The Python type of a term's values: bool, str, int or float."""
    if isinstance(term, Flag):
        return bool
    if isinstance(term, Choice):
        return str
    return int if term.integer else float


def option_name(term: Term) -> str:
    """The term's command-line option: its ``option``, else ``--`` and the name with dashes."""
    return term.option or "--" + term.name.replace("_", "-")


def with_switches(*sources: type, after: str) -> Callable[[type], type]:
    """Class decorator, applied under ``@dataclass``: the class gets one field per
    :func:`trial_terms` switch of the dataclasses ``sources`` (same name, the type of
    :func:`value_type`, declared by :func:`switch` on the same term), placed in their order
    right after its own field ``after``, and a line per switch at the end of its docstring.

    This is how TrialSpec carries the sim's switches without writing them a second time:
    a switch added to the sim's option dataclass is a field of the spec as well."""
    added = trial_terms(*sources)

    def add(cls: type) -> type:
        own = dict(cls.__dict__.get("__annotations__", {}))
        if after not in own:
            raise TypeError(f"{cls.__name__} has no field {after!r} to put the switches after")
        clash = set(added) & set(own)
        if clash:
            raise TypeError(f"{cls.__name__} declares {', '.join(sorted(clash))} itself and by with_switches")
        annotations: dict[str, Any] = {}
        for name, annotation in own.items():
            annotations[name] = annotation
            if name == after:
                for switch_name, term in added.items():
                    annotations[switch_name] = value_type(term).__name__  # as `from __future__ import annotations` writes them
                    setattr(cls, switch_name, switch(term))
        cls.__annotations__ = annotations
        where = ", ".join(src.__name__ for src in sources)
        listed = "".join(f"    * ``{name}``: {term.help}\n" for name, term in added.items())
        cls.__doc__ = f"{(cls.__doc__ or '').rstrip()}\n\n    Switches of the sim ({where}; :func:`of2.vocab.with_switches`):\n\n{listed}"
        return cls

    return add


def check_fields(obj: Any, owner: str | None = None, *, normalise: bool = True) -> None:
    """Check every :func:`switch` field of the frozen dataclass instance ``obj`` against its
    term (ValueError naming ``owner.field``; ``owner`` defaults to the class name) and, with
    ``normalise``, store the checked value (a Range's int as a float)."""
    who = type(obj).__name__ if owner is None else owner
    for name, term in terms(type(obj)).items():
        value = term.check(getattr(obj, name), who)
        if normalise:
            object.__setattr__(obj, name, value)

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

# The robot interface and the firmware's realism switches (services/sim/interface.py,
# services/sim/firmware.py FirmwareOptions). The defaults are the nominal twin's.
INTERFACE = Choice("interface", ("ideal", "baxter-sdk"), "ideal",
                   "Robot interface: ideal (1 kHz, no delay, the paper's loop) or baxter-sdk (the documented SDK "
                   "path: states and commands at --state-rate, ≈4.6 ms latency plus jitter, zero-order hold).")
PID_VELOCITY = Choice("pid_velocity", ("true", "encoder"), "true",
                      "Velocity in the PID's derivative: true (the simulator's) or encoder (a low-passed finite "
                      "difference of the encoder positions, as a joint board has).")
VELOCITY_LIMITS = Choice("velocity_limits", ("urdf", "paper"), "urdf",
                         "Joint velocity limits of the speed-ratio limiter and the velocity watch: urdf (e1 1.5 "
                         "rad/s) or paper (e1 2 rad/s).")

# --- switches ------------------------------------------------------------------
LIMITER_FEEDFORWARD = Flag("limiter_feedforward", True,
                           "PID position mode: the speed-ratio limiter's setpoint rate feeds the derivative "
                           "(default), or the derivative acts on the measured velocity only.")
GRAVITY_PAYLOAD = Flag("gravity_payload", False,
                       "Put the payload into the robot's own gravity model (Baxter's URDF configuration allows "
                       "it); default: outside it, as in the paper.")
S1_SPRING = Flag("s1_spring", False,
                 "Add Baxter's S1 gravity-assist spring (and the robot's spring model) to the twin.")
TORQUE_SPEED_LIMIT = Flag("torque_speed_limit", False,
                          "Limit each joint's torque by the motor's torque-speed line (services/sim/effects.py).")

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
                        "--pid-velocity encoder: cut-off of the first-order low-pass on the encoder difference.",
                        option="--velocity-filter")
S1_SPRING_SHARE = Range("s1_spring_share", 0.0, 1.0, 0.5, "",
                        "--s1-spring: fraction of s1's gravity torque the spring carries.")
S1_SPRING_MODEL_ERROR = Range("s1_spring_model_error", -0.5, 0.5, 0.0, "",
                              "--s1-spring: relative error of the robot's model of the spring.")
WRIST_STIFFNESS = Range("wrist_stiffness", 10.0, 5000.0, 250.0, "N·m/rad",
                        "SEA spring stiffness of the wrists w0–w2 (a prior, unpublished; nominal 250).")

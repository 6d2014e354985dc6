"""The controller plug-in contract: what a control law implements, and how one is found.

A controller is a class published under the Python entry-point group
:data:`ENTRY_POINT_GROUP` (``of2.controllers``); the entry point's name is the name users
type (``of2 trial tracking --controller NAME``). The project's own controllers are
registered the same way, in its ``pyproject.toml``, so built-in and installed plug-ins
are found by one mechanism. A plug-in package depends on this module only.

What a controller class declares (class attributes):

* ``SUMMARY`` (str): one line for ``of2 controllers``.
* ``READS_VELOCITY`` (bool): the law uses a joint-velocity signal. The controller service
  never hands a law the velocity in the JointState (observer-free is the default), so a
  law that needs velocity estimates it from the encoder positions it is given
  (:class:`VelocityEstimator`); this flag says that it does.
* ``NEEDS_MODEL`` (bool): the law needs the nominal dynamics model. It then receives the
  nominal MJCF text (rigid actuators, no payload: what the robot's maker knows) as
  :attr:`ControllerContext.model_mjcf`; it never imports the simulator.
* ``COMMANDS`` (str): ``"torque"`` or ``"position"``, what :meth:`Controller.step` returns.
* ``PARAMS`` (tuple of :class:`Param`): its parameters (gains), with defaults, units and
  bounds; :func:`validate_params` checks a mapping against them (and calls the optional
  classmethod ``check_params(params)`` for rules that tie parameters together).
* ``READS`` (str, optional): what it reads, in words, for ``of2 controllers``.

and implements the :class:`Controller` protocol: ``__init__(params, context)``,
``mode`` (the JointCommand mode it sends: :data:`TORQUE_MODE`, :data:`POSITION_MODE` or
:data:`RAW_POSITION_MODE`), ``reset(q0, q_d0)`` at trial start, ``step(t, q, ref)`` once
per joint state, and ``telemetry()``.

The contract has no Zenoh and no MuJoCo import; a law is a pure function of arrays.
Joint order [s0, s1, e0, e1, w0, w1, w2]; rad, rad/s, rad/s², N·m, s.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import import_module, metadata
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .errors import OF2Error
from .robot import N_JOINTS
from .vocab import CONTROLLER
from .wire import MODE_NAMES, POSITION_MODE, RAW_POSITION_MODE, TORQUE_MODE

__all__ = [
    "ENTRY_POINT_GROUP", "TORQUE_MODE", "POSITION_MODE", "RAW_POSITION_MODE",
    "ControllerError", "UnknownController", "Reference", "ControllerContext", "Controller", "Param",
    "ControllerInfo", "VelocityEstimator", "validate_params", "names", "load", "describe", "available",
    "check_controller_class",
]

ENTRY_POINT_GROUP = "of2.controllers"
# Registered laws that are experiments, not tracking controllers (the system-identification
# excitation of `of2 identify`): `of2 paper --controllers all` leaves them out.
EXPERIMENTS = ("excite",)
_LOADED_AS: dict[type, str] = {}  # class → the name it was loaded under, for messages
COMMAND_KINDS = ("torque", "position")


class ControllerError(OF2Error, ValueError):
    """A controller cannot be found, loaded, configured, or broke the contract."""


class UnknownController(ControllerError):
    """No controller of that name is registered."""


class Reference(Protocol):
    """The desired motion at one instant: ``q`` (7,) rad; ``qd`` (7,) rad/s and ``qdd`` (7,)
    rad/s² where the trajectory provides them, else None. (The controller service passes
    its trajectory's sample, which has all three.)"""

    q: np.ndarray
    qd: np.ndarray | None
    qdd: np.ndarray | None


@dataclass(frozen=True)
class ControllerContext:
    """What the service tells a controller besides its parameters.

    Attributes:
        dt: control period (s); one :meth:`Controller.step` per ``dt`` (1 kHz: 0.001).
        model_mjcf: the nominal dynamics model as MJCF text, for a class with
            ``NEEDS_MODEL = True``; None otherwise.
    """

    dt: float = 0.001
    model_mjcf: str | None = None

    def __post_init__(self) -> None:
        if isinstance(self.dt, bool) or not isinstance(self.dt, (int, float)) or not math.isfinite(self.dt) \
                or not 0.0 < self.dt <= 0.1:
            raise ControllerError(f"ControllerContext.dt must be a period in (0, 0.1] s, got {self.dt!r}")
        if self.model_mjcf is not None and not isinstance(self.model_mjcf, str):
            raise ControllerError("ControllerContext.model_mjcf must be MJCF text or None")


@runtime_checkable
class Controller(Protocol):
    """One control law, configured for one trial.

    ``__init__(params, context)`` receives the output of :func:`validate_params` for the
    class's ``PARAMS`` and a :class:`ControllerContext`.
    """

    mode: int  # JointCommand mode of every command: TORQUE_MODE, POSITION_MODE or RAW_POSITION_MODE

    def reset(self, q0: np.ndarray, q_d0: np.ndarray) -> None:
        """Start a trial: forget all state. ``q0`` the first measured positions (7,) rad,
        ``q_d0`` the desired positions at that instant (7,) rad. The first :meth:`step`
        follows at the same instant."""

    def step(self, t: float, q: np.ndarray, ref: Reference) -> np.ndarray:
        """One control period: ``t`` (s since the trial started), measured positions ``q``
        (7,) rad (encoder readings; never velocities), the reference at ``t``.

        Returns a fresh (7,) float64 array: joint torques (N·m) in torque mode, joint
        angle setpoints (rad) in a position mode. The service clips torques to the effort
        limits and positions to the joint limits, and withholds a non-finite command."""

    def telemetry(self) -> Mapping[str, list[float]]:
        """Signals of the last step for the telemetry message, as lists of 7 floats, under
        the names of ``schemas/ControllerTelemetry.json`` (``e``, ``e_f``, ``r_f``, ``p``,
        ``tau_d_hat``, ``sgn``, ``tau``); any subset, possibly empty (``e`` is then q_d − q)."""


@dataclass(frozen=True)
class Param:
    """One controller parameter.

    Attributes:
        name: key in the gains mapping.
        default: a float, an int, a string, or a tuple of 7 floats (per joint).
        unit: for ``of2 controllers`` and the docs.
        doc: one line.
        lo, hi: inclusive bounds of every value (numbers only).
        choices: allowed strings (string parameters only).
        per_joint: the value is 7 numbers (a single number is accepted and repeated).
        integer: the value is a whole number.
    """

    name: str
    default: Any
    unit: str = ""
    doc: str = ""
    lo: float = -math.inf
    hi: float = math.inf
    choices: tuple[str, ...] = ()
    per_joint: bool = False
    integer: bool = False

    def check(self, value: Any, where: str) -> Any:
        """The validated, JSON-able value (float, int, str or list of 7 floats)."""
        label = f"{where}: {self.name}"
        if self.choices:
            if not isinstance(value, str) or value not in self.choices:
                raise ControllerError(f"{label} must be one of {', '.join(self.choices)}, not {value!r}")
            return value
        if self.per_joint:
            vals = [value] * N_JOINTS if _is_number(value) else value
            if isinstance(vals, (str, bytes, Mapping)) or not hasattr(vals, "__len__") or len(vals) != N_JOINTS:
                raise ControllerError(f"{label} must be one number or {N_JOINTS} numbers (one per joint "
                                      f"s0…w2), not {value!r}")
            return [self._number(v, label) for v in vals]
        return self._number(value, label)

    def _number(self, v: Any, label: str) -> float | int:
        if not _is_number(v):
            raise ControllerError(f"{label} must be a number, not {v!r}")
        x = float(v)
        if not math.isfinite(x) or not self.lo <= x <= self.hi:
            raise ControllerError(f"{label} = {v!r} must be a finite number in [{self.lo:g}, {self.hi:g}]"
                                  + (f" {self.unit}" if self.unit else ""))
        if self.integer:
            if x != int(x):
                raise ControllerError(f"{label} must be a whole number, not {v!r}")
            return int(x)
        return x

    def as_dict(self) -> dict:
        d = {"name": self.name, "default": list(self.default) if isinstance(self.default, tuple) else self.default,
             "unit": self.unit, "doc": self.doc}
        if self.choices:
            d["choices"] = list(self.choices)
        else:
            d.update({"lo": None if math.isinf(self.lo) else self.lo, "hi": None if math.isinf(self.hi) else self.hi})
        return d


def _is_number(v: Any) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float, np.integer, np.floating))


def validate_params(cls: type, params: Mapping[str, Any] | None, where: str | None = None) -> dict[str, Any]:
    """Check ``params`` against ``cls.PARAMS``; return every parameter, defaults filled in.

    Raises:
        ControllerError: ``params`` is not a mapping, names an unknown parameter, or a
            value is of the wrong kind or out of bounds. The message names the controller
            and the parameter.
    """
    where = where or f"controller {_LOADED_AS.get(cls, cls.__name__)!r}"
    params = {} if params is None else params
    if not isinstance(params, Mapping):
        raise ControllerError(f"{where}: gains must be a map of parameter → value, not {type(params).__name__}")
    spec = {p.name: p for p in cls.PARAMS}
    unknown = sorted(set(params) - set(spec))
    if unknown:
        raise ControllerError(f"{where}: unknown parameter(s) {', '.join(map(str, unknown))}; "
                              f"known: {', '.join(spec) or 'none'}")
    out = {}
    for name, p in spec.items():
        out[name] = p.check(params[name] if name in params else p.default, where)
    extra = getattr(cls, "check_params", None)  # optional: rules that tie parameters together
    if extra is not None:
        try:
            extra(out)
        except ControllerError:
            raise
        except ValueError as exc:
            raise ControllerError(f"{where}: {exc}") from None
    return out


class VelocityEstimator:
    """Joint velocity from encoder positions: backward difference, first-order low-pass.

    v_k = a v_{k−1} + (1 − a)(q_k − q_{k−1}) / dt, a = exp(−2π f_c dt); v_0 = 0.
    This is the "dirty derivative" of industrial servo drives: an observer-free law has no
    better velocity, and a baseline that reads velocity must pay for it the same way.

    Args:
        dt: sample period (s).
        cutoff_hz: low-pass corner f_c (Hz), > 0.
    """

    __slots__ = ("a", "b", "q_prev", "v", "_dq", "_started")

    def __init__(self, dt: float, cutoff_hz: float) -> None:
        if not (math.isfinite(cutoff_hz) and cutoff_hz > 0.0 and math.isfinite(dt) and dt > 0.0):
            raise ControllerError(f"velocity filter needs dt > 0 and cutoff > 0 Hz, got {dt!r}, {cutoff_hz!r}")
        self.a = math.exp(-2.0 * math.pi * cutoff_hz * dt)
        self.b = (1.0 - self.a) / dt
        self.q_prev = np.zeros(N_JOINTS)
        self.v = np.zeros(N_JOINTS)
        self._dq = np.zeros(N_JOINTS)
        self._started = False

    def reset(self, q0: np.ndarray) -> None:
        self.q_prev[:] = q0
        self.v[:] = 0.0
        self._started = True

    def update(self, q: np.ndarray) -> np.ndarray:
        """Take the positions of this sample (7,) rad; return the estimate (7,) rad/s (a view)."""
        if not self._started:
            self.reset(q)
            return self.v
        np.subtract(q, self.q_prev, out=self._dq)
        self._dq *= self.b
        self.v *= self.a
        self.v += self._dq
        self.q_prev[:] = q
        return self.v


# --------------------------------------------------------------------------- registry


@dataclass(frozen=True)
class ControllerInfo:
    """What ``of2 controllers`` shows of one controller."""

    name: str
    target: str
    summary: str
    reads_velocity: bool
    needs_model: bool
    commands: str
    params: tuple[Param, ...]
    distribution: str
    error: str = ""

    def as_dict(self) -> dict:
        return {"name": self.name, "target": self.target, "summary": self.summary,
                "reads": "positions and estimated velocity" if self.reads_velocity else "positions only",
                "reads_velocity": self.reads_velocity, "needs_model": self.needs_model, "commands": self.commands,
                "params": [p.as_dict() for p in self.params], "distribution": self.distribution,
                **({"error": self.error} if self.error else {})}


def _entry_points() -> dict[str, tuple[str, str]]:
    """name → (target "module:attr", distribution) from the installed metadata, in its order."""
    found: dict[str, tuple[str, str]] = {}
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        dist = getattr(getattr(ep, "dist", None), "name", None) or "?"
        found.setdefault(ep.name, (ep.value, dist))
    return found


def names() -> list[str]:
    """Every registered controller name: the paper's two (:data:`of2.vocab.CONTROLLER`) first,
    then every other plug-in's, sorted, and the experiments (:data:`EXPERIMENTS`) last."""
    eps = _entry_points()
    paper = [n for n in CONTROLLER.values if n in eps]
    rest = sorted(n for n in eps if n not in paper)
    return paper + [n for n in rest if n not in EXPERIMENTS] + [n for n in rest if n in EXPERIMENTS]


def load(name: str) -> type:
    """The controller class registered as ``name``, checked against the contract.

    Raises:
        UnknownController: nothing is registered under ``name``.
        ControllerError: the entry point does not import or its class breaks the contract.
    """
    eps = _entry_points()
    if not isinstance(name, str) or name not in eps:
        raise UnknownController(f"no controller named {name!r}; registered: {', '.join(names())}. "
                                f"A plug-in registers under the entry-point group {ENTRY_POINT_GROUP!r} "
                                "(see docs/controllers.md); `of2 controllers` lists them.")
    target, _dist = eps[name]
    cls = _import(name, target)
    check_controller_class(cls, name)
    _LOADED_AS.setdefault(cls, name)
    return cls


def _import(name: str, target: str) -> Any:
    module, _, attr = target.partition(":")
    try:
        obj = import_module(module)
        for part in attr.split(".") if attr else ():
            obj = getattr(obj, part)
    except Exception as exc:  # a broken plug-in must say so, not crash the caller with its own error
        raise ControllerError(f"controller {name!r}: cannot load {target!r}: {type(exc).__name__}: {exc}") from exc
    return obj


def check_controller_class(cls: Any, name: str = "?") -> None:
    """Raise :class:`ControllerError` unless ``cls`` declares and implements the contract."""
    where = f"controller {name!r} ({getattr(cls, '__module__', '?')}.{getattr(cls, '__qualname__', cls)!s})"
    if not isinstance(cls, type):
        raise ControllerError(f"{where}: the entry point must name a class")
    problems = []
    if not isinstance(getattr(cls, "SUMMARY", None), str):
        problems.append("SUMMARY (str)")
    for flag in ("READS_VELOCITY", "NEEDS_MODEL"):
        if not isinstance(getattr(cls, flag, None), bool):
            problems.append(f"{flag} (bool)")
    if getattr(cls, "COMMANDS", None) not in COMMAND_KINDS:
        problems.append(f"COMMANDS (one of {COMMAND_KINDS})")
    params = getattr(cls, "PARAMS", None)
    if not isinstance(params, tuple) or not all(isinstance(p, Param) for p in params):
        problems.append("PARAMS (tuple of of2.controllers.Param)")
    for meth in ("reset", "step", "telemetry"):
        if not callable(getattr(cls, meth, None)):
            problems.append(f"method {meth}()")
    if problems:
        raise ControllerError(f"{where} does not declare: {', '.join(problems)} (see docs/controllers.md)")


def check_mode(ctrl: Any, name: str) -> int:
    """The instance's ``mode``, checked against its class's ``COMMANDS``."""
    mode = getattr(ctrl, "mode", None)
    kind = type(ctrl).COMMANDS
    ok = mode == TORQUE_MODE if kind == "torque" else mode in (POSITION_MODE, RAW_POSITION_MODE)
    if not ok:
        raise ControllerError(f"controller {name!r}: mode {mode!r} does not fit COMMANDS = {kind!r} "
                              f"(modes: {MODE_NAMES})")
    return int(mode)


def describe(name: str) -> ControllerInfo:
    """:class:`ControllerInfo` of ``name``; a plug-in that does not load is described by its error."""
    eps = _entry_points()
    if name not in eps:
        raise UnknownController(f"no controller named {name!r}; registered: {', '.join(names())}")
    target, dist = eps[name]
    try:
        cls = load(name)
    except ControllerError as exc:
        return ControllerInfo(name, target, "", False, False, "?", (), dist, error=str(exc))
    return ControllerInfo(name, target, cls.SUMMARY, cls.READS_VELOCITY, cls.NEEDS_MODEL, cls.COMMANDS,
                          cls.PARAMS, dist)


def available() -> list[ControllerInfo]:
    """:func:`describe` of every registered controller."""
    return [describe(n) for n in names()]

"""Named trial parameters for sweeps and calibration, and the pluggable priors table.

A parameter name is one of:

* a :class:`~of2tools.run.trial.TrialSpec` field: ``omega``, ``payload_kg``, ``speed_ratio``,
  ``encoder_noise_std``, ``controller``, ``seed``, …, and every sim switch a trial carries
  (``pid_velocity``, ``velocity_filter_hz``, ``s1_spring``, …: of2tools/run/trial.py SIM_SWITCHES);
* a scalar :class:`~services.sim.physics.SimConfig` field the services' reset does not
  take: ``encoder_resolution``, ``gravity_comp``, ``rigid_armature``;
* a series-elastic actuator field with a joint selection, ``sea.<field>[<joints>]``:
  ``<field>`` one of :class:`~services.sim.actuator.SeaParams` (``spring_stiffness``,
  ``motor_inertia``, ``torque_kp``, …), ``<joints>`` a comma list of joint names
  (``s0,s1``) or a group (``big`` = s0–e1, ``wrist`` = w0–w2, ``all``). The value
  replaces the nominal of those joints; the others keep theirs;
* a physical effect of :class:`~services.sim.effects.EffectParams` (the sim's realism switches):
  ``effects.<field>[<joints>]`` for a per-joint field (``sea_hysteresis``,
  ``sea_hysteresis_stiffness``, ``coulomb``, ``stiction``, ``link_damping``; joints as for
  ``sea``) or ``effects.<field>`` for a scalar one (``s1_spring_share``,
  ``no_load_speed_ratio``, …). These go into the TrialSpec's ``effects`` map, so the
  services run them too. An on/off effect (``torque_speed_limit``) is not an ``effects.``
  parameter: put ``effects = {torque_speed_limit = true}`` in the base;
* the robot interface's ``interface.state_rate_hz``, ``interface.latency_s``,
  ``interface.jitter_s`` (TrialSpec ``state_rate_hz``, ``interface_latency_s``,
  ``interface_jitter_s``; they need ``interface = "baxter-sdk"`` in the base).

:func:`apply` turns {name: value} into a TrialSpec and the ``sim_overrides`` of
:func:`of2tools.run.inprocess.run_inprocess`.

The priors (every unpublished model parameter: nominal, plausible range, reason) belong to
the sim (``services/sim/priors.py``). :func:`prior_range` looks a name up there, so a sweep
or a plan may say ``prior = true`` instead of typing a range.
"""

from __future__ import annotations

import tomllib

import dataclasses
import math
import re
from pathlib import Path
from dataclasses import dataclass
from typing import Any

from of2.robot import JOINTS, N_JOINTS
from services.sim import priors as sim_priors
from services.sim.actuator import SeaParams
from services.sim.effects import EffectParams

from of2tools.run import robot_params
from of2tools.run.trial import TrialSpec

GROUPS = {"big": tuple(range(4)), "wrist": (4, 5, 6), "all": tuple(range(N_JOINTS))}
SPEC_FIELDS = tuple(f.name for f in dataclasses.fields(TrialSpec))
SIM_SCALARS = ("encoder_resolution", "gravity_comp", "rigid_armature")
SEA_FIELDS = tuple(f.name for f in dataclasses.fields(SeaParams))
_SEA_RE = re.compile(r"^sea\.(\w+)\[([\w,]+)\]$")
_EFFECTS_RE = re.compile(r"^effects\.(\w+)(?:\[([\w,]+)\])?$")
_EFFECT_DEFAULTS = EffectParams()
# the on/off effects (torque_speed_limit) go in the base's effects map; s1_spring is a TrialSpec field
EFFECT_FIELDS = tuple(f.name for f in dataclasses.fields(EffectParams)
                      if not isinstance(getattr(_EFFECT_DEFAULTS, f.name), bool))
EFFECT_JOINT_FIELDS = tuple(n for n in EFFECT_FIELDS if isinstance(getattr(_EFFECT_DEFAULTS, n), tuple))
# interface.<field> → the TrialSpec field that carries it
INTERFACE_FIELDS = {"interface.state_rate_hz": "state_rate_hz", "interface.latency_s": "interface_latency_s",
                    "interface.jitter_s": "interface_jitter_s"}
# the priors table's names of the effects' fields (services/sim/priors.py)
_EFFECT_PRIOR = {"sea_hysteresis": "sea.hysteresis", "sea_hysteresis_stiffness": "sea.hysteresis_stiffness"}


@dataclass(frozen=True)
class Target:
    """Where a named parameter goes: ``kind`` ``spec``, ``sim`` or ``sea``; ``field``;
    ``joints`` (indices, for ``sea``)."""

    name: str
    kind: str
    field: str
    joints: tuple[int, ...] = ()


def resolve(name: str) -> Target:
    """The :class:`Target` of a parameter name.

    Raises:
        ValueError: a name that is none of the forms in the module docstring.
    """
    if not isinstance(name, str):
        raise ValueError(f"a parameter name must be text, not {name!r}")
    if name in SPEC_FIELDS:
        return Target(name, "spec", name)
    if name in SIM_SCALARS:
        return Target(name, "sim", name)
    if name in INTERFACE_FIELDS:
        return Target(name, "spec", INTERFACE_FIELDS[name])
    m = _SEA_RE.match(name)
    if m:
        fld, sel = m.groups()
        if fld not in SEA_FIELDS:
            raise ValueError(f"{name}: no SEA field {fld!r}; known: {', '.join(SEA_FIELDS)}")
        return Target(name, "sea", fld, _joints(name, sel))
    m = _EFFECTS_RE.match(name)
    if m:
        fld, sel = m.groups()
        if fld not in EFFECT_FIELDS:
            raise ValueError(f"{name}: no effect {fld!r}; known: {', '.join(EFFECT_FIELDS)}")
        if (fld in EFFECT_JOINT_FIELDS) != (sel is not None):
            raise ValueError(f"{name}: per-joint effects ({', '.join(EFFECT_JOINT_FIELDS)}) need [<joints>], "
                             "the others take none")
        return Target(name, "effects", fld, _joints(name, sel) if sel else ())
    raise ValueError(f"unknown parameter {name!r}: use a TrialSpec field ({', '.join(SPEC_FIELDS)}), "
                     f"a sim setting ({', '.join(SIM_SCALARS)}), sea.<field>[<joints>] "
                     f"with <field> in {', '.join(SEA_FIELDS)}, effects.<field>[<joints>] with <field> in "
                     f"{', '.join(EFFECT_FIELDS)}, or {', '.join(INTERFACE_FIELDS)}")


def _joints(name: str, sel: str) -> tuple[int, ...]:
    joints: list[int] = []
    for part in sel.split(","):
        if part in GROUPS:
            joints.extend(GROUPS[part])
        elif part in JOINTS:
            joints.append(JOINTS.index(part))
        else:
            raise ValueError(f"{name}: {part!r} is not a joint ({', '.join(JOINTS)}) or group "
                             f"({', '.join(GROUPS)})")
    return tuple(sorted(set(joints)))


def apply(base: dict[str, Any], values: dict[str, Any]) -> tuple[TrialSpec, dict[str, Any]]:
    """The trial of ``base`` (TrialSpec fields) with ``values`` ({parameter name: value})
    applied: (spec, sim_overrides for the engine).

    Raises:
        ValueError: an unknown name, or a value the TrialSpec / SimConfig refuses.
    """
    spec_kw = dict(base)
    sim: dict[str, Any] = {}
    sea: dict[str, list[float]] = {}
    effects: dict[str, Any] = dict(base.get("effects") or {})
    nominal = SeaParams()
    for name, value in values.items():
        tgt = resolve(name)
        if tgt.kind == "spec":
            spec_kw[tgt.field] = _plain(value)
        elif tgt.kind == "sim":
            sim[tgt.field] = _plain(value)
        elif tgt.kind == "effects":
            if tgt.joints:
                arr = list(effects.get(tgt.field, getattr(_EFFECT_DEFAULTS, tgt.field)))
                for j in tgt.joints:
                    arr[j] = float(value)
                effects[tgt.field] = tuple(arr)
            else:
                effects[tgt.field] = float(value)
        else:
            arr = sea.setdefault(tgt.field, list(getattr(nominal, tgt.field)))
            for j in tgt.joints:
                arr[j] = float(value)
    if sea:
        sim["sea"] = {k: tuple(v) for k, v in sea.items()}
    if effects:
        spec_kw["effects"] = effects
    return TrialSpec.from_dict(spec_kw), sim


def fixed_by_robot(name: str, robot: dict[str, Any] | None) -> bool:
    """True when a measured robot's parameters (``TrialSpec.robot_params``,
    of2tools/run/robot_params.py) set every joint the parameter ``name`` would change: sampling
    it would change nothing, since the measured values are applied last."""
    tgt = resolve(name)
    return tgt.kind == "effects" and robot_params.fixed_by(robot, tgt.field, tgt.joints)


def with_robot(base: dict[str, Any], params: tuple, robot: dict[str, Any] | None) -> tuple[dict, tuple, list[str]]:
    """A design's ``base`` with the measured robot in it, and its parameters without those the
    robot fixes: (base, kept parameters, names dropped). ``params`` are objects with a ``name``."""
    if robot is None:
        return base, params, []
    kept = tuple(p for p in params if not fixed_by_robot(p.name, robot))
    return {**base, "robot_params": robot}, kept, [p.name for p in params if p not in kept]


def _plain(v: Any) -> Any:
    """numpy scalars → Python scalars (TrialSpec checks types)."""
    if hasattr(v, "item") and not isinstance(v, (list, tuple, dict)):
        return v.item()
    return v


def prior_range(name: str) -> tuple[float, float, float] | None:
    """(nominal, low, high) of ``name`` in the sim's priors table, or None when it has no
    entry. A ``sea.<field>[<joints>]`` name uses the entry ``sea.<field>``: the nominal,
    low and high of the first selected joint (the groups share their values)."""
    table = sim_priors.PRIORS
    tgt = resolve(name)
    key = (f"sea.{tgt.field}" if tgt.kind == "sea" else
           _EFFECT_PRIOR.get(tgt.field, f"effects.{tgt.field}") if tgt.kind == "effects" else name.split("[")[0])
    for p in table:
        if getattr(p, "name", None) == key:
            def pick(v):
                if isinstance(v, tuple):
                    return float(v[tgt.joints[0]] if tgt.joints else v[0])
                return float(v)
            return pick(p.nominal), pick(p.low), pick(p.high)
    return None


def finite_number(owner: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{owner} must be a finite number, not {v!r}")
    return float(v)


def read_toml(path, error: type[Exception]) -> tuple[str, dict]:
    """A study file's text and its parsed TOML; ``error`` (naming the file) when it cannot be read."""
    try:
        text = Path(path).read_text()
        return text, tomllib.loads(text)
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise error(f"{path}: {exc}") from None

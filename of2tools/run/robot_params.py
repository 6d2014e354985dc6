"""The robot-parameters file: what ``of2 identify`` measured, for the twin to use.

``of2 identify`` writes it (JSON); ``of2 trial``, ``of2 sweep`` and ``of2 calibrate`` take
it with ``--robot-params FILE`` (JSON, or TOML for a ``.toml`` name, e.g. written by hand).
Its values replace the twin's priors on the joints it names: the trial's ``robot_params``
(a TrialSpec field, so the recording's metadata holds it) is applied over the sim's
effects after everything else, and a sweep or calibration parameter whose every joint the
file fixes is dropped from the design (:func:`fixed_by`). Format::

    format = "of2.robot-params"
    version = 1
    [joints.w1]              # any of s0 … w2; a joint may give any subset of the fields
    link_damping = 1.21      # N·m·s/rad → the twin's effects.link_damping
    coulomb = 0.24           # N·m       → the twin's effects.coulomb
    inertia = 0.031          # kg·m², measured at the pose (information: the twin's comes from the URDF)
    spring = 4.13            # N·m/rad, effective spring in the experiment (information)
    [source]                 # free-form: who measured what, where, when (written by of2 identify)

A trial's copy also holds ``path``, the file it was read from. Every value is checked on read (finite, within physical bounds); an unknown key, joint or
field is refused with the file's name, so a typo cannot silently leave a prior in place.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path
from typing import Any, Sequence

from of2.errors import OF2Error
from of2.robot import JOINTS
from services.sim.effects import EffectParams

FORMAT = "of2.robot-params"
VERSION = 1
# field → (unit, low, high, the EffectParams field it sets, or None for information only)
FIELDS: dict[str, tuple[str, float, float, str | None]] = {
    "link_damping": ("N·m·s/rad", 0.0, 100.0, "link_damping"),
    "coulomb": ("N·m", 0.0, 50.0, "coulomb"),
    "inertia": ("kg·m²", 0.0, 100.0, None),
    "spring": ("N·m/rad", -1e4, 1e4, None),
}
APPLIED = {f: eff for f, (_, _, _, eff) in FIELDS.items() if eff is not None}


class RobotParamsError(OF2Error, ValueError):
    """A robot-parameters file that cannot be used."""


def validate(d: Any, where: str = "robot parameters") -> dict[str, Any]:
    """The checked content of a robot-parameters map: ``{"format", "version", "joints", "source"}``.

    Raises:
        RobotParamsError: a wrong format or version, an unknown key, joint or field, or a
            value that is not a finite number within its bounds; the message names ``where``.
    """
    if not isinstance(d, dict):
        raise RobotParamsError(f"{where}: must be a map with format, version and joints, not {type(d).__name__}")
    unknown = set(d) - {"format", "version", "joints", "source", "path"}
    if unknown:
        raise RobotParamsError(f"{where}: unknown key(s) {', '.join(sorted(map(str, unknown)))}; "
                               "known: format, version, joints, source")
    if d.get("format") != FORMAT:
        raise RobotParamsError(f"{where}: format must be {FORMAT!r}, not {d.get('format')!r} "
                               "(is this a file written by `of2 identify`?)")
    if d.get("version") != VERSION:
        raise RobotParamsError(f"{where}: version {d.get('version')!r} is not supported (this of2 reads {VERSION})")
    joints = d.get("joints")
    if not isinstance(joints, dict) or not joints:
        raise RobotParamsError(f"{where}: [joints] must name at least one joint ({', '.join(JOINTS)})")
    out: dict[str, dict[str, float]] = {}
    for name, fields in joints.items():
        if name not in JOINTS:
            raise RobotParamsError(f"{where}: {name!r} is not a joint; joints are {', '.join(JOINTS)}")
        if not isinstance(fields, dict) or not fields:
            raise RobotParamsError(f"{where}: joints.{name} must be a map of {', '.join(FIELDS)}")
        row = {}
        for f, v in fields.items():
            if f not in FIELDS:
                raise RobotParamsError(f"{where}: joints.{name}.{f} is not a field; fields are {', '.join(FIELDS)}")
            unit, lo, hi, _ = FIELDS[f]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
                raise RobotParamsError(f"{where}: joints.{name}.{f} = {v!r} must be a finite number in "
                                       f"[{lo:g}, {hi:g}] {unit}")
            row[f] = float(v)
        out[name] = row
    source = d.get("source", {})
    if not isinstance(source, dict):
        raise RobotParamsError(f"{where}: [source] must be a map")
    return {"format": FORMAT, "version": VERSION, "joints": {j: out[j] for j in JOINTS if j in out},
            "source": source, **({"path": str(d["path"])} if "path" in d else {})}


def load(path: str | Path) -> dict[str, Any]:
    """Read and :func:`validate` a robot-parameters file (JSON, or TOML for ``.toml``)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise RobotParamsError(f"cannot read robot parameters {path}: {exc.strerror or exc}") from None
    try:
        d = tomllib.loads(text) if path.suffix.lower() == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise RobotParamsError(f"{path}: not valid {'TOML' if path.suffix.lower() == '.toml' else 'JSON'}: {exc}") \
            from None
    return {**validate(d, str(path)), "path": str(path)}


def write(path: str | Path, joints: dict[str, dict[str, float]], source: dict[str, Any]) -> dict[str, Any]:
    """Write a robot-parameters file (JSON) and return its checked content."""
    d = validate({"format": FORMAT, "version": VERSION, "joints": joints, "source": source}, str(path))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(d, indent=2) + "\n")
    return d


def apply_to_effects(effects: dict[str, Any], params: dict[str, Any] | None) -> dict[str, Any]:
    """``effects`` (EffectParams fields) with the file's applied fields replacing the joints it names."""
    if not params:
        return effects
    defaults = EffectParams()
    out = dict(effects)
    for f, eff in APPLIED.items():
        named = {j: row[f] for j, row in params["joints"].items() if f in row}
        if named:
            arr = list(out.get(eff, getattr(defaults, eff)))
            for j, v in named.items():
                arr[JOINTS.index(j)] = v
            out[eff] = tuple(arr)
    return out


def known_link_damping(params: dict[str, Any] | None, default: Sequence[float]) -> dict[str, Any] | None:
    """What the file says of the robot's link damping, for the Baxter bridge's OF² stability
    check: ``{"link_damping": 7 values, "from": text}`` with ``default`` on the joints it does
    not name; None when it names none (the check then says it used the placeholder)."""
    named = {j: row["link_damping"] for j, row in (params or {}).get("joints", {}).items() if "link_damping" in row}
    if not named:
        return None
    values = [float(named.get(j, d)) for j, d in zip(JOINTS, default)]
    others = "" if len(named) == len(JOINTS) else f"; {', '.join(j for j in JOINTS if j not in named)} at the default"
    where = params.get("path", "the robot parameters")
    return {"link_damping": values, "from": f"{where} ({', '.join(named)} measured{others})"}


def fixed_by(params: dict[str, Any] | None, field: str, joints: tuple[int, ...]) -> bool:
    """True when the file sets the effect ``field`` on every joint index in ``joints``."""
    if not params or not joints:
        return False
    applied = {eff: f for f, eff in APPLIED.items()}
    f = applied.get(field)
    return f is not None and all(f in params["joints"].get(JOINTS[j], {}) for j in joints)

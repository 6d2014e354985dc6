"""Every metric of one recording, computed from the MCAP file alone.

:func:`load` reads a recording (joint states, references, torques, events and contacts
through :func:`of2.recording.read_trial`); :func:`file_metrics` gives the metrics of its
kind — computed by :func:`of2.analysis.trial_metrics` in the contract, the same function
:func:`of2.load`'s ``Trial.metrics()`` calls, so a notebook and ``of2 compare`` agree by
construction — and :func:`describe` names the condition and controller it belongs to, both
from the trial configuration stored in the file. Nothing comes from memory of the run.
The metrics by kind are listed in :mod:`of2.analysis`.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from of2 import analysis, recording, robot, vocab
from of2.recording import TrialData
from of2.errors import RecordingError
from of2tools.run.trial import SIM_SWITCHES

KINDS = analysis.KINDS
CONTACT_FIELDS = recording.CONTACT_FIELDS


@dataclass
class Recording:
    """One recording, read back.

    Attributes:
        path: the file.
        data: joint-state, reference, torque, event and contact arrays (of2.recording.TrialData).
        spec: the trial configuration stored at recording time.
        kind: one of KINDS.
    """

    path: Path
    data: TrialData
    spec: dict
    kind: str

    @property
    def contacts(self) -> dict[str, np.ndarray] | None:
        """The contact stream's arrays (of2.recording.TrialData.contacts), or None."""
        return self.data.contacts


def load(path: str | Path) -> Recording:
    """Read one recording of this project.

    Raises:
        RecordingError: not an of2 MCAP file, damaged, without a stored trial configuration,
            or of an unknown kind.
    """
    path = Path(path)
    data = recording.read_trial(path)
    spec = data.spec
    if spec is None:
        raise RecordingError(f"{path}: holds no trial configuration (metadata of2.trial/spec)")
    return Recording(path, data, spec, analysis.trial_kind(data))


# --- naming --------------------------------------------------------------------------------
def controller_key(spec: dict) -> tuple:
    """The structured identity of a trial's controller, for grouping and look-ups:
    ``("of2",)``, ``("pid", "position", ratio)``, ``("pid", "raw")``, ``(name,)`` for any
    other controller, ``("none",)`` for a trial without one (teaching)."""
    c = spec.get("controller")
    if spec.get("kind") == "teach" or not c:
        return ("none",)
    if c == "pid":
        return ("pid", "raw") if spec.get("pid_mode") == "raw" else (
            "pid", "position", float(spec.get("speed_ratio", robot.DEFAULT_SPEED_RATIO)))
    return (str(c),)


OF2_KEY = ("of2",)


def pid_key(mode: str = "position", ratio: float = robot.DEFAULT_SPEED_RATIO) -> tuple:
    """:func:`controller_key` of the factory PID in ``mode`` (``position`` or ``raw``)."""
    return ("pid", "raw") if mode == "raw" else ("pid", "position", float(ratio))


def controller_label(key: tuple) -> str:
    """``OF²``, ``PID r=0.3``, ``PID raw`` … for a :func:`controller_key` (display only)."""
    if key == OF2_KEY:
        return "OF²"
    if key[0] == "pid":
        return "PID raw" if key[1] == "raw" else f"PID r={key[2]:g}"
    if key == ("none",):
        return "none (teaching)"
    return key[0]


def tracking_condition(omega: float, payload_kg: float, actuator: str, duration: float, variant: str = "") -> tuple:
    """The structured condition of a tracking trial (what :func:`describe` groups by);
    ``variant`` is :func:`variant_label` of a spec with non-default realism settings."""
    key = ("tracking", ("actuator", actuator), ("duration", float(duration)), ("omega", float(omega)),
           ("payload_kg", float(payload_kg)))
    return key + ((("variant", variant),) if variant else ())


def _frozen(v: Any) -> Any:
    if isinstance(v, dict):
        return tuple((k, _frozen(v[k])) for k in sorted(v))
    if isinstance(v, (list, tuple)):
        return tuple(_frozen(x) for x in v)
    return v


def _trajectory_id(spec: dict) -> str:
    text = json.dumps(spec.get("trajectory"), sort_keys=True, separators=(",", ":"))
    return hashlib.sha1(text.encode()).hexdigest()[:8]


# Realism settings that make a tracking condition different from the nominal twin, with their
# terms (whose default is the nominal): the wrist springs, the interface and every sim switch a
# trial carries. A recording made before one existed has none of it: the default.
_VARIANT_TERMS: dict[str, vocab.Term] = {"wrist_stiffness": vocab.WRIST_STIFFNESS, "interface": vocab.INTERFACE,
                                         "state_rate_hz": vocab.STATE_RATE, **SIM_SWITCHES}
# A setting's words in a condition's label; one not named here reads "<name> <value>" (a Flag:
# "<name>" when on, "no <name>" when off), so a new switch still makes its own condition.
_LABELS = {
    "wrist_stiffness": lambda v: f"wrist springs {float(v):.0f} N·m/rad",
    "interface": lambda v: f"interface {v}",
    "state_rate_hz": lambda v: f"{float(v):g} Hz states",
    "pid_velocity": lambda v: f"PID velocity {v}",
    "velocity_filter_hz": lambda v: f"velocity filter {float(v):g} Hz",
    "velocity_limits": lambda v: f"velocity limits {v}",
    "limiter_feedforward": lambda v: "no limiter feed-forward" if not v else "",
    "gravity_payload": lambda v: "payload in the gravity model" if v else "",
    "s1_spring": lambda v: "S1 spring" if v else "",
}


def _label(name: str, v: Any) -> str:
    if name in _LABELS:
        return _LABELS[name](v)
    words = name.replace("_", " ")
    if isinstance(_VARIANT_TERMS[name], vocab.Flag):
        return words if v else f"no {words}"
    return f"{words} {v:g}" if isinstance(v, (int, float)) else f"{words} {v}"


def variant_label(spec: dict) -> str:
    """The condition suffix of a spec's non-default realism settings ("" for the nominal twin),
    e.g. ``", interface baxter-sdk"``. ``state_rate_hz`` counts only with a non-ideal interface;
    a non-empty ``effects`` map comes last."""
    parts = []
    for name, term in _VARIANT_TERMS.items():
        v = spec.get(name, term.default)
        if name == "state_rate_hz" and spec.get("interface", "ideal") == "ideal":
            continue
        if v != term.default and _label(name, v):
            parts.append(_label(name, v))
    if spec.get("effects"):
        parts.append("effects " + json.dumps(spec["effects"], sort_keys=True, separators=(",", ":")))
    return "".join(f", {p}" for p in parts)


def describe(rec: Recording) -> dict[str, Any]:
    """The condition this recording belongs to, from its stored configuration.

    Returns:
        ``{"kind", "condition", "controller", "params", "condition_key", "controller_key"}``:
        ``condition`` a readable label that differs whenever anything but the controller
        differs (so repeated replays of one demonstration share it), ``params`` the values it
        is made of; the two keys are their structured (hashable) forms, which grouping and
        look-ups use (the labels are for display only).
    """
    s = rec.spec
    actuator = s.get("actuator", "sea")
    dur = float(s.get("duration", 0.0))
    if rec.kind == "tracking":
        params = {"omega": float(s["omega"]), "payload_kg": float(s["payload_kg"]), "actuator": actuator,
                  "duration": dur}
        cond = f"tracking ω={params['omega']:g} rad/s, {params['payload_kg']:g} kg, {actuator}, {dur:g} s"
        variant = variant_label(s)
        if variant:  # a moved prior is a different condition (of2tools/paper/experiments.py SENSITIVITY_VARIANTS)
            params["variant"] = variant
            cond += variant
    elif rec.kind == "pick_place":
        params = {"demo": _trajectory_id(s), "actuator": actuator, "duration": dur,
                  "encoder_noise_std": float(s.get("encoder_noise_std", 0.0))}
        cond = f"pick-place replay of demo {params['demo']}, {actuator}, {dur:g} s"
    elif rec.kind == "disturbance":
        pushes = (s.get("scenario") or {}).get("pushes") or [{}]
        push = pushes[0]
        params = {"body": push.get("body"), "magnitude": push.get("magnitude"), "force": push.get("force"),
                  "push_t": push.get("t"), "push_duration": push.get("duration"), "actuator": actuator, "duration": dur}
        size = (f"{np.linalg.norm(push['force']):g} N" if push.get("force") else f"{push.get('magnitude', 0):g} N")
        cond = (f"disturbance: {size} on {push.get('body')} for {push.get('duration', 0):g} s at "
                f"t={push.get('t', 0):g} s, {actuator}, {dur:g} s")
    else:
        params = {"actuator": actuator}
        cond = f"teaching demonstration, {actuator}"
    ctl = controller_key({**s, "kind": rec.kind})
    cond_key = (rec.kind,) + tuple((k, _frozen(params[k])) for k in sorted(params))
    return {"kind": rec.kind, "condition": cond, "controller": controller_label(ctl), "params": params,
            "condition_key": cond_key, "controller_key": ctl}


# --- metrics --------------------------------------------------------------------------------
def file_metrics(rec: Recording) -> dict[str, float | None]:
    """The metrics of one recording (:func:`of2.analysis.trial_metrics`); None = not defined."""
    return analysis.trial_metrics(rec.data)

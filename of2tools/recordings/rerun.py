"""Re-run a recording's controller offline and compare its commands bit for bit.

:func:`rerun_controller` rebuilds the controller the trial configured, from the
``of2.trial`` metadata's TrialSpec, with the same ``configure`` params a trial sends
(:func:`of2tools.run.trial.controller_configure`: the plug-in, its gains, the trajectory,
the control period of the trial's interface profile, the nominal model for a law that
needs one). It then answers the recorded joint states, in sequence order, through the
controller service's own :class:`services.controller.answers.Answerer` (the law's reset at
the first state, the reference at each state's time, the clip), exactly as the service
and the in-process engine answered them. Under the baxter-sdk interface the recorded
states are the ones the controller saw (one every state period), so nothing is skipped
or invented. Every controller plug-in is re-run the same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from of2 import recording, wire
from of2.errors import RecordingError
from of2tools.recordings.replay import RecordingInfo
from of2tools.run.trial import TrialSpec, controller_configure
from services.controller.answers import Answerer, configure

PROGRESS_EVERY = 1000  # states between two progress calls of rerun_controller


@dataclass
class RerunResult:
    """Offline re-run of a trial's controller over its recorded joint states.

    ``steps``: joint states answered by the re-run; ``compared``: of them, those with a
    recorded command (all of them: a state without one is not answered); ``mismatched``:
    commands not bitwise equal (mode or values); ``max_abs_diff``: the largest
    difference (N·m in torque mode, rad in a position mode, ``unit``);
    ``missing_commands``: states the controller never answered in the recording.
    """

    controller: str
    steps: int
    compared: int
    mismatched: int
    max_abs_diff: float
    missing_commands: int
    first_mismatch_seq: int | None = None
    unit: str = "N·m"
    control_dt: float = 0.001

    @property
    def exact(self) -> bool:
        return self.compared > 0 and self.mismatched == 0

    def as_dict(self) -> dict[str, Any]:
        return {"controller": self.controller, "steps": self.steps, "compared": self.compared,
                "mismatched": self.mismatched, "max_abs_diff": self.max_abs_diff, "unit": self.unit,
                "control_dt": self.control_dt, "missing_commands": self.missing_commands,
                "first_mismatch_seq": self.first_mismatch_seq, "exact": self.exact}


def recorded_configure(info: RecordingInfo) -> dict:
    """The controller's ``configure`` params of the recorded trial.

    Raises:
        RecordingError: the metadata has no valid TrialSpec, or its controller is not installed.
    """
    try:
        spec = TrialSpec.from_dict(info.trial["spec"])
    except (KeyError, TypeError, ValueError) as exc:
        raise RecordingError(f"{info.path}: metadata {recording.METADATA_TRIAL!r} does not describe the trial's "
                             f"controller (its 'spec' is missing or not valid here): {exc}") from None
    return controller_configure(spec, info.trial_id)


def _recorded_answers(info: RecordingInfo) -> tuple[dict[int, dict], dict[int, dict]]:
    """The recorded JointStates and JointCommands by ``seq``."""
    states: dict[int, dict] = {}
    commands: dict[int, dict] = {}
    for suffix, _lt, msg in recording.iter_messages(info.path, (wire.JOINT_STATES, wire.JOINT_COMMAND)):
        (states if suffix == wire.JOINT_STATES else commands)[msg["seq"]] = msg
    return states, commands


def rerun_controller(info: RecordingInfo, progress: Callable[[int, int], None] | None = None) -> RerunResult:
    """Answer the recorded joint states again with the trial's controller and compare.

    ``progress(done, total)`` is called every :data:`PROGRESS_EVERY` states and at the end.

    A state the recording holds no command for was not answered by the controller (not
    armed yet, or lost on the way): the law did not step for it, so the re-run skips it
    too and counts it under ``missing_commands``.

    Raises:
        RecordingError: the metadata does not describe the controller, or it cannot be
            configured here (an uninstalled plug-in, refused gains).
    """
    params = recorded_configure(info)
    try:
        cfg = configure(params)
    except ValueError as exc:  # ControllerError among them
        raise RecordingError(f"{info.path}: the recorded controller cannot be configured here: {exc}") from None
    answerer = Answerer(cfg)
    answerer.start()
    states, commands = _recorded_answers(info)
    res = RerunResult(controller=cfg.kind, steps=0, compared=0, mismatched=0, max_abs_diff=0.0, missing_commands=0,
                      unit="N·m" if cfg.mode == wire.TORQUE_MODE else "rad", control_dt=cfg.dt)
    order = sorted(states)
    for i, k in enumerate(order):
        if progress is not None and i % PROGRESS_EVERY == 0:
            progress(i, len(order))
        rec = commands.get(k)
        if rec is None:
            res.missing_commands += 1
            continue
        st = states[k]
        t = st["t"]
        _ref, out = answerer.command(t, np.asarray(st["position"], dtype=float))
        answerer.prefetch(t)
        res.steps += 1
        res.compared += 1
        got = np.asarray(rec["command"], dtype=float)
        same = (out is not None and rec["mode"] == cfg.mode and got.shape == out.shape
                and np.array_equal(out.view(np.uint64), got.view(np.uint64)))
        if not same:
            res.mismatched += 1
            if res.first_mismatch_seq is None:
                res.first_mismatch_seq = k
            comparable = out is not None and got.shape == out.shape
            res.max_abs_diff = max(res.max_abs_diff, float(np.max(np.abs(out - got))) if comparable else math.inf)
    if progress is not None:
        progress(len(order), len(order))
    return res


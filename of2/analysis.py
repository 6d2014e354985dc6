"""The paper's metrics of a trial read back from its MCAP file.

Nothing here uses memory of the run: every figure comes from the file, read by the
recording format's one reader (:func:`of2.recording.read_trial`), scene facts included
(:func:`of2.recording.scene_of`). This lives in the contract so that the Python API
(:func:`of2.load`) gives the same numbers as the tools (``of2 trial``, ``of2 compare``,
the paper report), which call it from here.

:func:`trial_metrics` gives every metric of one recording, by the kind of trial stored in
its spec (all floats, None where undefined; units in docs/experiments.md):

* every controlled trial: Eq. (33) ``error_norm`` (rad), Eq. (34) ``torque_controller`` and
  ``torque_total`` (N·m), ``max_abs_error`` (rad), ``duration_s``, and the per-joint
  diagnostics flattened (:func:`diagnostic_metrics`);
* ``pick_place`` (:func:`contact_metrics`): contact with the table (arm–table, plus
  object–table while the object is held) and with the object (arm–object while it is not
  held): peak (N) and impulse (N·s); ``grasped`` (1/0), ``placed`` (1/0: released, resting
  within 3 cm of the place spot and 1 cm of its resting height), ``place_error_m``;
* ``disturbance`` (:func:`disturbance_metrics`): for s0 after the push starts,
  ``peak_deviation`` (rad) from q_d, ``time_to_return`` (s from the push's start until
  |e_s0| ≤ :data:`RETURN_TOLERANCE` for good; None if never within the record),
  ``error_at_push`` (rad), the push's force (N) and impulse (N·s), and the s0 torque used
  while rejecting it: peak and mean |τ| over :data:`PUSH_WINDOW` after the push starts,
  controller and total (N·m);
* ``teach`` (:func:`teach_metrics`): the demonstration's length, grasp and release times,
  place error and contacts, the operator's peak force (N).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from . import contact_metrics as cm
from . import metrics, robot, wire
from .errors import RecordingError
from .recording import TrialData, scene_of

KINDS = ("tracking", "pick_place", "disturbance", "teach")  # TrialSpec.kind values (teach: of2 teach)
RETURN_TOLERANCE = 0.01  # rad: |e_s0| within this after a push counts as returned
PUSH_WINDOW = 1.0  # s after the push starts over which the s0 torque used is taken


def tracking_metrics(data: TrialData) -> dict[str, Any]:
    """Eq. (33) and Eq. (34), over the steps that have a reference.

    * ``error_norm`` — Σᵢ‖eᵢ‖₂ (rad), e = q_d − q over the 1 kHz samples.
    * ``torque_controller`` — Σᵢ|avg(τᵢ)| of the controller's own torque
      (OF²'s command; the factory PID's output), N·m.
    * ``torque_total`` — the same for the measured joint torque, which
      includes the robot's gravity compensation, N·m.
    """
    ok = ~np.isnan(data.q_d).any(axis=1)
    if not ok.any():
        raise RecordingError(f"{data.path}: no step has a reference; was a controller running?")
    e = data.q_d[ok] - data.q[ok]
    return {
        "samples": int(ok.sum()),
        "duration_s": float(data.t[ok][-1] - data.t[ok][0] + (data.t[1] - data.t[0] if len(data.t) > 1 else 0.0)),
        "error_norm": metrics.total_error_norm(e),
        "error_norm_per_joint": metrics.error_norm_per_joint(e).tolist(),
        "torque_controller": metrics.total_abs_avg_torque(data.commanded_effort[ok]),
        "torque_controller_per_joint": metrics.abs_avg_torque_per_joint(data.commanded_effort[ok]).tolist(),
        "torque_total": metrics.total_abs_avg_torque(data.effort[ok]),
        "torque_total_per_joint": metrics.abs_avg_torque_per_joint(data.effort[ok]).tolist(),
        "max_abs_error": float(np.abs(e).max()),
        "holding_steps": int(data.holding.sum()),
        # What decides the numbers above, per joint (of2.metrics.joint_diagnostics): RMS
        # error with N, saturation of the controller's torque, limit cycles, totals
        # without the wrists.
        "diagnostics": metrics.joint_diagnostics(e, data.commanded_effort[ok], robot.EFFORT_LIMIT,
                                                 _sample_period(data.t[ok])),
    }


def _sample_period(t: np.ndarray) -> float:
    """Median sample period (s) of a time axis; the 1 ms default for a single sample."""
    if t.shape[0] < 2:
        return 0.001
    return float(np.median(np.diff(t)))


def command_delays(data: TrialData, dt: float = 0.001) -> np.ndarray:
    """How long each torque command took to act, measured from the recording alone (s).

    A JointState reports as ``commanded_effort`` the torque the firmware applied in the
    step before it, so a command answering the state at time t_n acted from the step that
    precedes the first later state reporting exactly that torque (clipped to the effort
    limit): delay = t_first − t_n − dt. With a state every step (``--state-rate 1000``)
    the resolution is one physics step; with fewer states the delay is rounded up to the
    state period. Commands never seen acting (superseded, or after the last state) and
    non-torque commands are left out.

    Args:
        data: a recording read by of2.recording.read_trial.
        dt: physics timestep (s).

    Returns:
        (M,) delays in s, in command order.
    """
    cmds = data.commands
    if cmds["seq"].size == 0:
        return np.zeros(0)
    index = {int(s): i for i, s in enumerate(data.seq)}
    out = []
    for seq, mode, cmd in zip(cmds["seq"], cmds["mode"], cmds["command"]):
        i = index.get(int(seq))
        if mode != wire.TORQUE_MODE or i is None:
            continue
        tau = np.clip(cmd, -robot.EFFORT_LIMIT, robot.EFFORT_LIMIT)
        later = np.flatnonzero(np.all(data.commanded_effort[i + 1:] == tau, axis=1))
        if later.size:
            out.append(float(data.t[i + 1 + later[0]] - data.t[i] - dt))
    return np.array(out)



# --- every metric of a recording, by kind -------------------------------------------------------
def trial_kind(data: TrialData) -> str:
    """The kind of trial a recording holds (its spec's ``kind``; ``tracking`` without a spec).

    Raises:
        RecordingError: a kind this version does not know.
    """
    kind = (data.spec or {}).get("kind", "tracking")
    if kind not in KINDS:
        raise RecordingError(f"{data.path}: unknown trial kind {kind!r}; this version knows {', '.join(KINDS)}")
    return kind


def trial_metrics(data: TrialData) -> dict[str, float | None]:
    """Every metric of one recording, as ``of2 compare`` prints it (module docstring); None =
    not defined for this file.

    Raises:
        RecordingError: an unknown kind; a controlled trial without a reference; a pick and
            place, push or teaching recording without its contact stream (or push event).
    """
    kind = trial_kind(data)
    out: dict[str, float | None] = {}
    if kind != "teach":
        tm = tracking_metrics(data)
        out.update({k: tm[k] for k in ("error_norm", "torque_controller", "torque_total", "max_abs_error",
                                       "duration_s")})
        out.update(diagnostic_metrics(tm["diagnostics"]))
    if kind == "pick_place":
        out.update(contact_metrics(data))
    elif kind == "disturbance":
        out.update(disturbance_metrics(data))
    elif kind == "teach":
        out.update(teach_metrics(data))
    return out


def diagnostic_metrics(diag: dict) -> dict[str, float]:
    """The per-joint diagnostics (of2.metrics.joint_diagnostics) as flat, averageable numbers.

    Names: ``error_norm_<j>`` (rad, Eq. 33 of joint j), ``error_rms_<j>`` (rad),
    ``saturation_<j>`` (fraction), ``cycle_hz_<j>`` / ``cycle_share_<j>`` / ``cycle_share_varying_<j>`` /
    ``cycle_amplitude_<j>`` (the error's dominant peak above a few Hz: Hz, share of Σe²
    and of the varying error's energy, rad), ``torque_cycle_hz_<j>``, and ``error_norm_without_wrists``,
    ``limit_cycle_error_norm_share``, ``samples``, ``error_rms_sum``.
    """
    out: dict[str, float] = {"samples": float(diag["n"]), "error_rms_sum": float(sum(diag["error_rms"])),
                             "error_norm_without_wrists": diag["totals"]["error_norm_without_wrists"],
                             "limit_cycle_error_norm_share": diag["totals"]["limit_cycle_error_norm_share"]}
    for j, name in enumerate(robot.JOINTS):
        cyc = diag["limit_cycle"][j]
        out[f"error_norm_{name}"] = diag["error_norm"][j]
        out[f"error_rms_{name}"] = diag["error_rms"][j]
        out[f"saturation_{name}"] = diag["saturation"][j]
        out[f"cycle_hz_{name}"] = cyc["error"]["freq_hz"]
        out[f"cycle_share_{name}"] = cyc["error"]["share"]
        out[f"cycle_share_varying_{name}"] = cyc["error"]["share_varying"]
        out[f"cycle_amplitude_{name}"] = cyc["error"]["amplitude"]
        out[f"torque_cycle_hz_{name}"] = cyc["torque"]["freq_hz"]
    return out


def _need_contacts(data: TrialData) -> dict[str, np.ndarray]:
    if data.contacts is None:
        raise RecordingError(f"{data.path}: a {trial_kind(data)} recording without its contact stream "
                             f"({wire.CONTACTS})")
    return data.contacts


def contact_metrics(data: TrialData) -> dict[str, float | None]:
    """Contacts and placement of a pick and place (or a demonstration); see the module docstring.

    ``place_error_m`` and ``placed`` need the place spot (the spec's ``scenario.place_target``)
    and the cube's resting height (:func:`of2.recording.scene_of`): None without a place spot.

    Raises:
        RecordingError: no contact stream; a place spot but no resting height (a recording
            with neither the stored scene nor the model attachment).
    """
    c = _need_contacts(data)
    held = c["grasping"]
    table = c["arm_table"] + np.where(held, c["object_table"], 0.0)
    obj = np.where(held, 0.0, c["arm_object"])
    out: dict[str, float | None] = {
        "contact_table_peak": cm.peak_force(table), "contact_table_impulse": cm.contact_impulse(c["t"], table),
        "contact_object_peak": cm.peak_force(obj), "contact_object_impulse": cm.contact_impulse(c["t"], obj),
        "grasped": float(held.any()),
    }
    target = ((data.spec or {}).get("scenario") or {}).get("place_target")
    if "object_position" in c and target is not None:
        rest_z = scene_of(data).object_rest_z
        if rest_z is None:
            raise RecordingError(f"{data.path}: the place metrics need the cube's resting height, and the file "
                                 "holds neither the scene facts (of2.trial scene) nor a model attachment with the "
                                 "pick object; re-run it (`of2 rerun`) to get a recording that does")
        final = c["object_position"][-1]
        dxy, _dz = cm.place_error(final, target, rest_z)
        out["place_error_m"] = dxy
        out["placed"] = float(cm.place_success(final, target, rest_z, grasping=bool(held[-1])))
    else:
        out["place_error_m"] = out["placed"] = None
    return out


def _event_times(events: list[dict], code: str) -> list[float]:
    return [float(e["t"]) for e in events if e.get("code") == code and "t" in e]


def disturbance_metrics(data: TrialData) -> dict[str, float | None]:
    """The push's effect on s0 and the torque used against it; see the module docstring.

    Raises:
        RecordingError: no contact stream, no ``push_start`` event, or no sample after it.
    """
    d = data
    c = _need_contacts(data)
    starts = _event_times(d.events, "push_start")
    if not starts:
        raise RecordingError(f"{d.path}: a disturbance recording without a push_start event")
    t0 = starts[0]
    ok = ~np.isnan(d.q_d).any(axis=1)
    t, q, qd = d.t[ok], d.q[ok, 0], d.q_d[ok, 0]
    after = t >= t0
    if not after.any():
        raise RecordingError(f"{d.path}: no sample after the push at t = {t0:g} s")
    ret = metrics.time_to_return(t, q, qd, tol=RETURN_TOLERANCE, t_ref=t0)
    k0 = int(np.argmax(after))
    win = after & (t < t0 + PUSH_WINDOW)
    tau_c, tau_t = d.commanded_effort[ok, 0], d.effort[ok, 0]
    fnorm = np.linalg.norm(c["external_force"], axis=1)
    return {
        "push_time": t0,
        "push_force_peak": cm.peak_force(fnorm),
        "push_impulse": cm.contact_impulse(c["t"], fnorm),
        "error_at_push": float(abs(qd[k0] - q[k0])),
        "peak_deviation": metrics.peak_deviation(q[after], qd[after]),
        "time_to_return": None if not np.isfinite(ret) else ret,
        "s0_torque_peak_controller": float(np.max(np.abs(tau_c[win]))),
        "s0_torque_peak_total": float(np.max(np.abs(tau_t[win]))),
        "s0_torque_mean_controller": float(np.mean(np.abs(tau_c[win]))),
        "s0_torque_mean_total": float(np.mean(np.abs(tau_t[win]))),
    }


def teach_metrics(data: TrialData) -> dict[str, float | None]:
    """A demonstration's length (s), grasp and release times (s, None if absent), its
    contacts and placement (:func:`contact_metrics`) and the operator's peak force (N)."""
    d = data
    c = _need_contacts(data)
    grasp = _event_times(d.events, "grasp")
    release = _event_times(d.events, "release")
    out = contact_metrics(data)
    out.update({"duration_s": float(d.t[-1] - d.t[0]), "grasp_time": grasp[0] if grasp else None,
                "release_time": release[0] if release else None,
                "operator_force_peak": cm.peak_force(np.linalg.norm(c["external_force"], axis=1))})
    return out

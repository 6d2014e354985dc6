"""Which prior moves a number most: one-at-a-time sensitivity of Table I cells, in-process.

:func:`run_inprocess` runs a tracking :class:`~of2tools.run.trial.TrialSpec` with no bus on the
in-process trial engine (:func:`of2tools.run.inprocess.run_inprocess`: the sim service's own loops
and the controller service's own answer, the robot interface's delays and hold included)
and reports the metrics of this study. It gives the services' numbers exactly (checked by
tests/test_sensitivity.py), so dozens of variations fit in minutes. Recordings, Foxglove,
replay: use ``of2 trial`` for those (or the engine's ``record``).

:func:`one_at_a_time` moves each named factor from the base spec to one alternative value
and reports the change of Eq. (33) and (34) per cell.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

from of2 import metrics, robot, vocab
from services.sim import priors as sim_priors

from of2tools.run.inprocess import EngineResult, run_inprocess
from of2tools.run.trial import TrialSpec

# The wrist springs' nominal (of2/vocab.py WRIST_STIFFNESS) and the factor they are moved by
# (the prior's: services/sim/priors.py).
WRIST_NOMINAL = vocab.WRIST_STIFFNESS.default
WRIST_FACTOR = sim_priors.WRIST_RANGE_FACTOR

# Factors of the one-at-a-time study: name → (what changes, TrialSpec overrides). Each is a
# prior (services/sim/priors.py) or a documented setting moved to the other end of its range.
FACTORS: dict[str, tuple[str, dict[str, Any]]] = {
    "wrist_stiffness_low": (f"wrist springs {WRIST_NOMINAL / WRIST_FACTOR:.0f} N·m/rad (nominal/{WRIST_FACTOR:g})",
                            {"wrist_stiffness": WRIST_NOMINAL / WRIST_FACTOR}),
    "wrist_stiffness_high": (f"wrist springs {WRIST_NOMINAL * WRIST_FACTOR:.0f} N·m/rad (nominal×{WRIST_FACTOR:g})",
                             {"wrist_stiffness": WRIST_NOMINAL * WRIST_FACTOR}),
    "pid_velocity_encoder": (f"PID derivative on filtered encoder differences ({vocab.VELOCITY_FILTER.default:g} Hz)",
                             {"pid_velocity": "encoder"}),
    "limiter_no_feedforward": ("limiter rate not fed to the PID's derivative", {"limiter_feedforward": False}),
    "velocity_limits_paper": ("e1 velocity limit 2 rad/s (paper) instead of 1.5 (URDF)", {"velocity_limits": "paper"}),
    "gravity_payload": ("payload inside the robot's gravity model", {"gravity_payload": True}),
    "s1_spring": ("S1 gravity-assist spring carrying half of s1's gravity torque", {"s1_spring": True}),
    "joint_friction": ("joint Coulomb 1 / 0.3 N·m, stiction 1.5 / 0.45 N·m (big / wrist joints)",
                       {"effects": {"coulomb": (1.0,) * 4 + (0.3,) * 3, "stiction": (1.5,) * 4 + (0.45,) * 3}}),
    "sea_hysteresis": ("SEA hysteresis ±1 / ±0.25 N·m (big / wrist joints)",
                       {"effects": {"sea_hysteresis": (1.0,) * 4 + (0.25,) * 3}}),
    "interface_sdk": ("baxter-sdk interface, 100 Hz, 4.6 ms + U(0, 1 ms)", {"interface": "baxter-sdk"}),
}


def state_period_s(res: EngineResult) -> float:
    """The time between the trial's published states (s): the physics step, or the
    interface's state period (baxter-sdk)."""
    link = res.extra["summary"].get("interface")
    return res.sim_config.timestep * (1 if link is None else link["period_steps"])


def study_metrics(res: EngineResult) -> dict[str, Any]:
    """The metrics of this study for one in-process trial.

    Returns:
        ``{"error_norm", "torque_controller", "torque_total", "samples", "diagnostics",
        "interface"}`` over the published states (what a recording holds), as
        of2.analysis.tracking_metrics computes them; the diagnostics at the
        interface's state period.
    """
    m, d = res.metrics, res.data
    diag = metrics.joint_diagnostics(d.q_d - d.q, d.commanded_effort, robot.EFFORT_LIMIT, state_period_s(res))
    return {"error_norm": m["error_norm"], "torque_controller": m["torque_controller"],
            "torque_total": m["torque_total"], "samples": m["samples"], "diagnostics": diag,
            "interface": res.extra["summary"].get("interface")}


def cell_metrics(spec: TrialSpec, progress: Callable[[float], None] | None = None) -> dict[str, Any]:
    """One tracking trial on the in-process runner; its :func:`study_metrics`
    (``progress(fraction done)`` as it runs).

    Raises:
        ValueError: a spec this study does not cover (realtime timing, a scenario,
            non-tracking kinds).
    """
    if spec.timing != "lockstep" or spec.scenario is not None or spec.kind != "tracking":
        raise ValueError("the one-at-a-time study covers lockstep tracking trials only; use of2 trial for the rest")
    return study_metrics(run_inprocess(spec, progress=None if progress is None else
                                       (lambda t, duration: progress(t / duration))))


def _merge(spec: TrialSpec, overrides: dict[str, Any]) -> TrialSpec:
    over = dict(overrides)
    if "effects" in over and spec.effects:
        over["effects"] = {**spec.effects, **over["effects"]}
    return dataclasses.replace(spec, **over)


def one_at_a_time(base: TrialSpec, factors: dict[str, tuple[str, dict]] | None = None,
                  progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Eq. (33)/(34) of ``base`` and of each factor moved alone.

    Returns:
        ``{"base": metrics, "factors": {name: {"what", "error_norm", "d_error_norm",
        "error_rms_sum", "d_error_rms_sum", "samples", "torque_total", "d_torque_total",
        "torque_controller"}}, "largest": name}`` where ``largest`` is the factor with the
        largest |Δ Σᵢ RMS(eᵢ)| (rad; independent of the sample count, unlike Eq. 33).
    """
    factors = FACTORS if factors is None else factors
    ref = cell_metrics(base)
    ref_rms = float(sum(ref["diagnostics"]["error_rms"]))
    out: dict[str, Any] = {}
    for name, (what, over) in factors.items():
        if progress is not None:
            progress(name)
        try:
            spec = _merge(base, over)
        except ValueError as exc:  # e.g. a factor that does not apply to this cell
            out[name] = {"what": what, "skipped": str(exc)}
            continue
        r = cell_metrics(spec)
        rms = float(sum(r["diagnostics"]["error_rms"]))
        out[name] = {"what": what, "error_norm": r["error_norm"], "d_error_norm": r["error_norm"] - ref["error_norm"],
                     "error_rms_sum": rms, "d_error_rms_sum": rms - ref_rms, "samples": r["samples"],
                     "torque_total": r["torque_total"], "d_torque_total": r["torque_total"] - ref["torque_total"],
                     "torque_controller": r["torque_controller"]}
    # Ranked by Σᵢ RMS(eᵢ), which does not depend on the sample count (an interface at 100 Hz
    # has a tenth of the samples, so its Eq. (33) is not comparable).
    moved = {k: abs(v["d_error_rms_sum"]) for k, v in out.items() if "d_error_rms_sum" in v}
    return {"base": {**{k: ref[k] for k in ("error_norm", "torque_controller", "torque_total", "samples")},
                     "error_rms_sum": ref_rms},
            "factors": out, "largest": max(moved, key=moved.get) if moved else None}

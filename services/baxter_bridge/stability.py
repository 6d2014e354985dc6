"""What OF²'s stability map (:mod:`of2.stability`) says about the link the bridge drives: the
warning it gives before an OF² torque trial on a robot whose damping and loop latency are known."""

from __future__ import annotations

from typing import Any

from of2 import robot, stability
from of2.service import require_number


def of2_stability(params: dict, measured_loop_s: float | None, state_rate_hz: float) -> dict:
    """What OF²'s stability map says about this link, for a start request's ``params``
    (``stability_map``, ``robot_params.link_damping``, ``link_latency_s``) and the loop time the
    bridge measured last (s, or None). Returns :func:`of2.stability.assess`'s answer with
    ``latency_s``, ``link_damping``, where each came from, and ``warning`` (text or None).

    Raises:
        ValueError: a map or robot parameters that are not maps, or unusable values.
    """
    smap = params.get("stability_map")
    rp = params.get("robot_params") or {}
    if not isinstance(rp, dict):
        raise ValueError("robot_params must be a map (e.g. {link_damping: [7 values]})")
    if "link_damping" in rp:
        told = rp.get("from")
        damping = rp["link_damping"]
        damping_from = told[:300] if isinstance(told, str) and told else "the robot parameters given"
    else:
        damping, damping_from = robot.DAMPING.tolist(), "the URDF's uniform 0.7 placeholder (not measured)"
    if params.get("link_latency_s") is not None:
        latency = require_number(params, "link_latency_s", 0.0, lo=0.0, hi=1.0)
        latency_from = "the start request"
    elif measured_loop_s is not None:
        latency = stability.SDK_PATH_LATENCY_S + measured_loop_s
        latency_from = (f"the documented SDK path {stability.SDK_PATH_LATENCY_S * 1e3:g} ms + this bridge's "
                        f"measured state → command time {measured_loop_s * 1e3:.2f} ms (previous trial, median)")
    else:
        latency = stability.SDK_PATH_LATENCY_S
        latency_from = "the documented SDK path only (no trial has measured this link's loop yet)"
    out: dict[str, Any] = {"latency_s": latency, "latency_from": latency_from, "link_damping": damping,
                           "link_damping_from": damping_from, "state_rate_hz": float(state_rate_hz), "warning": None}
    if smap is None:
        return {**out, "stable": None, "status": "no map", "why": "no stability map in the start request"}
    if not isinstance(smap, dict):
        raise ValueError("stability_map must be a map (docs/data/stability-map.json)")
    out.update(stability.assess(smap, damping, latency, state_rate_hz))
    if out["stable"] is False:
        out["warning"] = (f"OF² with the paper's gains is not stable on this link as known: latency "
                          f"{latency * 1e3:.1f} ms ({latency_from}), link damping from {damping_from}, "
                          f"{state_rate_hz:g} Hz: the stability map's {out['why']}. Measure the damping "
                          "(of2 identify) or shorten the loop before trusting an OF² torque trial.")
    return out

"""Is OF² stable at (link damping, command latency, state rate)? A lookup in a measured map.

The map (``docs/data/stability-map.json``, made by ``python -m of2tools.studies.stability``) holds one
in-process trial per grid point — OF² with the paper's gains on the twin through the
Baxter SDK interface — classified as ``stable``, ``limit_cycle`` (a joint's tracking error
carries a spectral peak above of2.metrics.LIMIT_CYCLE_MIN_HZ with at least
LIMIT_CYCLE_DOMINANT_SHARE of its varying energy while its torque sits at the effort limit
at least SATURATION_DOMINANT_FRACTION of the time: a saturated cycle) or ``failed`` (the
physics diverged).

:func:`assess` answers for any point by the grid point on the unsafe side of it: the
largest grid damping at or below the robot's (less damping is less stable; a per-joint
damping counts by its smallest joint), the smallest grid latency at or above the
measured one (a longer delay is less stable), the grid rate nearest on a log scale.
A point outside the grid has no answer (``stable`` None). Pure Python: the Baxter bridge
uses it before an OF² torque trial (services/baxter_bridge/service.py).

Units: N·m·s/rad, s, Hz.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Sequence

STATUSES = ("stable", "limit_cycle", "failed")
MAP_PATH = Path(__file__).resolve().parents[1] / "docs" / "data" / "stability-map.json"  # in the source tree
SDK_PATH_LATENCY_S = 0.0046  # Rethink SDK wiki: ≈1.6 ms over ROS + 3 × 1 ms inside the robot (approximate)


class StabilityMapError(ValueError):
    """A stability map that cannot be used."""


def load_map(path: Path | None = None) -> dict | None:
    """The committed map (default :data:`MAP_PATH`), or None when there is no file there."""
    p = Path(path) if path is not None else MAP_PATH
    return json.loads(p.read_text(encoding="utf-8")) if p.exists() else None


def _axis(m: dict, name: str) -> list[float]:
    try:
        vals = sorted(float(v) for v in m["axes"][name])
    except (KeyError, TypeError, ValueError):
        raise StabilityMapError(f"the stability map has no numeric axis {name!r}") from None
    if not vals:
        raise StabilityMapError(f"the stability map's axis {name!r} is empty")
    return vals


def _damping(value: float | Sequence[float]) -> float:
    vals = [float(value)] if isinstance(value, (int, float)) else [float(v) for v in value]
    if not vals or not all(math.isfinite(v) and v >= 0.0 for v in vals):
        raise ValueError(f"link damping must be finite and >= 0 (one value or one per joint), not {value!r}")
    return min(vals)


def assess(stability_map: dict, link_damping: float | Sequence[float], latency_s: float,
           state_rate_hz: float) -> dict[str, Any]:
    """OF²'s status at a point, from the map.

    Args:
        stability_map: the map (the JSON of ``docs/data/stability-map.json``).
        link_damping: the robot's link viscous damping (N·m·s/rad): one value or one per joint.
        latency_s: the state → command delay (s).
        state_rate_hz: the joint-state/command rate (Hz).

    Returns:
        ``{"stable": True/False/None, "status": one of STATUSES or "outside", "at": the grid
        point used (or None), "error_norm": Eq. 33 there (or None), "why": words}``.

    Raises:
        StabilityMapError: a map without the axes or points this needs.
        ValueError: a non-finite or negative input.
    """
    b = _damping(link_damping)
    for name, v in (("latency_s", latency_s), ("state_rate_hz", state_rate_hz)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0 or \
                (name == "state_rate_hz" and v == 0):
            raise ValueError(f"{name} must be a finite number > 0 (latency ≥ 0), not {v!r}")
    damp, lat, rate = (_axis(stability_map, n) for n in ("link_damping", "latency_s", "state_rate_hz"))
    out: dict[str, Any] = {"stable": None, "status": "outside", "at": None, "error_norm": None}
    below = [d for d in damp if d <= b + 1e-12]
    above = [t for t in lat if t >= latency_s - 1e-12]
    if not below or not above:
        out["why"] = (f"damping {b:g} N·m·s/rad and latency {latency_s * 1e3:g} ms lie outside the map "
                      f"(damping ≥ {damp[0]:g}, latency ≤ {lat[-1] * 1e3:g} ms)")
        return out
    r = min(rate, key=lambda x: abs(math.log(x / float(state_rate_hz))))
    at = {"link_damping": below[-1], "latency_s": above[0], "state_rate_hz": r}
    for p in stability_map.get("points", []):
        try:
            hit = all(abs(float(p[k]) - v) <= 1e-9 * max(1.0, abs(v)) for k, v in at.items())
        except (KeyError, TypeError, ValueError):
            raise StabilityMapError(f"a stability map point lacks {', '.join(at)}: {p!r}") from None
        if hit:
            status = p.get("status")
            if status not in STATUSES:
                raise StabilityMapError(f"a stability map point has status {status!r}; known: {STATUSES}")
            out.update(stable=status == "stable", status=status, at=at, error_norm=p.get("error_norm"),
                       why=f"map point damping {at['link_damping']:g} N·m·s/rad, latency "
                           f"{at['latency_s'] * 1e3:g} ms, {at['state_rate_hz']:g} Hz: {status.replace('_', ' ')}")
            return out
    out["why"] = f"the map has no trial at {at}"
    return out

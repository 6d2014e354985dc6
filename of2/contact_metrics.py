"""Metrics of contact and placement for the pick-and-place experiment (pure numpy).

Forces are sampled once per physics step (1 kHz) as (N,) arrays of normal-force
magnitudes in newtons; times ``t`` are (N,) seconds, non-decreasing.

* :func:`peak_force` — max_k f[k] (N).
* :func:`contact_impulse` — ∫ f dt (N·s) by the rectangle rule of the sampled record:
  each sample holds for the step that follows it, f[k]·(t[k+1] − t[k]), and the last one
  for the median step. That is exactly how the sim applies it (one contact solution per
  physics step), so a constant force F over N samples at dt gives F·N·dt.
* :func:`place_error` / :func:`place_success` — did the object end resting at the place
  spot: horizontal distance to the target and height above its resting height.

All raise ``ValueError`` on wrong shapes, empty or non-finite input.
"""

from __future__ import annotations

import math

import numpy as np

from .metrics import as_signal  # (N,) finite float64, or ValueError naming the argument

__all__ = ["peak_force", "contact_impulse", "place_error", "place_success",
           "DEFAULT_PLACE_TOLERANCE", "DEFAULT_REST_TOLERANCE"]

DEFAULT_PLACE_TOLERANCE = 0.03  # m, horizontal: within 3 cm of the spot (the cube is 5 cm)
DEFAULT_REST_TOLERANCE = 0.01  # m, vertical: resting on the table, not held above it or fallen off


def peak_force(f: np.ndarray) -> float:
    """Largest sample of a force record (N).

    Args:
        f: normal-force magnitudes, (N,) N, ≥ 0.
    """
    return float(np.max(as_signal("f", f)))


def contact_impulse(t: np.ndarray, f: np.ndarray) -> float:
    """∫ f dt over the record (N·s), each sample held for the step after it.

    Args:
        t: sample times, (N,) s, non-decreasing.
        f: normal-force magnitudes, (N,) N.

    Returns:
        Σₖ f[k]·Δtₖ with Δtₖ = t[k+1] − t[k] and, for the last sample, the median step
        (0 for a single sample).
    """
    ts, fs = as_signal("t", t), as_signal("f", f)
    if ts.shape != fs.shape:
        raise ValueError(f"t and f must have the same shape, got {ts.shape} and {fs.shape}")
    dt = np.diff(ts)
    if np.any(dt < 0.0):
        raise ValueError("t must be non-decreasing")
    last = float(np.median(dt)) if dt.size else 0.0
    return float(np.sum(fs[:-1] * dt) + fs[-1] * last)


def place_error(final_position: np.ndarray, target_xy: np.ndarray, rest_z: float) -> tuple[float, float]:
    """How far the object ended from its place spot.

    Args:
        final_position: object centre at the end (m, (3,)).
        target_xy: place spot on the table (m, (2,)).
        rest_z: height of the object centre when it rests on the table (m).

    Returns:
        (horizontal distance to the spot, |z − rest_z|), both m.
    """
    p = np.asarray(final_position, dtype=float)
    xy = np.asarray(target_xy, dtype=float)
    if p.shape != (3,) or xy.shape != (2,) or not (np.all(np.isfinite(p)) and np.all(np.isfinite(xy))):
        raise ValueError(f"final_position must be 3 and target_xy 2 finite numbers, got {p!r}, {xy!r}")
    if not math.isfinite(rest_z):
        raise ValueError(f"rest_z must be finite, got {rest_z!r}")
    return float(np.hypot(*(p[:2] - xy))), float(abs(p[2] - rest_z))


def place_success(final_position: np.ndarray, target_xy: np.ndarray, rest_z: float, *, grasping: bool,
                  tol_xy: float = DEFAULT_PLACE_TOLERANCE, tol_z: float = DEFAULT_REST_TOLERANCE) -> bool:
    """True when the object ended released, resting on the table within ``tol_xy`` of the spot.

    Args:
        final_position: object centre at the end (m, (3,)).
        target_xy: place spot (m, (2,)).
        rest_z: resting height of the object centre (m).
        grasping: the gripper still holds the object at the end (then it was not placed).
        tol_xy: horizontal tolerance (m, > 0).
        tol_z: vertical tolerance (m, > 0).
    """
    if not (tol_xy > 0 and tol_z > 0):
        raise ValueError(f"tolerances must be positive, got {tol_xy!r}, {tol_z!r}")
    dxy, dz = place_error(final_position, target_xy, rest_z)
    return (not grasping) and dxy <= tol_xy and dz <= tol_z

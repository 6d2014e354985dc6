"""Trial metrics of the paper (Eqs. 33, 34) and for the robustness experiment.

Signals are sampled at the trial's control rate (1 kHz) and laid out as (N, 7): one row
per sample, one column per joint in the order ``[s0, s1, e0, e1, w0, w1, w2]``.

Eq. (33), total 2-norm error, is Σᵢ ‖eᵢ‖₂ with ‖eᵢ‖₂ = sqrt(Σₖ eᵢ[k]²) taken over the
trial's samples *without* normalisation by N or dt: it grows like √N, so it is only
comparable between trials of the same length and rate (20 s at 1 kHz, N = 20 000, in
the experiments). A constant error c on one joint gives c·√N. Eq. (34), total absolute
average torque, is Σᵢ |meanₖ τᵢ[k]|.

All functions are pure numpy and raise ``ValueError`` on wrong shapes, empty or
non-finite input.
"""

from __future__ import annotations

import math

import numpy as np

from of2.robot import N_JOINTS

__all__ = [
    "error_norm_per_joint",
    "total_error_norm",
    "abs_avg_torque_per_joint",
    "total_abs_avg_torque",
    "peak_deviation",
    "time_to_return",
    "saturation_fraction_per_joint",
    "spectral_peak",
    "joint_diagnostics",
]


def _joint_signal(name: str, x: np.ndarray) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != N_JOINTS or a.shape[0] < 1:
        raise ValueError(f"{name} must have shape (N, {N_JOINTS}) with N >= 1, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return a


def as_signal(name: str, x: np.ndarray) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 1 or a.shape[0] < 1:
        raise ValueError(f"{name} must have shape (N,) with N >= 1, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return a


def error_norm_per_joint(e: np.ndarray) -> np.ndarray:
    """‖eᵢ‖₂ = sqrt(Σₖ eᵢ[k]²) for each joint.

    Args:
        e: tracking error q_d − q, (N, 7) rad, one row per sample.

    Returns:
        (7,) rad.
    """
    a = _joint_signal("e", e)
    return np.sqrt(np.sum(a * a, axis=0))


def total_error_norm(e: np.ndarray) -> float:
    """Eq. (33): Σᵢ ‖eᵢ‖₂ over the 7 joints (rad), unnormalised (grows like √N).

    Args:
        e: tracking error q_d − q, (N, 7) rad.
    """
    return float(np.sum(error_norm_per_joint(e)))


def abs_avg_torque_per_joint(tau: np.ndarray) -> np.ndarray:
    """|meanₖ τᵢ[k]| for each joint.

    Args:
        tau: torque, (N, 7) N·m, one row per sample (uniformly sampled).

    Returns:
        (7,) N·m.
    """
    a = _joint_signal("tau", tau)
    return np.abs(np.mean(a, axis=0))


def total_abs_avg_torque(tau: np.ndarray) -> float:
    """Eq. (34): Σᵢ |meanₖ τᵢ[k]| over the 7 joints (N·m).

    Args:
        tau: torque, (N, 7) N·m.
    """
    return float(np.sum(abs_avg_torque_per_joint(tau)))


def _deviation(x: np.ndarray, target: float | np.ndarray) -> np.ndarray:
    a = as_signal("x", x)
    tgt = np.asarray(target, dtype=np.float64)
    if tgt.ndim != 0 and tgt.shape != a.shape:
        raise ValueError(f"target must be a scalar or have the shape of x {a.shape}, got {tgt.shape}")
    if not np.all(np.isfinite(tgt)):
        raise ValueError("target must be finite")
    return np.abs(a - tgt)


def peak_deviation(x: np.ndarray, target: float | np.ndarray) -> float:
    """max_k |x[k] − target[k]| (units of x).

    Args:
        x: one joint's signal, (N,), e.g. q_s0 in rad.
        target: scalar or (N,), e.g. the desired position.
    """
    return float(np.max(_deviation(x, target)))


def time_to_return(
    t: np.ndarray,
    x: np.ndarray,
    target: float | np.ndarray,
    tol: float = 0.01,
    t_ref: float | None = None,
) -> float:
    """Time from a reference instant until |x − target| enters ``tol`` for good.

    The peak is the first sample of largest |x − target| at or after ``t_ref`` (over
    the whole record if ``t_ref`` is None). The return instant is the first sample
    time after the peak from which |x − target| ≤ tol holds to the end of the record
    (the peak itself if it is already within tol).

    Args:
        t: sample times, (N,) s, non-decreasing.
        x: one joint's signal, (N,).
        target: scalar or (N,), same units as x.
        tol: band half-width (units of x), > 0. Default 0.01 (rad).
        t_ref: reference instant (s), e.g. when the push started; ``None`` measures
            from the peak.

    Returns:
        return instant − (t_ref if given else peak time), s; ``math.inf`` if the signal
        is outside the band at the last sample (never returned within the record).

    Raises:
        ValueError: shapes differ, non-finite input, tol ≤ 0, or no sample at/after t_ref.
    """
    ts = as_signal("t", t)
    dev = _deviation(x, target)
    if ts.shape != dev.shape:
        raise ValueError(f"t and x must have the same shape, got {ts.shape} and {dev.shape}")
    if np.any(np.diff(ts) < 0.0):
        raise ValueError("t must be non-decreasing")
    if isinstance(tol, bool) or not math.isfinite(float(tol)) or float(tol) <= 0.0:
        raise ValueError(f"tol must be positive and finite, got {tol!r}")
    start = 0
    if t_ref is not None:
        if not math.isfinite(float(t_ref)):
            raise ValueError(f"t_ref must be finite, got {t_ref!r}")
        start = int(np.searchsorted(ts, float(t_ref), side="left"))
        if start >= ts.shape[0]:
            raise ValueError(f"no samples at or after t_ref = {t_ref!r} (last sample at {float(ts[-1])!r})")
    k_peak = start + int(np.argmax(dev[start:]))
    outside = np.nonzero(dev[k_peak:] > float(tol))[0]
    if outside.size == 0:
        k_return = k_peak
    else:
        k_last_out = k_peak + int(outside[-1])
        if k_last_out == ts.shape[0] - 1:
            return math.inf
        k_return = k_last_out + 1
    origin = float(t_ref) if t_ref is not None else float(ts[k_peak])
    return float(ts[k_return]) - origin


# --- per-joint diagnostics ---------------------------------------------------------------
# What decides a trial's Eq. (33)/(34): which joint, how much of it is a limit cycle, how
# often the torque sits at its limit. Pure numpy, on the same (N, 7) arrays.

WRISTS = (4, 5, 6)  # w0, w1, w2 in the joint order
LIMIT_CYCLE_MIN_HZ = 5.0  # spectral peaks below this are the motion itself, not a cycle
# A joint's error is "dominated by a limit cycle" when the band around its peak above
# LIMIT_CYCLE_MIN_HZ carries at least this share of the error's varying part Σ (e − ē)²
# (its share of Σ e², mean included, is reported beside it).
LIMIT_CYCLE_DOMINANT_SHARE = 0.5
LIMIT_CYCLE_BAND = 0.25  # half-width of a peak's band, relative to its frequency
# A joint is "dominated by saturation" when its torque is at the limit this often.
SATURATION_DOMINANT_FRACTION = 0.2
SATURATION_TOLERANCE = 1e-6  # relative: |τ| ≥ (1 − tol)·τ_max counts as saturated


def saturation_fraction_per_joint(tau: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """Fraction of samples at which |τᵢ| is at its limit (within 1e-6 relative), (7,).

    Args:
        tau: torque, (N, 7) N·m.
        limit: effort limit per joint, (7,) N·m, > 0.
    """
    a = _joint_signal("tau", tau)
    lim = np.asarray(limit, dtype=np.float64)
    if lim.shape != (N_JOINTS,) or not np.all(np.isfinite(lim)) or np.any(lim <= 0.0):
        raise ValueError(f"limit must be {N_JOINTS} positive finite values, got {limit!r}")
    return np.mean(np.abs(a) >= lim * (1.0 - SATURATION_TOLERANCE), axis=0)


def spectral_peak(x: np.ndarray, dt: float, min_hz: float = LIMIT_CYCLE_MIN_HZ,
                  band_rel: float = LIMIT_CYCLE_BAND) -> dict:
    """Dominant spectral peak of one signal above ``min_hz``.

    The mean is removed and a Hann window applied before the FFT. The peak's band is
    f_peak·(1 ± ``band_rel``) (at least ± 2 bins): a limit cycle of a moving arm wanders
    in frequency, so its energy is spread over a few Hz, not one bin. Energies come from
    the window-corrected one-sided periodogram (Parseval), so a pure sine above
    ``min_hz`` gives shares near 1 and a slow drift shares near 0.

    Args:
        x: (N,) samples at a uniform period.
        dt: sample period (s), > 0.
        min_hz: lowest frequency considered (Hz).
        band_rel: half-width of the band relative to the peak frequency.

    Returns:
        ``{"freq_hz", "amplitude", "share", "share_varying"}``: the peak frequency (Hz),
        the amplitude of a sine carrying the band's energy (units of x), the band's share
        of Σ x² (mean included) and of Σ (x − mean)² (the varying part), each 0–1. All
        zero when N < 8 or nothing lies above ``min_hz``.
    """
    a = as_signal("x", x)
    if isinstance(dt, bool) or not math.isfinite(float(dt)) or float(dt) <= 0.0:
        raise ValueError(f"dt must be positive and finite, got {dt!r}")
    n = a.shape[0]
    zero = {"freq_hz": 0.0, "amplitude": 0.0, "share": 0.0, "share_varying": 0.0}
    total = float(np.sum(a * a))
    varying = float(np.sum((a - a.mean()) ** 2))
    if n < 8 or total == 0.0 or varying == 0.0:
        return zero
    w = np.hanning(n)
    spec = np.abs(np.fft.rfft((a - a.mean()) * w)) ** 2
    freqs = np.fft.rfftfreq(n, float(dt))
    # One-sided, window-corrected: Σ over bins ≈ Σ (x − mean)².
    power = spec / np.sum(w * w)
    power[1:] *= 2.0
    if n % 2 == 0:
        power[-1] /= 2.0
    above = np.flatnonzero(freqs >= min_hz)
    if above.size == 0:
        return zero
    k = int(above[np.argmax(power[above])])
    df = float(freqs[1] - freqs[0])
    half = max(2, int(round(band_rel * float(freqs[k]) / df)))
    lo, hi = max(int(above[0]), k - half), min(power.shape[0], k + half + 1)
    band = float(np.sum(power[lo:hi]))
    # Parabolic interpolation of the peak on the log spectrum (sub-bin frequency).
    freq = float(freqs[k])
    if 0 < k < power.shape[0] - 1 and power[k - 1] > 0 and power[k + 1] > 0 and power[k] > 0:
        l0, l1, l2 = np.log(power[k - 1]), np.log(power[k]), np.log(power[k + 1])
        den = l0 - 2.0 * l1 + l2
        if den != 0.0:
            freq += 0.5 * float((l0 - l2) / den) * df
    return {"freq_hz": float(freq), "amplitude": math.sqrt(2.0 * band / n), "share": min(1.0, band / total),
            "share_varying": min(1.0, band / varying)}


def joint_diagnostics(e: np.ndarray, tau: np.ndarray, limit: np.ndarray, dt: float) -> dict:
    """What decides each joint's share of Eqs. (33)/(34).

    Args:
        e: tracking error q_d − q, (N, 7) rad.
        tau: the controller's torque (N·m), (N, 7), the signal whose saturation counts.
        limit: effort limit (7,) N·m.
        dt: sample period (s).

    Returns:
        A JSON-ready map:

        * ``n`` samples, ``dt`` s;
        * ``error_norm`` (7,) Eq. (33) per joint (rad, unnormalised, ∝ √N) and
          ``error_rms`` (7,) rad (= error_norm/√N, comparable across N and rates);
        * ``torque_abs_avg`` (7,) Eq. (34) per joint (N·m);
        * ``saturation`` (7,) fraction of samples at the effort limit;
        * ``limit_cycle``: per joint ``{"error": peak, "torque": peak}`` (see
          :func:`spectral_peak`; the torque peak's amplitude is in N·m);
        * ``flags`` (7,) lists of words: ``"limit cycle f Hz …"`` when the error's peak
          carries ≥ LIMIT_CYCLE_DOMINANT_SHARE of its varying part, ``"saturated p %"`` when saturation ≥
          SATURATION_DOMINANT_FRACTION;
        * ``totals``: Eq. (33) and (34) with all joints and without the wrists (w0–w2),
          the error energy share of the wrists, and the share of all joints' Σ‖eᵢ‖₂ that
          sits in joints flagged for a limit cycle.
    """
    ea = _joint_signal("e", e)
    ta = _joint_signal("tau", tau)
    if ea.shape != ta.shape:
        raise ValueError(f"e and tau must have the same shape, got {ea.shape} and {ta.shape}")
    n = ea.shape[0]
    norm = error_norm_per_joint(ea)
    tabs = abs_avg_torque_per_joint(ta)
    sat = saturation_fraction_per_joint(ta, limit)
    cycles, flags = [], []
    for j in range(N_JOINTS):
        pe = spectral_peak(ea[:, j], dt)
        pt = spectral_peak(ta[:, j], dt)
        cycles.append({"error": pe, "torque": pt})
        words = []
        if pe["share_varying"] >= LIMIT_CYCLE_DOMINANT_SHARE:
            words.append(f"limit cycle {pe['freq_hz']:.0f} Hz, ±{pe['amplitude']:.3g} rad "
                         f"({100 * pe['share_varying']:.0f} % of the varying error, "
                         f"{100 * pe['share']:.0f} % of Σe²)")
        if sat[j] >= SATURATION_DOMINANT_FRACTION:
            words.append(f"saturated {100 * sat[j]:.0f} % of the time")
        flags.append(words)
    arm = [j for j in range(N_JOINTS) if j not in WRISTS]
    energy = np.sum(ea * ea, axis=0)
    cyc = [j for j in range(N_JOINTS) if cycles[j]["error"]["share_varying"] >= LIMIT_CYCLE_DOMINANT_SHARE]
    total = float(np.sum(norm))
    return {
        "n": int(n), "dt": float(dt),
        "error_norm": norm.tolist(), "error_rms": (norm / math.sqrt(n)).tolist(),
        "torque_abs_avg": tabs.tolist(), "saturation": sat.tolist(),
        "limit_cycle": cycles, "flags": flags,
        "totals": {
            "error_norm": total, "error_norm_without_wrists": float(np.sum(norm[arm])),
            "torque_abs_avg": float(np.sum(tabs)), "torque_abs_avg_without_wrists": float(np.sum(tabs[arm])),
            "wrist_error_energy_share": float(np.sum(energy[list(WRISTS)]) / np.sum(energy)) if np.sum(energy) else 0.0,
            "limit_cycle_error_norm_share": float(np.sum(norm[cyc]) / total) if total else 0.0,
            "limit_cycle_joints": [int(j) for j in cyc],
        },
    }

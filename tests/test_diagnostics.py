"""Per-joint diagnostics: spectral peak, saturation, limit-cycle flags, totals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from of2.metrics import (
    LIMIT_CYCLE_MIN_HZ,
    joint_diagnostics,
    saturation_fraction_per_joint,
    spectral_peak,
)
from of2.robot import EFFORT_LIMIT

DT = 0.001
T = np.arange(20000) * DT


def test_spectral_peak_of_a_sine_gives_its_frequency_amplitude_and_full_share():
    p = spectral_peak(0.05 * np.sin(2 * np.pi * 22.3 * T), DT)
    assert p["freq_hz"] == pytest.approx(22.3, abs=0.02)
    assert p["amplitude"] == pytest.approx(0.05, rel=1e-3)
    assert p["share"] == pytest.approx(1.0, abs=1e-3)
    assert p["share_varying"] == pytest.approx(1.0, abs=1e-3)


def test_spectral_peak_gathers_a_wandering_cycle_and_separates_a_mean_offset():
    f = 22.0 + 1.5 * np.sin(0.5 * T)  # frequency wanders ±1.5 Hz, as a cycle on a moving arm does
    x = 0.03 * np.sin(2 * np.pi * np.cumsum(f) * DT) + 0.03  # plus a constant offset
    p = spectral_peak(x, DT)
    assert p["freq_hz"] == pytest.approx(22.0, abs=2.0)
    assert p["share_varying"] > 0.95
    # Σx² = N(0.03²/2 + 0.03²): the cycle is a third of it
    assert p["share"] == pytest.approx(1 / 3, abs=0.03)


def test_spectral_peak_share_is_the_energy_ratio_beside_a_slow_motion():
    x = 0.05 * np.sin(2 * np.pi * 22.3 * T) + 0.3 * np.sin(T)
    p = spectral_peak(x, DT)
    assert p["freq_hz"] == pytest.approx(22.3, abs=0.02)
    # energy ratio of the two sines: 0.05² / (0.05² + 0.3²)
    assert p["share"] == pytest.approx(0.05**2 / (0.05**2 + 0.3**2), rel=0.02)
    assert p["share_varying"] == pytest.approx(p["share"], rel=0.02)


def test_spectral_peak_ignores_everything_below_the_floor():
    p = spectral_peak(np.sin(2 * np.pi * 1.0 * T), DT)
    assert p["freq_hz"] >= LIMIT_CYCLE_MIN_HZ
    assert p["share"] < 1e-3


def test_spectral_peak_refuses_bad_dt():
    with pytest.raises(ValueError, match="dt"):
        spectral_peak(np.zeros(100), 0.0)


def test_saturation_fraction_counts_samples_at_the_limit():
    tau = np.zeros((10, 7))
    tau[:3, 4] = 15.0
    tau[3:5, 4] = -15.0
    tau[:, 0] = 49.0  # below its 50 N·m limit
    np.testing.assert_allclose(saturation_fraction_per_joint(tau, EFFORT_LIMIT), [0, 0, 0, 0, 0.5, 0, 0])


def test_joint_diagnostics_flags_a_bang_bang_wrist_and_splits_totals():
    e = np.zeros((T.size, 7))
    tau = np.zeros((T.size, 7))
    e[:, 3] = 0.1 * np.sin(T)  # e1: the tracking motion, no cycle
    e[:, 5] = 0.02 * np.sin(2 * np.pi * 21.0 * T)  # w1: a 21 Hz cycle
    tau[:, 5] = 15.0 * np.sign(np.sin(2 * np.pi * 21.0 * T))  # bang-bang at the limit
    d = joint_diagnostics(e, tau, EFFORT_LIMIT, DT)
    assert d["n"] == T.size
    assert d["limit_cycle"][5]["error"]["freq_hz"] == pytest.approx(21.0, abs=0.05)
    assert d["limit_cycle"][5]["torque"]["freq_hz"] == pytest.approx(21.0, abs=0.05)
    assert d["saturation"][5] > 0.95
    assert any("limit cycle 21 Hz" in w for w in d["flags"][5])
    assert any("saturated" in w for w in d["flags"][5])
    assert d["flags"][3] == []
    norms = np.array(d["error_norm"])
    assert d["totals"]["error_norm"] == pytest.approx(norms.sum())
    assert d["totals"]["error_norm_without_wrists"] == pytest.approx(norms[:4].sum())
    assert d["totals"]["limit_cycle_error_norm_share"] == pytest.approx(norms[5] / norms.sum())
    assert d["totals"]["limit_cycle_joints"] == [5]
    np.testing.assert_allclose(d["error_rms"], norms / math.sqrt(T.size))


def test_joint_diagnostics_refuses_mismatched_shapes():
    with pytest.raises(ValueError, match="same shape"):
        joint_diagnostics(np.zeros((10, 7)), np.zeros((9, 7)), EFFORT_LIMIT, DT)

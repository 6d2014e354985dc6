"""Known answers for the science: Eq. (33) and Eq. (34) of a synthetic recording whose
error and torques are set by construction, through the project's whole path from an
MCAP file to the reported figures (recorder writer → recording.read_trial →
analysis.tracking_metrics → of2.metrics), and through the independent reader of
tests/independent.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from of2 import recording, robot, wire
from of2 import analysis
from services.recorder.writer import TrialWriter

from .independent import eq33_eq34

NAMES = list(robot.JOINT_NAMES)
N = 600          # samples with a reference
C = 0.0125       # rad: q_d − q on e1, constant
E1 = 3
# Controller torque per joint: a known mean plus a zero-mean sine over whole periods;
# signs mixed so that a missing |·| or a sum before the mean shows.
MEAN_TAU = np.array([1.5, -4.0, 0.25, -0.75, 2.0, -0.5, 0.125])
GRAVITY = np.array([0.0, -20.0, 1.0, 5.0, 0.0, 0.5, 0.0])


def _write_recording(path, *, missing_ref: tuple[int, ...] = (), extra_holding: int = 0, n: int = N,
                     t0: float = 0.0):
    """N + len(missing_ref) joint states at 1 kHz; every state but ``missing_ref`` has a
    Reference with q_d = q + C on e1 (q itself moves, so only the difference is known)."""
    total = n + len(missing_ref)
    with open(path, "wb") as f, TrialWriter(f, "of2", 1_700_000_000_000_000_000, {"spec": {"controller": "of2"}},
                                            foxglove=False) as w:
        for k in range(total):
            t = t0 + k * 0.001
            q = robot.PAPER_Q0.copy()
            q[E1] = 0.872 + 0.4 * math.sin(2 * math.pi * t)
            q[0] = 0.2 * math.cos(3 * t)
            wiggle = np.sin(2 * math.pi * k / 100.0)  # whole periods over N = 600 samples
            tau_c = MEAN_TAU + 0.3 * wiggle
            base = {"seq": k, "t": t, "trial_id": "known"}
            w.write(wire.JOINT_STATES, {**base, "names": NAMES, "position": q.tolist(), "velocity": [0.0] * 7,
                                        "effort": (tau_c + GRAVITY).tolist(), "commanded_effort": tau_c.tolist(),
                                        "gravity_model_effort": GRAVITY.tolist(), "mode": wire.TORQUE_MODE,
                                        "holding": k < extra_holding})
            if k in missing_ref:
                continue
            q_d = q.copy()
            q_d[E1] += C
            w.write(wire.REFERENCE, {**base, "q_d": q_d.tolist()})
    return path


def test_constant_error_on_one_joint_gives_c_sqrt_n(tmp_path):
    m = analysis.tracking_metrics(recording.read_trial(_write_recording(tmp_path / "k.mcap")))
    assert m["samples"] == N
    assert m["error_norm"] == pytest.approx(C * math.sqrt(N), rel=1e-12)  # 0.30619 rad
    per = np.array(m["error_norm_per_joint"])
    assert per[E1] == pytest.approx(C * math.sqrt(N), rel=1e-12)
    assert np.all(np.delete(per, E1) == 0.0)
    assert m["max_abs_error"] == pytest.approx(C, rel=1e-12)
    assert m["duration_s"] == pytest.approx(N * 0.001, rel=1e-9)


def test_torque_means_are_the_known_means(tmp_path):
    m = analysis.tracking_metrics(recording.read_trial(_write_recording(tmp_path / "k.mcap")))
    assert m["torque_controller"] == pytest.approx(np.abs(MEAN_TAU).sum(), abs=1e-12)  # 9.125 N·m
    assert m["torque_controller_per_joint"] == pytest.approx(np.abs(MEAN_TAU).tolist(), abs=1e-12)
    assert m["torque_total"] == pytest.approx(np.abs(MEAN_TAU + GRAVITY).sum(), abs=1e-12)  # 29.375 N·m
    assert m["torque_total_per_joint"] == pytest.approx(np.abs(MEAN_TAU + GRAVITY).tolist(), abs=1e-12)


def test_steps_without_reference_are_left_out(tmp_path):
    """States that no Reference answered do not count: still N samples, still C·√N."""
    path = _write_recording(tmp_path / "gaps.mcap", missing_ref=(N + 0, N + 1, N + 2))
    m = analysis.tracking_metrics(recording.read_trial(path))
    assert m["samples"] == N
    assert m["error_norm"] == pytest.approx(C * math.sqrt(N), rel=1e-12)


def test_holding_steps_are_counted(tmp_path):
    m = analysis.tracking_metrics(recording.read_trial(_write_recording(tmp_path / "h.mcap", extra_holding=7)))
    assert m["holding_steps"] == 7


def test_independent_reader_agrees_on_the_known_answer(tmp_path):
    """The test-side reader used on real trials (tests/independent.py) gets the known answer too."""
    ind = eq33_eq34(_write_recording(tmp_path / "k.mcap", missing_ref=(N,)))
    assert ind["samples"] == N
    assert ind["error_norm"] == pytest.approx(C * math.sqrt(N), rel=1e-12)
    assert ind["torque_controller"] == pytest.approx(np.abs(MEAN_TAU).sum(), abs=1e-12)


def test_duration_counts_from_the_first_referenced_step(tmp_path):
    """References from step 3 on: N samples, N ms, whatever the first step's time."""
    path = _write_recording(tmp_path / "late.mcap", missing_ref=(0, 1, 2))
    # _write_recording leaves out the listed seqs' references but writes N + 3 states
    m = analysis.tracking_metrics(recording.read_trial(path))
    assert m["samples"] == N
    assert m["duration_s"] == pytest.approx(N * 0.001, abs=1e-12)
    # a record that does not start at t = 0 (a late-joined or recovered file): the same
    m = analysis.tracking_metrics(recording.read_trial(_write_recording(tmp_path / "t0.mcap", t0=0.5)))
    assert m["duration_s"] == pytest.approx(N * 0.001, abs=1e-9)


@pytest.mark.parametrize("n, duration", [(1, 0.0), (2, 0.002)])
def test_duration_of_tiny_recordings(tmp_path, n, duration):
    m = analysis.tracking_metrics(recording.read_trial(_write_recording(tmp_path / "tiny.mcap", n=n)))
    assert m["samples"] == n and m["duration_s"] == pytest.approx(duration, abs=1e-12)
    assert m["error_norm"] == pytest.approx(C * math.sqrt(n), rel=1e-12)


def test_a_recording_without_references_is_refused(tmp_path):
    from of2.errors import RecordingError

    path = _write_recording(tmp_path / "noref.mcap", missing_ref=(0, 1, 2), n=0)
    with pytest.raises(RecordingError, match="no step has a reference; was a controller running"):
        analysis.tracking_metrics(recording.read_trial(path))

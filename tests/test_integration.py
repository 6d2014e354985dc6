"""End to end: three OS processes over real Zenoh on loopback, real MuJoCo,
real MCAP files read back with the mcap library.

The tracking bounds are set from measured values with a stated margin, and each
controller must also beat two trivial baselines (no control at all: zero torque on top
of the robot's gravity compensation; and holding q0 in position mode, i.e. ignoring the
reference) by a factor, so a bound cannot pass with a controller that does nothing.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from mcap.reader import make_reader

from of2 import robot, wire
from of2tools.run.trial import TrialSpec, run_trial

from .independent import eq33_eq34
from .kit import FakeController, start_sim_trial, unique_ns, wait_sim_done

pytestmark = pytest.mark.integration

DURATION = 2.0
N_STEPS = int(round(DURATION / 0.001))

# Eq. (33) over a 2 s trial at ω = 1 (SEA actuator, lockstep), measured on main at bab8a09:
# OF² 5.77 rad, PID 0.67 rad; zero torque 18.07, hold q0 18.06. Deterministic runs
# (lockstep, seed 0), so the margin covers model changes, not noise: 30 % over the measured
# value. When a deliberate model change moves a figure, re-measure and restate it here.
MEASURED = {"of2": 5.77, "pid": 0.67}
MARGIN = 1.3
# Each must beat both baselines by at least this factor (measured: OF² 3.1×, PID 27×).
BEATS_BASELINE_BY = {"of2": 2.5, "pid": 10.0}


def _check_recording(path, namespace, n_steps):
    # a tracking trial has no contacts and no robot-side efforts: those channels are not written at all
    unused = {wire.key(namespace, s) for s in (wire.CONTACTS, wire.ROBOT_EFFORTS)}
    streams = [wire.key(namespace, s) for s in wire.STREAM_KEYS if wire.key(namespace, s) not in unused]
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic for c in summary.channels.values()}
        assert set(streams) <= topics and not unused & topics
        counts = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
        seqs = {t: [] for t in streams}
        for _s, ch, msg in reader.iter_messages():
            if ch.topic in seqs and ch.topic != wire.key(namespace, wire.EVENTS):
                seqs[ch.topic].append(json.loads(msg.data)["seq"])
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    for suffix in (wire.JOINT_STATES, wire.JOINT_COMMAND, wire.REFERENCE, wire.TELEMETRY):
        topic = wire.key(namespace, suffix)
        assert counts[topic] == n_steps, topic
        assert sorted(seqs[topic]) == list(range(n_steps)), f"gaps or duplicates on {topic}"
    assert counts[wire.key(namespace, wire.EVENTS)] >= 1
    assert "of2.trial" in meta and "of2.summary" in meta
    channels = json.loads(meta["of2.summary"]["channels"])
    assert all(ch["gaps"] == 0 for ch in channels.values())


def _elbow_sine(t: np.ndarray, omega: float = 1.0) -> np.ndarray:
    """q_d(t) of the tracking experiment, (N, 7): e1 = q0_e1 + (π/6) sin(ωt), the rest q0."""
    q_d = np.tile(robot.PAPER_Q0, (t.size, 1))
    q_d[:, 3] = robot.PAPER_Q0[3] + (math.pi / 6) * np.sin(omega * t)
    return q_d


@pytest.fixture(scope="module")
def baselines(stack):
    """Eq. (33) of the two do-nothing controllers, answered from the test process over real
    Zenoh to the real sim: {"zero_torque": …, "hold_q0": …} (rad)."""
    _local, bus, _events, _out = stack
    policies = {"zero_torque": lambda st: (wire.TORQUE_MODE, [0.0] * 7),
                "hold_q0": lambda st: (wire.POSITION_MODE, robot.PAPER_Q0.tolist())}
    out = {}
    for name, policy in policies.items():
        fake = FakeController(bus, policy)
        try:
            trial_id = unique_ns(name)
            start_sim_trial(bus, trial_id, DURATION, config={"actuator": "sea"})
            summ = wait_sim_done(bus, 120.0)
            states = [s for s in fake.snapshot() if s["trial_id"] == trial_id]
        finally:
            fake.close()
        assert summ["published"] == N_STEPS and len(states) == N_STEPS
        t = np.array([s["t"] for s in states])
        q = np.array([s["position"] for s in states])
        e = _elbow_sine(t) - q
        out[name] = float(np.sqrt((e ** 2).sum(axis=0)).sum())
    return out


@pytest.mark.parametrize("controller", ["of2", "pid"])
def test_short_trial_end_to_end(stack, baselines, controller):
    local, bus, _events, out = stack
    spec = TrialSpec(controller=controller, omega=1.0, duration=DURATION)
    res = run_trial(spec, bus, out_dir=out, service_check=lambda: None)
    assert res.problems == []
    assert res.sim_summary["published"] == N_STEPS
    assert res.sim_summary["commands_applied"] == N_STEPS
    _check_recording(res.path, bus.namespace, N_STEPS)
    # Eq. (33)/(34) as reported equal the figures recomputed from the raw MCAP JSON by test code
    ind = eq33_eq34(res.path)
    assert ind["samples"] == res.metrics["samples"] == N_STEPS
    for k in ("error_norm", "torque_controller", "torque_total"):
        assert res.metrics[k] == pytest.approx(ind[k], rel=1e-9), k
    err = res.metrics["error_norm"]
    print(f"\nEq33 {controller}: {err:.4f}; baselines {baselines}")
    assert err < MEASURED[controller] * MARGIN, (err, MEASURED[controller])
    worst_ok = min(baselines.values()) / BEATS_BASELINE_BY[controller]
    assert err < worst_ok, (err, baselines)
    assert res.metrics["holding_steps"] == 0
    # No full collection of the sim's heap ran mid-trial (one walks ~130,000 objects, tens of ms
    # of stalled loop in realtime timing): the hot path frees what it makes.
    gcp = res.sim_summary["gc"]
    assert len(gcp["collections"]) == 3 and gcp["collections"][2] == 0, gcp


def test_baselines_do_not_track(baselines):
    """The baselines are what they claim: ~the reference's own swing, π/6 on e1 (≈ 18 rad over 2 s)."""
    t = np.arange(N_STEPS) * 0.001
    swing = float(np.sqrt(((_elbow_sine(t) - robot.PAPER_Q0) ** 2).sum(axis=0)).sum())
    for name, value in baselines.items():
        assert 0.8 * swing < value < 1.2 * swing, (name, value, swing)


def test_missing_service_is_named(tmp_path):
    """A trial against a bus with no services says what is absent instead of hanging
    (run_trial's own 5 s liveliness wait bounds it)."""
    from of2.bus import Bus, BusConfig
    from of2.errors import ServiceUnavailable

    with Bus(BusConfig(namespace="nobody-here")) as bus:
        with pytest.raises(ServiceUnavailable, match="sim"):
            run_trial(TrialSpec(duration=0.1), bus)

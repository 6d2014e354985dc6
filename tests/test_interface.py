"""Robot interface profiles (services/sim/interface.py): the SDK path's rate, delay and hold.

The unit tests drive InterfaceLink directly; the integration test runs baxter-sdk trials
over real Zenoh services and measures the state rate and the command latency back from
the MCAP file alone (of2.analysis.command_delays).
"""

from __future__ import annotations

import numpy as np
import pytest

from of2 import recording
from of2 import analysis
from of2tools.run.trial import TrialSpec, run_trial
from services.sim.interface import SDK_JITTER_S, SDK_LATENCY_S, InterfaceLink, InterfaceProfile

DT = 0.001


def _cmd(seq: int) -> dict:
    return {"seq": seq, "mode": 3, "command": [float(seq)] * 7}


def test_sdk_profile_has_the_documented_defaults():
    p = InterfaceProfile.named("baxter-sdk")
    assert (p.state_rate_hz, p.latency_s, p.jitter_s) == (100.0, SDK_LATENCY_S, SDK_JITTER_S)
    assert p.period_steps(DT) == 10 and p.control_dt(DT) == pytest.approx(0.01)
    assert InterfaceProfile.from_dict(None) == InterfaceProfile()  # ideal


@pytest.mark.parametrize("bad, match", [
    ({"name": "ros2"}, "interface must be one of"),
    ({"name": "baxter-sdk", "state_rate_hz": 2000.0}, "state_rate_hz"),
    ({"name": "ideal", "latency_s": 0.004}, "ideal interface"),
    ({"name": "baxter-sdk", "rate": 100}, "unknown interface option"),
])
def test_bad_profiles_are_refused(bad, match):
    with pytest.raises(ValueError, match=match):
        InterfaceProfile.from_dict(bad)


def test_a_rate_that_does_not_divide_1khz_is_refused():
    with pytest.raises(ValueError, match="does not divide"):
        InterfaceProfile.named("baxter-sdk", state_rate_hz=300.0).period_steps(DT)


def test_commands_act_after_the_latency_and_hold_in_between():
    link = InterfaceLink(InterfaceProfile.named("baxter-sdk", jitter_s=0.0), DT, seed=0)
    seen = []
    for k in range(40):
        if link.delivers(k):
            link.submit(_cmd(k // 10), k)
        cur = link.due(k)
        seen.append(None if cur is None else cur["seq"])
    # ⌈4.6 ms / 1 ms⌉ = 5 steps: state 0's command from step 5, state 1's from 15, … (zero-order hold)
    assert seen[:5] == [None] * 5
    assert seen[5:15] == [0] * 10 and seen[15:25] == [1] * 10 and seen[25:35] == [2] * 10
    assert link.delays == [5, 5, 5, 5]  # states 0–3 (state 3 acts from step 35)


def test_jitter_spreads_the_delay_over_the_documented_interval_and_newest_wins():
    link = InterfaceLink(InterfaceProfile.named("baxter-sdk", state_rate_hz=1000.0, latency_s=0.0046,
                                                jitter_s=0.003), DT, seed=4)
    current = []
    for k in range(3000):
        link.submit(_cmd(k), k)
        cur = link.due(k)
        current.append(-1 if cur is None else cur["seq"])
    d = np.array(link.delays)
    assert d.min() >= 5 and d.max() <= 8  # ⌈4.6 ms⌉ … ⌈7.6 ms⌉
    assert len(set(d.tolist())) >= 3  # jitter really spreads it
    assert link.superseded > 0  # some commands overtaken by a newer one were dropped
    assert np.all(np.diff(current) >= 0)  # the command in force never goes back to an older one


def test_same_seed_same_delays():
    def delays(seed: int) -> list[int]:
        link = InterfaceLink(InterfaceProfile.named("baxter-sdk"), DT, seed=seed)
        for k in range(2020):
            if link.delivers(k) and k < 2000:
                link.submit(_cmd(k // 10), k)
            link.due(k)
        return link.delays

    assert delays(1) == delays(1) and delays(1) != delays(2)


def test_trial_spec_refuses_an_sdk_interface_in_realtime():
    with pytest.raises(ValueError, match="lockstep"):
        TrialSpec(interface="baxter-sdk", timing="realtime")
    with pytest.raises(ValueError, match="divide 1000"):
        TrialSpec(interface="baxter-sdk", state_rate_hz=300.0)


@pytest.mark.integration
@pytest.mark.parametrize("controller", ["of2", "pid"])
def test_sdk_trial_over_the_services_records_its_rate_and_latency(stack, controller):
    local, bus, _events, out = stack
    spec = TrialSpec(controller=controller, duration=0.5, interface="baxter-sdk", state_rate_hz=100.0)
    res = run_trial(spec, bus, out_dir=out, service_check=lambda: None)
    assert res.problems == []
    data = recording.read_trial(res.path)
    np.testing.assert_allclose(np.diff(data.t), 0.01, atol=1e-9)  # the configured state rate
    assert data.seq.tolist() == list(range(50))
    iface = data.summary["extra"]["sim"]["interface"]  # the sim summary, in the recording's metadata
    assert iface["name"] == "baxter-sdk" and iface["period_steps"] == 10
    assert 5.0 <= iface["command_latency_ms"]["min"] <= iface["command_latency_ms"]["max"] <= 6.0
    assert data.trial["spec"]["interface"] == "baxter-sdk"


@pytest.mark.integration
def test_latency_is_measured_back_from_the_recording_at_1khz(stack):
    local, bus, _events, out = stack
    spec = TrialSpec(controller="of2", duration=0.5, interface="baxter-sdk", state_rate_hz=1000.0)
    res = run_trial(spec, bus, out_dir=out, service_check=lambda: None)
    assert res.problems == []
    d = analysis.command_delays(recording.read_trial(res.path))
    assert d.size > 300
    # 4.6 ms + U(0, 1 ms) on the robot's 1 ms tick: 5 or 6 steps, both seen
    assert set(np.round(d * 1000).astype(int).tolist()) == {5, 6}

"""The in-process engine against the three services: the same commands, bit for bit."""

from __future__ import annotations


import numpy as np
import pytest

from of2 import recording
from of2 import analysis
from of2.errors import TrialFailed
from of2tools.run.inprocess import ENGINE, engine_sim_config, run_inprocess
from of2tools.run.trial import TrialLifecycle, TrialSpec, plan_trial

DURATION = 0.3  # s: 300 steps, enough for OF²'s filter and the PID's rate limiter to act


# A non-ideal trial: the SDK interface at 200 Hz with a latency and jitter of its own (the
# seeded jitter stream must line up too), SEA hysteresis on every joint, the S1 spring.
SDK_HYSTERESIS = {"interface": "baxter-sdk", "state_rate_hz": 200.0, "interface_latency_s": 0.006,
                  "interface_jitter_s": 0.002, "s1_spring": True,
                  "effects": {"sea_hysteresis": (0.8,) * 4 + (0.2,) * 3}}
# A pick-and-place replay's scenario: the pick object on the table, a grasp (out of reach
# from the start pose: a miss, reported) and a release, the contact stream on.
PICK_PLACE = {"pick_object": True, "kind": "pick_place",
              "scenario": {"contacts": True, "grasps": [{"t": 0.05, "action": "grasp"},
                                                        {"t": 0.2, "action": "release"}]}}


@pytest.mark.integration
@pytest.mark.parametrize("controller,extra", [("of2", {}), ("pid", {}), ("of2", SDK_HYSTERESIS),
                                              ("pid", SDK_HYSTERESIS), ("of2", PICK_PLACE)],
                         ids=["of2", "pid", "of2-sdk-hysteresis", "pid-sdk-hysteresis", "of2-pick-place"])
def test_inprocess_commands_equal_the_services_bit_for_bit(stack, controller, extra, tmp_path):
    _local, bus, _events, out = stack
    spec = TrialSpec(controller=controller, omega=2.0, payload_kg=1.0, duration=DURATION, seed=3,
                     encoder_noise_std=1e-4, **extra)  # noise on: the seeded generator must line up too
    plan = plan_trial(spec)
    with TrialLifecycle(bus, plan, out_dir=out) as life:
        outcome = life.run()
    assert outcome.problems() == []
    svc = recording.read_trial(outcome.path)
    mine = run_inprocess(spec, record=tmp_path / "engine.mcap")
    eng = recording.read_trial(mine.path)
    n = int(round(DURATION * spec.state_rate_hz)) if spec.interface != "ideal" else int(round(DURATION / 0.001))
    for data in (svc, eng):
        assert data.commands["command"].shape == (n, 7)
    # bit for bit: equal as float64, no tolerance
    assert np.array_equal(svc.commands["seq"], eng.commands["seq"])
    assert np.array_equal(svc.commands["mode"], eng.commands["mode"])
    assert svc.commands["command"].tobytes() == eng.commands["command"].tobytes()
    assert svc.q.tobytes() == eng.q.tobytes()
    # the engine's own arrays are what its recording holds
    assert mine.data.commands["command"].tobytes() == eng.commands["command"].tobytes()
    assert mine.metrics == analysis.tracking_metrics(svc)
    assert eng.trial["engine"] == ENGINE
    # the commands move (a test that a zero trial would pass is no test)
    assert np.ptp(svc.commands["command"], axis=0).max() > 1e-3
    if spec.interface != "ideal":  # the interface's delays were the sim's, drawn alike
        hist = outcome.summary["interface"]["latency_steps_histogram"]
        assert mine.extra["summary"]["interface"]["latency_steps_histogram"] == hist
        assert set(hist) <= {"6", "7", "8"} and len(hist) > 1
    if spec.scenario is not None:  # the same contact stream and the same grasp events
        assert svc.contacts is not None and eng.contacts is not None
        for name, arr in svc.contacts.items():
            assert np.asarray(arr).tobytes() == np.asarray(eng.contacts[name]).tobytes(), name
        codes = [e.get("code") for e in svc.events if e.get("source") == "sim" and e.get("code") in
                 ("grasp", "grasp_missed", "release", "release_empty")]
        assert codes == [e.get("code") for e in eng.events if e.get("code") in
                         ("grasp", "grasp_missed", "release", "release_empty")]
        assert codes == ["grasp_missed", "release_empty"]


@pytest.mark.integration
def test_teaching_inprocess_equals_the_services(stack, tmp_path):
    """The zero-G demonstration (no controller, the operator pushing the hand) in-process
    moves the arm exactly as the sim service does."""
    from of2tools.run.inprocess import run_teach_inprocess
    from of2tools.paper.teach import TeachSpec, run_teach

    _local, bus, _events, out = stack
    spec = TeachSpec(duration=0.4)
    svc = recording.read_trial(run_teach(spec, bus, out_dir=out, service_check=lambda: None).path)
    mine = run_teach_inprocess(spec)
    assert svc.q.shape == mine.data.q.shape == (400, 7)
    assert svc.q.tobytes() == mine.data.q.tobytes()
    assert np.ptp(svc.q, axis=0).max() > 1e-4  # the operator moved the arm


def test_overrides_reach_the_model_and_bad_ones_are_refused():
    spec = TrialSpec(controller="of2", duration=0.05)
    soft = engine_sim_config(spec, {"sea": {"spring_stiffness": (843.0,) * 4 + (100.0,) * 3}})
    assert soft.sea.spring_stiffness[4] == 100.0 and soft.actuator == "sea"
    a = run_inprocess(spec)
    b = run_inprocess(spec, sim_overrides={"sea": {"spring_stiffness": (843.0,) * 4 + (100.0,) * 3}})
    assert a.metrics["error_norm"] != b.metrics["error_norm"]
    with pytest.raises(ValueError, match="unknown sim setting"):
        engine_sim_config(spec, {"sprng": 1})
    with pytest.raises(ValueError, match="sea"):
        engine_sim_config(spec, {"sea": {"stiff": 1}})
    with pytest.raises(ValueError, match="lockstep"):
        run_inprocess(TrialSpec(timing="realtime", duration=0.05))


def test_same_spec_same_trial():
    spec = TrialSpec(controller="pid", duration=0.1, encoder_noise_std=1e-4, seed=7)
    a, b = run_inprocess(spec), run_inprocess(spec)
    assert a.data.commands["command"].tobytes() == b.data.commands["command"].tobytes()
    assert a.metrics == b.metrics


def test_the_engines_arrays_are_what_its_recording_holds(tmp_path):
    """Every array of the engine's TrialData (written by the sim straight into the engine's
    rows) equals the same field read back from its MCAP (built from the messages), bit for bit."""
    spec = TrialSpec(controller="of2", duration=0.2, payload_kg=1.0, encoder_noise_std=1e-4, seed=2)
    mine = run_inprocess(spec, record=tmp_path / "engine.mcap")
    back = recording.read_trial(mine.path)
    for name in ("t", "q", "qdot", "effort", "commanded_effort", "gravity", "q_d", "holding"):
        a, b = getattr(mine.data, name), getattr(back, name)
        assert a.shape == b.shape and np.asarray(a).tobytes() == np.asarray(b).tobytes(), name
    assert mine.data.commands["command"].tobytes() == back.commands["command"].tobytes()
    # the five state fields are five different signals (a swapped row would show here)
    fields = [mine.data.q, mine.data.qdot, mine.data.effort, mine.data.commanded_effort, mine.data.gravity]
    assert all(not np.array_equal(x, y) for i, x in enumerate(fields) for y in fields[i + 1:])
    assert np.abs(mine.data.qdot).max() > 1e-3 and np.abs(mine.data.gravity).max() > 1.0

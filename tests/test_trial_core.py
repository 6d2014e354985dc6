"""The sim's trial core (services/sim/loops.py) over a scripted port: what the lockstep loop
asks of its port, and what it does with the answers. (The bus port and the in-process port
are tested against each other in tests/test_engine.py, over real Zenoh.)"""

from __future__ import annotations

import numpy as np

from of2 import robot, wire
from services.sim.loops import TrialCore
from services.sim.physics import BaxterSim, SimConfig


class ScriptedPort:
    """Answers state k with a zero torque, after ``silent[k]`` empty receives; records the
    core's questions. ``fault_after``: the number of ``answerer_fault`` calls after which it
    reports the answerer lost."""

    def __init__(self, silent: dict[int, int] | None = None, fault_after: int | None = None):
        self.t_pub = 0.0
        self.silent = dict(silent or {})
        self.fault_after = fault_after
        self.asked: list[tuple[int, float]] = []
        self.events: list[tuple[str, str]] = []
        self.published: list[tuple[int, bool]] = []
        self._k = -1

    def publish_state(self, k, holding):
        self._k = k
        self.published.append((k, holding))
        return 0.001 * k

    def publish_contacts(self, msg):
        pass

    def receive(self, timeout):
        if self.silent.get(self._k, 0) > 0:
            self.silent[self._k] -= 1
            return None
        if self._k < 0:
            return None
        k, self._k = self._k, -1
        return {"seq": k, "mode": wire.TORQUE_MODE, "command": [0.0] * robot.N_JOINTS, "_rx": 0.0}

    def reject(self, text, **data):
        raise AssertionError(f"nothing should be refused: {text}")

    def answerer_fault(self, seq, waited_s):
        self.asked.append((seq, waited_s))
        if self.fault_after is not None and len(self.asked) >= self.fault_after:
            return f"lost while waiting for state {seq}"
        return None

    def event(self, level, text, code, t, data):
        self.events.append((level, code))

    def aborted(self):
        return False

    def estop(self):
        return False


def _core(port: ScriptedPort, steps: int) -> TrialCore:
    sim = BaxterSim(SimConfig(actuator="rigid"))
    sim.reset(robot.PAPER_Q0)
    trial = {"trial_id": "t", "timing": "lockstep", "duration": steps * 0.001, "steps": steps, "health_limit": 1.0}
    return TrialCore(sim, trial, port)


def test_lockstep_waits_through_silence_and_steps_as_if_nothing_happened():
    quiet, paused = ScriptedPort(), ScriptedPort(silent={5: 3})
    a, b = _core(quiet, 20), _core(paused, 20)
    a.run()
    b.run()
    assert [k for k, _ in paused.asked] == [5, 5, 5]  # asked about the answerer while it waited, only then
    assert all(w1 <= w2 for (_, w1), (_, w2) in zip(paused.asked, paused.asked[1:]))  # the wait is one wait
    for core in (a, b):
        assert core.summary["step"] == 20 and core.summary["missed"] == 0 and core.summary["holding_steps"] == 0
    assert a.sim.state().position.tobytes() == b.sim.state().position.tobytes()
    assert "failed" not in b.summary and paused.events == []


def test_a_lost_answerer_fails_the_trial_holding_at_the_state_it_waited_for():
    port = ScriptedPort(silent={7: 100}, fault_after=2)
    core = _core(port, 20)
    core.run()
    s = core.summary
    assert s["failed"] == "lost while waiting for state 7" and s["holding"]
    assert s["step"] == 7 and s["commands_applied"] == 7  # state 7 went out; the sim never stepped past it
    assert port.published[-1] == (7, False)
    assert ("error", "trial_failed") in port.events
    assert np.array_equal(core.hold_q, core.sim.state().position)  # the arm holds where it is

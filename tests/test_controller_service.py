"""The controller service itself, in-process, over real Zenoh sessions on loopback: the
service on one session, the test acting as the sim on another (no process boundary
is needed to show these properties, so none is paid for).

Observer-free: OF² reads joint positions only. Streams of JointStates that differ only in
velocity, effort and the gravity-model torque must give bit-identical commands; a state
whose velocity is NaN is refused at the boundary (the codec's finiteness rule) and
changes nothing; a 1 mrad change of one position must change the command.
"""

from __future__ import annotations

import threading

import msgpack
import numpy as np
import pytest

from of2 import codec, robot, wire
from of2.bus import Bus, BusConfig, free_tcp_port
from services.controller.service import ControllerService

from .kit import unique_ns
from tests.kit import joint_state

N = 150


@pytest.fixture(scope="module")
def rig():
    """(controller service, the test's Bus): two Zenoh sessions, the test's listening."""
    ns = unique_ns("ctl")
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    with Bus(BusConfig(listen=(ep,), namespace=ns)) as test_bus, \
            Bus(BusConfig(connect=(ep,), namespace=ns), source="controller") as svc_bus:
        svc = ControllerService(svc_bus)
        assert not test_bus.wait_alive(["controller"], timeout=30.0)
        yield svc, test_bus
        svc.close()


class _Sim:
    """Publishes JointStates one at a time and collects the answering commands by seq."""

    def __init__(self, bus: Bus):
        self.bus = bus
        self.commands: dict[int, dict] = {}
        self._lock = threading.Lock()
        self._arrived = threading.Condition(self._lock)
        self._pub = bus.publisher(wire.JOINT_STATES)
        self._sub = bus.subscribe(wire.JOINT_COMMAND, self._on)

    def _on(self, _key: str, payload: bytes) -> None:
        c = codec.decode("JointCommand", payload)
        with self._arrived:
            self.commands[c["seq"]] = c
            self._arrived.notify_all()

    def send(self, st: dict, *, raw: bytes | None = None, answer: bool = True) -> None:
        self._pub.put_bytes(raw if raw is not None else codec.encode(st))
        if answer:
            with self._arrived:
                got = self._arrived.wait_for(lambda: st["seq"] in self.commands, timeout=10.0)
            assert got, f"no command for state {st['seq']}"

    def close(self) -> None:
        self._sub.undeclare()
        self._pub.undeclare()


def _positions(k: int) -> list[float]:
    q = robot.PAPER_Q0.copy()
    t = k * 0.001
    q += 0.02 * np.sin(3 * t + np.arange(7))
    return q.tolist()


def _run(rig, controller: str, trial_id: str, make_state, *, nan_before: tuple[int, ...] = ()) -> list[list[float]]:
    svc, bus = rig
    bus.request("controller", "configure", {"controller": controller, "trial_id": trial_id})
    bus.request("controller", "start", {})
    sim = _Sim(bus)
    try:
        for k in range(N):
            st = make_state(k, trial_id)
            if k in nan_before:
                bad = dict(st, velocity=[float("nan")] + st["velocity"][1:])
                sim.send(bad, raw=msgpack.packb(bad), answer=False)  # refused: must not step the law
            sim.send(st)
    finally:
        sim.close()
        stopped = bus.request("controller", "stop", {})
    assert stopped["published"] == N
    return [sim.commands[k]["command"] for k in range(N)], stopped


def _plain(k: int, trial_id: str) -> dict:
    st = joint_state(k, k * 0.001, trial_id)
    st["position"] = _positions(k)
    return st


def _noisy(seed: int):
    rng = np.random.default_rng(seed)

    def make(k: int, trial_id: str) -> dict:
        st = _plain(k, trial_id)
        st["velocity"] = rng.normal(0.0, 50.0, 7).tolist()
        st["effort"] = rng.normal(0.0, 30.0, 7).tolist()
        st["commanded_effort"] = rng.normal(0.0, 30.0, 7).tolist()
        st["gravity_model_effort"] = rng.normal(0.0, 10.0, 7).tolist()
        return st

    return make


@pytest.mark.parametrize("controller", ["of2", "pid"])
def test_commands_do_not_depend_on_velocity_or_effort(rig, controller):
    base, _ = _run(rig, controller, f"{controller}-a", _plain)
    other, stopped = _run(rig, controller, f"{controller}-b", _noisy(7), nan_before=(5, 60, 149))
    assert other == base  # bit for bit, every step
    assert stopped["rejected"] == {wire.JOINT_STATES: 3}  # the NaN-velocity states, refused
    assert any(abs(c) > 0.1 for cmd in base for c in cmd)  # the commands are not trivially zero


def test_a_position_change_does_change_the_command(rig):
    """The other half: the same test would pass for a law that ignores its input."""
    base, _ = _run(rig, "of2", "of2-c", _plain)

    def nudged(k: int, trial_id: str) -> dict:
        st = _plain(k, trial_id)
        st["position"][3] += 1e-3
        return st

    moved, _ = _run(rig, "of2", "of2-d", nudged)
    assert all(abs(m[3] - b[3]) > 1e-3 for m, b in zip(moved, base))

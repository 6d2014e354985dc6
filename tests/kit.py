"""The one set of test helpers: valid example messages (the one JointState factory),
synthetic recording streams, the service stack (every test that needs the three services
as processes gets them from :func:`service_stack`, through the ``stack`` fixture of
conftest.py), waiting on conditions, watching ``events``, answering the sim from the test
process, reading recordings back (through :func:`of2.recording.records`, the one reader),
and running services as client processes behind a router. Free ports come from
:func:`of2.bus.free_tcp_port`."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path
from contextlib import contextmanager
from typing import Callable, Iterable, Iterator

from mcap.records import Channel, Message, Metadata

from of2 import codec, recording, robot, wire
from of2.bus import Bus, BusConfig, free_tcp_port
from of2tools.deploy.local import LocalServices, service_args, service_command
from services.sim.model import build_mjcf

ROOT = Path(__file__).resolve().parents[1]
# Give-up bound for a stack to come up (imports of MuJoCo/Zenoh on a loaded 2-core machine).
STACK_START_TIMEOUT_S = 120.0
NAMES = list(robot.JOINT_NAMES)
ARM_MJCF = build_mjcf("rigid", table=True)  # the arm model an orchestrator sends with the recorder's open


# ------------------------------------------------------------------ example messages

def joint_state(seq: int = 0, t: float = 0.0, trial_id: str = "t", *, moving: bool = False) -> dict:
    """A valid JointState: the arm at the paper's q0 (``moving``: the elbow on the paper's
    sine at ω = 1 rad/s and s0 on a slow one, velocities growing with ``seq``)."""
    if not moving:
        return {"seq": seq, "t": t, "trial_id": trial_id, "names": NAMES, "position": robot.PAPER_Q0.tolist(),
                "velocity": [0.0] * 7, "effort": [0.5] * 7, "commanded_effort": [0.1] * 7,
                "gravity_model_effort": [0.4] * 7, "mode": 3, "holding": False}
    q = list(robot.PAPER_Q0)
    q[3] = 0.872 + (math.pi / 6) * math.sin(t)
    q[0] = 0.3 * math.sin(0.5 * t)
    return {"seq": seq, "t": t, "trial_id": trial_id, "names": NAMES, "position": q,
            "velocity": [0.01 * seq] * 7, "effort": [1.5] * 7, "commanded_effort": [0.5] * 7,
            "gravity_model_effort": [2.0] * 7, "mode": wire.TORQUE_MODE, "holding": False}


def joint_command(seq: int = 0, t: float = 0.0, mode: int = 3, trial_id: str = "t") -> dict:
    return {"seq": seq, "t": t, "trial_id": trial_id, "mode": mode, "names": NAMES, "command": [0.0] * 7}


EXAMPLES = {
    "JointState": joint_state(3, 0.003),
    "JointCommand": joint_command(3, 0.003),
    "Reference": {"seq": 3, "t": 0.003, "trial_id": "t", "q_d": robot.PAPER_Q0.tolist(), "qd_d": [0.0] * 7},
    "ControllerTelemetry": {"seq": 3, "t": 0.003, "controller": "of2", "e": [0.0] * 7, "e_f": [0.0] * 7,
                            "r_f": [0.0] * 7, "p": [0.0] * 7, "tau_d_hat": [0.0] * 7, "sgn": [0.0] * 7,
                            "tau": [0.0] * 7, "mode": 3, "command": [0.0] * 7},
    "ControllerOutput": {"trial_id": "t", "samples": [
        {"seq": k, "t": 0.001 * k, "controller": "of2", "e": [0.0] * 7, "e_f": [0.0] * 7, "r_f": [0.0] * 7,
         "p": [0.0] * 7, "tau_d_hat": [0.0] * 7, "sgn": [0.0] * 7, "tau": [0.0] * 7, "mode": 3,
         "command": [0.0] * 7, "q_d": robot.PAPER_Q0.tolist(), **({"qd_d": [0.0] * 7} if k % 2 else {})}
        for k in (3, 4)]},
    "Event": {"level": "info", "source": "sim", "text": "hello", "t_wall": time.time(), "code": "x", "t": 0.5,
              "data": {"k": 1}},
    "ContactState": {"seq": 3, "t": 0.003, "trial_id": "t", "arm_table": 0.0, "object_table": 1.96,
                     "arm_object": 0.5, "arm_floor": 0.0, "count": 4, "grasping": False,
                     "gripper_position": [0.6, -0.3, 0.1], "object_position": [0.65, -0.35, -0.175],
                     "external_force": [0.0, 30.0, 0.0], "external_torque": [0.0, 0.0, 0.0]},
    "RobotEfforts": {"seq": 3, "t": 0.003, "trial_id": "t", "names": NAMES, "commanded_effort": [0.1] * 7,
                     "actual_effort": [0.5] * 7, "gravity_model_effort": [0.4] * 7, "gravity_only": [0.4] * 7,
                     "hysteresis_model_effort": [0.0] * 7, "crosstalk_model_effort": [0.0] * 7},
    "ControlRequest": {"op": "status", "params": {}},
    "ControlReply": {"ok": True, "op": "status", "service": "sim", "data": {"running": False}},
}


def synthetic_stream(n: int, dt: float = 0.001, trial_id: str = "synthetic"):
    """(suffix, message) of n control steps: state, command, reference, telemetry each."""
    for k in range(n):
        t = k * dt
        st = joint_state(k, t, trial_id, moving=True)
        base = {"seq": k, "t": t, "trial_id": trial_id}
        tau = [0.1 * math.sin(t + j) for j in range(7)]
        yield wire.JOINT_STATES, st
        yield wire.JOINT_COMMAND, {**base, "mode": wire.TORQUE_MODE, "names": NAMES, "command": tau}
        yield wire.REFERENCE, {**base, "q_d": st["position"], "qd_d": [0.0] * 7}
        yield wire.TELEMETRY, {**base, "controller": "of2", "e": [1e-3] * 7, "e_f": [1e-4] * 7, "r_f": [0.0] * 7,
                               "p": [0.0] * 7, "tau_d_hat": [0.0] * 7, "sgn": [0.9] * 7, "tau": tau,
                               "mode": wire.TORQUE_MODE, "command": tau}


def event(text: str, level: str = "info", code: str | None = "test", t: float | None = None) -> dict:
    """A valid Event from the test."""
    msg = {"level": level, "source": "test", "text": text, "t_wall": 1.7e9}
    if code:
        msg["code"] = code
    if t is not None:
        msg["t"] = t
    return codec.validate("Event", msg)


def unique_ns(prefix: str) -> str:
    """A namespace no other test (or concurrent run) uses."""
    return f"{prefix}-{uuid.uuid4().hex[:8]}"


def wait_for(predicate: Callable[[], object], timeout: float, interval: float = 0.01):
    """Poll ``predicate`` until it returns something truthy (returned) or ``timeout`` s pass (None).

    The only polling helper of the suite; ``timeout`` is a give-up bound, never a check of speed."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() >= deadline:
            return None
        time.sleep(interval)


class EventLog:
    """Every valid ``events`` message seen by a bus, with its local arrival time."""

    def __init__(self, bus: Bus):
        self._lock = threading.Lock()
        self.items: list[tuple[float, dict]] = []
        self._sub = bus.subscribe(wire.EVENTS, self._on)

    def _on(self, key: str, payload: bytes) -> None:
        try:
            ev = codec.decode("Event", payload)
        except Exception:
            return
        with self._lock:
            self.items.append((time.monotonic(), ev))

    def with_code(self, code: str, source: str | None = None) -> list[dict]:
        with self._lock:
            return [e for _, e in self.items if e.get("code") == code and (source is None or e["source"] == source)]

    def wait_code(self, code: str, timeout: float, source: str | None = None) -> list[dict]:
        return wait_for(lambda: self.with_code(code, source), timeout) or []

    def close(self) -> None:
        self._sub.undeclare()


class FakeController:
    """Answers each JointState with ``policy(state) -> (mode, command)`` (or None: no answer),
    from the test process; keeps every state it saw."""

    def __init__(self, bus: Bus, policy: Callable[[dict], tuple[int, list[float]] | None]):
        self.policy = policy
        self._lock = threading.Lock()
        self.states: list[dict] = []
        self.sent = 0
        self._pub = bus.publisher(wire.JOINT_COMMAND, express=True)
        self._sub = bus.subscribe(wire.JOINT_STATES, self._on_state)

    def _on_state(self, key: str, payload: bytes) -> None:
        st = codec.decode("JointState", payload)
        with self._lock:
            self.states.append(st)
        answer = self.policy(st)
        if answer is None:
            return
        mode, command = answer
        self._pub.put({"seq": st["seq"], "t": st["t"], "trial_id": st["trial_id"], "mode": mode, "names": NAMES,
                       "command": [float(c) for c in command]})
        self.sent += 1

    def snapshot(self) -> list[dict]:
        with self._lock:
            return list(self.states)

    def close(self) -> None:
        self._sub.undeclare()
        self._pub.undeclare()


def start_sim_trial(bus: Bus, trial_id: str, duration: float, *, config: dict | None = None,
                    q0: Iterable[float] = robot.PAPER_Q0, **start) -> dict:
    """reset + start the sim alone (no controller configured): the test answers its states."""
    bus.request("sim", "reset", {"q0": [float(v) for v in q0], "config": config or {}})
    return bus.request("sim", "start", {"trial_id": trial_id, "duration": duration, **start})


def wait_sim_done(bus: Bus, timeout: float) -> dict:
    """The sim's summary once its trial is done; AssertionError after ``timeout`` s."""
    def done():
        summ = bus.request("sim", "status", {})["summary"]
        return summ if summ.get("done") else None

    summ = wait_for(done, timeout, interval=0.05)
    assert summ is not None, f"the sim's trial did not finish within {timeout} s"
    return summ


def read_messages(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    """topic → [(log_time, data)] of every channel (bus and viz/), in file order."""
    topics: dict[int, str] = {}
    out: dict[str, list[tuple[int, bytes]]] = {}
    for rec in recording.records(path):
        if isinstance(rec, Channel):
            topics[rec.id] = rec.topic
        elif isinstance(rec, Message):
            out.setdefault(topics[rec.channel_id], []).append((rec.log_time, bytes(rec.data)))
    return out


def read_json(path: Path, topic: str) -> list[dict]:
    """The JSON messages of one topic, in file order."""
    return [json.loads(d) for _lt, d in read_messages(path).get(topic, [])]


def read_recording(path: Path, namespace: str) -> tuple[dict[str, list[dict]], dict[str, dict]]:
    """(messages per bus key suffix in log-time order, metadata records with JSON-decoded values)."""
    prefix = namespace + "/"
    msgs: dict[str, list[dict]] = {}
    for topic, items in read_messages(path).items():
        if topic.startswith(prefix) and not topic.startswith(prefix + "viz/"):
            msgs[topic[len(prefix):]] = [json.loads(d) for _lt, d in sorted(items, key=lambda item: item[0])]
    meta = {r.name: {k: json.loads(v) for k, v in r.metadata.items()}
            for r in recording.records(path) if isinstance(r, Metadata)}
    return msgs, meta


class ClientServices:
    """sim, controller and recorder as ``of2 serve <name> --mode client --connect <router>``
    processes (optionally each with its own ``--config``), logs in ``log_dir``."""

    def __init__(self, endpoint: str, namespace: str, out_dir: Path, *, names: tuple[str, ...] = wire.SERVICES,
                 configs: dict[str, Path] | None = None):
        self.endpoint, self.namespace, self.out_dir = endpoint, namespace, Path(out_dir)
        self.log_dir = self.out_dir / "logs"
        self.names, self.configs = names, configs or {}
        self.procs: dict[str, subprocess.Popen] = {}

    def bus_config(self, name: str) -> BusConfig:
        return BusConfig(mode="client", connect=(self.endpoint,), namespace=self.namespace,
                         config_file=self.configs.get(name))

    def start(self, name: str) -> None:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        with open(self.log_dir / f"{name}.log", "ab") as log:
            self.procs[name] = subprocess.Popen(
                service_command(name, self.bus_config(name), service_args(self.out_dir).get(name, ())), cwd=ROOT, stdout=log,
                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env={**os.environ, "PYTHONUNBUFFERED": "1"})

    def log(self, name: str) -> str:
        path = self.log_dir / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def dead(self) -> dict[str, int]:
        return {n: p.returncode for n, p in self.procs.items() if p.poll() is not None}

    def __enter__(self) -> "ClientServices":
        for name in self.names:
            self.start(name)
        return self

    def stop(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.terminate()
        for p in self.procs.values():
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()

    def __exit__(self, *exc: object) -> None:
        self.stop()


class RouterProcess:
    """``of2 router --listen tcp/127.0.0.1:<port>`` as a process that can be stopped and
    started again on the same port."""

    def __init__(self, port: int | None = None, log_path: Path | None = None):
        self.port = port or free_tcp_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.log_path = log_path
        self.proc: subprocess.Popen | None = None

    def start(self) -> None:
        log = open(self.log_path, "ab") if self.log_path else subprocess.DEVNULL
        try:
            self.proc = subprocess.Popen([sys.executable, "-m", "of2tools.cli", "router", "--listen", self.endpoint],
                                         cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        finally:
            if self.log_path:
                log.close()
        from of2.bus import endpoint_reachable

        assert wait_for(lambda: endpoint_reachable(self.endpoint, timeout=0.2), 20.0, 0.05), "router did not start"

    def kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)

    def __enter__(self) -> "RouterProcess":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.kill()


@contextmanager
def service_stack(out: Path, prefix: str = "stack", *, services: tuple[str, ...] = wire.SERVICES,
                  extra_env: dict[str, str] | None = None) -> Iterator[tuple[LocalServices, Bus, "EventLog", Path]]:
    """The services as OS processes on a fresh namespace over loopback Zenoh, a client Bus
    and an EventLog: yields ``(local, bus, events, out)``; everything stopped on exit."""
    out = Path(out)
    with LocalServices(namespace=unique_ns(prefix), out_dir=out, services=services,
                       extra_env=extra_env) as local, Bus(local.bus) as bus:
        missing = bus.wait_alive(services, timeout=STACK_START_TIMEOUT_S)
        assert not missing, {m: local.log_tail(m) for m in missing}
        events = EventLog(bus)
        try:
            yield local, bus, events, out
        finally:
            events.close()

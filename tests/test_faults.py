"""Faults during trials: a controller killed (a lockstep trial fails at once; a realtime one
holds the arm and re-arms the restarted controller), the Zenoh router stopped and started
again, a service missing. Real service processes; facts read back from the MCAP.

(The recorder killed with SIGKILL and its file recovered is tested in tests/test_recover.py.)
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from typer.testing import CliRunner

from of2 import recording, robot, wire
from of2.bus import Bus, BusConfig
from of2.errors import TrialFailed
from of2tools.cli import app
from of2tools.run.trial import TrialSpec, run_trial

from .kit import ClientServices, service_stack, RouterProcess, read_recording, unique_ns, wait_for

pytestmark = pytest.mark.integration

# Realtime: the dead controller's last command is held for Baxter's 0.2 s command timeout
# before the watchdog holds the arm, so the arm reaches the trip moving (OF²'s SEA wrists at
# several rad/s) and overshoots while the hold brakes it; what is bound is where it ends up:
# every joint back on the held angles.
SETTLED = 0.005  # rad from the held angles, over the last 0.5 s of the hold
CONTROLLED_AFTER = 6000  # steps under the restarted controller before the test ends its trial (it may start
# from a hold at the wrists' limits, ~3 rad off the trajectory)
HELD_BEFORE_RESTART = 2000  # sim steps from the token's loss to the restart: 0.2 s to the trip, then a hold
# long enough to settle (earlier runs settled within 5 mrad in well under 1,000 steps) and to check it


def _in_thread(fn):
    box: dict = {}

    def target():
        try:
            box["result"] = fn()
        except BaseException as exc:
            box["error"] = exc

    th = threading.Thread(target=target, daemon=True)
    th.start()
    return th, box


def _trial_t(bus: Bus, label: str) -> float:
    st = bus.request("sim", "status", {})
    if not st["running"] or not st["summary"].get("trial_id", "").startswith(label + "-"):
        return 0.0
    return st["summary"].get("t", 0.0)


@pytest.fixture
def local(tmp_path):
    """A stack of its own for each test: these tests kill and restart its processes."""
    with service_stack(tmp_path, "faults") as (services, bus, _events, out):
        yield services, bus, out


def _kill_controller_mid_trial(local, spec: TrialSpec, restart: bool, at: float = 0.8):
    """Run ``spec`` in a thread and SIGKILL the controller once the sim is ``at`` s in. With
    ``restart``, start it again, and once the sim has applied :data:`CONTROLLED_AFTER`
    commands more than at the kill, stop the trial (a realtime trial otherwise runs its
    whole length, however long the restarted process takes to come up). Returns (the
    thread's box, token loss seen after s, wall s from the kill to the end of the trial)."""
    services, bus, out = local
    lost = threading.Event()
    when: dict[str, float] = {}

    def on_token(name, up):
        if name == "controller" and not up and "killed" in when:
            when.setdefault("lost", time.monotonic())
            lost.set()

    watch = bus.watch_alive(on_token)
    th, box = _in_thread(lambda: run_trial(spec, bus, out_dir=out))
    assert wait_for(lambda: _trial_t(bus, spec.label) >= at, 60.0, 0.01)
    when["killed"] = time.monotonic()
    services.kill("controller")
    assert lost.wait(10.0), "the controller's liveliness token did not go"
    if restart:
        # the arm must have held long enough to show it settles on the held angles before the
        # controller comes back: a warm restart on a quiet machine takes under a second, so
        # wait for HELD_BEFORE_RESTART steps of the sim's own count instead of trusting it
        status = bus.request("sim", "status", {})["summary"]
        applied, step_lost = status["commands_applied"], status["step"]
        assert wait_for(lambda: bus.request("sim", "status", {})["summary"]["step"]
                        >= step_lost + HELD_BEFORE_RESTART, 60.0, 0.05), "the sim stopped stepping"
        services.start("controller")
        assert wait_for(lambda: bus.request("sim", "status", {})["summary"]["commands_applied"]
                        >= applied + CONTROLLED_AFTER, 240.0, 0.05), "control never resumed"
        bus.request("sim", "stop", {})
    th.join(180)
    ended = time.monotonic()
    watch.undeclare()
    return box, when["lost"] - when["killed"], ended - when["killed"]


def _hold_after_kill(msgs):
    """The trip step, the resume step, the held states and the largest joint excursion from
    the angles held (until the sim left its hold, or the end). On a loaded
    machine may trip the 0.2 s watchdog briefly before the kill too: the kill's hold is the
    longest one."""
    states = msgs[wire.JOINT_STATES]
    holds = [e["data"]["step"] for e in msgs[wire.EVENTS] if e.get("code") == "watchdog_hold"]
    assert holds, "no watchdog_hold event in the recording"
    resumed = [e["data"]["step"] for e in msgs[wire.EVENTS] if e.get("code") == "watchdog_resume"]
    end = states[-1]["seq"] + 1
    spans = [(k, min([r for r in resumed if r > k], default=end)) for k in holds]
    k_trip, k_end = max(spans, key=lambda span: span[1] - span[0])
    by_seq = {s["seq"]: s for s in states}
    # the angles held: those at the trip, inside the joint limits (a wrist flung past its limit
    # by the dead controller's last torque is held at the limit, as Baxter clamps its targets)
    q_kill = np.clip(np.array(by_seq[k_trip]["position"]), robot.POSITION_LOWER, robot.POSITION_UPPER)
    held = [by_seq[k] for k in range(k_trip + 1, k_end) if k in by_seq]
    dev = np.array([np.abs(np.array(s["position"]) - q_kill) for s in held])  # (steps, 7)
    assert len(held) > 1000, f"held for {len(held)} steps only"
    assert dev[-500:].max() < SETTLED, f"the arm did not settle on the held angles: {dev[-500:].max(axis=0)} rad"
    return k_trip, k_end, held, dev


def test_controller_killed_mid_lockstep_trial_fails_it_at_once_the_arm_held(local):
    services, bus, out = local
    spec = TrialSpec(duration=20.0, label="kill")
    box, detect_s, took = _kill_controller_mid_trial(local, spec, restart=False)
    err = box.get("error")
    assert isinstance(err, TrialFailed), box
    assert "controller is gone" in str(err) and "arm holding" in str(err), str(err)
    assert took < detect_s + 2.0, f"the trial ended {took:.2f} s after the kill"
    summary = bus.request("sim", "status", {})["summary"]
    assert summary["done"] and summary["step"] < round(spec.duration / 0.001)
    assert summary["watchdog_trips"] == 0 and summary["commands_applied"] == summary["step"]
    kept = sorted(out.glob("kill-*.mcap"))
    assert len(kept) == 1
    assert recording.read_trial(kept[0]).summary["extra"]["aborted"] is True  # finished, and marked
    msgs, _ = read_recording(kept[0], services.namespace)
    states = msgs[wire.JOINT_STATES]
    assert states and not any(s["holding"] for s in states)  # never held and carried on
    print(f"\nFIGURE controller kill (lockstep): token loss seen after {detect_s * 1e3:.0f} ms; the trial "
          f"failed {took * 1e3:.0f} ms after the kill at t≈{summary['t']:.3f} s")


@pytest.mark.flaky(reruns=2)  # a wall-clock race under load (docs/testing.md, "Reruns")
def test_controller_killed_mid_realtime_trial_the_arm_holds_and_a_restart_resumes_control(local):
    services, bus, out = local
    # long enough for a restarted process to come up on a loaded machine (one took 28 s at a
    # load average of 29); the test stops the trial once control has resumed
    spec = TrialSpec(duration=300.0, timing="realtime", label="restart")
    box, _, _ = _kill_controller_mid_trial(local, spec, restart=True)
    assert "error" not in box, box.get("error")
    result = box["result"]
    assert any("controller lost" in p for p in result.problems), result.problems
    assert any("configured and started again" in p for p in result.problems), result.problems
    msgs, _ = read_recording(result.path, services.namespace)
    k_trip, k_resume, held, held_dev = _hold_after_kill(msgs)
    dev = held_dev.max(axis=0)
    assert all(s["holding"] and s["mode"] == wire.POSITION_MODE for s in held)
    assert k_resume < result.sim_summary["published"], "the sim never left its hold"
    states = {s["seq"]: s for s in msgs[wire.JOINT_STATES]}
    after = [states[k] for k in sorted(states) if k > k_resume]
    assert len(after) > 500 and all(s["mode"] == wire.TORQUE_MODE and not s["holding"] for s in after)
    # the restarted controller's law starts afresh at its first step: e_f(0) = 0, r_f(0) = 0
    tel = [m for m in msgs[wire.TELEMETRY] if m["seq"] > k_trip]
    first = tel[0]
    assert first["seq"] >= k_trip and np.allclose(first["e_f"], 0.0) and np.allclose(first["r_f"], 0.0)
    # and it tracks again: in the last second |e| stays within what an uninterrupted OF² trial
    # shows (≈ 0.2 rad at most, on the wrists), the shoulder and elbow much closer
    e_before = np.max([np.abs(m["e"]) for m in msgs[wire.TELEMETRY] if m["t"] < states[k_trip]["t"]], axis=0)
    e_tail = np.max([np.abs(m["e"]) for m in tel if m["t"] >= states[max(states)]["t"] - 1.0], axis=0)
    assert e_tail.max() < 0.3 and e_tail[:4].max() < 0.1, (e_tail, e_before)
    worst_from = np.maximum.accumulate(held_dev.max(axis=1)[::-1])[::-1]  # the largest excursion from step i on
    settled = int(np.argmax(worst_from < SETTLED))
    print(f"\nFIGURE controller restart (realtime): hold steps {k_trip}..{k_resume} ({len(held)} steps), settled "
          f"within {SETTLED * 1e3:g} mrad after {settled} steps; "
          f"max deviation while held (mrad) {np.round(dev * 1e3, 1).tolist()}; max |e| per joint before the kill "
          f"{np.round(e_before, 3).tolist()}, in the last second {np.round(e_tail, 3).tolist()} rad")


# ----------------------------------------------------------------------------- routed deployment


@pytest.fixture(scope="module")
def routed(tmp_path_factory):
    out = tmp_path_factory.mktemp("routed")
    with RouterProcess(log_path=out / "router.log") as router:
        ns = unique_ns("routed")
        with ClientServices(router.endpoint, ns, out) as services:
            cfg = BusConfig(mode="client", connect=(router.endpoint,), namespace=ns)
            with Bus(cfg) as bus:
                missing = bus.wait_alive(wire.SERVICES, timeout=60.0)
                assert not missing, {m: services.log(m)[-2000:] for m in missing}
            yield router, services, cfg, out


def test_router_restart_services_reconnect_and_say_so(routed):
    router, services, cfg, out = routed
    with Bus(cfg) as bus:
        assert run_trial(TrialSpec(duration=0.3), bus, out_dir=out).problems == []
    router.kill()
    assert wait_for(lambda: all("lost the bus" in services.log(n) for n in wire.SERVICES), 10.0), \
        "every service logs that it lost the bus"
    t_restart = time.monotonic()
    router.start()
    with Bus(cfg) as bus:
        missing = bus.wait_alive(wire.SERVICES, timeout=30.0)
        t_alive = time.monotonic() - t_restart
        assert not missing
        assert wait_for(lambda: all("reconnected to the bus" in services.log(n) for n in wire.SERVICES), 10.0)
        for name in wire.SERVICES:
            conn = bus.request(name, "status", {})["bus"]
            assert conn["linked"] and conn["disconnects"] >= 1 and conn["reconnects"] >= 1, (name, conn)
        outages = {n: bus.request(n, "status", {})["bus"]["last_outage_s"] for n in wire.SERVICES}
        result = run_trial(TrialSpec(duration=0.5), bus, out_dir=out)
        assert result.problems == []
    assert services.dead() == {}
    print(f"\nFIGURE router restart: all services alive again {t_alive:.2f} s after the router was restarted; "
          f"outage seen by each service (s): {outages}")


def test_a_missing_service_is_named_within_seconds(routed):
    router, _, cfg, out = routed
    ns = unique_ns("two")
    runner = CliRunner()
    with ClientServices(router.endpoint, ns, out / "two", names=("sim", "recorder")) as two:
        with Bus(cfg.with_(namespace=ns)) as bus:
            assert not bus.wait_alive(("sim", "recorder"), timeout=60.0), two.log("sim")[-2000:]
        t0 = time.monotonic()
        res = runner.invoke(app, ["trial", "tracking", "--duration", "0.2", "--connect", router.endpoint,
                                  "--namespace", ns, "--out", str(out)])
        took = time.monotonic() - t0
    assert res.exit_code == 1, res.output
    assert "not running" in res.output and "controller" in res.output
    assert "sim" not in res.output.split("not running")[1].split(".")[0]  # only the absent one is named
    assert took < 15.0
    assert "Traceback" not in res.output


def test_no_services_at_all_with_spawn_never(tmp_path):
    t0 = time.monotonic()
    res = CliRunner().invoke(app, ["trial", "tracking", "--duration", "0.2", "--spawn", "never",
                                   "--namespace", unique_ns("nobody"), "--out", str(tmp_path)])
    assert res.exit_code == 1, res.output
    for name in wire.SERVICES:
        assert name in res.output
    assert time.monotonic() - t0 < 15.0
    assert "Traceback" not in res.output

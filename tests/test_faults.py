"""Faults during trials: a controller killed (and restarted), the Zenoh router stopped and
started again, a service missing. Real service processes; facts read back from the MCAP.

(The recorder killed with SIGKILL and its file recovered is tested in tests/test_recover.py.)
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from typer.testing import CliRunner

from of2 import wire
from of2.bus import Bus, BusConfig
from of2tools.cli import app
from of2tools.run.trial import TrialSpec, run_trial

from .kit import ClientServices, service_stack, RouterProcess, read_recording, unique_ns, wait_for

pytestmark = pytest.mark.integration

# How far the arm may move once the controller is gone (rad). The gravity-loaded joints
# (s0 s1 e0 e1) must not sag; the light wrists may overshoot while the hold brakes the
# motion they had at the kill (the SEA wrists oscillate at several rad/s under OF²), and
# everything must settle back on the held angles.
HOLD_BOUND_ARM = 0.03
HOLD_BOUND_ANY = 0.1
SETTLED = 0.005  # rad from the held angles, 0.3 s after the trip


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


def _kill_controller_mid_trial(local, label: str, duration: float, restart: bool):
    services, bus, out = local
    lost = threading.Event()
    when: dict[str, float] = {}

    def on_token(name, up):
        if name == "controller" and not up and "killed" in when:
            when.setdefault("lost", time.monotonic())
            lost.set()

    watch = bus.watch_alive(on_token)
    spec = TrialSpec(duration=duration, label=label)
    th, box = _in_thread(lambda: run_trial(spec, bus, out_dir=out))
    assert wait_for(lambda: _trial_t(bus, label) >= 0.8, 60.0, 0.01)
    when["killed"] = time.monotonic()
    services.kill("controller")
    assert lost.wait(10.0), "the controller's liveliness token did not go"
    if restart:
        services.start("controller")
    th.join(180)
    watch.undeclare()
    assert "error" not in box, box.get("error")
    return box["result"], when["lost"] - when["killed"]


def _hold_after_kill(msgs):
    """Position of the last commanded step, and the largest joint excursion from it while
    the sim had no controller (until it left its hold, or the end)."""
    states = msgs[wire.JOINT_STATES]
    holds = [e for e in msgs[wire.EVENTS] if e.get("code") == "watchdog_hold"]
    assert holds, "no watchdog_hold event in the recording"
    k_trip = holds[0]["data"]["step"]
    resumed = [e["data"]["step"] for e in msgs[wire.EVENTS] if e.get("code") == "watchdog_resume"]
    k_end = resumed[0] if resumed else states[-1]["seq"] + 1
    by_seq = {s["seq"]: s for s in states}
    q_kill = np.array(by_seq[k_trip]["position"])
    held = [by_seq[k] for k in range(k_trip + 1, k_end) if k in by_seq]
    dev = np.array([np.abs(np.array(s["position"]) - q_kill) for s in held])  # (steps, 7)
    assert dev[:, :4].max() < HOLD_BOUND_ARM, f"shoulder/elbow moved {dev[:, :4].max(axis=0)} rad while held"
    assert dev.max() < HOLD_BOUND_ANY, f"a joint moved {dev.max(axis=0)} rad while held"
    if len(held) > 300:
        assert dev[300:].max() < SETTLED, "the arm did not settle on the held angles"
    return k_trip, k_end, held, dev.max(axis=0)


def test_controller_killed_mid_trial_the_arm_holds_and_the_trial_says_so(local):
    services, bus, out = local
    result, detect_s = _kill_controller_mid_trial(local, "kill", duration=2.0, restart=False)
    assert result.problems, "a trial that lost its controller must not be reported clean"
    assert any("controller lost" in p for p in result.problems)
    assert any("controller absent at the end" in p for p in result.problems)
    assert result.sim_summary["watchdog_trips"] == 1
    msgs, meta = read_recording(result.path, services.namespace)
    k_trip, k_end, held, dev = _hold_after_kill(msgs)
    assert len(held) > 500, "the rest of the trial was held"
    assert all(s["holding"] and s["mode"] == wire.POSITION_MODE for s in held)
    # lockstep: sim time stands still while the sim waits for the missing command, so
    # the hold starts at the very next step (the bounds are checked in _hold_after_kill)
    # every step before the trip had its command applied (the recorder may miss the last
    # one or two the killed controller had sent to the sim but not yet to it)
    assert result.sim_summary["commands_applied"] == k_trip
    assert 0 <= k_trip - 1 - max(c["seq"] for c in msgs[wire.JOINT_COMMAND]) <= 3
    print(f"\nFIGURE controller kill (lockstep): token loss seen after {detect_s * 1e3:.0f} ms; "
          f"hold from step {k_trip}; max deviation per joint while held (mrad) {np.round(dev * 1e3, 1).tolist()} "
          f"over {len(held)} steps")


@pytest.mark.flaky(reruns=2)  # a wall-clock race under load (docs/testing.md, "Reruns")
def test_controller_restarted_mid_trial_control_resumes(local):
    services, bus, out = local
    # 10 s: the held remainder runs at about real-time pace, and a restarted process may take
    # several seconds to come up on a loaded machine before > 500 controlled steps remain
    result, _ = _kill_controller_mid_trial(local, "restart", duration=10.0, restart=True)
    assert any("configured and started again" in p for p in result.problems), result.problems
    msgs, _ = read_recording(result.path, services.namespace)
    k_trip, k_resume, held, dev = _hold_after_kill(msgs)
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
    print(f"\nFIGURE controller restart: hold steps {k_trip}..{k_resume} ({len(held)} steps), "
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

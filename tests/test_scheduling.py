"""Real-time scheduling and CPU affinity by default where permitted (of2/service.py).

The calls that change scheduling run in child processes, so the test process itself is
never made real-time or pinned.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from of2 import service as sched

_PROBE = """
import json, logging, os, sys
logging.basicConfig(level=logging.INFO, stream=sys.stderr)
from of2.service import LOOP_SERVICES, cpu_affinity, realtime_priority, scheduling_of
name = sys.argv[1]
prio = realtime_priority(name) if name in LOOP_SERVICES else None  # as entry_point(realtime_loop=...)
cpus = cpu_affinity(name)
print(json.dumps({"prio": prio, "cpus": sorted(cpus) if cpus else None, "got": scheduling_of(os.getpid())}))
"""


def _probe(name: str, **env: str) -> tuple[dict, str]:
    full = {k: v for k, v in os.environ.items() if k not in (sched.RT_PRIORITY_ENV, sched.CPU_AFFINITY_ENV)}
    full.update(env)
    p = subprocess.run([sys.executable, "-c", _PROBE, name], capture_output=True, text=True, env=full, timeout=60)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1]), p.stderr


def test_priority_values():
    assert sched._parse_priority("") == sched.DEFAULT_RT_PRIORITY
    assert sched._parse_priority(" 50 ") == 50
    for off in ("0", "off", "OFF", "no", "false", "none"):
        assert sched._parse_priority(off) is None
    for bad in ("99", "-3", "high", "1.5"):
        assert sched._parse_priority(bad) is None


def test_cpu_lists():
    assert sched._parse_cpus("1") == {1}
    assert sched._parse_cpus("0,2-3") == {0, 2, 3}
    for bad in ("", "a", "3-1", "-1", "1,,2"):
        with pytest.raises(ValueError):
            sched._parse_cpus(bad)
    assert sched.loop_cpus({0, 1}) == {1}
    assert sched.loop_cpus({2, 5, 7}) == {7}
    assert sched.loop_cpus({3}) == {3}


def test_scheduling_of_this_process():
    got = sched.scheduling_of(os.getpid())
    assert got["policy"] in ("SCHED_OTHER", "SCHED_FIFO", "SCHED_RR", "SCHED_BATCH", "SCHED_IDLE")
    assert set(got["cpus"]) == os.sched_getaffinity(0)
    assert sched.scheduling_of(2 ** 22 + 12345) == {}  # no such process


def test_loop_services_ask_for_sched_fifo_by_default_and_say_when_refused():
    res, err = _probe("sim")
    if res["prio"] is not None:
        assert res["prio"] == sched.DEFAULT_RT_PRIORITY
        assert res["got"]["policy"] == "SCHED_FIFO" and res["got"]["priority"] == sched.DEFAULT_RT_PRIORITY
        assert "SCHED_FIFO priority" in err
    else:  # not permitted here: ordinary scheduling, and the log says so
        assert res["got"]["policy"] == "SCHED_OTHER"
        assert "real-time scheduling not permitted" in err


def test_off_and_other_services_keep_ordinary_scheduling():
    res, _ = _probe("sim", OF2_RT_PRIORITY="off", OF2_CPU_AFFINITY="off")
    assert res["prio"] is None and res["cpus"] is None and res["got"]["policy"] == "SCHED_OTHER"
    rec, _ = _probe("recorder")
    assert rec["prio"] is None and rec["got"]["policy"] == "SCHED_OTHER"


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs to split")
def test_default_affinity_puts_the_loop_on_one_cpu_and_leaves_the_recorder_free():
    allowed = os.sched_getaffinity(0)
    sim, _ = _probe("sim", OF2_RT_PRIORITY="off")
    ctrl, _ = _probe("controller", OF2_RT_PRIORITY="off")
    rec, _ = _probe("recorder")
    assert sim["cpus"] == ctrl["cpus"] == [max(allowed)] == sim["got"]["cpus"]
    assert rec["cpus"] is None and rec["got"]["cpus"] == sorted(allowed)


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs to split")
def test_an_explicit_cpu_list_pins_the_loop_there_and_the_recorder_elsewhere():
    allowed = sorted(os.sched_getaffinity(0))
    sim, _ = _probe("sim", OF2_RT_PRIORITY="off", OF2_CPU_AFFINITY=str(allowed[0]))
    rec, _ = _probe("recorder", OF2_CPU_AFFINITY=str(allowed[0]))
    assert sim["cpus"] == [allowed[0]] == sim["got"]["cpus"]
    assert rec["cpus"] == allowed[1:] == rec["got"]["cpus"]


def test_a_bad_cpu_list_leaves_the_service_unpinned():
    res, err = _probe("sim", OF2_RT_PRIORITY="off", OF2_CPU_AFFINITY="zero")
    assert res["cpus"] is None and "not a CPU list" in err
    res, err = _probe("sim", OF2_RT_PRIORITY="off", OF2_CPU_AFFINITY="4000")
    assert res["cpus"] is None and "names no CPU" in err


def test_gc_pauses_counts_each_generations_collections_and_resets():
    import gc

    from of2.service import GcPauses

    w = GcPauses()
    try:
        w.reset()
        gc.collect(2)
        gc.collect(0)
        s = w.snapshot()
        assert s["collections"][2] >= 1 and s["collections"][0] >= 1
        assert s["max_ms"][2] > 0 and s["total_ms"] >= s["max_ms"][2]
        w.reset()
        assert w.snapshot() == {"collections": [0, 0, 0], "max_ms": [0.0, 0.0, 0.0], "total_ms": 0.0}
    finally:
        w.close()
    gc.collect(2)
    assert w.snapshot()["collections"] == [0, 0, 0]  # closed: no longer hooked


def test_sim_and_controller_unhook_their_gc_pause_counter_when_closed():
    """Each service hooks a GcPauses into gc.callbacks; closing it takes the hook out, so
    services made and closed in one process (the suite, the tools) do not pile hooks up."""
    import gc
    import time

    from of2.bus import Bus, BusConfig
    from services.controller.service import ControllerService
    from services.sim.service import SimService

    n0 = len(gc.callbacks)
    with Bus(BusConfig(namespace=f"gc-hooks-{time.monotonic_ns()}")) as bus:
        for cls in (ControllerService, SimService):
            svc = cls(bus)
            assert len(gc.callbacks) == n0 + 1
            svc.close()
            assert len(gc.callbacks) == n0, cls.__name__


def test_tick_grid_is_on_time_until_an_overrun_then_restarts_at_the_wake_up():
    """Known answers: lateness under a period keeps the grid (the next tick is still due at
    t0 + k·dt, so the loop catches up within a tick); more than a period restarts it at the
    late wake-up, so the next tick is due one period after it, not at once."""
    g = sched.TickGrid(10.0, 0.001)
    assert g.due(0) == 10.0 and g.due(3) == pytest.approx(10.003)
    assert g.woke(0, 10.0000_2) == pytest.approx(2e-5)
    assert g.woke(1, 10.0019) == pytest.approx(0.0009)  # 0.9 ms late: kept (caught up next tick)
    assert g.overruns == 0 and g.due(2) == pytest.approx(10.002)
    assert g.woke(2, 10.007) == pytest.approx(0.005)  # a 5 ms stall: an overrun
    assert g.overruns == 1 and g.overrun_s == pytest.approx(0.005)
    assert g.due(2) == pytest.approx(10.007) and g.due(3) == pytest.approx(10.008)
    assert g.woke(3, 10.008_01) == pytest.approx(1e-5)  # on time against the restarted grid
    assert g.woke(4, 10.009 + 0.00099) == pytest.approx(0.00099)  # just under a period: not an overrun
    assert g.overruns == 1
    assert g.woke(5, 10.010 + 0.00101) == pytest.approx(0.00101)  # just over: the second
    assert g.overruns == 2 and g.overrun_s == pytest.approx(0.00601)


def test_tick_grid_refuses_a_bad_period():
    for t0, dt in ((0.0, 0.0), (0.0, -1e-3), (float("nan"), 1e-3), (0.0, float("inf"))):
        with pytest.raises(ValueError, match="period"):
            sched.TickGrid(t0, dt)

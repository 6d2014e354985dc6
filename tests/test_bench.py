"""of2 bench: the cheap parts run and report the documented structure (never timing)."""

from __future__ import annotations

import math
import time

import pytest

from of2tools.bench import harness as bench


def test_step_costs_are_positive_numbers():
    costs = bench.step_costs(n=50)
    assert set(costs) == {"of2_step_us", "pid_step_us", "firmware_position_step_us"}
    assert all(isinstance(v, float) and v > 0 and math.isfinite(v) for v in costs.values())


def test_inprocess_trial_runs_the_loop():
    r = bench.inprocess_trial(0.05)
    assert set(r) == {"realtime_factor", "step_us", "physics_share", "cpu_us_per_step", "trials_per_hour_per_core"}
    assert r["realtime_factor"] > 0 and 0 < r["physics_share"] <= 1
    assert r["cpu_us_per_step"] > 0
    # 20 s trials of 20,000 steps per hour of one core: exactly 3600 s / (20,000 × CPU per step)
    assert math.isclose(r["trials_per_hour_per_core"], 3600.0 / (20_000 * r["cpu_us_per_step"] * 1e-6), rel_tol=1e-9)


def test_inprocess_figures_are_the_median_of_an_odd_number_of_trials():
    r = bench.inprocess_trials(0.02, 3)
    assert len(r["trials"]) == 3
    for key in ("realtime_factor", "step_us", "physics_share", "cpu_us_per_step", "trials_per_hour_per_core"):
        assert r[key] == sorted(t[key] for t in r["trials"])[1], key
    # the CPU per step and the trials per hour come from the same (median) trial
    assert math.isclose(r["trials_per_hour_per_core"], 3600.0 / (20_000 * r["cpu_us_per_step"] * 1e-6), rel_tol=1e-9)
    with pytest.raises(ValueError, match="odd"):
        bench.inprocess_trials(0.02, 2)


def test_run_bench_reports_exactly_the_documented_keys(tmp_path):
    cfg = bench.BenchConfig(lockstep_s=0.05, step_samples=20, parts=("steps", "inprocess"), out_dir=tmp_path)
    stages = []
    fig, det = bench.run_bench(cfg, progress=lambda stage, f: stages.append((stage, f)))
    assert tuple(fig) == bench.KEYS
    measured = {"of2_step_us", "pid_step_us", "inprocess_realtime_factor", "inprocess_step_us",
                "inprocess_cpu_us_per_step", "inprocess_trials_per_hour_per_core", "inprocess_cpu_s_per_trial"}
    for key in measured:
        assert isinstance(fig[key], float) and fig[key] > 0
    # one 20 s trial's CPU: 20,000 steps of the in-process CPU per step
    assert math.isclose(fig["inprocess_cpu_s_per_trial"], 20_000 * fig["inprocess_cpu_us_per_step"] * 1e-6)
    assert [r["figure"] for r in fig["targets"]] == [t.key for t in bench.TARGETS]
    for key in set(bench.KEYS) - measured - {"cpu_count", "cpu_model", "machine", "targets"}:
        assert fig[key] is None, key  # not run: None, never a made-up number
    assert isinstance(fig["cpu_count"], int) and fig["cpu_model"] and fig["machine"]
    assert {"steps", "inprocess"} <= set(det)
    assert stages and all(0.0 <= f <= 1.0 for _, f in stages)
    rows = bench.check_targets(fig)
    assert [k for k, _, _ in rows] == [t.key for t in bench.TARGETS]
    met = dict((k, m) for k, _, m in rows)
    assert met["loop_rtt_us_p50"] is None and met["recorder_lost"] is None
    assert isinstance(met["of2_step_us"], bool)


def test_targets_carry_this_runs_floor_and_the_ratio_to_it():
    fig = {k: None for k in bench.KEYS}
    fig.update(realtime_deadline_miss_ratio=0.03, realtime_floor_rtt_miss_ratio=0.02,
               realtime_loop_rtt_us_p50=400.0, realtime_floor_rtt_us_p50=250.0,
               cpu_us_per_step_total=700.0, inprocess_cpu_us_per_step=35.0, recorder_msgs_per_s=20000.0,
               recorder_offered_msgs_per_s=50000.0)
    rows = {r["figure"]: r for r in bench.target_rows(fig)}
    miss = rows["realtime_deadline_miss_ratio"]
    assert (miss["floor"], miss["ratio"], miss["met"]) == (0.02, 1.5, True)  # ≤ 2 × its floor
    rtt = rows["realtime_loop_rtt_us_p50"]
    assert (rtt["floor_key"], rtt["ratio"], rtt["met"]) == ("realtime_floor_rtt_us_p50", 1.6, False)  # > 1.3 ×
    cpu = rows["cpu_us_per_step_total"]
    assert (cpu["ratio"], cpu["met"]) == (20.0, False)  # an absolute bound; the floor only reported
    assert rows["recorder_msgs_per_s"]["ratio"] == 0.4 and rows["recorder_msgs_per_s"]["met"] is False
    assert rows["idle_cpu_percent"]["met"] is None  # not measured: never met
    fig["realtime_floor_rtt_miss_ratio"] = None
    assert {r["figure"]: r for r in bench.target_rows(fig)}["realtime_deadline_miss_ratio"]["met"] is None


def test_the_table_renders_a_partial_run(tmp_path):
    from rich.console import Console

    from of2tools.commands.bench import bench_table

    fig = {k: None for k in bench.KEYS}
    fig.update(bench.machine_info(), of2_step_us=5.0, zenoh_rtt_us_p50=100.0, loop_rtt_us_p50=120.0)
    console = Console(record=True, width=100)
    console.print(bench_table(fig, {}))
    text = console.export_text()
    assert "1.20× = 120.0 µs" in text and "of2_step_us" in text


def test_quick_config_and_validation():
    q = bench.BenchConfig.quick()
    assert q.lockstep_s == 5.0 and q.realtime_s == 10.0
    with pytest.raises(ValueError, match="part"):
        bench.BenchConfig(parts=("warp",))
    with pytest.raises(ValueError, match="lockstep_s"):
        bench.BenchConfig(lockstep_s=0.0)


def test_sample_state_is_a_valid_joint_state():
    from of2 import codec

    msg = bench.sample_state(7, 0.007)
    assert codec.decode("JointState", codec.encode(msg)) == msg


def test_derived_figures_follow_their_definitions():
    fig = {k: None for k in bench.KEYS}
    fig.update(zenoh_rtt_us_p50=200.0, loop_rtt_us_p50=300.0, inprocess_step_us=50.0, lockstep_realtime_factor=2.0)
    bench.derive(fig, {})
    assert fig["loop_rtt_ratio"] == 1.5
    assert fig["lockstep_floor_factor"] == 1000.0 / 250.0  # 1 ms of sim time per (rtt + step)
    assert fig["lockstep_floor_ratio"] == 2.0 / 4.0
    # the in-process step's CPU time, where measured, is the step of the floor (see _derived)
    cpu = {k: None for k in bench.KEYS}
    cpu.update(zenoh_rtt_us_p50=200.0, inprocess_step_us=400.0, inprocess_cpu_us_per_step=50.0)
    bench.derive(cpu, {})
    assert cpu["lockstep_floor_factor"] == 1000.0 / 250.0
    partial = {k: None for k in bench.KEYS}
    partial.update(zenoh_rtt_us_p50=200.0)
    bench.derive(partial, {})
    assert partial["lockstep_floor_factor"] is None and partial["loop_rtt_ratio"] is None


def test_bench_config_scheduling_options():
    assert bench.BenchConfig(rt_priority=0).rt_priority == 0
    with pytest.raises(ValueError, match="rt_priority"):
        bench.BenchConfig(rt_priority=99)
    with pytest.raises(ValueError, match="cpu_affinity"):
        bench.BenchConfig(cpu_affinity=1)


def test_median_figures_of_several_runs():
    """--repeat: each numeric figure is the median over the runs that measured it; a figure no
    run measured stays None; every run is kept; the machine line says what the medians are of."""
    def run(i: int, rtt, lost) -> dict:
        fig = {k: None for k in bench.KEYS}
        fig.update(cpu_count=2, cpu_model="cpu", machine=f"run {i}", scheduling={"sim": i}, scale={"i": i},
                   zenoh_rtt_us_p50=rtt, recorder_lost=lost)
        return fig

    runs = [run(0, 100.0, 0), run(1, 300.0, 2), run(2, 150.0, None)]
    fig = bench.median_figures(runs)
    assert fig["zenoh_rtt_us_p50"] == 150.0  # median of 100, 300, 150
    assert fig["recorder_lost"] == 1.0  # median of the two runs that measured it
    assert fig["loop_rtt_us_p50"] is None
    assert fig["scheduling"] == {"sim": 2} and fig["scale"] == {"i": 2} and fig["cpu_count"] == 2
    assert fig["machine"] == "median of 3 runs; last run: run 2"
    assert fig["repeat"] == 3 and [r["zenoh_rtt_us_p50"] for r in fig["runs"]] == [100.0, 300.0, 150.0]
    loop = {r["figure"]: r for r in fig["targets"]}["loop_rtt_us_p50"]
    assert loop["floor"] == 150.0 and loop["met"] is None  # the median floor; no loop figure measured
    assert set(bench.KEYS) <= set(fig)
    with pytest.raises(ValueError, match="at least one run"):
        bench.median_figures([])


def test_repeat_is_bounded_on_the_command_line():
    from typer.testing import CliRunner

    from of2tools.cli import app

    for bad in ("0", "21"):
        res = CliRunner().invoke(app, ["bench", "--repeat", bad])
        assert res.exit_code == 2 and "--repeat" in res.output


def test_the_tick_floor_helper_reports_every_tick_with_the_sims_scheduling():
    """The realtime floor's helper process runs its ticks and reports their lateness: a
    share of ticks in [0, 1] that agrees with its own jitter (no tick late by more than the
    maximum; when the maximum is under the deadline, no miss)."""
    r = bench.tick_floor(0.2)
    assert r["ticks"] == 200
    j = r["jitter_us"]
    assert 0.0 <= j["p50"] <= j["p99"] <= j["max"]
    assert 0.0 <= r["miss_ratio"] <= 1.0
    if j["max"] <= bench.FLOOR_LATE_S * 1e6:
        assert r["miss_ratio"] == 0.0
    else:
        assert r["miss_ratio"] >= 1 / 200
    assert set(r["scheduling"]) >= {"policy", "cpus"}  # what it got, as for the services


def test_rt_neighbours_finds_a_real_time_process_on_the_loops_cpus_only():
    """A real SCHED_FIFO child process is found when it may run on the CPUs asked about,
    and not when excluded or pinned elsewhere; an ordinary process never is."""
    import os
    import subprocess
    import sys

    cpus = sorted(os.sched_getaffinity(0))
    code = "import sys, time; sys.stdout.write('up\\n'); sys.stdout.flush(); time.sleep(30)"
    rt = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE)
    plain = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE)
    try:
        rt.stdout.readline(), plain.stdout.readline()
        try:
            os.sched_setaffinity(rt.pid, {cpus[0]})
            os.sched_setscheduler(rt.pid, os.SCHED_FIFO, os.sched_param(1))
        except PermissionError:
            pytest.skip("SCHED_FIFO is not permitted here (needs CAP_SYS_NICE)")
        found = bench.rt_neighbours({cpus[0]}, exclude=set())
        assert rt.pid in found and plain.pid not in found
        assert found[rt.pid]["policy"] == "SCHED_FIFO" and found[rt.pid]["priority"] == 1
        assert found[rt.pid]["cpus"] == [cpus[0]]
        assert rt.pid not in bench.rt_neighbours({cpus[0]}, exclude={rt.pid})
        others = set(cpus) - {cpus[0]}
        if others:
            assert rt.pid not in bench.rt_neighbours(others, exclude=set())
    finally:
        for p in (rt, plain):
            p.kill()
            p.wait()


def test_the_ping_pong_takes_another_port_when_its_free_port_was_taken(monkeypatch):
    """free_tcp_port's port can be taken by someone else before the ping helper listens on
    it (a bench run lost its whole result that way on the shared machine): the helper then
    exits with its own code and zenoh_rtt tries a fresh port. Here the first port offered is
    held by a real listening socket."""
    import socket

    from of2.bus import free_tcp_port

    held = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    held.bind(("127.0.0.1", 0))
    held.listen()
    ports = [held.getsockname()[1]]
    offered = []

    def next_port():
        p = ports.pop(0) if ports else free_tcp_port()
        offered.append(p)
        return p

    from of2tools.bench import helpers  # where zenoh_rtt takes its ports

    monkeypatch.setattr(helpers, "free_tcp_port", next_port)
    try:
        r = bench.zenoh_rtt(n=20)
    finally:
        held.close()
    assert len(offered) == 2 and offered[0] != offered[1]
    assert r["p50"] > 0 and r["payload_bytes"] > 0


def test_the_paced_ping_pong_sends_one_ping_a_period_and_counts_round_trips_over_the_deadline():
    """The realtime transport floor: pings at t0 + i·period (200 warm-up pings included), so
    the run lasts at least that long; the deadline share agrees with the percentiles."""
    n, period = 50, 0.002
    t0 = time.monotonic()
    r = bench.zenoh_rtt(n=n, period_s=period)
    assert time.monotonic() - t0 >= (n + 200 - 1) * period
    assert r["period_us"] == 2000 and 0.0 < r["p50"] <= r["p99"]
    assert 0.0 <= r["miss_ratio"] <= 1.0
    if r["p50"] > bench.FLOOR_LATE_S * 1e6:
        assert r["miss_ratio"] >= 0.5
    if r["p99"] <= bench.FLOOR_LATE_S * 1e6:
        assert r["miss_ratio"] <= 1 / n  # at most the one sample above the interpolated p99
    back_to_back = bench.zenoh_rtt(n=20)
    assert back_to_back["period_us"] == 0
    for bad in (-0.001, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="period_s"):
            bench.zenoh_rtt(n=5, period_s=bad)


def test_a_repeat_keeps_the_runs_that_finished_and_names_the_lost_one(monkeypatch):
    """--repeat 3 with the second run failing (as a port race once made it): the command
    still reports the median of the two that finished, names the lost run in the output and
    under failed_runs in the JSON; all runs failing is an error that says why."""
    import json

    from typer.testing import CliRunner

    from of2tools.cli import app

    calls = []

    def fake_run(cfg, progress):
        calls.append(cfg)
        if len(calls) == 2:
            raise RuntimeError("the ping helper ended without a result (exit code 1)")
        fig = {k: None for k in bench.KEYS}
        fig.update(bench.machine_info(), of2_step_us=float(len(calls)))
        return fig, {}

    monkeypatch.setattr(bench, "run_bench", fake_run)
    res = CliRunner().invoke(app, ["bench", "--quick", "--repeat", "3", "--json"])
    assert res.exit_code == 0, res.output
    assert "run 2 of 3 could not finish" in res.output
    out = json.loads(res.stdout[res.stdout.index("{"):])
    assert out["repeat"] == 2 and out["of2_step_us"] == 2.0  # median of runs 1 and 3
    assert out["failed_runs"] == ["run 2 of 3: the ping helper ended without a result (exit code 1)"]

    def always_fail(cfg, progress):
        raise RuntimeError("no port")

    monkeypatch.setattr(bench, "run_bench", always_fail)
    res = CliRunner().invoke(app, ["bench", "--quick", "--repeat", "2"])
    assert res.exit_code != 0 and "no bench run could finish" in res.output


def test_per_service_figures_are_read_from_the_parts_details():
    """The table's rows: each per-service figure from where the trials part puts it."""
    from of2tools.bench.figures import FIGURES, read

    det = {"rss_peak_mb": {"sim": 200.0, "controller": 170.0, "recorder": 120.0},
           "lockstep": {"cpu_us_per_step": {"sim": 240.0, "controller": 220.0, "recorder": 230.0}}}
    fig = {f.key: read(det, f.row) for f in FIGURES if f.row is not None}
    assert (fig["rss_peak_mb_sim"], fig["rss_peak_mb_controller"], fig["rss_peak_mb_recorder"]) == (200.0, 170.0, 120.0)
    assert fig["cpu_us_per_step_recorder"] == 230.0 and fig["zenoh_rtt_us_p50"] is None
    full = {k: None for k in bench.KEYS} | fig
    bench.derive(full, det)
    assert full["cpu_us_per_step_total"] == 690.0

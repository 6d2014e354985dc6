"""Lockstep is deterministic whatever the machine does: a busy machine and a controller
stopped for a while change nothing; one lost for longer than the health limit fails the
trial loudly; a recorder that goes stops the trial at once.

Real services as OS processes over Zenoh on loopback, real MuJoCo, recordings read back
through of2.recording; the in-process engine through `of2 sweep`.
"""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from of2 import recording, wire
from of2.errors import TrialFailed
from of2tools.cli import app
from of2tools.recordings.recover import recover_file
from of2tools.run.trial import TrialSpec, run_trial

from .kit import service_stack, wait_for

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[1]
BUSY_LOOPS = 3
STOP_S = 2.0  # the controller SIGSTOPped this long in the middle of the loaded trial


@contextlib.contextmanager
def busy_machine(n: int = BUSY_LOOPS):
    """``n`` processes spinning on the CPU for the length of the block."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        yield
    finally:
        for p in procs:
            p.kill()
            p.wait()


def _sim_t(bus, trial_label: str) -> float:
    st = bus.request("sim", "status", {})
    if not st["running"] or not st["summary"].get("trial_id", "").startswith(trial_label + "-"):
        return 0.0
    return float(st["summary"].get("t", 0.0))


class _Background:
    def __init__(self, fn):
        self.result = self.error = None
        self.t_end: float | None = None

        def run():
            try:
                self.result = fn()
            except BaseException as exc:  # the test inspects it
                self.error = exc
            self.t_end = time.monotonic()

        self._th = threading.Thread(target=run, daemon=True)
        self._th.start()

    def join(self, timeout: float) -> None:
        self._th.join(timeout)
        assert not self._th.is_alive(), f"the trial did not end within {timeout} s"


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    with service_stack(tmp_path_factory.mktemp("lockload"), "lockload") as stack:
        yield stack


def test_default_trial_is_bit_identical_quiet_and_loaded_with_the_controller_stopped(rig):
    local, bus, _events, out = rig
    spec = TrialSpec(duration=5.0, label="quiet")
    quiet = run_trial(spec, bus, out_dir=out)
    assert quiet.problems == []

    loaded_spec = TrialSpec(duration=5.0, label="loaded")
    ctl = local.procs["controller"]
    with busy_machine():
        trial = _Background(lambda: run_trial(loaded_spec, bus, out_dir=out))
        assert wait_for(lambda: _sim_t(bus, "loaded") >= 2.0, 120.0, 0.01), "the loaded trial did not get going"
        ctl.send_signal(signal.SIGSTOP)
        try:
            time.sleep(STOP_S)  # the condition under test is the stop itself
            t_during = _sim_t(bus, "loaded")
        finally:
            ctl.send_signal(signal.SIGCONT)
        trial.join(300)
    assert trial.error is None, trial.error
    loaded = trial.result
    assert loaded.problems == []
    assert t_during < spec.duration, "the controller was stopped after the trial had ended"
    assert loaded.sim_summary["watchdog_trips"] == 0 and loaded.sim_summary["missed"] == 0
    assert loaded.metrics["error_norm"] == quiet.metrics["error_norm"]  # Eq. 33, to the last digit
    a, b = recording.read_trial(quiet.path), recording.read_trial(loaded.path)
    assert a.commands["command"].shape == b.commands["command"].shape == (5000, 7)
    assert a.commands["command"].tobytes() == b.commands["command"].tobytes()
    assert a.q.tobytes() == b.q.tobytes()
    assert not b.holding.any()
    print(f"\nFIGURE lockstep under load: Eq. 33 quiet {quiet.metrics['error_norm']!r}, loaded with "
          f"{BUSY_LOOPS} busy loops and the controller stopped {STOP_S:g} s at t≈{t_during:.3f} s: "
          f"{loaded.metrics['error_norm']!r}; wall {quiet.wall_s:.1f} s vs {loaded.wall_s:.1f} s")


def test_a_controller_stopped_past_the_health_limit_fails_the_trial_and_the_next_is_clean(rig):
    local, bus, events, out = rig
    limit = 1.5
    spec = TrialSpec(duration=20.0, label="stopped", health_limit=limit)
    ctl = local.procs["controller"]
    trial = _Background(lambda: run_trial(spec, bus, out_dir=out))
    assert wait_for(lambda: _sim_t(bus, "stopped") >= 0.3, 120.0, 0.01), "the trial did not start"
    ctl.send_signal(signal.SIGSTOP)
    t_stop, t_stop_wall = time.monotonic(), time.time()
    try:
        trial.join(60)
    finally:
        ctl.send_signal(signal.SIGCONT)
    took = trial.t_end - t_stop
    assert isinstance(trial.error, TrialFailed), trial.error
    text = str(trial.error)
    assert "controller" in text and "health probe" in text and f"{limit:g} s" in text, text
    assert "arm holding" in text
    # the sim fails the trial within the limit plus a second (its event's wall time; not before
    # the limit less one probe period, as the last answer may precede the stop); the
    # orchestrator returns once the recording is finished, a second later at most
    failed = wait_for(lambda: [e for e in events.with_code("trial_failed") if "health probe" in e.get("text", "")
                               and e["t_wall"] > t_stop_wall], 5.0)
    assert failed, "no trial_failed event for the health probes"
    detected = failed[0]["t_wall"] - t_stop_wall
    assert limit - 0.5 <= detected < limit + 1.0, f"the sim failed the trial {detected:.2f} s after the controller stopped"
    assert took < detected + 1.0, f"the trial returned {took:.2f} s after the controller stopped"
    summary = bus.request("sim", "status", {})["summary"]
    assert summary["done"] and summary["holding"] and "health probe" in summary["failed"]
    assert summary["step"] < round(spec.duration / 0.001) and summary["watchdog_trips"] == 0
    kept = sorted(out.glob("stopped-*.mcap"))
    assert len(kept) == 1
    data = recording.read_trial(kept[0])  # finished, and marked
    assert data.summary["extra"]["aborted"] is True and len(data.seq) > 0
    assert wait_for(lambda: [e for e in events.with_code("trial_failed")
                             if e.get("trial_id") == data.trial["trial_id"]], 5.0)
    # the same services run the next trial cleanly
    nxt = run_trial(TrialSpec(duration=0.3, label="after"), bus, out_dir=out)
    assert nxt.problems == [], nxt.problems
    print(f"\nFIGURE controller stopped past a {limit:g} s health limit: the sim failed the trial "
          f"{detected:.2f} s after the SIGSTOP, the trial returned after {took:.2f} s")


def test_a_recorder_killed_mid_trial_stops_the_trial_at_once(tmp_path):
    with service_stack(tmp_path, "reckill") as (local, bus, _events, out):
        spec = TrialSpec(duration=30.0, label="reckill")
        trial = _Background(lambda: run_trial(spec, bus, out_dir=out))
        assert wait_for(lambda: _sim_t(bus, "reckill") >= 0.5, 120.0, 0.01), "the trial did not start"
        # once the recorder holds (and so has flushed) a good part of a second of the trial
        assert wait_for(lambda: bus.request("recorder", "status", {}, timeout=5.0)
                        ["channels"][wire.JOINT_STATES]["count"] >= 500, 60.0, 0.05), "the recorder got nothing"
        t_kill = time.monotonic()
        local.kill("recorder")
        trial.join(60)
        took = trial.t_end - t_kill
        assert isinstance(trial.error, TrialFailed), trial.error
        text = str(trial.error)
        assert "recorder" in text and "of2 recover" in text and "arm holding" in text, text
        assert took < 5.0, f"the trial went on {took:.1f} s after the recorder was killed"
        summary = bus.request("sim", "status", {})["summary"]
        assert summary["done"] and summary["step"] < round(spec.duration / 0.001)
        partial = sorted(out.glob("reckill-*.mcap"))
        assert len(partial) == 1
        rep = recover_file(partial[0], tmp_path / "fixed.mcap")
        assert rep.channels.get(f"{bus.namespace}/{wire.JOINT_STATES}", 0) > 0
        print(f"\nFIGURE recorder killed: the trial stopped {took:.2f} s later at t≈{summary['t']:.3f} s")


def _sweep_rows(out: Path) -> list[dict]:
    table = pq.read_table(sorted((out / "tiny-grid" / "rows").glob("*.parquet")))
    # what the machine's clock and process say about a row (not the trial's result)
    timing = ["cpu_s", "finished_at", "trial_wall_s", "wall_s", "worker"]
    assert set(timing) <= set(table.column_names)
    rows = table.drop_columns(timing).to_pylist()
    return sorted(rows, key=lambda r: (r["controller"], r["omega"]))


def test_an_inprocess_sweep_gives_the_same_rows_quiet_and_loaded(tmp_path):
    toml = ROOT / "examples" / "sweep-grid-tiny.toml"
    runner = CliRunner()
    quiet = runner.invoke(app, ["sweep", str(toml), "--workers", "0", "--out", str(tmp_path / "quiet")])
    assert quiet.exit_code == 0, quiet.output
    with busy_machine():
        loaded = runner.invoke(app, ["sweep", str(toml), "--workers", "0", "--out", str(tmp_path / "loaded")])
    assert loaded.exit_code == 0, loaded.output
    a, b = _sweep_rows(tmp_path / "quiet"), _sweep_rows(tmp_path / "loaded")
    assert len(a) == len(b) == 4
    assert [r.get("error_norm") for r in a] == [r.get("error_norm") for r in b]
    assert all(np.isfinite(r["error_norm"]) for r in a)
    assert a == b

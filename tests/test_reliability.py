"""Reliability (issue 15): a hung controller, a full disk, a busy refusal, velocity_guard.

Real services as OS processes over Zenoh on loopback, real MuJoCo, recordings read back
with the mcap library. Every wait is on a condition with a timeout; nothing asserts on
how long something took.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
from pathlib import Path

import pytest
from typer.testing import CliRunner

from of2 import recording, wire
from of2.bus import Bus
from of2.errors import ControlError, TrialFailed
from of2tools.cli import app
from of2tools.deploy.local import LocalServices
from of2tools.recordings.recover import recover_file
from of2tools.run.follow import HUNG_AFTER_S
from of2tools.run.trial import TrialSpec, run_trial

from .kit import EventLog, unique_ns, wait_for

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def rig(stack):
    """The module's service stack (conftest.py)."""
    return stack


def _sim_t(bus: Bus) -> float:
    return float(bus.request("sim", "status", {})["summary"].get("t", 0.0))


class _Background:
    """run_trial in a thread; ``.result`` or ``.error`` once joined."""

    def __init__(self, spec: TrialSpec, bus: Bus, **kw):
        self.result = self.error = None
        self._th = threading.Thread(target=self._run, args=(spec, bus), kwargs=kw, daemon=True)
        self._th.start()

    def _run(self, spec, bus, **kw):
        try:
            self.result = run_trial(spec, bus, **kw)
        except Exception as exc:  # the test inspects it
            self.error = exc

    def join(self, timeout: float) -> None:
        self._th.join(timeout)
        assert not self._th.is_alive(), f"the trial did not end within {timeout} s"


def _started(bus: Bus, min_t: float = 0.2) -> None:
    """Wait until the sim's current trial has advanced ``min_t`` s."""
    def running():
        st = bus.request("sim", "status", {})
        return st["running"] and float(st["summary"].get("t", 0.0)) >= min_t
    assert wait_for(running, 60.0, 0.02), "the trial did not start"


# --- 5. velocity_guard -------------------------------------------------------------------

def test_velocity_guard_is_a_trial_option_and_recorded(rig, tmp_path):
    local, bus, _events, out = rig
    with pytest.raises(ValueError, match="velocity_guard must be one of monitor, damp"):
        TrialSpec(velocity_guard="brake")
    res = run_trial(TrialSpec(duration=0.3, velocity_guard="damp"), bus)
    assert res.problems == []
    data = recording.read_trial(res.path)
    assert data.spec["velocity_guard"] == "damp"
    assert data.summary["extra"]["sim_config"]["velocity_guard"] == "damp"  # what the sim actually ran
    assert TrialSpec.from_dict(data.spec).velocity_guard == "damp"  # a rerun gets it back
    runner = CliRunner()
    help_text = runner.invoke(app, ["trial", "tracking", "--help"], env={"COLUMNS": "200"}).output
    assert "--velocity-guard" in help_text and "monitor" in help_text and "damp" in help_text
    bad = runner.invoke(app, ["trial", "tracking", "--velocity-guard", "brake", "--spawn", "never"])
    assert bad.exit_code == 2 and "brake" in bad.output


# --- 7. a busy refusal does not taint the running trial --------------------------------

def test_second_trial_is_refused_without_tainting_the_first(rig):
    local, bus, events, out = rig
    first = _Background(TrialSpec(duration=2.0, label="first"), bus)
    _started(bus)
    with pytest.raises(ControlError) as refused:
        run_trial(TrialSpec(duration=1.0, label="second"), bus)
    text = str(refused.value)
    assert "a recording is already open" in text and "first-" in text  # names the running trial
    assert "--namespace" in text and "--spawn always" in text  # and how to run alongside it
    first.join(120)
    assert first.error is None, first.error
    assert first.result.problems == [], first.result.problems
    assert not first.result.recorder["rejected"]
    assert events.with_code("busy_refusal", source="recorder")


# --- 1. a controller that hangs but keeps its session -----------------------------------

def test_hung_controller_fails_a_lockstep_trial_after_the_health_limit_and_keeps_the_recording(rig):
    local, bus, events, out = rig
    ctl = local.procs["controller"]
    spec = TrialSpec(duration=30.0, label="hung-lockstep", health_limit=2.0)
    steps = round(spec.duration / 0.001)
    trial = _Background(spec, bus)
    _started(bus, 0.3)
    ctl.send_signal(signal.SIGSTOP)
    try:
        trial.join(120)
    finally:
        ctl.send_signal(signal.SIGCONT)
    assert isinstance(trial.error, TrialFailed), trial.error
    text = str(trial.error)
    assert "the controller has not answered a health probe" in text and "2 s health limit" in text, text
    assert "arm holding" in text and "recording kept" in text, text
    summary = bus.request("sim", "status", {})["summary"]
    assert summary["done"] and summary["step"] < steps  # stopped early, not held to the end
    assert summary["holding"] and summary["watchdog_trips"] == 0
    kept = sorted(out.glob("hung-lockstep-*.mcap"))
    assert len(kept) == 1
    data = recording.read_trial(kept[0])
    assert data.summary["extra"]["aborted"] is True and len(data.seq) > 0
    assert not data.holding.any()  # the sim waited; it never held and carried on
    # The controller answers again and serves the next trial as usual.
    assert run_trial(TrialSpec(duration=0.3), bus).problems == []


@pytest.mark.flaky(reruns=2)  # a wall-clock race under load (docs/testing.md, "Reruns")
def test_hung_controller_is_rearmed_when_it_answers_again_in_realtime(rig):
    local, bus, events, out = rig
    ctl = local.procs["controller"]
    trial = _Background(TrialSpec(duration=8.0, timing="realtime", label="hung-realtime"), bus)
    _started(bus, 0.5)
    ctl.send_signal(signal.SIGSTOP)
    try:
        # Stopped for longer than HUNG_AFTER_S (the orchestrator notes the hang first).
        assert wait_for(lambda: _sim_t(bus) >= 0.5 + HUNG_AFTER_S + 1.0, 60, 0.05)
    finally:
        ctl.send_signal(signal.SIGCONT)
    trial.join(120)
    assert trial.error is None, trial.error
    problems = trial.result.problems
    assert any("controller stopped answering" in p for p in problems), problems
    assert any("controller answering again" in p and "configured and started again" in p for p in problems), problems
    data = recording.read_trial(trial.result.path)
    assert data.holding.any()  # the sim held the arm meanwhile
    assert not data.holding[-1]  # and left the hold once the re-armed controller answered
    ctl_stop = data.summary["extra"]["controller"]
    assert 0 < ctl_stop["published"] < len(data.seq)  # counted from the re-arm, not from the start


def test_status_tells_a_hung_service_from_a_healthy_one(rig):
    local, bus, events, out = rig
    args = ["status", "--connect", local.endpoint, "--namespace", bus.namespace, "--json"]
    ok = CliRunner().invoke(app, args)
    assert ok.exit_code == 0, ok.output
    assert set(json.loads(ok.stdout)["healthy"]) == set(wire.SERVICES)
    ctl = local.procs["controller"]
    ctl.send_signal(signal.SIGSTOP)
    try:
        hung = CliRunner().invoke(app, args + ["--service", "controller"])
    finally:
        ctl.send_signal(signal.SIGCONT)
    assert hung.exit_code == 1
    got = json.loads(hung.stdout)
    assert "controller" in got["alive"] and "controller" not in got["healthy"]
    assert not got["answers"]["controller"]["answered"] and got["answers"]["sim"]["answered"]


# --- 2. a recording folder that fills up -------------------------------------------------

@pytest.fixture
def small_disk(tmp_path):
    """A 300 KiB tmpfs mounted by the test (needs root), unmounted afterwards."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=300k,mode=0777", "tmpfs", str(mnt)],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (root needed): {proc.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_a_full_disk_stops_the_trial_at_once_and_the_file_is_recoverable(small_disk, tmp_path):
    ns = unique_ns("diskfull")
    with LocalServices(namespace=ns, out_dir=small_disk, log_dir=tmp_path / "logs") as local, \
            Bus(local.bus) as bus:
        assert not bus.wait_alive(wire.SERVICES, timeout=60.0)
        events = EventLog(bus)
        # long enough that the disk fills while the sim still runs, however far a loaded machine
        # leaves the recorder behind the lockstep sim (seconds of sim time at a load average of 30)
        spec = TrialSpec(duration=60.0, label="full")
        with pytest.raises(TrialFailed) as failed:
            run_trial(spec, bus)
        text = str(failed.value)
        assert "the disk is full" in text and str(small_disk) in text and "of2 recover" in text
        summary = bus.request("sim", "status", {})["summary"]
        assert summary["done"] and summary["step"] < round(spec.duration / 0.001)  # stopped, not run to the end
        assert events.with_code("recording_failed", source="recorder")
        assert not local.dead()  # the recorder survives it
        partial = sorted(small_disk.glob("full-*.mcap"))
        assert len(partial) == 1
        rep = recover_file(partial[0], tmp_path / "fixed.mcap")
        assert rep.kept_messages > 0 and rep.channels.get(f"{ns}/{wire.JOINT_STATES}", 0) > 0
        events.close()

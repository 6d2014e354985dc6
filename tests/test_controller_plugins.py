"""Controllers through the real services: the baselines, and a plug-in installed with pip.

Real parts only: the sim, controller and recorder as OS processes over Zenoh on loopback,
MuJoCo, MCAP read back with the mcap library. The plug-in test builds and installs a
throw-away package into this venv from a temporary folder, runs it through `of2 trial`
in a subprocess, reads its recording, and uninstalls it again.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from of2 import recording, robot, wire
from of2tools.bench import controllers as bc
from of2tools.paper import experiments
from of2tools.run.trial import TrialSpec, run_trial

from .kit import read_recording, unique_ns

pytestmark = [pytest.mark.integration, pytest.mark.slow]
BIN = Path(sys.executable).parent
BASELINES = ("pd-gravity", "computed-torque", "rise", "nn")


@pytest.mark.parametrize("name", BASELINES)
def test_baseline_through_the_services_equals_the_in_process_loop(stack, name):
    """Lockstep is deterministic: the recorded Eq. (33) is the in-process one exactly."""
    _local, bus, _events, _out = stack
    gains = {"hidden": 12} if name == "nn" else None
    res = run_trial(TrialSpec(controller=name, duration=0.4, gains=gains), bus)
    assert res.problems == []
    inproc = bc.closed_loop(name, gains, duration=0.4)
    assert res.metrics["error_norm"] == pytest.approx(inproc.error_norm, rel=1e-12, abs=1e-15)
    assert res.metrics["torque_controller"] == pytest.approx(inproc.torque_controller, rel=1e-12, abs=1e-15)
    data = recording.read_trial(res.path)
    meta = data.trial
    assert meta["controller"]["name"] == name
    assert meta["controller"]["reads_velocity"] is True
    assert meta["gains"]["velocity_cutoff_hz"] == 20.0
    if name == "nn":
        assert meta["gains"]["hidden"] == 12


def test_a_baseline_runs_the_disturbance_experiment(stack):
    _local, bus, _events, _out = stack
    spec = dataclasses.replace(experiments.disturbance_spec("rise", experiments.SMOKE), gains={"alpha2": 2.0})
    res = run_trial(spec, bus)
    assert res.problems == []
    assert recording.read_trial(res.path).trial["gains"]["alpha2"] == 2.0


def test_the_service_refuses_bad_controller_configurations(stack):
    _local, bus, _events, _out = stack
    from of2.errors import ControlError

    for params, match in (({"controller": "lqr"}, "no controller named 'lqr'"),
                          ({"controller": "computed-torque"}, "needs the nominal model"),
                          ({"controller": "nn", "gains": {"hidden": -1}}, "hidden = -1"),
                          ({"controller": "computed-torque", "model": "<mujoco>"}, "does not compile")):
        with pytest.raises(ControlError, match=match):
            bus.request("controller", "configure", params)
    # nothing was lost: a good configuration still works afterwards
    assert bus.request("controller", "configure", {"controller": "pd-gravity"})["mode"] == "torque"


PLUGIN = textwrap.dedent('''
    """A throw-away of2 controller plug-in: holds the first measured angles plus an offset."""
    import numpy as np

    from of2.controllers import POSITION_MODE, Param


    class HoldStart:
        SUMMARY = "holds the angles measured at the start, plus an offset (test plug-in)"
        READS_VELOCITY = False
        NEEDS_MODEL = False
        COMMANDS = "position"
        PARAMS = (Param("offset", 0.0, "rad", "added to every held angle", lo=-0.1, hi=0.1),)
        mode = POSITION_MODE

        def __init__(self, params, context):
            self.offset = params["offset"]
            self.hold = None

        def reset(self, q0, q_d0):
            self.hold = np.asarray(q0, dtype=float) + self.offset

        def step(self, t, q, ref):
            return self.hold.copy()

        def telemetry(self):
            return {}


    class NanAfter:
        SUMMARY = "zero torque, then NaN from 0.1 s on (test plug-in)"
        READS_VELOCITY = False
        NEEDS_MODEL = False
        COMMANDS = "torque"
        PARAMS = ()
        mode = 3

        def __init__(self, params, context):
            pass

        def reset(self, q0, q_d0):
            pass

        def step(self, t, q, ref):
            return np.zeros(7) if t < 0.1 else np.full(7, np.nan)

        def telemetry(self):
            return {"e": [0.0] * 7, "not_in_the_schema": [1.0]}
''')
PYPROJECT = textwrap.dedent('''
    [build-system]
    requires = ["setuptools>=61"]
    build-backend = "setuptools.build_meta"

    [project]
    name = "of2-test-plugin-hold"
    version = "0.0.1"

    [project.entry-points."of2.controllers"]
    hold-start = "of2_test_plugin_hold:HoldStart"
    nan-after = "of2_test_plugin_hold:NanAfter"

    [tool.setuptools]
    py-modules = ["of2_test_plugin_hold"]
''')


def _of2(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / "of2"), *args], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, "COLUMNS": "200"})


def _pip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pip", *args], capture_output=True, text=True, timeout=600)


@pytest.fixture
def installed_plugin(tmp_path):
    src = tmp_path / "plugin-src"
    src.mkdir()
    (src / "of2_test_plugin_hold.py").write_text(PLUGIN)
    (src / "pyproject.toml").write_text(PYPROJECT)
    res = _pip("install", "--no-deps", "--quiet", str(src))
    assert res.returncode == 0, res.stderr
    try:
        yield "hold-start"
    finally:
        _pip("uninstall", "--yes", "--quiet", "of2-test-plugin-hold")


def test_an_installed_plugin_is_listed_and_runs_through_the_real_services(installed_plugin, tmp_path):
    name = installed_plugin
    listing = _of2("controllers", "--json")
    assert listing.returncode == 0, listing.stderr
    info = {c["name"]: c for c in json.loads(listing.stdout)}
    assert info[name]["distribution"] == "of2-test-plugin-hold"
    assert info[name]["commands"] == "position" and info[name]["reads_velocity"] is False

    gains = tmp_path / "gains.toml"
    gains.write_text(f"[{name}]\noffset = 0.01\n")
    out = tmp_path / "runs"
    res = _of2("trial", "tracking", "--controller", name, "--gains", str(gains), "--duration", "0.3",
               "--out", str(out), "--spawn", "always", "--namespace", unique_ns("plugin"), "--json")
    assert res.returncode == 0, res.stdout + res.stderr
    path = Path(json.loads(res.stdout)["path"])
    data = recording.read_trial(path)
    assert data.trial["gains"] == {"offset": 0.01}
    assert data.trial["controller"]["distribution"] == "of2-test-plugin-hold"
    msgs, _ = read_recording(path, data.namespace)
    states = msgs[wire.JOINT_STATES]
    cmds = msgs[wire.JOINT_COMMAND]
    assert len(cmds) == len(states) == 300
    # known answer: the first measured angles + offset, clipped to the joint limits by the service
    # (e0 starts at 3.05 rad, 4 mrad from its limit: the offset takes it past)
    want = np.clip(np.asarray(states[0]["position"]) + 0.01, robot.POSITION_LOWER, robot.POSITION_UPPER)
    assert want[2] == robot.POSITION_UPPER[2]
    for c in cmds:
        assert c["mode"] == wire.POSITION_MODE
        np.testing.assert_array_equal(c["command"], want)
    assert {t["controller"] for t in msgs[wire.TELEMETRY]} == {name}

    # a gains value the plug-in's own declaration refuses: a clear error naming the file and parameter
    gains.write_text(f"[{name}]\noffset = 0.5\n")
    bad = _of2("trial", "tracking", "--controller", name, "--gains", str(gains), "--duration", "0.3",
               "--spawn", "never", "--out", str(out))
    assert bad.returncode != 0
    assert "offset = 0.5 must be a finite number in [-0.1, 0.1]" in " ".join(bad.stderr.split())


def test_a_plugin_that_goes_non_finite_never_reaches_the_robot(installed_plugin, tmp_path):
    out = tmp_path / "runs"
    res = _of2("trial", "tracking", "--controller", "nan-after", "--duration", "0.3", "--out", str(out),
               "--spawn", "always", "--namespace", unique_ns("nanplugin"), "--json")
    # lockstep: the controller withholds the non-finite command, so the sim fails the trial at once,
    # the arm held, and --json still says what failed and where the recording is
    assert res.returncode == 1
    failed = json.loads(res.stdout)
    assert "sent no command" in failed["error"] and "withholds" in failed["error"], failed["error"]
    path = Path(failed["path"])
    data = recording.read_trial(path)
    msgs, _ = read_recording(path, data.namespace)
    cmds = msgs[wire.JOINT_COMMAND]
    assert 90 <= len(cmds) <= 101  # the commands before t = 0.1 s, nothing after
    assert all(np.isfinite(c["command"]).all() for c in cmds)
    assert any(e.get("code") == "nonfinite_torque" for e in msgs[wire.EVENTS])
    assert "not_in_the_schema" not in msgs[wire.TELEMETRY][0]  # dropped, and the rest recorded
    assert len(msgs[wire.TELEMETRY]) == len(cmds)


def test_an_uninstalled_plugin_is_gone_and_an_unknown_name_is_refused():
    listing = _of2("controllers", "--json")
    assert "hold-start" not in {c["name"] for c in json.loads(listing.stdout)}
    res = _of2("trial", "tracking", "--controller", "hold-start", "--duration", "0.1", "--spawn", "never")
    assert res.returncode == 2
    assert "no controller named 'hold-start'" in " ".join(res.stderr.split())

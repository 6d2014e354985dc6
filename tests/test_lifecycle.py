"""Process lifecycle: the recorder finishes its file on SIGINT/SIGTERM, and
`of2 up` serves trials until Ctrl-C."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from mcap.reader import make_reader

from of2 import wire
from of2.bus import Bus, BusConfig, free_tcp_port
from of2tools.deploy.local import service_args, service_command

from .messages import joint_state

pytestmark = pytest.mark.integration


def _wait(cond, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.05)
    pytest.fail(f"timed out waiting for {what}")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_recorder_finishes_the_file_on_signal(tmp_path, sig):
    port = free_tcp_port()
    ns = f"lc{sig}"
    rec_cfg = BusConfig(listen=(f"tcp/127.0.0.1:{port}",), namespace=ns)
    proc = subprocess.Popen(service_command("recorder", rec_cfg, service_args(tmp_path)["recorder"]), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        with Bus(BusConfig(connect=(f"tcp/127.0.0.1:{port}",), namespace=ns)) as bus:
            assert not bus.wait_alive(["recorder"], 30.0)
            data = bus.request("recorder", "open", {"name": "sig.mcap", "trial_id": "t", "metadata": {"x": 1}})
            pub = bus.publisher(wire.JOINT_STATES)
            for k in range(500):
                pub.put(joint_state(k, k * 0.001))
            _wait(lambda: bus.request("recorder", "status", {})["channels"][wire.JOINT_STATES]["count"] == 500,
                  20.0, "the recorder to receive 500 states")
            proc.send_signal(sig)
            assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    path = tmp_path / "sig.mcap"
    assert data["path"] == str(path.resolve())
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()  # a finished file has a summary section and footer
        assert summary is not None and summary.statistics.message_count >= 500
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    closed = json.loads(meta["of2.summary"]["closed_by"])
    assert closed == "shutdown"
    assert json.loads(meta["of2.summary"]["channels"])[wire.JOINT_STATES]["count"] == 500


def _ignore_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@pytest.mark.parametrize("sigint", ["default", "ignored"])
def test_of2_up_serves_trials_until_ctrl_c(tmp_path, sigint):
    """``ignored``: started the way a script's background job is (SIGINT ignored, so Python has
    no KeyboardInterrupt), it must stop on SIGINT all the same; it ran on with its services
    until a fresh-clone CI run launched that way killed it after 30 s. ``default``: with the
    runner's own SIGINT disposition."""
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    log = open(tmp_path / "up.log", "wb")
    # its own session: the finally below can take down services a stuck `of2 up` leaves behind
    up = subprocess.Popen([sys.executable, "-m", "of2tools.cli", "up", "--listen", endpoint, "--namespace", "uptest",
                           "--out", str(tmp_path)], stdout=log, stderr=subprocess.STDOUT, env=env,
                          start_new_session=True, preexec_fn=_ignore_sigint if sigint == "ignored" else None)
    try:
        status = None
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            status = subprocess.run([sys.executable, "-m", "of2tools.cli", "status", "--connect", endpoint,
                                     "--namespace", "uptest", "--json"], capture_output=True, text=True, env=env)
            if status.returncode == 0 and len(json.loads(status.stdout)["alive"]) == 3:
                break
            time.sleep(0.5)
        assert json.loads(status.stdout)["alive"] == ["controller", "recorder", "sim"]
        trial = subprocess.run([sys.executable, "-m", "of2tools.cli", "trial", "tracking", "--duration", "0.5",
                                "--connect", endpoint, "--namespace", "uptest", "--out", str(tmp_path), "--json"],
                               capture_output=True, text=True, env=env, timeout=120)
        assert trial.returncode == 0, trial.stderr
        res = json.loads(trial.stdout)
        assert res["problems"] == [] and res["sim"]["published"] == 500
        assert (tmp_path / os.path.basename(res["path"])).is_file()
        up.send_signal(signal.SIGINT)
        try:
            up.wait(timeout=30)
        except subprocess.TimeoutExpired:
            raise AssertionError("of2 up did not stop within 30 s of SIGINT; its log:\n"
                                 + (tmp_path / "up.log").read_text(errors="replace")[-3000:]) from None
    finally:
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGKILL)  # of2 up and the services it started
            up.wait()
        log.close()
    # every service went down with it
    gone = subprocess.run([sys.executable, "-m", "of2tools.cli", "status", "--connect", endpoint, "--json"],
                          capture_output=True, text=True, env=env)
    assert gone.returncode != 0

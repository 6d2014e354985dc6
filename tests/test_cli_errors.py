"""Bad command lines and bad files: a clear message and a non-zero exit, never a traceback.

Run in-process with typer's CliRunner on ``of2tools.cli.app``. Nothing here starts a service:
every case is refused before a trial would begin (``--spawn never`` and an unused
namespace where a command could otherwise look for services).
"""

from __future__ import annotations

import io
import socket

import pytest
from mcap.writer import Writer
from typer.testing import CliRunner

from of2tools.cli import app
from services.recorder.writer import TrialWriter

from .messages import joint_state
from .kit import unique_ns

runner = CliRunner()


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("clifiles")
    (d / "garbage.mcap").write_bytes(b"this is not an MCAP file at all\n" * 10)
    (d / "empty.mcap").write_bytes(b"")
    # a real of2 recording, then the same cut in half (no summary, no footer)
    buf = io.BytesIO()
    w = TrialWriter(buf, "of2", 1_700_000_000_000_000_000, trial_metadata={"spec": {"duration": 0.01}}, foxglove=False)
    for k in range(10):
        w.write("baxter/right/joint_states", joint_state(k, 0.001 * k))
    w.finish()
    (d / "good.mcap").write_bytes(buf.getvalue())
    (d / "truncated.mcap").write_bytes(buf.getvalue()[: len(buf.getvalue()) // 2])
    # a recording whose stored trial spec asks for impossible gains
    buf = io.BytesIO()
    w = TrialWriter(buf, "of2", 1_700_000_000_000_000_000, foxglove=False,
                    trial_metadata={"spec": {"duration": 1.0, "gains": {"k2": -30.0, "kd": 1.0}}})
    w.write("baxter/right/joint_states", joint_state(0, 0.0))
    w.finish()
    (d / "bad-gains.mcap").write_bytes(buf.getvalue())
    # a valid MCAP that of2 did not write
    buf = io.BytesIO()
    foreign = Writer(buf)
    foreign.start()
    sid = foreign.register_schema(name="x", encoding="jsonschema", data=b"{}")
    cid = foreign.register_channel(topic="/x", message_encoding="json", schema_id=sid)
    foreign.add_message(channel_id=cid, log_time=0, publish_time=0, data=b"{}")
    foreign.finish()
    (d / "foreign.mcap").write_bytes(buf.getvalue())
    (d / "broken.json5").write_text("{ mode: 'client', connect: { endpoints: [ ")
    return d


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def refused(args: list[str], *needles: str, code: int | None = None) -> str:
    res = runner.invoke(app, args)
    out = res.output
    assert res.exit_code != 0, f"{args} exited 0:\n{out}"
    if code is not None:
        assert res.exit_code == code, f"{args}: exit {res.exit_code}\n{out}"
    assert "Traceback" not in out, out
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    flat = " ".join(out.replace("│", " ").replace("╭", " ").replace("╰", " ").split())  # rich boxes wrap lines
    for needle in needles:
        assert needle in flat or needle in out, f"{args}: {needle!r} not in\n{out}"
    return out


NOBODY = ["--spawn", "never", "--namespace", "cli-nobody"]


@pytest.mark.parametrize("name", ["garbage.mcap", "empty.mcap", "truncated.mcap"])
@pytest.mark.parametrize("command", [["replay"], ["rerun", *NOBODY], ["compare"]])
def test_unreadable_recordings_are_refused(files, command, name):
    refused([command[0], str(files / name), *command[1:]], name)


def test_recover_refuses_what_is_not_mcap(files, tmp_path):
    refused(["recover", str(files / "garbage.mcap"), str(tmp_path / "out.mcap")], "garbage.mcap")


def test_rerun_refuses_a_recording_of_another_program(files):
    refused(["rerun", str(files / "foreign.mcap"), *NOBODY], "foreign.mcap")


def test_rerun_refuses_impossible_stored_gains(files):
    refused(["rerun", str(files / "bad-gains.mcap"), *NOBODY], "k2 must be positive")


@pytest.mark.parametrize("args", [
    ["replay", "does-not-exist.mcap"],
    ["trial", "pick-place", "--demo", "does-not-exist.mcap", *NOBODY],
    ["gains", "check", "--demo", "does-not-exist.mcap"],
    ["trial", "tracking", "--config", "does-not-exist.json5", *NOBODY],
])
def test_missing_files_are_named(args):
    refused(args, "does-not-exist", code=2)


def test_a_demo_that_is_not_a_recording_is_refused(files):
    refused(["trial", "pick-place", "--demo", str(files / "garbage.mcap"), *NOBODY], "not a readable MCAP")


@pytest.mark.parametrize("args, needle", [
    (["--duration", "-1"], "--duration"),
    (["--duration", "0"], "--duration"),
    (["--duration", "1e9"], "--duration"),
    (["--duration", "nan"], "--duration"),
    (["--duration", "soon"], "--duration"),
    (["--speed", "0"], "--speed"),
    (["--speed", "inf"], "--speed"),
    (["--payload", "-2"], "--payload"),
    (["--speed-ratio", "1.5"], "--speed-ratio"),
    (["--command-timeout", "0"], "--command-timeout"),
    (["--encoder-noise", "1"], "--encoder-noise"),
    (["--controller", "lqr"], "--controller"),
    (["--timing", "sometimes"], "--timing"),
    (["--connect", "not-an-endpoint"], "not-an-endpoint"),
    (["--mode", "bogus"], "bogus"),
    (["--namespace", "bad/*"], "bad/*"),
])
def test_impossible_trial_options_are_usage_errors(args, needle):
    refused(["trial", "tracking", *args, "--spawn", "never"], needle, code=2)


def test_impossible_disturbance_timing(tmp_path):
    refused(["trial", "disturbance", "--at", "10", "--duration", "5", *NOBODY], "push", code=2)


def test_unwritable_output_folder(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    refused(["trial", "tracking", "--out", str(blocker / "sub"), *NOBODY], "cannot create the output folder", code=1)


def test_broken_zenoh_config_file(files):
    refused(["trial", "tracking", "--config", str(files / "broken.json5"), "--duration", "0.1",
             "--namespace", unique_ns("cli")], "not a readable Zenoh configuration", code=2)


def test_status_and_estop_say_when_nothing_answers():
    ep = f"tcp/127.0.0.1:{_closed_port()}"
    refused(["status", "--connect", ep], "nothing answers", code=1)
    refused(["estop", "--connect", ep, "--timeout", "1"], "NOT confirmed", code=1)


def test_the_cli_loads_no_compiled_kernels_until_a_command_needs_them():
    """``of2 --help``, ``status``, ``estop``: the CLI module loads neither numba (≈ 0.6 s of CPU
    even with a warm cache) nor the sim or the control laws; the commands that run them
    import them when they run."""
    import subprocess
    import sys
    from pathlib import Path

    code = ("import sys, of2tools.cli; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'numba' or m in "
            "('services.sim.physics', 'services.sim.firmware', 'services.controller.of2_equations', 'mujoco'))[:3])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=Path(__file__).resolve().parents[1])
    assert out.stdout.strip() == "[]"

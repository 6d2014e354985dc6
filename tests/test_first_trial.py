"""What a newcomer's first trial prints: progress from the first second (plain lines when
stderr is not a terminal, as in a CI log or a notebook), which services it uses, and one
line under the table when the diagnostics say what dominates Eq. (33).

A real ``of2 trial tracking`` in a subprocess with its own services on loopback, and real
in-process trials recorded to MCAP and read back for the diagnosis line.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from of2 import analysis, recording
from of2tools.cli import app
from of2tools.commands.trial import diagnosis
from of2tools.run.inprocess import run_inprocess
from of2tools.run.trial import TrialSpec

from .kit import unique_ns

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


@pytest.fixture(scope="module")
def first_trials(tmp_path_factory):
    """The default trial's conditions, 1 s long, for OF² (the paper's gains) and the PID."""
    d = tmp_path_factory.mktemp("first")
    out = {}
    for c in ("of2", "pid"):
        spec = TrialSpec(controller=c, duration=1.0)
        run_inprocess(spec, record=d / f"{c}.mcap")
        out[c] = (spec, analysis.tracking_metrics(recording.read_trial(d / f"{c}.mcap")), d / f"{c}.mcap")
    return out


def test_the_diagnosis_line_names_the_saturated_wrists_and_the_limit_cycle_share(first_trials):
    spec, metrics, _ = first_trials["of2"]
    line = diagnosis(metrics, spec)
    assert line is not None
    d = metrics["diagnostics"]
    for j in (4, 5):  # w0 and w1 sit at their effort limit most of the time
        name = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")[j]
        assert f"{name} {100 * d['saturation'][j]:.0f} %" in line, line
    assert f"{100 * d['totals']['limit_cycle_error_norm_share']:.0f} % of Eq. (33)" in line, line
    assert "paper's gains" in line and "README" in line


def test_no_diagnosis_line_when_nothing_dominates(first_trials):
    spec, metrics, _ = first_trials["pid"]
    assert diagnosis(metrics, spec) is None


def test_a_first_trial_talks_from_its_first_second(tmp_path):
    """stderr a pipe (not a terminal): the first line says what the trial is (printed before
    anything slow), the second that it starts its own services (before they are started:
    test_running_services checks that order), plain progress lines follow, the note under the table names what dominates
    Eq. (33). How long the first line took is printed, not asserted (no timed assertions)."""
    env_cmd = [sys.executable, "-m", "of2tools.cli"]
    t0 = time.monotonic()
    subprocess.run([*env_cmd, "--version"], capture_output=True, check=True, cwd=ROOT)
    cli_up_s = time.monotonic() - t0  # the interpreter and the CLI's imports, on this machine now
    lines: list[tuple[float, str]] = []
    t0 = time.monotonic()
    proc = subprocess.Popen([*env_cmd, "trial", "tracking", "--duration", "1", "--spawn", "always",
                             "--namespace", unique_ns("first"), "--out", str(tmp_path)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=ROOT)

    def read() -> None:
        for ln in proc.stderr:
            lines.append((time.monotonic() - t0, ln.rstrip("\n")))

    reader = threading.Thread(target=read)
    reader.start()
    proc.wait(timeout=300)
    reader.join(10)
    text = "\n".join(ln for _, ln in lines)
    assert proc.returncode == 0, text
    first_at, first = lines[0]
    assert first.startswith("trial tracking: of2, 1 s of simulated time"), text
    assert lines[1][1].startswith("services: this trial's own sim, controller and recorder on loopback"), text
    print(f"\nFIGURE first line after {first_at:.2f} s; `of2 --version` alone took {cli_up_s:.2f} s; "
          f"the table after {lines[-1][0]:.1f} s")
    progress = [ln for _, ln in lines if " s sim (" in ln]
    assert progress and progress[-1].endswith("s elapsed") and "1/1 s sim (100 %)" in progress[-1], text
    assert any(ln.startswith("note: of2: torque saturated in w0") for _, ln in lines), text


@pytest.mark.parametrize("command", [["plot"], ["export"], ["gains", "check"], ["compare"],
                                     ["rerun", "--controller-only"]])
def test_file_commands_show_progress_off_a_terminal(first_trials, tmp_path, command):
    _, _, path = first_trials["of2"]
    args = {"plot": [str(path), "--out", str(tmp_path / "f.png")], "export": [str(path), "--out", str(tmp_path)],
            "gains": [str(path)], "compare": [str(path), str(first_trials["pid"][2])],
            "rerun": [str(path)]}[command[0]]
    res = runner.invoke(app, [*command, *args])
    assert res.exit_code == 0, res.output
    assert "(100 %)" in res.output and "elapsed" in res.output, res.output


def test_cli_log_lines_read_as_ours():
    """A library's warning in a CLI command (the numba compile notice, a skipped cache folder)
    reads ``warning: <message>``, not Python's ``WARNING:of2.jit:…``."""
    code = ("import logging; from of2tools.commands.options import setup_logging; setup_logging(); "
            "logging.getLogger('of2.jit').warning('compiling the kernels'); logging.getLogger('x').info('quiet')")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == "warning: compiling the kernels\n", proc.stderr

"""Soak and chaos (issue 15, item 6).

Soak: one ``of2 up`` (router + three service processes) serves many consecutive trials
through its router; every trial must be clean (no gaps, nothing missing, nothing
rejected), and each service's resident memory and open file descriptors are read from
/proc at the start and the end.

Chaos: in each trial a random service is killed (SIGKILL) or stopped (SIGSTOP, then
SIGCONT after a random pause) at a random time. Every trial must either complete clean,
which is then checked against the recording itself, or fail loudly (problems listed, or
an error raised), and its recording must be kept or recoverable with ``of2 recover``.
Killed services are started again (what compose's restart policy or a supervisor does)
and the next trial must find all three answering.

The short versions run in the default suite. The long ones (200 soak trials, 40 chaos
trials) carry the ``soak`` marker, which pyproject's addopts deselects:
``pytest -m soak tests/test_soak.py``. With ``OF2_SOAK_REPORT=FILE`` each test writes
its figures there as JSON (docs/safety.md quotes them).
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from of2 import recording, wire
from of2.bus import Bus, BusConfig, free_tcp_port
from of2.errors import OF2Error
from of2 import health
from of2tools.deploy.local import LocalServices
from of2tools.recordings.recover import recover_file
from of2tools.run.trial import TrialSpec, run_trial

from .kit import ROOT, unique_ns, wait_for

pytestmark = pytest.mark.integration

# Bounds for the soak, between the end of the first trial and the end of the last (docs/safety.md).
# The 200-trial soak on the shared 2-core machine: fds grew by 0 (sim, controller) and 2
# (recorder); RSS by 0.5, 0.5 and 28.5 MB, the recorder's almost all within its first ten
# trials (the C heap reaching its working size), then flat: tests/test_recorder_memory.py
# finds no growth per trial in Python's heap or the C heap. A leak of one file descriptor a
# trial breaks the first bound; one of 0.2 MB a trial (40 MB over 200, on top of that start) the second.
FD_GROWTH_MAX = 4
RSS_GROWTH_MAX_MB = 40.0


def _report(name: str, figures: dict) -> None:
    path = os.environ.get("OF2_SOAK_REPORT")
    if not path:
        return
    p = Path(path)
    data = json.loads(p.read_text()) if p.exists() else {}
    data[name] = figures
    p.write_text(json.dumps(data, indent=2) + "\n")


def _proc_figures(pid: int) -> dict:
    """Resident memory (MB) and open file descriptors of a process, from /proc."""
    rss_kb = 0
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            rss_kb = int(line.split()[1])
    return {"rss_mb": round(rss_kb / 1024, 1), "fds": len(os.listdir(f"/proc/{pid}/fd"))}


def _service_pids(up_pid: int) -> dict[str, int]:
    """service name → pid of the children ``of2 up`` started (python -m services.<name>)."""
    found = {}
    for task in Path(f"/proc/{up_pid}/task").iterdir():
        for child in (task / "children").read_text().split():
            cmd = Path(f"/proc/{child}/cmdline").read_bytes().split(b"\0")
            for name in wire.SERVICES:
                if f"services.{name}".encode() in cmd:
                    found[name] = int(child)
    return found


def _machine() -> dict:
    return {"cores": os.cpu_count(), "load_1min": round(os.getloadavg()[0], 2), "python": sys.version.split()[0]}


def _soak(tmp_path: Path, trials: int, duration: float, report_as: str) -> dict:
    port = free_tcp_port()
    ns = unique_ns("soak")
    out = tmp_path / "runs"
    log = open(tmp_path / "up.log", "wb")
    up = subprocess.Popen([sys.executable, "-m", "of2tools.cli", "up", "--listen", f"tcp/127.0.0.1:{port}",
                           "--namespace", ns, "--out", str(out)], cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                          stdin=subprocess.DEVNULL)
    figures: dict = {"trials": trials, "duration_s": duration, "machine_start": _machine()}
    try:
        cfg = BusConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",), namespace=ns)
        assert wait_for(lambda: _try_bus(cfg), 60.0, 0.2), (tmp_path / "up.log").read_text()[-3000:]
        with Bus(cfg) as bus:
            assert not bus.wait_alive(wire.SERVICES, timeout=60.0), (tmp_path / "up.log").read_text()[-3000:]
            pids = _service_pids(up.pid)
            assert set(pids) == set(wire.SERVICES), pids
            start = {n: _proc_figures(p) for n, p in pids.items()}
            problems, gaps, walls = [], 0, []
            after_first: dict = {}
            for i in range(trials):
                try:
                    res = run_trial(TrialSpec(duration=duration, label=f"soak{i:03d}"), bus, out_dir=out)
                except OF2Error as exc:  # counted, and the soak goes on: the figures say how many
                    problems.append((i, f"{type(exc).__name__}: {exc}"[:300]))
                    continue
                walls.append(res.wall_s)
                gaps += sum(st["gaps"] for st in res.recorder["channels"].values())
                if res.problems:
                    problems.append((i, res.problems))
                if not after_first:
                    after_first = {n: _proc_figures(p) for n, p in pids.items()}
            end = {n: _proc_figures(p) for n, p in pids.items()}
            assert up.poll() is None and set(_service_pids(up.pid).values()) == set(pids.values()), \
                "a service process was replaced or exited during the soak"
        figures.update(start=start, after_first=after_first, end=end, gaps=gaps, problem_trials=len(problems),
                       problems=problems[:5],
                       wall_s_median=sorted(walls)[len(walls) // 2], machine_end=_machine(),
                       recordings=len(list(out.glob("soak*.mcap"))))
    finally:
        up.send_signal(signal.SIGTERM)
        try:
            up.wait(timeout=30)
        except subprocess.TimeoutExpired:
            up.kill()
            up.wait()
        log.close()
    _report(report_as, figures)
    assert problems == [], problems[:3]
    assert gaps == 0 and figures["recordings"] == trials
    for name in wire.SERVICES:
        assert end[name]["fds"] <= after_first[name]["fds"] + FD_GROWTH_MAX, (name, after_first[name], end[name])
        assert end[name]["rss_mb"] <= after_first[name]["rss_mb"] + RSS_GROWTH_MAX_MB, (name, after_first[name],
                                                                                         end[name])
    return figures


def _try_bus(cfg: BusConfig) -> bool:
    try:
        Bus(cfg).close()
        return True
    except OF2Error:
        return False


def test_soak_short(tmp_path):
    _soak(tmp_path, trials=8, duration=0.2, report_as="soak_short")


@pytest.mark.soak
@pytest.mark.slow
def test_soak_200_trials(tmp_path):
    _soak(tmp_path, trials=200, duration=0.2, report_as="soak_200")


# --- chaos -------------------------------------------------------------------------------

def _all_answer(bus: Bus) -> bool:
    return all(health.probe(bus, n).answered for n in wire.SERVICES)


def _check_clean(path: Path, spec: TrialSpec) -> None:
    """A trial reported clean: the recording itself must say so too."""
    data = recording.read_trial(path)
    steps = round(spec.duration / 0.001)
    assert len(data.seq) == steps and list(data.seq[:3]) == [0, 1, 2], (path, len(data.seq))
    assert len(data.commands["seq"]) == steps, (path, len(data.commands["seq"]))
    assert not data.holding.any(), f"{path}: the arm was held in a trial reported clean"


def _chaos(tmp_path: Path, trials: int, duration: float, seed: int, report_as: str) -> dict:
    rng = random.Random(seed)
    out = tmp_path / "runs"
    outcomes: list[dict] = []
    with LocalServices(namespace=unique_ns("chaos"), out_dir=out) as local, Bus(local.bus) as bus:
        assert not bus.wait_alive(wire.SERVICES, timeout=60.0)
        for i in range(trials):
            victim, action = rng.choice(wire.SERVICES), rng.choice(("kill", "stop"))
            at = rng.uniform(0.25, 0.9) * duration  # sim time
            pause = rng.uniform(0.5, 3.0)  # wall s, for "stop"
            spec = TrialSpec(duration=duration, label=f"chaos{i:03d}")
            box: dict = {}

            def run(spec=spec, box=box):
                try:
                    box["result"] = run_trial(spec, bus, out_dir=out, service_check=None)
                except OF2Error as exc:
                    box["error"] = f"{type(exc).__name__}: {exc}"

            th = threading.Thread(target=run, daemon=True)
            th.start()

            def reached():
                if not th.is_alive():
                    return True
                try:
                    st = bus.request("sim", "status", {}, timeout=2.0)
                except OF2Error:
                    return False
                # this trial's clock, not the previous trial's final summary
                return (st["running"] and st["trial"].get("trial_id", "").startswith(spec.label + "-")
                        and float(st["summary"].get("t", 0.0)) >= at)

            wait_for(reached, 120.0, 0.01)
            proc = local.procs[victim]
            if action == "kill":
                proc.send_signal(signal.SIGKILL)
                proc.wait(timeout=10)
            else:
                proc.send_signal(signal.SIGSTOP)
                time.sleep(pause)  # the fault itself: a process that does nothing for a while
                proc.send_signal(signal.SIGCONT)
            th.join(300)
            assert not th.is_alive(), f"trial {i} ({action} {victim}) did not end"
            res = box.get("result")
            if res is not None and not res.problems:
                outcome = "clean"
                _check_clean(res.path, spec)
            else:
                outcome = "failed loudly"
                assert (res is not None and res.problems) or box.get("error"), box
            # the services come back: restart what died, then all three must answer
            for name, code in local.dead().items():
                local.start(name)
            back = wait_for(lambda: _all_answer(bus), 90.0, 0.2)
            wait_for(lambda: not bus.request("recorder", "status", {}).get("open"), 30.0, 0.1)
            files = sorted(out.glob(f"chaos{i:03d}-*.mcap"))
            if len(files) != 1:
                kept = f"not kept ({len(files)} files)"
            else:
                try:
                    recording.read_trial(files[0])
                    kept = "finished"
                except OF2Error as exc:
                    try:
                        rep = recover_file(files[0], tmp_path / f"recovered{i:03d}.mcap")
                        kept = "recovered" if rep.kept_messages > 0 else "recovered empty"
                    except OF2Error as exc2:
                        kept = f"unreadable ({files[0].stat().st_size} B): {exc}; {exc2}"[:300]
            outcomes.append({"trial": i, "victim": victim, "action": action, "at_s": round(at, 3),
                             "pause_s": round(pause, 2) if action == "stop" else None, "outcome": outcome,
                             "recording": kept, "services_back": bool(back),
                             "why": (res.problems[:2] if res is not None else [box.get("error", "")[:200]])})
            if not back:
                break
    summary: dict = {}
    for o in outcomes:
        key = f"{o['action']} {o['victim']}"
        row = summary.setdefault(key, {"clean": 0, "failed loudly": 0, "finished": 0, "recovered": 0, "other": 0})
        row[o["outcome"]] += 1
        row[o["recording"] if o["recording"] in ("finished", "recovered") else "other"] += 1
    figures = {"trials": trials, "duration_s": duration, "seed": seed, "machine": _machine(), "by_fault": summary,
               "outcomes": outcomes}
    _report(report_as, figures)
    bad = [o for o in outcomes if o["recording"] not in ("finished", "recovered") or not o["services_back"]]
    assert not bad and len(outcomes) == trials, bad
    return figures


def test_chaos_short(tmp_path):
    _chaos(tmp_path, trials=4, duration=2.0, seed=15, report_as="chaos_short")


@pytest.mark.soak
@pytest.mark.slow
def test_chaos_40_trials(tmp_path):
    _chaos(tmp_path, trials=40, duration=2.0, seed=1515, report_as="chaos_40")

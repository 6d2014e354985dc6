"""of2 sweep: designs, Parquet rows, resume, failures, MCAPs, SALib, and a real Ray cluster."""

from __future__ import annotations

import os
import secrets
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from of2 import recording
from of2tools.studies import params as P
from of2tools.cli import app
from of2tools.run.inprocess import run_inprocess
from of2tools.studies.global_sensitivity import analyse
from of2tools.studies.sweep import SweepError, SweepSpec, load_rows, run_sweep

ROOT = Path(__file__).resolve().parents[1]
METRIC_COLS = ("error_norm", "torque_controller", "torque_total", "max_abs_error", "error_norm_w0", "error_rms_e1")


def grid(duration: float = 0.2, **extra) -> SweepSpec:
    d = {"sweep": {"name": "g", "design": "grid"}, "base": {"duration": duration},
         "cross": {"controller": ["pid", "of2"]}, "param": [{"name": "omega", "values": [1.0, 2.0]}]}
    d.update(extra)
    return SweepSpec.from_dict(d, text=repr(d))


def test_spec_errors_name_the_problem():
    with pytest.raises(SweepError, match="design must be one of"):
        SweepSpec.from_dict({"sweep": {"design": "latin"}, "param": [{"name": "omega", "low": 1, "high": 2}]})
    with pytest.raises(SweepError, match="unknown parameter 'omga'"):
        SweepSpec.from_dict({"sweep": {"design": "random"}, "param": [{"name": "omga", "low": 1, "high": 2}]})
    with pytest.raises(SweepError, match="'w9' is not a joint"):
        SweepSpec.from_dict({"sweep": {"design": "random"},
                             "param": [{"name": "sea.spring_stiffness[w9]", "low": 1, "high": 2}]})
    with pytest.raises(SweepError, match="grid needs values"):
        SweepSpec.from_dict({"sweep": {"design": "grid"}, "param": [{"name": "omega", "low": 1, "high": 2}]})
    with pytest.raises(SweepError, match="low 2.0 must be below high 1.0"):
        SweepSpec.from_dict({"sweep": {"design": "sobol"}, "param": [{"name": "omega", "low": 2, "high": 1}]})
    with pytest.raises(SweepError, match=r"\[base\]"):
        SweepSpec.from_dict({"base": {"duration": -1}, "param": [{"name": "omega", "values": [1.0]}]})


def test_designs_cover_their_ranges_and_are_seeded():
    d = {"sweep": {"design": "sobol", "samples": 8, "seed": 3},
         "param": [{"name": "sea.spring_stiffness[wrist]", "low": 83.0, "high": 750.0, "log": True},
                   {"name": "speed_ratio", "low": 0.1, "high": 0.9}]}
    a, b = SweepSpec.from_dict(d).points(), SweepSpec.from_dict(d).points()
    assert a == b and len(a) == 8
    k = np.array([p["sea.spring_stiffness[wrist]"] for p in a])
    assert k.min() >= 83.0 and k.max() <= 750.0
    spec, sim = P.apply({}, {"sea.spring_stiffness[wrist]": 100.0, "speed_ratio": 0.5})
    assert spec.speed_ratio == 0.5
    assert sim["sea"]["spring_stiffness"] == (843.0,) * 4 + (100.0,) * 3
    d["sweep"]["design"] = "morris"
    d["sweep"]["samples"] = 2
    assert len(SweepSpec.from_dict(d).points()) == 2 * (2 + 1)
    jobs = SweepSpec.load(ROOT / "examples/sensitivity-morris.toml").trials()
    assert len({j.key for j in jobs}) == len(jobs) == 4 * 6 * 8  # a revisited point is still its own row


def test_serial_sweep_rows_resume_and_known_answers(tmp_path):
    spec = grid()
    s1 = run_sweep(spec, tmp_path, workers=0)
    assert (s1.total, s1.ran, s1.failed, s1.backend) == (4, 4, 0, "serial")
    rows = load_rows(tmp_path)
    assert len(rows) == 4 and {r["status"] for r in rows} == {"ok"}
    for r in rows:  # each row is the engine's own trial, recomputed here
        res = run_inprocess(P.apply({"duration": 0.2}, {"controller": r["controller"], "omega": r["omega"]})[0])
        assert r["error_norm"] == res.metrics["error_norm"]
        assert r["torque_total"] == res.metrics["torque_total"]
        assert r["engine"] == "inprocess" and "mujoco" in r["versions"] and r["seed"] == 0
        for c in METRIC_COLS:
            assert np.isfinite(r[c])
    s2 = run_sweep(spec, tmp_path, workers=0)
    assert (s2.ran, s2.skipped) == (0, 4)  # resumed: nothing run twice
    with pytest.raises(SweepError, match="different sweep spec"):
        run_sweep(grid(duration=0.3), tmp_path, workers=0)


def test_a_failing_trial_is_isolated_recorded_and_counted(tmp_path):
    spec = SweepSpec.from_dict({"sweep": {"name": "f", "design": "grid", "record": "all"},
                                "base": {"duration": 0.1, "controller": "of2"},
                                "param": [{"name": "sea.spring_stiffness[w2]", "values": [250.0, -5.0]}]}, text="f")
    s = run_sweep(spec, tmp_path, workers=0)
    assert (s.ran, s.failed) == (2, 1)
    rows = {r["sea_spring_stiffness_w2"]: r for r in load_rows(tmp_path)}
    assert rows[-5.0]["status"] == "failed" and "must be > 0" in rows[-5.0]["error"]
    assert rows[-5.0].get("error_norm") is None  # no metric invented for a failed trial
    ok = rows[250.0]
    assert ok["status"] == "ok" and ok["recording"]
    data = recording.read_trial(ok["recording"])  # a real MCAP, as the recorder writes
    assert data.commands["command"].shape == (100, 7)
    assert data.trial["engine"] == "inprocess"


def test_cli_sweep_and_its_refusals(tmp_path):
    runner = CliRunner()
    r = runner.invoke(app, ["sweep", str(ROOT / "examples/sweep-grid-tiny.toml"), "--workers", "0",
                            "--out", str(tmp_path), "--json"])
    assert r.exit_code == 0, r.output
    assert len(load_rows(tmp_path / "tiny-grid")) == 4
    bad = tmp_path / "bad.toml"
    bad.write_text('[sweep]\ndesign = "grid"\n[[param]]\nname = "omega"\nlow = 1\nhigh = 2\n')
    r = runner.invoke(app, ["sweep", str(bad), "--workers", "0", "--out", str(tmp_path)])
    assert r.exit_code == 2 and "grid needs values" in r.output
    r = runner.invoke(app, ["sweep", str(bad), "--workers", "-1"])
    assert r.exit_code == 2


def _speed_ratio_and_wrist_spring(name: str, design: str, *, samples: int, duration: float) -> SweepSpec:
    """A sensitivity sweep of PID and OF² at ω = 2 over two priors: the speed ratio (which
    only shapes the PID's position commands) and the wrist springs' stiffness."""
    return SweepSpec.from_dict({"sweep": {"name": name, "design": design, "samples": samples, "seed": 0},
                                "base": {"duration": duration, "payload_kg": 0.0},
                                "cross": {"controller": ["pid", "of2"], "omega": [2.0]},
                                "param": [{"name": "speed_ratio", "low": 0.05, "high": 1.0},
                                          {"name": "sea.spring_stiffness[wrist]", "low": 83.0, "high": 750.0}]},
                               text=name)


def test_morris_knows_which_prior_cannot_matter(tmp_path):
    """speed_ratio only shapes the PID's position commands: OF²'s μ* for it is exactly 0."""
    spec = _speed_ratio_and_wrist_spring("m", "morris", samples=2, duration=0.2)
    run_sweep(spec, tmp_path, workers=0)
    res = analyse(spec, tmp_path)
    of2 = res.indices["of2 error_norm ω=2 m=0"]["mu_star"]
    pid = res.indices["pid error_norm ω=2 m=0"]["mu_star"]
    assert of2["speed_ratio"] == 0.0
    assert of2["sea.spring_stiffness[wrist]"] > 0.0
    assert pid["speed_ratio"] > 0.0
    assert "PID−OF² error_norm ω=2 m=0" in res.indices
    assert (tmp_path / "sensitivity.json").exists()
    from of2tools.report.studies import sensitivity_section

    md = "\n".join(sensitivity_section(tmp_path, tmp_path))
    assert "## Sensitivity to the priors (morris" in md and "`speed_ratio`" in md
    assert (tmp_path / "sensitivity-{}.png".format(tmp_path.name)).exists()


def test_saltelli_gives_sobol_indices_and_knows_what_cannot_matter(tmp_path):
    """The Sobol path (SALib Saltelli sampling and sobol.analyze): OF²'s indices for the
    speed ratio (which only shapes the PID's commands) are exactly 0, the PID's are not."""
    spec = _speed_ratio_and_wrist_spring("s", "saltelli", samples=4, duration=0.1)
    assert len(spec.trials()) == 4 * (2 + 2) * 2
    run_sweep(spec, tmp_path, workers=0)
    res = analyse(spec, tmp_path)
    assert res.method == "sobol"
    of2 = res.indices["of2 error_norm ω=2 m=0"]
    pid = res.indices["pid error_norm ω=2 m=0"]
    assert of2["ST"]["speed_ratio"] == 0.0 and of2["S1"]["speed_ratio"] == 0.0
    assert of2["ST"]["sea.spring_stiffness[wrist]"] > 0.0
    assert pid["ST"]["speed_ratio"] > 0.0
    from of2tools.report.studies import sensitivity_section

    md = "\n".join(sensitivity_section(tmp_path, tmp_path))
    assert "## Sensitivity to the priors (sobol" in md and "total Sobol index ST" in md


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.integration
def test_sweep_on_a_real_ray_cluster_gives_the_local_rows(tmp_path, monkeypatch):
    ray_bin = Path(sys.executable).with_name("ray")
    if not ray_bin.exists():
        ray_bin = Path(shutil.which("ray") or "ray")
    port = _free_port()
    temp = Path(f"/tmp/ray-of2-{os.getpid()}")
    token = tmp_path / "ray-token"  # Ray's token authentication, with a token of this test's own
    token.write_text(secrets.token_hex(32))
    token.chmod(0o600)
    monkeypatch.setenv("RAY_AUTH_TOKEN_PATH", str(token))  # this process joins with it too
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    start = [str(ray_bin), "start", "--head", "--node-ip-address=127.0.0.1", f"--port={port}",
             "--include-dashboard=false", "--num-cpus=2", f"--temp-dir={temp}", "--disable-usage-stats"]
    try:
        for _ in range(3):  # Ray waits a fixed 30 s for its raylet: a loaded machine may need another go
            started = subprocess.run(start, env=env, capture_output=True, text=True, timeout=300)
            if started.returncode == 0 or "timed out during startup" not in started.stdout + started.stderr:
                break
            subprocess.run([str(ray_bin), "stop", "--force"], env=env, capture_output=True, timeout=120)
        assert started.returncode == 0, started.stdout + started.stderr
        spec = grid()
        cluster = run_sweep(spec, tmp_path / "cluster", address=f"127.0.0.1:{port}")
        assert cluster.backend == "ray-cluster" and cluster.failed == 0 and cluster.ran == 4
        local = run_sweep(spec, tmp_path / "local", workers=0)
        a, b = load_rows(tmp_path / "cluster"), load_rows(tmp_path / "local")
        assert [r["key"] for r in a] == [r["key"] for r in b]
        for ra, rb in zip(a, b):
            for c in METRIC_COLS:
                assert ra[c] == rb[c], c
        assert local.ran == 4
    finally:
        subprocess.run([str(ray_bin), "stop", "--force"], env=env, capture_output=True, timeout=120)
        _kill_leftovers(str(temp))
        shutil.rmtree(temp, ignore_errors=True)


def _kill_leftovers(marker: str) -> None:
    """Processes of this test's Ray (their command line names its temp dir) that ray stop missed."""
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if marker in cmd:
            try:
                os.kill(int(proc.name), 9)
            except OSError:
                pass


def test_effect_and_interface_parameters_reach_the_spec_and_the_priors():
    """The sim's effects and the SDK interface are sweep parameters: into the TrialSpec (so
    the services run them too), their ranges from the sim's priors table."""
    spec, sim = P.apply({"interface": "baxter-sdk", "effects": {"coulomb": (0.1,) * 7}},
                        {"effects.sea_hysteresis[wrist]": 0.3, "effects.sea_hysteresis[s0]": 1.0,
                         "effects.s1_spring_share": 0.25, "interface.latency_s": 0.005,
                         "interface.jitter_s": 0.0, "interface.state_rate_hz": 200.0})
    assert sim == {}
    assert spec.effects == {"coulomb": (0.1,) * 7, "sea_hysteresis": (1.0, 0.0, 0.0, 0.0, 0.3, 0.3, 0.3),
                            "s1_spring_share": 0.25}
    assert (spec.state_rate_hz, spec.interface_latency_s, spec.interface_jitter_s) == (200.0, 0.005, 0.0)
    assert P.prior_range("effects.sea_hysteresis[wrist]") == (0.0, 0.0, 0.5)
    assert P.prior_range("effects.sea_hysteresis[big]") == (0.0, 0.0, 2.0)
    assert P.prior_range("interface.latency_s") == (0.0046, 0.003, 0.008)
    with pytest.raises(ValueError, match="need \\[<joints>\\]"):
        P.resolve("effects.sea_hysteresis")
    with pytest.raises(ValueError, match="no effect 'glue'"):
        P.resolve("effects.glue[all]")
    with pytest.raises(ValueError, match="needs interface baxter-sdk"):
        P.apply({}, {"interface.latency_s": 0.005})
    with pytest.raises(ValueError, match="latency_s"):
        P.apply({"interface": "baxter-sdk"}, {"interface.latency_s": 0.5})  # the sim's own bound (0.1 s)
    res = run_inprocess(spec.__class__.from_dict({**spec.to_dict(), "duration": 0.1}))
    assert res.metrics["samples"] == 20  # 0.1 s at 200 Hz


RAYLET_KILL = """
import json, os, signal
from of2tools.studies import params as P
from of2tools.run.inprocess import run_inprocess
from of2tools.studies.sweep import Runner, TrialJob

jobs = []
# 10 s trials (about 0.7 s of CPU each here): when the first row is back, six are still running
# or waiting, so the kill always lands on trials in flight (with 1 s trials a quiet machine had
# finished all eight before the kill, and nothing was lost to restart for)
for i in range(8):
    spec, sim = P.apply({"duration": 10.0}, {"seed": i})
    jobs.append(TrialJob(i, {"seed": i}, spec, sim))
with Runner(None, 2) as runner:
    import ray

    raylet = ray._private.worker.global_worker.node.all_processes["raylet"][0].process.pid
    rows = []
    for _job, row in runner.run(jobs):
        rows.append(row)
        if len(rows) == 1:
            os.kill(raylet, signal.SIGKILL)  # the raylet this runner started, nothing else
    restarts = runner.restarts
serial = {j.key: run_inprocess(j.spec).metrics["error_norm"] for j in jobs}
print("RESULT " + json.dumps({"restarts": restarts, "keys": sorted(j.key for j in jobs), "serial": serial,
                              "rows": [{k: r.get(k) for k in ("key", "status", "error", "ray_retried", "error_norm")}
                                       for r in rows]}))
"""


@pytest.mark.slow
def test_a_raylet_that_dies_mid_run_costs_no_trial():
    """A local Ray whose raylet dies (as one did under load ≈ 25 mid-calibration) is
    restarted once and the trials it lost run again: every row ok, none lost, none twice.
    In a process of its own (Ray keeps per-process state, e.g. the cluster test's token)."""
    import json

    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    env.pop("RAY_ADDRESS", None)
    env.pop("RAY_AUTH_TOKEN_PATH", None)
    done = subprocess.run([sys.executable, "-c", RAYLET_KILL], env=env, capture_output=True, text=True, timeout=600)
    line = [ln for ln in done.stdout.splitlines() if ln.startswith("RESULT ")]
    assert done.returncode == 0 and line, done.stdout[-2000:] + done.stderr[-2000:]
    out = json.loads(line[-1][len("RESULT "):])
    rows = out["rows"]
    assert out["restarts"] == 1
    assert sorted(r["key"] for r in rows) == out["keys"]
    assert all(r["status"] == "ok" for r in rows), [r["error"] for r in rows]
    assert any(r.get("ray_retried") for r in rows)
    assert {r["key"]: r["error_norm"] for r in rows} == out["serial"]


MULTI_NODE = """
import json, os, sys, time
from pathlib import Path
from ray.cluster_utils import Cluster
from of2tools.studies.sweep import Runner, SweepSpec, load_rows, run_sweep


def running_trial(raylet: int) -> bool:
    # A worker of that raylet is inside a trial (Ray titles a busy worker ray::<task>).
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and int((proc / "stat").read_text().rsplit(")", 1)[1].split()[1]) == raylet \
                    and (proc / "cmdline").read_bytes().startswith(b"ray::_ray_job"):
                return True
        except (OSError, ValueError, IndexError):
            continue
    return False


out = sys.argv[1]
spec = SweepSpec.from_dict({"sweep": {"name": "mn", "design": "grid"}, "base": {"duration": 1.0},
                            "param": [{"name": "seed", "values": list(range(8))}]}, text="mn")
# The run that loses a node has longer trials, so that the one in flight on the second node is
# still running when that node is killed (a 1 s trial can finish within the kill's own latency).
long = SweepSpec.from_dict({"sweep": {"name": "mn-long", "design": "grid"}, "base": {"duration": 8.0},
                            "param": [{"name": "seed", "values": list(range(8))}]}, text="mn-long")


def started(make):
    # Ray waits a fixed 30 s for a node's raylet: a loaded machine may need another go.
    for attempt in range(3):
        try:
            return make()
        except Exception as exc:
            if "timed out during startup" not in str(exc) or attempt == 2:
                raise


# A dead node is noticed after 5 missed 1 s health checks instead of Ray's 5 x 3 s.
cluster = started(lambda: Cluster(initialize_head=True, head_node_args={
    "num_cpus": 1, "include_dashboard": False,
    "_system_config": {"health_check_period_ms": 1000, "health_check_failure_threshold": 5}}))
try:
    second = started(lambda: cluster.add_node(num_cpus=1))
    cluster.wait_for_nodes()
    summary = run_sweep(spec, out + "/cluster", address=cluster.address)
    serial = run_sweep(spec, out + "/serial", workers=0)
    run_sweep(long, out + "/serial-long", workers=0)
    killed, rows = None, []
    with Runner(cluster.address) as runner:
        for _job, row in runner.run(long.trials()):  # the second node dies mid-run
            rows.append(row)
            if killed is None and row.get("ray_node") == second.node_id:
                raylet = second.all_processes["raylet"][0].process.pid
                deadline = time.monotonic() + 60
                while not running_trial(raylet) and time.monotonic() < deadline:
                    time.sleep(0.005)
                killed = second.node_id if running_trial(raylet) else "idle"
                cluster.remove_node(second, allow_graceful=False)  # its raylet and workers, SIGKILL
    cols = ("key", "status", "error", "ray_node", "ray_retried", "error_norm", "torque_total")
    print("RESULT " + json.dumps({
        "workers": summary.workers, "backend": summary.backend, "ran": summary.ran,
        "nodes": [cluster.head_node.node_id, second.node_id], "killed": killed,
        "cluster": [{k: r.get(k) for k in cols} for r in load_rows(out + "/cluster")],
        "serial": [{k: r.get(k) for k in cols} for r in load_rows(out + "/serial")],
        "after_kill": [{k: r.get(k) for k in cols} for r in rows], "long_keys": sorted(j.key for j in long.trials()),
        "serial_long": [{k: r.get(k) for k in cols} for r in load_rows(out + "/serial-long")]}))
finally:
    cluster.shutdown()
"""


@pytest.mark.slow
@pytest.mark.integration
@pytest.mark.flaky(reruns=2)  # the kill must land while a trial runs on the node (docs/testing.md, "Reruns")
def test_a_sweep_spreads_over_two_ray_nodes_and_survives_losing_one(tmp_path):
    """Ray's own multi-node harness (a head and a second node, one CPU each, separate raylets
    on this machine): the sweep's rows name both nodes and equal the serial run's; with the
    second node killed mid-run, its trial is run again on the head, none lost, none twice.
    In a process of its own (Ray keeps per-process state)."""
    import json

    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    env.pop("RAY_ADDRESS", None)
    env.pop("RAY_AUTH_TOKEN_PATH", None)
    done = subprocess.run([sys.executable, "-c", MULTI_NODE, str(tmp_path)], env=env, capture_output=True,
                          text=True, timeout=600)
    line = [ln for ln in done.stdout.splitlines() if ln.startswith("RESULT ")]
    assert done.returncode == 0 and line, done.stdout[-3000:] + done.stderr[-3000:]
    out = json.loads(line[-1][len("RESULT "):])
    head, second = out["nodes"]
    assert (out["backend"], out["workers"], out["ran"]) == ("ray-cluster", 2, 8)
    cluster, serial = out["cluster"], out["serial"]
    assert [r["key"] for r in cluster] == [r["key"] for r in serial] and len(cluster) == 8
    assert {r["ray_node"] for r in cluster} == {head, second}  # spread over both nodes
    for a, b in zip(cluster, serial):
        assert a["status"] == "ok" and (a["error_norm"], a["torque_total"]) == (b["error_norm"], b["torque_total"])
    rows = out["after_kill"]
    assert out["killed"] == second
    assert sorted(r["key"] for r in rows) == out["long_keys"]  # each once
    assert all(r["status"] == "ok" for r in rows), [r["error"] for r in rows]
    retried = [r for r in rows if r.get("ray_retried")]
    assert retried and all(r["ray_node"] == head for r in retried)  # the lost trial ran again on the head
    by_key = {r["key"]: r["error_norm"] for r in out["serial_long"]}
    assert {r["key"]: r["error_norm"] for r in rows} == by_key  # and each equal to the serial run's

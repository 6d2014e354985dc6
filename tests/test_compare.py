"""``of2 compare`` on small recordings made here with the real services: every metric from
the files alone, grouped by condition and controller with mean ± sd."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from of2 import wire
from of2.analysis import PUSH_WINDOW
from of2tools.cli import app
from of2tools.paper import analyze, compare, experiments
from of2tools.paper.compare import aggregate, fmt
from of2tools.paper.teach import Demo, pick_place_specs
from of2tools.run.trial import TrialSpec, run_trial

from .independent import eq33_eq34, held_impulse, raw_messages

pytestmark = pytest.mark.integration


def test_aggregate_and_fmt():
    assert aggregate([1.0, 3.0]) == {"mean": 2.0, "sd": pytest.approx(np.sqrt(2.0)), "n": 2}
    assert aggregate([4.0]) == {"mean": 4.0, "sd": 0.0, "n": 1}
    assert aggregate([1.0, None]) == {"mean": None, "sd": None, "n": 2}
    assert fmt({"mean": 2.0, "sd": 1.41421, "n": 2}) == "2.00 ± 1.41"
    assert fmt({"mean": 4.0, "sd": 0.0, "n": 1}) == "4.00"
    assert fmt({"mean": None, "sd": None, "n": 2}) == "—"


@pytest.fixture(scope="module")
def recordings(stack):
    """Two PID replicas (noise seeds 1, 2), one OF² trial, one push, one pick-and-place replay."""
    local, bus, _events, out = stack
    n = 400
    t = np.arange(n) * 0.001
    q = np.tile(np.array(experiments.TEACH_REST_POSE), (n, 1))
    q[:, 3] += 0.05 * np.sin(4 * t)
    demo = Demo(Path("demo.mcap"), "demo", t, q, grasp_t=0.1, release_t=0.3, place_target=experiments.PLACE_SPOT,
                actuator="sea")
    plan = experiments.Plan("test", disturbance_duration=0.6, move_start=0.0, move_duration=0.2, push_time=0.3,
                      push_duration=0.1)
    specs = [TrialSpec(controller="pid", duration=0.4, seed=s, encoder_noise_std=1e-3) for s in (1, 2)]
    specs += [TrialSpec(controller="of2", duration=0.4), experiments.disturbance_spec("of2", plan)]
    specs += pick_place_specs(demo, "pid", 1, tail=0.1)
    results = [run_trial(s, bus, out_dir=out, service_check=lambda: None) for s in specs]
    for r in results:
        assert r.problems == [], r.problems
    return [r.path for r in results]


def test_groups_by_condition_and_controller_with_mean_and_sd(recordings):
    result = compare.compare_files(recordings)
    files = {f["path"]: f for f in result["files"]}
    assert len(files) == 5
    groups = compare.group_index(result)
    cond = analyze.tracking_condition(1.0, 0.0, "sea", 0.4)
    pid, of2 = groups[(cond, analyze.pid_key("position", 0.3))], groups[(cond, analyze.OF2_KEY)]
    assert (pid["condition"], pid["controller"], of2["controller"]) == (
        "tracking ω=1 rad/s, 0 kg, sea, 0.4 s", "PID r=0.3", "OF²")  # the labels are for display
    assert pid["n"] == 2 and of2["n"] == 1
    per_file = [files[p]["metrics"]["error_norm"] for p in pid["files"]]
    assert per_file[0] != per_file[1]  # distinct noise seeds, distinct trials
    assert pid["metrics"]["error_norm"]["mean"] == pytest.approx(np.mean(per_file))
    assert pid["metrics"]["error_norm"]["sd"] == pytest.approx(np.std(per_file, ddof=1))
    # Eq. (33)/(34) as test code recomputes them from the raw MCAP JSON
    for p in recordings[:3]:
        ind = eq33_eq34(p)
        for k in ("error_norm", "torque_controller", "torque_total"):
            assert files[str(p)]["metrics"][k] == pytest.approx(ind[k], rel=1e-9), k
    kinds = [g["kind"] for g in result["groups"]]
    assert kinds == sorted(kinds, key=["tracking", "pick_place", "disturbance", "teach"].index)


def test_push_and_pick_place_metrics_come_from_the_recording(recordings):
    result = compare.compare_files(recordings[3:])
    dist, pp = result["files"]
    assert dist["kind"] == "disturbance" and pp["kind"] == "pick_place"
    m = dist["metrics"]
    assert m["push_time"] == pytest.approx(0.3, abs=1.5e-3)
    assert m["push_impulse"] == pytest.approx(30.0 * 0.1, rel=0.02)  # 30 N for 0.1 s, from the contact stream
    # peak deviation and s0 torque peak, recomputed from the raw file by test code
    path = recordings[3]
    states = {s["seq"]: s for s in raw_messages(path, wire.JOINT_STATES)}
    refs = {r["seq"]: r["q_d"] for r in raw_messages(path, wire.REFERENCE)}
    t0 = next(e["t"] for e in raw_messages(path, wire.EVENTS) if e.get("code") == "push_start")
    seqs = [k for k in sorted(refs) if k in states and states[k]["t"] >= t0]
    dev = [abs(states[k]["position"][0] - refs[k][0]) for k in seqs]
    assert m["peak_deviation"] == pytest.approx(max(dev), rel=1e-12) and max(dev) > 1e-3  # the push moved s0
    win = [abs(states[k]["commanded_effort"][0]) for k in seqs if states[k]["t"] < t0 + PUSH_WINDOW]
    assert m["s0_torque_peak_controller"] == pytest.approx(max(win), rel=1e-12)
    p = pp["metrics"]
    c = raw_messages(recordings[4], wire.CONTACTS)
    t = np.array([x["t"] for x in c])
    held = np.array([x["grasping"] for x in c])
    table = np.array([x["arm_table"] + (x["object_table"] if x["grasping"] else 0.0) for x in c])
    cube = np.where(held, 0.0, [x["arm_object"] for x in c])
    assert p["contact_table_peak"] == pytest.approx(table.max(), rel=1e-12)
    assert p["contact_object_peak"] == pytest.approx(cube.max(), rel=1e-12)
    assert p["contact_table_impulse"] == pytest.approx(held_impulse(t, table), rel=1e-9, abs=1e-12)
    assert p["contact_object_impulse"] == pytest.approx(held_impulse(t, cube), rel=1e-9, abs=1e-12)
    assert p["grasped"] == 0.0  # the synthetic demo never brings the gripper to the cube: the grasp misses
    assert p["placed"] == 0.0 and p["place_error_m"] == pytest.approx(np.hypot(0.65 - 0.62, -0.35 + 0.10), abs=0.01)


def test_of2_compare_cli_prints_the_same_numbers_as_json(recordings):
    res = CliRunner().invoke(app, ["compare", *map(str, recordings), "--json"])
    assert res.exit_code == 0, res.output
    printed = json.loads(res.stdout)
    assert printed == json.loads(json.dumps(compare.compare_files(recordings)))
    res = CliRunner().invoke(app, ["compare", *map(str, recordings)])
    assert res.exit_code == 0, res.output
    assert "PID r=0.3" in res.output and "OF²" in res.output


def test_of2_compare_refuses_a_file_that_is_not_a_recording(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file at all")
    res = CliRunner().invoke(app, ["compare", str(bad)])
    assert res.exit_code == 1
    assert "x.mcap" in res.output
    res = CliRunner().invoke(app, ["compare", str(tmp_path / "missing.mcap")])
    assert res.exit_code == 2

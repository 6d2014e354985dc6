"""Issue 18: ``of2.load(path).metrics()`` gives, for every kind of trial (tracking, pick and
place, push, teaching), exactly the metrics ``of2 compare`` prints, from the recording alone.

Known answers come from a synthetic pick-and-place recording written with the recorder's own
:class:`services.recorder.writer.TrialWriter` (contact forces, grasp and final cube position
chosen, so the peaks, impulses and place error are computed here by hand); its scene facts
come from the stored metadata, from the model attachment for an older file, or are missing
(a clear error). Real recordings of a short demonstration, a replay of it and a push, made
through the three services, check that the API and ``of2 compare --json`` agree on them.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from typer.testing import CliRunner

import of2
from of2 import recording, robot, wire
from of2.errors import RecordingError
from of2tools.cli import app
from of2tools.paper import experiments
from of2tools.paper.teach import TeachSpec, load_demo, pick_place_specs, run_teach
from of2tools.run.trial import run_trial
from services.recorder.writer import TrialWriter
from services.sim import model
from tests.recordings import NAMES

runner = CliRunner()
T0 = 1_700_000_000_000_000_000
N = 300  # steps of the synthetic pick and place, 1 ms each
REST_Z = model.PICK_OBJECT_POS[2]  # the cube's resting centre in the project's scene (m)
TARGET = (0.62, -0.10)  # m, the place spot
FINAL = (0.63, -0.12, REST_Z + 0.004)  # m, where the synthetic cube ends: 2.24 cm off, 4 mm up


def _contact(k: int) -> dict:
    """Step k of the synthetic contact stream: the arm on the table 5 N for steps 50–99, the
    cube held 100–199 and pressed into the table 20 N meanwhile, the arm bumping the cube 8 N
    for steps 20–29 (and 3 N while holding it: that is the grasp, not a bump)."""
    held = 100 <= k < 200
    return {"seq": k, "t": k * 0.001, "trial_id": "syn", "arm_table": 5.0 if 50 <= k < 100 else 0.0,
            "object_table": 20.0 if held else 0.0, "arm_object": 8.0 if 20 <= k < 30 else (3.0 if held else 0.0),
            "arm_floor": 0.0, "count": 1, "grasping": held, "gripper_position": [0.6, -0.3, 0.0],
            "external_force": [0.0, 0.0, 0.0],
            "object_position": list(FINAL) if k >= 200 else list(model.PICK_OBJECT_POS)}


def write_pick_place(path: Path, *, scene: dict | None, mjcf: str | None) -> Path:
    """A pick-and-place recording as the recorder writes it, with the scene facts in its
    metadata (``scene``), only in the model attachment (``mjcf``), or nowhere."""
    spec = {"kind": "pick_place", "controller": "of2", "duration": N / 1000, "actuator": "sea", "omega": 1.0,
            "payload_kg": 0.0, "pick_object": True, "trajectory": {"kind": "hold"},
            "scenario": {"contacts": True, "grasps": [], "pushes": [], "place_target": list(TARGET)}}
    meta = {"spec": spec, "trial_id": f"syn-{path.stem}", "t0_ns": T0}
    if scene is not None:
        meta[recording.TRIAL_SCENE] = scene
    with open(path, "wb") as f:
        w = TrialWriter(f, "of2", T0, meta, foxglove=False, model_mjcf=mjcf)
        for k in range(N):
            base = {"seq": k, "t": k * 0.001, "trial_id": "syn"}
            q = list(robot.PAPER_Q0)
            w.write(wire.JOINT_STATES, {**base, "names": NAMES, "position": q, "velocity": [0.0] * 7,
                                        "effort": [1.5] * 7, "commanded_effort": [0.5] * 7,
                                        "gravity_model_effort": [1.0] * 7, "mode": wire.TORQUE_MODE,
                                        "holding": False})
            w.write(wire.REFERENCE, {**base, "q_d": [x + 0.01 for x in q], "qd_d": [0.0] * 7})
            w.write(wire.CONTACTS, _contact(k))
        w.finish({})
    return path


def test_pick_place_metrics_have_the_known_answers(tmp_path):
    scene = model.scene(table=True, pick_object=True).to_dict()
    trial = of2.load(write_pick_place(tmp_path / "pp.mcap", scene=scene, mjcf=None))
    m = trial.metrics()
    assert trial.kind == "pick_place"
    # by hand: each 1 ms sample held for its step
    assert m["contact_table_peak"] == 20.0
    assert m["contact_table_impulse"] == pytest.approx(5.0 * 50 * 0.001 + 20.0 * 100 * 0.001, rel=1e-12)  # 2.25 N·s
    assert m["contact_object_peak"] == 8.0  # the 3 N while held is the grasp itself
    assert m["contact_object_impulse"] == pytest.approx(8.0 * 10 * 0.001, rel=1e-12)
    assert m["grasped"] == 1.0
    assert m["place_error_m"] == pytest.approx(math.hypot(0.63 - 0.62, -0.12 + 0.10), rel=1e-12)
    assert m["placed"] == 1.0  # released, 2.24 cm from the spot (< 3 cm), 4 mm above rest (< 1 cm)
    assert m["error_norm"] == pytest.approx(7 * 0.01 * math.sqrt(N), rel=1e-9)  # e = 0.01 rad on every joint
    assert recording.scene_of(trial.data).source == "metadata"


def test_the_resting_height_comes_from_the_recording_not_from_this_version(tmp_path):
    """A cube resting 5 cm higher in the recorded scene: the same final position is 'held above'."""
    scene = model.scene(table=True, pick_object=True).to_dict()
    scene["object_rest_position"][2] += 0.05
    m = of2.load(write_pick_place(tmp_path / "high.mcap", scene=scene, mjcf=None)).metrics()
    assert m["placed"] == 0.0 and m["place_error_m"] == pytest.approx(math.hypot(0.01, 0.02), rel=1e-12)


def test_an_older_recording_takes_its_scene_from_the_model_attachment(tmp_path):
    mjcf = model.build_mjcf("rigid", table=True, pick_object=True)
    old = of2.load(write_pick_place(tmp_path / "old.mcap", scene=None, mjcf=mjcf))
    sc = recording.scene_of(old.data)
    assert sc.source == recording.ATTACHMENT_MODEL
    assert sc.object_rest_position == pytest.approx(model.PICK_OBJECT_POS, abs=1e-12)
    assert sc.table_top_z == pytest.approx(model.TABLE_TOP_Z, abs=1e-12)
    assert sc.object_half_size == pytest.approx(model.PICK_OBJECT_HALF_SIZE, abs=1e-12)
    new = of2.load(write_pick_place(tmp_path / "new.mcap", scene=model.scene(pick_object=True).to_dict(), mjcf=None))
    assert old.metrics()["placed"] == new.metrics()["placed"] == 1.0
    assert old.metrics()["place_error_m"] == new.metrics()["place_error_m"]


def test_a_recording_without_its_scene_facts_is_a_clear_error(tmp_path):
    path = write_pick_place(tmp_path / "bare.mcap", scene=None, mjcf=None)
    with pytest.raises(RecordingError, match="resting height.*of2 rerun"):
        of2.load(path).metrics()
    res = runner.invoke(app, ["compare", str(path)])
    assert res.exit_code == 1 and "resting height" in " ".join(res.output.split())
    bad = write_pick_place(tmp_path / "garbled.mcap", scene={"object_rest_position": [0.6, "x", 0.1]}, mjcf=None)
    with pytest.raises(RecordingError, match="object_rest_position must be 3 finite numbers"):
        of2.load(bad).metrics()


# ------------------------------------------------------------------------ real recordings

@pytest.fixture(scope="module")
def real_files(stack):
    """A 0.3 s demonstration, one OF² replay of it, and a 0.6 s push trial, through the services."""
    _local, bus, _events, out = stack
    demo = run_teach(TeachSpec(duration=0.3, label="teach-api"), bus, out_dir=out, service_check=lambda: None)
    # 0.3 s is too short for the operator to finish the demonstration; nothing else may go wrong
    assert [p for p in demo.problems if "did not finish" not in p] == [], demo.problems
    plan = experiments.Plan("test", disturbance_duration=0.6, move_start=0.0, move_duration=0.2, push_time=0.3,
                      push_duration=0.1)
    specs = pick_place_specs(load_demo(demo.path), "of2", 1, tail=0.1) + [experiments.disturbance_spec("pid", plan)]
    results = [run_trial(s, bus, out_dir=out, service_check=lambda: None) for s in specs]
    for r in results:
        assert r.problems == [], r.problems
    return {"teach": demo.path, "pick_place": results[0].path, "disturbance": results[1].path}


@pytest.mark.integration
def test_the_api_gives_what_of2_compare_prints_for_every_kind(real_files):
    paths = list(real_files.values())
    res = runner.invoke(app, ["compare", *map(str, paths), "--json"])
    assert res.exit_code == 0, res.output
    printed = {Path(f["path"]): f for f in json.loads(res.stdout)["files"]}
    table = of2.load(paths).table()
    for kind, path in real_files.items():
        trial = of2.load(path)
        m = trial.metrics()
        assert trial.kind == printed[path]["kind"] == kind
        assert json.loads(json.dumps(m)) == printed[path]["metrics"], kind  # every metric, every digit
        row = table[table["file"] == str(path)].iloc[0]
        for k, v in m.items():
            assert (math.isnan(row[k]) if v is None else row[k] == v), (kind, k)
    pp, dist, teach = (of2.load(real_files[k]).metrics() for k in ("pick_place", "disturbance", "teach"))
    # the kind's own metrics are there and measured something
    assert pp["place_error_m"] is not None and pp["placed"] in (0.0, 1.0) and pp["error_norm"] > 0
    assert dist["push_time"] == pytest.approx(0.3, abs=1.5e-3) and dist["peak_deviation"] > 1e-3
    assert dist["push_impulse"] == pytest.approx(30.0 * 0.1, rel=0.02)  # 30 N for 0.1 s
    assert teach["operator_force_peak"] > 0 and "error_norm" not in teach  # a demonstration has no reference


@pytest.mark.integration
def test_real_recordings_carry_their_scene(real_files):
    for kind, path in real_files.items():
        data = of2.load(path).data
        assert recording.TRIAL_SCENE in data.trial, kind
        sc = recording.scene_of(data)
        assert sc.source == "metadata" and sc.table_top_z == model.TABLE_TOP_Z
        expect = None if kind == "disturbance" else tuple(model.PICK_OBJECT_POS)
        assert sc.object_rest_position == expect, kind

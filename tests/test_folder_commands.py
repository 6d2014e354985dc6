"""Commands over many recordings (``of2 compare``, ``plot``, ``export``, :func:`of2.load` of a
folder) on real recordings written by the in-process engine (the recorder's format) and a real
``of2 recover``: trials of different length are never averaged together, recovered fragments
are marked, mixed physics versions are warned about, and one bad file does not stop a folder.
"""

from __future__ import annotations

import json
import shutil
import time

import numpy as np
import pytest
from typer.testing import CliRunner

import of2
from of2.errors import RecordingError
from of2tools.run import trial as trial_mod
from of2tools.cli import app
from of2tools.run.inprocess import run_inprocess
from of2tools.paper import compare
from of2tools.recordings.recover import recover_file
from of2tools.run.trial import TrialSpec, trial_metadata
from services.recorder.writer import TrialWriter

DURATION = 0.3


def _spec(seed: int) -> TrialSpec:
    return TrialSpec(controller="pid", duration=DURATION, seed=seed, encoder_noise_std=1e-3, label=f"folder{seed}")


@pytest.fixture(scope="module")
def recs(tmp_path_factory):
    """``full1``, ``full2``: two full trials (noise seeds 1, 2); ``other``: seed 3, recorded as if
    made with another mujoco; ``fragment``: full1 cut at 60 % of its bytes and recovered;
    ``empty``: a finished recording with its metadata and no step (what an e-stop refusal
    used to leave); ``garbage``: not MCAP at all."""
    d = tmp_path_factory.mktemp("folder")
    out = {}
    for seed in (1, 2):
        out[f"full{seed}"] = run_inprocess(_spec(seed), record=d / f"full{seed}.mcap").path
    real = trial_mod.software_versions

    def other_physics() -> dict:
        return {**real(), "mujoco": "0.0.0-test"}

    trial_mod.software_versions = other_physics
    try:
        out["other"] = run_inprocess(_spec(3), record=d / "other.mcap").path
    finally:
        trial_mod.software_versions = real
    cut = d / "cut" / "full1-cut.mcap"
    cut.parent.mkdir()
    raw = out["full1"].read_bytes()
    cut.write_bytes(raw[: int(len(raw) * 0.6)])
    out["fragment"] = d / "fragment.mcap"
    recover_file(cut, out["fragment"])
    spec = _spec(4)
    out["empty"] = d / "empty.mcap"
    with open(out["empty"], "wb") as f, TrialWriter(f, "of2", time.time_ns(),
                                                    trial_metadata=trial_metadata(spec, "empty", 0)):
        pass
    out["garbage"] = d / "garbage.mcap"
    out["garbage"].write_bytes(b"not an mcap file at all")
    return out


def _folder(tmp_path, recs, *names):
    for n in names:
        shutil.copy(recs[n], tmp_path / recs[n].name)
    return tmp_path


def test_compare_never_averages_trials_of_different_length_and_marks_fragments(recs):
    full = [of2.load(recs[k]).metrics()["error_norm"] for k in ("full1", "full2")]
    result = compare.compare_files([recs["full1"], recs["full2"], recs["fragment"]])
    assert len(result["groups"]) == 2, [(g["label"], g["n"]) for g in result["groups"]]
    whole, frag = result["groups"]
    assert whole["samples"] == 300 and whole["n"] == 2 and whole["recovered"] == []
    assert whole["metrics"]["error_norm"]["mean"] == pytest.approx(np.mean(full), rel=1e-12)
    assert 0 < frag["samples"] < 300 and frag["n"] == 1 and frag["recovered"] == [str(recs["fragment"])]
    assert frag["label"] == f"PID r=0.3 [N={frag['samples']}, recovered]" and whole["label"] == "PID r=0.3 [N=300]"
    files = {f["path"]: f for f in result["files"]}
    assert files[str(recs["fragment"])]["recovered"] is True and files[str(recs["full1"])]["recovered"] is False
    res = CliRunner().invoke(app, ["compare", str(recs["full1"]), str(recs["full2"]), str(recs["fragment"])])
    assert res.exit_code == 0, res.output
    assert f"[N={frag['samples']}, recovered]" in res.output and "grows like √N" in res.output
    assert "fragment rebuilt by of2 recover" in res.output


def test_compare_warns_when_a_group_mixes_physics_versions(recs):
    same = compare.compare_files([recs["full1"], recs["full2"]])
    assert same["groups"][0]["warnings"] == [] and same["groups"][0]["physics_versions"] == {}
    mixed = compare.compare_files([recs["full1"], recs["full2"], recs["other"]])
    (g,) = mixed["groups"]
    installed = trial_mod.software_versions()["mujoco"]
    assert g["n"] == 3 and g["physics_versions"] == {"mujoco": {installed: 2, "0.0.0-test": 1}}
    assert len(g["warnings"]) == 1 and "0.0.0-test" in g["warnings"][0] and installed in g["warnings"][0]
    res = CliRunner().invoke(app, ["compare", str(recs["full1"]), str(recs["other"])])
    assert res.exit_code == 0, res.output
    assert "warning:" in res.output and "different physics versions" in res.output
    # across groups (here: a full trial and a fragment of another version) one warning for the table
    across = compare.compare_files([recs["full1"], recs["other"], recs["fragment"]])
    assert across["physics_versions"] == {"mujoco": {installed: 2, "0.0.0-test": 1}}
    res = CliRunner().invoke(app, ["compare", str(recs["other"]), str(recs["fragment"])])
    assert res.exit_code == 0 and "the rows compare recordings made with different physics versions" in res.output
    meta = of2.load(recs["full1"]).metadata["of2.trial"]["software"]
    assert {"mujoco", "numpy", "numba", "machine"} <= set(meta)


def test_compare_skips_and_names_unreadable_files_in_a_folder(recs, tmp_path):
    folder = _folder(tmp_path, recs, "full1", "empty", "garbage")
    res = CliRunner().invoke(app, ["compare", str(folder), "--json"])
    assert res.exit_code == 0, res.output
    got = json.loads(res.stdout)
    assert [f["path"] for f in got["files"]] == [str(folder / "full1.mcap")]
    assert {s["path"] for s in got["skipped"]} == {str(folder / "empty.mcap"), str(folder / "garbage.mcap")}
    res = CliRunner().invoke(app, ["compare", str(folder)])
    assert res.exit_code == 0, res.output
    assert "skipped" in res.output and "empty.mcap: holds no joint states" in res.output
    assert "garbage.mcap" in res.output
    res = CliRunner().invoke(app, ["compare", str(folder), "--strict"])
    assert res.exit_code == 1 and "empty.mcap" in res.output
    (folder / "full1.mcap").unlink()
    res = CliRunner().invoke(app, ["compare", str(folder)])
    assert res.exit_code == 1 and "none of the 2 file(s)" in res.output


def test_export_and_plot_skip_and_name_unreadable_files(recs, tmp_path):
    (tmp_path / "in").mkdir()
    folder = _folder(tmp_path / "in", recs, "full1", "empty", "garbage")
    res = CliRunner().invoke(app, ["export", str(folder), "--out", str(tmp_path / "tables"), "--format", "csv"])
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in (tmp_path / "tables").iterdir()) == ["full1.csv"]
    assert "empty.mcap: holds no joint states" in res.output and "garbage.mcap" in res.output
    res = CliRunner().invoke(app, ["export", str(folder), "--out", str(tmp_path / "strict"), "--strict"])
    assert res.exit_code == 1
    fig = tmp_path / "fig.png"
    res = CliRunner().invoke(app, ["plot", str(folder), "--out", str(fig)])
    assert res.exit_code == 0, res.output
    assert fig.stat().st_size > 10_000 and "empty.mcap" in res.output
    assert CliRunner().invoke(app, ["plot", str(folder), "--out", str(fig), "--strict"]).exit_code == 1


def test_the_api_folder_load_skips_and_names_unreadable_files(recs, tmp_path):
    folder = _folder(tmp_path, recs, "full1", "empty", "garbage")
    trials = of2.load(folder)
    with pytest.warns(UserWarning) as warned:
        table = trials.table()
    said = [str(w.message) for w in warned]
    assert any("empty.mcap: holds no joint states" in s for s in said) and any("garbage.mcap" in s for s in said)
    assert list(table["file"]) == [str(folder / "full1.mcap")]
    assert sorted(s.path.name for s in trials.skipped) == ["empty.mcap", "garbage.mcap"]
    with pytest.raises(RecordingError, match="empty.mcap"):
        of2.load(folder, strict=True).table()
    (folder / "full1.mcap").unlink()
    with pytest.raises(RecordingError, match="none of the 2 file"):
        of2.load(folder).steps()

"""Issue 18: the Python API over recordings (``of2.load``), ``of2 export``, ``of2 plot`` and the
CLI conventions (``--version``, completion, folders for files, 80-column tables, Zenoh errors).

Known answers come from synthetic recordings written with the recorder's own
:class:`services.recorder.writer.TrialWriter` (q_d = q + c on e1, so Eq. (33) is c·√N; torques
constant by construction); a short real trial through the three services checks the API,
the export and the figure on what the services actually record.
"""

from __future__ import annotations

import json
import math
import re
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest
from rich.console import Console
from typer.testing import CliRunner

import of2
from of2 import analysis as of2_analysis
from of2 import recording, robot, wire
from of2.bus import zenoh_message
from of2.errors import RecordingError
from of2 import analysis
from of2tools.cli import app
from of2tools.commands.trial import metrics_table
from of2tools.run.trial import TrialSpec, run_trial
from services.recorder.writer import TrialWriter
from tests.kit import service_stack
from tests.recordings import NAMES, event

runner = CliRunner()
T0 = 1_700_000_000_000_000_000
C = 0.01  # rad: q_d − q on e1 in the synthetic recordings
TAU_CTRL, TAU_TOTAL = 0.5, 1.5  # N·m, every joint, every step


def write_synthetic(path: Path, n: int = 400, omega: float = 1.0, controller: str = "of2") -> Path:
    """A tracking recording as the recorder writes it, with known answers: e = C on e1 only."""
    spec = {"kind": "tracking", "controller": controller, "omega": omega, "payload_kg": 0.0, "duration": n / 1000,
            "actuator": "sea", "speed_ratio": 0.3, "pid_mode": "position", "seed": 0,
            "q0": list(robot.PAPER_Q0), "gains": {"k2": 30.0, "kd": 1.0, "k1": list(robot.PAPER_K1)}}
    with open(path, "wb") as f:
        traj = {"kind": "elbow_sine", "q0": list(robot.PAPER_Q0), "amplitude": math.pi / 6, "omega": omega, "joint": 3}
        w = TrialWriter(f, "of2", T0, {"spec": spec, "trial_id": f"syn-{path.stem}", "t0_ns": T0, "trajectory": traj},
                        foxglove=False)
        w.write(wire.EVENTS, event("start"))
        for k in range(n):
            t = k * 0.001
            q = list(robot.PAPER_Q0)
            q[3] = 0.872 + (math.pi / 6) * math.sin(omega * t)
            qd = list(q)
            qd[3] += C
            base = {"seq": k, "t": t, "trial_id": "syn"}
            w.write(wire.JOINT_STATES, {**base, "names": NAMES, "position": q, "velocity": [0.0] * 7,
                                        "effort": [TAU_TOTAL] * 7, "commanded_effort": [TAU_CTRL] * 7,
                                        "gravity_model_effort": [1.0] * 7, "mode": wire.TORQUE_MODE,
                                        "holding": False})
            w.write(wire.REFERENCE, {**base, "q_d": qd, "qd_d": [0.0] * 7})
            w.write(wire.JOINT_COMMAND, {**base, "mode": wire.TORQUE_MODE, "names": NAMES, "command": [TAU_CTRL] * 7})
            w.write(wire.TELEMETRY, {**base, "controller": controller, "e": [q_d - q_ for q_d, q_ in zip(qd, q)],
                                     "e_f": [k * 1e-6] * 7, "r_f": [0.0] * 7, "p": [0.0] * 7,
                                     "tau_d_hat": [0.0] * 7, "sgn": [0.9] * 7, "tau": [TAU_CTRL] * 7,
                                     "mode": wire.TORQUE_MODE, "command": [TAU_CTRL] * 7})
            if k == n // 2:
                w.write(wire.EVENTS, event("half way", t=t))
        w.finish({})
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Path:
    """A folder of three synthetic recordings (one in a sub-folder), ω = 1, 1 and 2."""
    d = tmp_path_factory.mktemp("runs")
    write_synthetic(d / "a.mcap", n=400, omega=1.0)
    write_synthetic(d / "b.mcap", n=400, omega=1.0, controller="pid")
    (d / "more").mkdir()
    write_synthetic(d / "more" / "c.mcap", n=900, omega=2.0)
    (d / "notes.txt").write_text("not a recording")
    return d


# ------------------------------------------------------------------------------ the API

def test_load_gives_arrays_frames_and_the_metrics_of2_prints(runs):
    trial = of2.load(runs / "a.mcap")
    assert isinstance(trial, of2.Trial)
    n = 400
    assert trial.t.shape == (n,) and trial.q.shape == (n, 7) and trial.q_d.shape == (n, 7)
    assert trial.spec["omega"] == 1.0 and trial.trial_id == "syn-a"
    assert recording.METADATA_TRIAL in trial.metadata and recording.METADATA_SUMMARY in trial.metadata
    st = trial.states
    assert len(st) == n and st["seq"].tolist() == list(range(n))
    np.testing.assert_allclose(st["e_e1"], C, atol=1e-12)
    np.testing.assert_allclose(st[[f"e_{j}" for j in robot.JOINTS if j != "e1"]], 0.0, atol=0)
    assert (st["tau_w2"] == TAU_CTRL).all() and (st["tau_total_s0"] == TAU_TOTAL).all()
    m = trial.metrics()
    assert m["error_norm"] == pytest.approx(C * math.sqrt(n), rel=1e-9)  # Eq. (33) on a constant error
    assert m["torque_controller"] == pytest.approx(7 * TAU_CTRL) and m["torque_total"] == pytest.approx(7 * TAU_TOTAL)
    assert m == of2_analysis.trial_metrics(recording.read_trial(runs / "a.mcap"))  # what of2 compare prints
    assert trial.kind == "tracking" and m["error_norm_e1"] == pytest.approx(C * math.sqrt(n)) and m["error_norm_s0"] == 0
    assert trial.tracking_metrics() == analysis.tracking_metrics(recording.read_trial(runs / "a.mcap"))  # of2 trial
    per = trial.metrics_per_joint()
    assert list(per.index) == list(robot.JOINTS)
    assert per.loc["e1", "error_norm"] == pytest.approx(C * math.sqrt(n)) and per.loc["s0", "error_norm"] == 0.0
    assert trial.commands["command_e0"].tolist() == [TAU_CTRL] * n
    ev = trial.events
    assert ev["text"].tolist() == ["start", "half way"] and math.isnan(ev["t"][0]) and ev["t"][1] == 0.2
    assert trial.contacts is None  # a tracking trial publishes none


def test_telemetry_is_decoded_on_demand_and_aligned_by_step(runs):
    trial = of2.load(runs / "a.mcap")
    _ = trial.states
    assert trial._telemetry is None  # reading the states did not decode the telemetry stream
    tel = trial.telemetry
    assert len(tel) == 400 and set(tel["controller"]) == {"of2"}
    np.testing.assert_allclose(tel["e_f_w1"], np.arange(400) * 1e-6)
    np.testing.assert_allclose(tel["e_e1"], trial.states["e_e1"], atol=1e-12)
    for col in ("r_f_s0", "p_s0", "tau_d_hat_s0", "sgn_s0", "tau_s0", "command_s0"):
        assert col in tel.columns


def test_a_time_window_cuts_every_stream_and_the_metrics(runs):
    trial = of2.load(runs / "a.mcap", t_start=0.1, t_end=0.2)
    assert trial.t[0] == pytest.approx(0.1) and trial.t[-1] == pytest.approx(0.2) and len(trial.t) == 101
    assert trial.metrics()["error_norm"] == pytest.approx(C * math.sqrt(101))
    assert trial.commands["seq"].tolist() == list(range(100, 201))
    assert trial.telemetry["seq"].tolist() == list(range(100, 201))
    assert trial.events["text"].tolist() == ["half way"]  # t = 0.2 s; the start event has no simulated time
    assert len(of2.load(runs / "a.mcap", t_start=0.35).t) == 50


def test_a_window_opens_only_the_chunks_that_hold_it(tmp_path):
    """A window of a long recording decodes its own steps, not the file: the same arrays as a full
    read cut to the window, from a small part of the file's message records."""
    from mcap.records import Message

    path = write_synthetic(tmp_path / "long.mcap", n=4000)
    full = recording.read_trial(path)
    window = recording.log_time_window(path, 1.0, 1.5)
    assert window == (T0 + 10**9 - 1, T0 + 15 * 10**8 + 1)
    seen = sum(isinstance(r, Message) for r in recording.records(path, window))
    everything = sum(isinstance(r, Message) for r in recording.records(path))
    assert everything == 4 * 4000 + 2
    # the window's 501 steps × 4 streams, plus at most the first chunk and the two that straddle its
    # edges (the writer's 64 kB chunks hold ~210 messages here): a fifth of the file, not all of it
    assert 4 * 501 <= seen <= 4 * 501 + 3 * 260, seen
    trial = of2.load(path, t_start=1.0, t_end=1.5)
    keep = (full.t >= 1.0) & (full.t <= 1.5)
    np.testing.assert_array_equal(trial.t, full.t[keep])
    np.testing.assert_array_equal(trial.q, full.q[keep])
    np.testing.assert_array_equal(trial.q_d, full.q_d[keep])
    assert trial.telemetry["seq"].tolist() == full.seq[keep].tolist()
    assert recording.log_time_window(path, None, None) is None


def test_a_folder_is_one_table_over_its_trials(runs):
    trials = of2.load(runs)
    assert isinstance(trials, of2.Trials) and len(trials) == 3
    assert [t.path.name for t in trials] == ["a.mcap", "b.mcap", "c.mcap"]  # sorted, sub-folders included
    table = trials.table()
    assert table["omega"].tolist() == [1.0, 1.0, 2.0] and table["controller"].tolist() == ["of2", "pid", "of2"]
    np.testing.assert_allclose(table["error_norm"], [C * math.sqrt(400), C * math.sqrt(400), C * math.sqrt(900)])
    assert table.groupby("omega")["samples"].sum().to_dict() == {1.0: 800, 2.0: 900}
    assert table["gains_k2"].tolist() == [30.0] * 3 and table["q0_e0"].tolist() == [robot.PAPER_Q0[2]] * 3
    steps = trials.steps(telemetry=False)
    assert len(steps) == 400 + 400 + 900 and steps.groupby("file").size().tolist() == [400, 400, 900]
    assert of2.load([runs / "a.mcap", runs / "more"]).table()["file"].str.endswith(("a.mcap", "c.mcap")).all()


def test_bad_paths_and_windows_are_clear_errors(runs, tmp_path):
    with pytest.raises(RecordingError, match="no such file"):
        of2.load(tmp_path / "missing.mcap")
    (tmp_path / "empty").mkdir()
    with pytest.raises(RecordingError, match="no .mcap recordings"):
        of2.load(tmp_path / "empty")
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file")
    with pytest.raises(RecordingError, match="bad.mcap"):
        of2.load(bad).metrics()
    with pytest.raises(ValueError, match="before t_start"):
        of2.load(runs / "a.mcap", t_start=0.3, t_end=0.1)
    with pytest.raises(ValueError, match="finite"):
        of2.load(runs / "a.mcap", t_start=float("nan"))
    with pytest.raises(RecordingError, match="no joint states between t = 5 s and end"):
        _ = of2.load(runs / "a.mcap", t_start=5.0).t


def test_the_api_stays_on_the_contract_floor():
    """``import of2`` costs no pandas; ``of2.load`` imports neither a service nor the tools."""
    code = ("import sys, of2; assert 'pandas' not in sys.modules; of2.load; "
            "print(sorted({m.split('.')[0] for m in sys.modules if m.split('.')[0] in ('of2tools', 'services')}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=Path(__file__).resolve().parents[1])
    assert out.stdout.strip() == "[]"


# ------------------------------------------------------------------------------ export and plot

def test_export_parquet_and_csv_read_back_with_pyarrow(runs, tmp_path):
    res = runner.invoke(app, ["export", str(runs), "--out", str(tmp_path / "pq"), "--json"])
    assert res.exit_code == 0, res.output
    tables = json.loads(res.stdout)["tables"]
    assert [Path(t["path"]).name for t in tables] == ["a.parquet", "b.parquet", "c.parquet"]
    t = pq.read_table(tmp_path / "pq" / "c.parquet")
    assert t.num_rows == 900
    assert set(t.column("omega").to_pylist()) == {2.0} and set(t.column("controller").to_pylist()) == {"of2"}
    np.testing.assert_allclose(t.column("e_e1").to_numpy(), C, atol=1e-12)
    np.testing.assert_allclose(t.column("q_e1").to_numpy(), of2.load(runs / "more" / "c.mcap").q[:, 3])
    np.testing.assert_allclose(t.column("e_f_s0").to_numpy(), np.arange(900) * 1e-6)  # telemetry joined by step
    assert json.loads(t.schema.metadata[b"of2.trial"])["trial_id"] == "syn-c"
    res = runner.invoke(app, ["export", str(runs / "a.mcap"), "--format", "csv", "--out", str(tmp_path / "csv"),
                              "--no-telemetry", "--t-end", "0.0995"])
    assert res.exit_code == 0, res.output
    c = pacsv.read_csv(tmp_path / "csv" / "a.csv")
    assert c.num_rows == 100 and "e_f_s0" not in c.column_names
    assert c.column("seq").to_pylist() == list(range(100)) and set(c.column("trial_id").to_pylist()) == {"syn-a"}
    # nothing is overwritten unless asked
    res = runner.invoke(app, ["export", str(runs / "a.mcap"), "--format", "csv", "--out", str(tmp_path / "csv")])
    assert res.exit_code == 1 and "--force" in res.output
    res = runner.invoke(app, ["export", str(runs / "a.mcap"), "--format", "xlsx"])
    assert res.exit_code == 2


def _png_content(path: Path) -> tuple[tuple[int, int], float, float]:
    """(height, width), fraction of pixels that are not white, fraction that are coloured (lines)."""
    import matplotlib.image as mpimg

    img = mpimg.imread(path)[..., :3]
    not_white = np.any(img < 0.95, axis=2)
    coloured = (img.max(axis=2) - img.min(axis=2)) > 0.3  # blue / orange lines, not black text
    return img.shape[:2], float(not_white.mean()), float(coloured.mean())


def test_plot_writes_a_png_per_joint_for_several_recordings(runs, tmp_path):
    out = tmp_path / "fig.png"
    res = runner.invoke(app, ["plot", str(runs / "a.mcap"), str(runs / "b.mcap"), "--joints", "s1,e1,w1",
                              "--out", str(out)])
    assert res.exit_code == 0, res.output
    (h, w), ink, colour = _png_content(out)
    # 3 joints × (tracking, torque) rows of 2.33 in, 2 columns of 5.5 in, at 110 dpi (matplotlib truncates)
    assert (h, w) == (int(2.33 * 6 * 110), int(2 * 5.5 * 110))
    assert ink > 0.02 and colour > 0.002, (ink, colour)
    assert out.stat().st_size > 20_000
    one = tmp_path / "one.png"
    assert runner.invoke(app, ["plot", str(runs / "a.mcap"), "-j", "e1", "--kind", "tracking", "-o", str(one)]).exit_code == 0
    (h1, w1), _, _ = _png_content(one)
    assert (h1, w1) == (3 * 110, int(5.5 * 110))  # one row: the 3 in minimum height
    res = runner.invoke(app, ["plot", str(runs / "a.mcap"), "--joints", "e1,elbow"])
    assert res.exit_code == 2 and "elbow" in res.output


# ------------------------------------------------------------------------------ CLI conventions

def test_version_and_completion():
    res = runner.invoke(app, ["--version"])
    assert res.exit_code == 0 and res.stdout.strip() == f"of2 {of2.__version__}"
    res = runner.invoke(app, ["--help"])
    assert "--install-completion" in res.output and "--show-completion" in res.output


def test_folders_are_accepted_where_files_are(runs, tmp_path):
    res = runner.invoke(app, ["compare", str(runs), "--json"])
    assert res.exit_code == 0, res.output
    assert len(json.loads(res.stdout)["files"]) == 3
    res = runner.invoke(app, ["gains", "check", str(runs / "more"), "--json"])
    assert res.exit_code == 0, res.output
    assert len(json.loads(res.stdout)["checks"]) == 1
    (tmp_path / "nothing").mkdir()
    res = runner.invoke(app, ["compare", str(tmp_path / "nothing")])
    assert res.exit_code == 2 and "no .mcap recordings" in " ".join(res.output.split())


def _said(res) -> str:
    """A command's output as one line of words, without the error box's frame."""
    return " ".join(re.sub("[│╭╮╰╯─]", " ", res.output).split())


def test_single_file_commands_say_what_to_do_with_a_folder(runs, tmp_path):
    for cmd in (["replay", str(runs)], ["rerun", str(runs)], ["recover", str(runs), str(tmp_path / "x.mcap")],
                ["trial", "pick-place", "--demo", str(runs)]):
        res = runner.invoke(app, cmd)
        said = _said(res)
        assert res.exit_code == 2, (cmd, res.output)
        assert f"{runs} is a folder of 3 recordings" in said and "takes one file, e.g." in said, (cmd, said)
        assert str(runs / "a.mcap") in said and "of2 compare" in said and "take folders" in said, (cmd, said)
    (tmp_path / "empty").mkdir()
    res = runner.invoke(app, ["replay", str(tmp_path / "empty")])
    assert res.exit_code == 2 and "is a folder with no .mcap recordings in it" in _said(res)
    # a folder holding one recording stands for it
    res = runner.invoke(app, ["recover", str(runs / "more"), str(tmp_path / "c.mcap")])
    assert res.exit_code == 0, res.output
    assert "holding one recording: using" in _said(res)
    assert of2.load(tmp_path / "c.mcap").metrics() == of2.load(runs / "more" / "c.mcap").metrics()
    res = runner.invoke(app, ["trial", "pick-place", "--demo", str(runs / "more")])
    assert res.exit_code == 2 and "c.mcap: not a teaching demonstration" in _said(res)


def test_the_trial_table_fits_80_columns_without_cutting_names():
    from types import SimpleNamespace

    results = [SimpleNamespace(spec=TrialSpec(controller="pid", actuator="rigid"), wall_s=0.1,
                               metrics={"error_norm": 12345.678, "torque_controller": 123.45, "torque_total": 1234.5}),
               SimpleNamespace(spec=TrialSpec(), wall_s=20.0,
                               metrics={"error_norm": 1.5, "torque_controller": 3.21, "torque_total": 45.6})]
    con = Console(width=80, record=True, file=open("/dev/null", "w"))
    con.print(metrics_table(results))
    text = con.export_text()
    assert max(len(line.rstrip()) for line in text.splitlines()) <= 80
    assert "…" not in text
    for word in ("controller", "actuator", "pid r=0.3", "rigid", "12345.68", "1234.50", "200.0×"):
        assert word in text, (word, text)


def test_zenoh_errors_do_not_show_the_librarys_source_paths(tmp_path):
    import zenoh

    bad = tmp_path / "zenoh.conf"
    bad.write_text("{}")
    with pytest.raises(zenoh.ZError) as info:
        zenoh.Config.from_file(str(bad))
    assert ".rs:" in str(info.value)  # the library's own text names its Rust source
    assert ".rs:" not in zenoh_message(info.value) and "Unsupported file type" in zenoh_message(info.value)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    res = runner.invoke(app, ["trial", "tracking", "--connect", f"tcp/127.0.0.1:{port}", "--duration", "0.1"])
    assert res.exit_code == 1
    flat = " ".join(res.output.split())
    assert "could not open a Zenoh session" in flat and "Is a Zenoh router" in flat
    assert ".rs:" not in flat and ".cargo" not in flat


# ------------------------------------------------------------------------------ a real trial

@pytest.fixture(scope="module")
def real_trial(tmp_path_factory):
    """A 0.5 s OF² tracking trial through the three services (separate processes, Zenoh on loopback)."""
    out = tmp_path_factory.mktemp("real")
    with service_stack(out, "api") as (_local, bus, _events, _out):
        res = run_trial(TrialSpec(controller="of2", duration=0.5), bus, out_dir=out, service_check=lambda: None)
    assert res.problems == [], res.problems
    return res


@pytest.mark.integration
def test_the_api_on_a_real_recording(real_trial, tmp_path):
    trial = of2.load(real_trial.path)
    n = len(trial.t)
    assert 490 <= n <= 510  # 0.5 s at 1 kHz
    assert trial.spec == json.loads(json.dumps(real_trial.spec.to_dict())) and trial.trial_id == real_trial.trial_id
    m = trial.metrics()
    for k in ("error_norm", "torque_controller", "torque_total"):
        assert m[k] == real_trial.metrics[k]  # the numbers `of2 trial` printed
    st = trial.states.dropna(subset=[f"q_d_{j}" for j in robot.JOINTS])
    e = st[[f"e_{j}" for j in robot.JOINTS]].to_numpy()
    assert m["error_norm"] == pytest.approx(np.sqrt((e ** 2).sum(axis=0)).sum(), rel=1e-12)
    assert m["error_norm"] > 0
    # the controller's telemetry, decoded on demand, lines up with the states step by step
    tel = trial.telemetry.merge(st[["seq"] + [f"e_{j}" for j in robot.JOINTS]], on="seq", suffixes=("", "_state"))
    assert len(tel) >= n - 5
    for j in robot.JOINTS:
        np.testing.assert_allclose(tel[f"e_{j}"], tel[f"e_{j}_state"], atol=1e-12)
    sent = trial.commands.merge(trial.telemetry, on="seq", suffixes=("", "_tel"))
    np.testing.assert_array_equal(sent[[f"command_{j}" for j in robot.JOINTS]].to_numpy(),
                                  sent[[f"command_{j}_tel" for j in robot.JOINTS]].to_numpy())
    assert (np.abs(tel[[f"tau_{j}" for j in robot.JOINTS]].to_numpy()) <= robot.EFFORT_LIMIT + 1e-9).all()
    # export and figure from the same file
    res = runner.invoke(app, ["export", str(real_trial.path), "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    t = pq.read_table(tmp_path / (real_trial.path.stem + ".parquet"))
    assert t.num_rows == n and set(t.column("controller").to_pylist()) == {"of2"}
    np.testing.assert_array_equal(t.column("tau_e1").to_numpy(), trial.tau[:, 3])
    fig = tmp_path / "real.png"
    res = runner.invoke(app, ["plot", str(real_trial.path), "--out", str(fig)])
    assert res.exit_code == 0, res.output
    (h, w), ink, colour = _png_content(fig)
    assert (h, w) == (int(2.33 * 6 * 110), int(5.5 * 110)) and ink > 0.02 and colour > 0.002


def test_compare_tables_fit_80_columns_even_with_ten_metrics(monkeypatch):
    """The widest table `of2 compare` prints (pick and place: ten metrics, mean ± sd) in 80 columns."""
    from of2tools.commands import paper as paper_cmd
    from of2tools.paper.compare import COLUMNS

    con = Console(width=80, record=True, file=open("/dev/null", "w"))
    monkeypatch.setattr(paper_cmd, "console", con)
    metrics = {m: {"mean": 123.456, "sd": 12.345, "n": 10} for m, _h in COLUMNS["pick_place"]}
    group = {"kind": "pick_place", "condition": "pick-place replay of demo 0123abcd, sea, 12.3 s",
             "controller": "PID r=0.3", "label": "PID r=0.3", "samples": 12300, "n": 10, "files": [],
             "recovered": [], "warnings": [], "params": {}, "metrics": metrics}
    paper_cmd._print_compare({"files": [], "skipped": [], "physics_versions": {}, "groups": [group]}, json_out=False)
    text = con.export_text()
    assert max(len(line.rstrip()) for line in text.splitlines()) <= 80
    assert "…" not in text and "PID r=0.3" in text and "controller" in text
    assert text.count("123.46") == len(COLUMNS["pick_place"])  # every mean printed whole


def test_find_recordings_expands_folders_in_order_once(tmp_path):
    for rel in ("b.mcap", "a.mcap", "sub/c.mcap", ".hidden/d.mcap", "sub/.e.mcap", "notes.txt"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_bytes(b"")
    got = recording.find_recordings([tmp_path / "b.mcap", tmp_path, tmp_path / "notes.txt"])
    names = [str(p.relative_to(tmp_path)) for p in got]
    assert names == ["b.mcap", "a.mcap", "sub/c.mcap", "notes.txt"]  # given files first, a folder sorted, once each
    with pytest.raises(RecordingError, match="no such file or folder"):
        recording.find_recordings(tmp_path / "nope")

"""One column naming scheme (docs/python-api.md, "Column names"): a sweep's rows, ``of2 export``
and ``of2.load(...).table()`` name the same things alike, on one real trial recorded by a real
sweep; an old sweep folder (``p.<name>``, ``spec.<field>``, ``error_norm.s0``) still loads, in
the current names; ``of2 sweep`` ends with a summary table of its result."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

import of2
from of2.api import column_name
from of2.robot import JOINTS
from of2tools.cli import app
from of2tools.studies.global_sensitivity import outputs_by_point
from of2tools.studies.sweep import ROWS_DIR, SweepSpec, load_rows, run_sweep

ROOT = Path(__file__).resolve().parents[1]
SCHEME = re.compile(r"^[a-z][a-z0-9_]*$")  # snake_case words; a joint's value ends in _<joint>


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """One PID trial (0.2 s, a wrist spring as the design's parameter) swept with its MCAP kept."""
    out = tmp_path_factory.mktemp("columns")
    spec = SweepSpec.from_dict({"sweep": {"name": "c", "design": "grid", "record": "all"},
                                "base": {"duration": 0.2, "controller": "pid"},
                                "param": [{"name": "sea.spring_stiffness[w2]", "values": [300.0]}]}, text="c")
    run_sweep(spec, out, workers=0)
    (row,) = load_rows(out)
    assert row["status"] == "ok", row["error"]
    return out, row


def test_sweep_rows_export_and_the_api_table_share_one_scheme(swept, tmp_path):
    out, row = swept
    trial = of2.load(row["recording"])
    api_row = of2.load(Path(row["recording"]).parent).table().iloc[0].to_dict()
    res = CliRunner().invoke(app, ["export", row["recording"], "--out", str(tmp_path), "--format", "parquet"])
    assert res.exit_code == 0, res.output
    exported = pq.read_table(tmp_path / (Path(row["recording"]).stem + ".parquet")).column_names
    for name in (*row, *api_row, *exported):
        assert SCHEME.match(name), f"column {name!r} is outside the scheme"
    # the design's parameter, the spec's fields and every metric the API gives: same names, same values
    assert row["sea_spring_stiffness_w2"] == 300.0 and json.loads(row["design"]) == {"sea.spring_stiffness[w2]": 300.0}
    assert row["controller"] == api_row["controller"] == "pid" and row["omega"] == api_row["omega"]
    params = set(trial.params)
    assert params <= set(row) and params <= set(exported)
    metrics = trial.metrics()
    assert set(metrics) <= set(row), sorted(set(metrics) - set(row))
    for name in ("error_norm", "torque_total", "error_norm_w2", "error_rms_e1", "saturation_w1", "cycle_hz_w1"):
        assert row[name] == pytest.approx(api_row[name], rel=1e-12, abs=1e-15), name
    for j in JOINTS:
        assert f"torque_controller_{j}" in row and f"error_norm_{j}" in row


def _old_style(row: dict) -> dict:
    """``row`` as a sweep folder written before the one scheme held it (of2tools/sweep.py at
    ffd5dca: ``p.<param>``, ``spec.<scalar field>``, ``<metric>.<joint>``, ``diag.<total>``)."""
    old = {k: row[k] for k in ("key", "sample", "engine", "seed", "worker", "status", "error", "recording",
                               "error_norm", "torque_controller", "torque_total", "max_abs_error", "samples",
                               "holding_steps", "wall_s", "spec", "sim_overrides", "versions")}
    for name, value in json.loads(row["design"]).items():
        old[f"p.{name}"] = value
    for k, v in json.loads(row["spec"]).items():
        if isinstance(v, (int, float, str, bool)):
            old[f"spec.{k}"] = v
    for j in JOINTS:
        old[f"error_norm.{j}"] = row[f"error_norm_{j}"]
        old[f"rms_error.{j}"] = row[f"error_rms_{j}"]
        old[f"saturation.{j}"] = row[f"saturation_{j}"]
        old[f"limit_cycle_hz.{j}"] = row[f"cycle_hz_{j}"]
        old[f"limit_cycle_share.{j}"] = row[f"cycle_share_varying_{j}"]
    old["diag.wrist_error_energy_share"] = row["wrist_error_energy_share"]
    return old


def test_an_old_sweep_folder_loads_in_the_current_names(swept, tmp_path):
    _out, row = swept
    old = _old_style(row)
    (tmp_path / ROWS_DIR).mkdir()
    pq.write_table(pa.Table.from_pylist([old]), tmp_path / ROWS_DIR / "part-00000-1.parquet")
    (got,) = load_rows(tmp_path)
    assert not any("." in k for k in got), sorted(k for k in got if "." in k)
    for name in ("sea_spring_stiffness_w2", "controller", "duration", "error_norm_s0", "error_rms_e1",
                 "saturation_w1", "cycle_hz_w1", "cycle_share_varying_w2", "wrist_error_energy_share", "design"):
        assert got[name] == row[name], name
    # what reads rows reads it: the sensitivity outputs see the same trial in both names
    assert outputs_by_point([got], 1).keys() == outputs_by_point([row], 1).keys() != set()


def test_column_name_flattens_parameter_names():
    assert column_name("sea.spring_stiffness[wrist]") == "sea_spring_stiffness_wrist"
    assert column_name("effects.coulomb[s0,s1]") == "effects_coulomb_s0_s1"
    assert column_name("interface.state_rate_hz") == "interface_state_rate_hz"
    assert column_name("omega") == "omega"


def test_of2_sweep_ends_with_a_summary_table(tmp_path):
    res = CliRunner().invoke(app, ["sweep", str(ROOT / "examples/sweep-grid-tiny.toml"), "--workers", "0",
                                   "--out", str(tmp_path)], terminal_width=100)
    assert res.exit_code == 0, res.output
    tail = res.output[res.output.index("sweep tiny-grid: Eq. (33)"):]
    rows = load_rows(tmp_path / "tiny-grid")
    for controller in ("pid", "of2"):
        e = [r["error_norm"] for r in rows if r["controller"] == controller]
        line = next(ln for ln in tail.splitlines() if ln.split() and ln.split()[0] == controller)
        assert line.split()[1:3] == ["2", "0"], line  # 2 ok (ω = 1, 2), 0 failed
        assert f"{np.median(e):.3f}" in line and f"{min(e):.3f}–{max(e):.3f}" in line, line
    res = CliRunner().invoke(app, ["sweep", str(ROOT / "examples/sweep-grid-tiny.toml"), "--workers", "0",
                                   "--out", str(tmp_path), "--json"])
    assert res.exit_code == 0, res.output
    got = json.loads(res.stdout)["result"]
    assert [(g["controller"], g["ok"], g["failed"]) for g in got] == [("pid", 2, 0), ("of2", 2, 0)]

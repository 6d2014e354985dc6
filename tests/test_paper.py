"""End to end: ``of2 paper --smoke`` runs every experiment through the real services and
writes a report whose numbers are exactly what ``of2 compare --json`` computes from the
recordings it lists; and the experiment commands on their own."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from services.sim.priors import markdown_table

from of2tools.cli import app
from of2tools.paper import experiments
from of2tools.paper.compare import COLUMNS, fmt

pytestmark = [pytest.mark.integration, pytest.mark.slow]

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    res = CliRunner().invoke(app, ["paper", "--out", str(out), "--smoke", "--spawn", "always",
                                   "--namespace", "of2paper-test", "--json"])
    assert res.exit_code == 0, res.output
    info = json.loads(res.stdout)
    return out, info


def _section(text: str, title: str) -> str:
    start = text.index(title)
    nxt = text.find("\n## ", start + 1)
    return text[start: nxt if nxt > 0 else len(text)]


def test_report_and_figures_exist(smoke):
    out, info = smoke
    report = (out / "report.md").read_text(encoding="utf-8")
    assert Path(info["report"]) == out / "report.md"
    for title in ("## Table I", "## Experiment 3", "## Experiment 4", "## Sensitivity to the robot model",
                  "## Gain condition Eq. (20)", "## Which torque", "## Our readings of the paper", "## Files",
                  "## What the unpublished numbers move", "## Priors", "Wrist-stiffness sweep"):
        assert title in report
    # every Table I cell's per-joint row is there, and the priors table as rendered by the code
    assert markdown_table() in report
    assert report.count("| OF² | ") >= 4 and "Σ without wrists" in report
    for fig in ("fig2_tracking_w1_m0", "fig3_torque_w1_m0", "fig4_tracking_w2_m1", "fig5_torque_w2_m1",
                "fig6_disturbance", "fig7_pick_place_contacts"):
        png = out / "figures" / f"{fig}.png"
        assert png.read_bytes()[:8] == PNG and png.stat().st_size > 10_000
        assert f"figures/{fig}.png" in report
    n = (1 + 8 + 2 * experiments.SMOKE.replays + 2 + len(experiments.sensitivity_specs(1.0))
         + len(experiments.variant_specs(experiments.SMOKE.sensitivity_duration)))
    assert len(info["files"]) == n
    for f in info["files"]:  # every recording is listed in the report
        assert str(Path(f).relative_to(out)) in report


def test_report_numbers_equal_of2_compare_on_its_files(smoke):
    out, info = smoke
    report = (out / "report.md").read_text(encoding="utf-8")
    cmd = re.search(r"^of2 compare (.+) --json$", report, re.M).group(1).split()
    res = CliRunner().invoke(app, ["compare", *[str(out / f) for f in cmd], "--json"])
    assert res.exit_code == 0, res.output
    result = json.loads(res.stdout)
    groups = {(g["condition"], g["controller"]): g for g in result["groups"]}

    table = _section(report, "## Table I")
    for (w, m), paper in experiments.PAPER_TABLE_I.items():
        cond = f"tracking ω={w:g} rad/s, {m:g} kg, sea, {experiments.SMOKE.table_duration:g} s"
        pid, of2 = groups[(cond, "PID r=0.3")], groups[(cond, "OF²")]
        row = next(line for line in table.splitlines() if line.startswith(f"| {w:g} | {m:g} |"))
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[2:4] == [fmt(pid["metrics"]["error_norm"]), fmt(of2["metrics"]["error_norm"])]
        assert cells[4:6] == [str(paper["error_norm"]["pid"]), str(paper["error_norm"]["of2"])]
        assert cells[6:8] == [fmt(pid["metrics"]["torque_controller"]), fmt(of2["metrics"]["torque_controller"])]
        assert cells[8:10] == [fmt(pid["metrics"]["torque_total"]), fmt(of2["metrics"]["torque_total"])]

    pick = _section(report, "## Experiment 3")
    pp = [g for g in result["groups"] if g["kind"] == "pick_place"]
    assert {g["controller"] for g in pp} == {"OF²", "PID r=0.3"}
    for g in pp:
        row = next(line for line in pick.splitlines() if line.startswith(f"| {g['controller']} | {g['n']} |"))
        for metric, _head in COLUMNS["pick_place"]:
            assert fmt(g["metrics"][metric]) in row, (metric, row)

    dist = _section(report, "## Experiment 4")
    for g in (g for g in result["groups"] if g["kind"] == "disturbance"):
        row = next(line for line in dist.splitlines() if line.startswith(f"| {g['controller']} |"))
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[1] == fmt(g["metrics"]["error_at_push"], 4)
        assert cells[2] == fmt(g["metrics"]["peak_deviation"], 4)
        assert cells[3] == fmt(g["metrics"]["time_to_return"], 3)

    sens = _section(report, "## Sensitivity to the robot model")
    for name, (actuator, mode, ratio, _) in experiments.SENSITIVITY_SETTINGS.items():
        block = sens[sens.index(f"### {name}"):]
        block = block[: block.find("\n### ", 4) if "\n### " in block[4:] else len(block)]
        label = "PID raw" if mode == "raw" else f"PID r={ratio:g}"
        for (w, m) in experiments.TABLE_I_CONDITIONS:
            cond = f"tracking ω={w:g} rad/s, {m:g} kg, {actuator}, {experiments.SMOKE.sensitivity_duration:g} s"
            row = next(line for line in block.splitlines() if line.startswith(f"| {w:g} | {m:g} |"))
            cells = [c.strip() for c in row.strip("|").split("|")]
            assert cells[2] == fmt(groups[(cond, label)]["metrics"]["error_norm"])
            assert cells[3] == fmt(groups[(cond, "OF²")]["metrics"]["error_norm"])


def test_gain_table_equals_of2_gains_check_on_its_files(smoke):
    out, _info = smoke
    report = (out / "report.md").read_text(encoding="utf-8")
    files = re.search(r"^of2 gains check (.+) --json$", report, re.M).group(1).split()
    res = CliRunner().invoke(app, ["gains", "check", *[str(out / f) for f in files], "--json"])
    assert res.exit_code == 0, res.output
    checks = json.loads(res.stdout)["checks"]
    gain = _section(report, "## Gain condition Eq. (20)")
    rows = [line for line in gain.splitlines() if line.startswith("| ") and "`" in line]
    assert len(rows) == len(checks) == len(files)
    for row, c in zip(rows, checks):
        cells = [x.strip() for x in row.strip("|").split("|")]
        assert cells[1:8] == [f"{v:.2f}" for v in c["margin"]]


def test_teach_replay_disturbance_and_gains_commands(tmp_path):
    runner = CliRunner()
    demo = tmp_path / "demo.mcap"
    ns = ["--spawn", "always", "--namespace", "of2cmd-test"]
    res = runner.invoke(app, ["teach", "--out", str(demo), "--duration", "0.3", *ns, "--json"])
    # a 0.3 s demonstration cannot finish: the command says so and still keeps the file
    assert res.exit_code == 1 and "did not finish" in res.output
    assert demo.is_file()
    res = runner.invoke(app, ["teach", "--out", str(demo), "--duration", "0.3", *ns])
    assert res.exit_code == 1 and "exists" in res.output
    res = runner.invoke(app, ["trial", "pick-place", "--demo", str(demo), "--controller", "pid", "--repeats", "2",
                              "--tail", "0.1", "--out", str(tmp_path / "pp"), *ns, "--json"])
    assert res.exit_code == 0, res.output
    groups = json.loads(res.stdout)["groups"]
    assert len(groups) == 1 and groups[0]["n"] == 2 and groups[0]["kind"] == "pick_place"
    res = runner.invoke(app, ["trial", "disturbance", "--controller", "pid", "--at", "0.2", "--push-duration", "0.05",
                              "--duration", "0.5", "--move-start", "0", "--move-duration", "0.1", "--force", "20",
                              "--out", str(tmp_path / "d"), *ns, "--json"])
    assert res.exit_code == 0, res.output
    m = json.loads(res.stdout)["groups"][0]["metrics"]
    assert m["push_impulse"]["mean"] == pytest.approx(20 * 0.05, rel=0.05)
    res = runner.invoke(app, ["gains", "check", "--duration", "1", "--json"])
    assert res.exit_code == 0, res.output
    names = [c["name"] for c in json.loads(res.stdout)["checks"]]
    assert len(names) == 5 and names[-1].startswith("disturbance")
    res = runner.invoke(app, ["trial", "pick-place", "--demo", str(tmp_path / "pp"), *ns])
    assert res.exit_code == 2  # a folder is not a demonstration
    res = runner.invoke(app, ["trial", "disturbance", "--body", "torso", *ns])
    assert res.exit_code == 2 and "'torso'" in res.output

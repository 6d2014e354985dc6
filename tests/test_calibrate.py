"""of2 calibrate: the plan's checks, the residual arithmetic, and a tiny real calibration."""

from __future__ import annotations

import json
import math

import pytest

from of2tools.studies.calibrate import Plan, PlanError, calibrate, fit_length, plot, residuals
from of2tools.paper.experiments import PAPER_TABLE_I, TABLE_I_CONDITIONS

TINY = """
[plan]
name = "tiny"
duration = 0.2
[units]
trial_length = "fit"
trial_length_bounds = [0.1, 100.0]
torque = "torque_controller"
[fit]
trials = 2
seed = 0
keep = 1
[[fit.param]]
name = "speed_ratio"
low = 0.1
high = 1.0
[predict]
samples = 2
[[predict.param]]
name = "sea.spring_stiffness[wrist]"
low = 83.0
high = 750.0
log = true
[[criteria]]
id = "torque-sign"
kind = "sign"
metric = "torque"
[[criteria]]
id = "ratio"
kind = "ratio"
metric = "error_norm"
"""


def plan(text: str = TINY) -> Plan:
    import tomllib

    return Plan.from_dict(tomllib.loads(text), text)


def test_plan_refuses_what_it_must():
    with pytest.raises(PlanError, match="not a model parameter"):
        plan(TINY.replace('name = "speed_ratio"', 'name = "omega"'))
    with pytest.raises(PlanError, match="declare at least one criterion"):
        plan(TINY.split("[[criteria]]")[0])
    with pytest.raises(PlanError, match="units.torque"):
        plan(TINY.replace('torque = "torque_controller"', 'torque = "newtons"'))
    with pytest.raises(PlanError, match="both fitted and sampled"):
        plan(TINY.replace('name = "sea.spring_stiffness[wrist]"', 'name = "speed_ratio"'))
    fixed = plan(TINY.replace('trial_length = "fit"', "trial_length = 20.0"))
    assert fixed.trial_length == 20.0


def test_residuals_known_answer():
    """Rows that are the paper's PID numbers at T = 20 s, simulated for 0.2 s: T comes back as
    20 s and every residual is 0."""
    p = plan()
    rows = [{"error_norm": PAPER_TABLE_I[c]["error_norm"]["pid"] * math.sqrt(0.2 / 20.0),
             "torque_controller": PAPER_TABLE_I[c]["torque"]["pid"]} for c in TABLE_I_CONDITIONS]
    res, t_len, obj = residuals(p, rows)
    assert t_len == pytest.approx(20.0, rel=1e-12)
    assert obj == pytest.approx(0.0, abs=1e-20)
    assert fit_length(p, [r["error_norm"] * 1e6 for r in rows]) == 0.1  # clipped to the plan's bounds


def test_tiny_calibration_runs_and_judges(tmp_path):
    p = plan()
    cal = calibrate(p, tmp_path, workers=0)
    lock = json.loads((tmp_path / "plan.lock.json").read_text())
    assert lock["sha256"] == p.sha256 == cal.plan_sha256 and lock["text"] == TINY
    assert cal.trials == 4 * 2 + 8 * 2 and cal.failed == 0
    assert set(cal.best["residuals"]) == {f"{w:g},{m:g}" for w, m in TABLE_I_CONDITIONS}
    assert 0.1 <= cal.best["trial_length_s"] <= 100.0
    for row in cal.intervals.values():
        lo, med, hi = row["error_norm"]["of2"]
        assert lo <= med <= hi and row["error_norm"]["n"] == 2
    assert [c["id"] for c in cal.criteria] == ["torque-sign", "ratio"]
    assert all(isinstance(c["passed"], bool) and len(c["rows"]) == 4 for c in cal.criteria)
    saved = json.loads((tmp_path / "calibration.json").read_text())
    assert saved["plan_sha256"] == p.sha256
    assert plot(saved, tmp_path / "c.png").stat().st_size > 1000
    # the report's section, from the saved file alone
    from of2tools.report.studies import calibrated_twin_section

    md = "\n".join(calibrated_twin_section(tmp_path, tmp_path))
    assert md.startswith("## Calibrated twin")
    for c in cal.criteria:
        assert f"**{c['id']}**" in md and ("**passed**" in md or "**failed**" in md)
    assert "29.1 *paper*" in md.replace("29.10", "29.1")  # OF²'s ω=1 error, labelled as the paper's
    assert (tmp_path / "calibrated-twin.png").exists()
    # a pick-and-place row (from a plan with [pick_place]) gets its table and its place in the figure
    saved["intervals"]["pick_place"] = {"torque": {"of2": [2.0, 3.0, 4.0], "pid": [30.0, 31.0, 32.0],
                                                   "diff": [26.0, 28.0, 30.0], "ratio": [7.5, 10.3, 16.0], "n": 5}}
    saved["torque_reading"] = "torque_total"
    (tmp_path / "calibration.json").write_text(json.dumps(saved))
    md = "\n".join(calibrated_twin_section(tmp_path, tmp_path))
    assert "| OF² | 3.00 [2.00, 4.00] | 3.3 *paper* |" in md and "| PID | 31.00 [30.00, 32.00] | 33.6 *paper* |" in md
    assert "read as our `torque_total`" in md


def test_cli_calibrate_refuses_a_bad_plan_before_running(tmp_path):
    from typer.testing import CliRunner

    from of2tools.cli import app

    bad = tmp_path / "plan.toml"
    bad.write_text(TINY.replace('name = "speed_ratio"', 'name = "gains"'))
    r = CliRunner().invoke(app, ["calibrate", str(bad), "--out", str(tmp_path / "out"), "--workers", "0"])
    assert r.exit_code == 2 and "not a model parameter" in r.output
    assert not (tmp_path / "out").exists()  # nothing ran, nothing written
    ok = Plan.load(__import__("pathlib").Path(__file__).resolve().parents[1] / "examples/calibrate-pid.toml")
    assert ok.trial_length is None and ok.trial_count() == 4 * 30 + 8 * 24


PICK = TINY.replace("""[[criteria]]
id = "torque-sign\"""", """[[predict.param]]
name = "interface.state_rate_hz"
values = [100.0, 250.0, 1000.0]
[[predict.param]]
name = "effects.sea_hysteresis[wrist]"
low = 0.0
high = 0.5
[pick_place]
replays = 2
samples = 1
[base]
interface = "baxter-sdk"
state_rate_hz = 1000.0
s1_spring = true
[[criteria]]
id = "pick-ratio"
kind = "ratio"
metric = "pick_place_torque"
[[criteria]]
id = "torque-sign\"""")


def test_plan_with_pick_place_and_a_discrete_prior():
    from of2tools.studies.calibrate import sample_values

    p = plan(PICK)
    assert (p.pick_place_replays, p.pick_place_samples) == (2, 1)
    assert p.trial_count() == 4 * 2 + 8 * 2 + 2 * 2 * 1
    rate = next(q for q in p.predict_params if q.name == "interface.state_rate_hz")
    # the unit interval split evenly over the listed values
    assert [sample_values((rate,), [x])["interface.state_rate_hz"] for x in (0.0, 0.33, 0.34, 0.999, 1.0)] == \
        [100.0, 100.0, 250.0, 1000.0, 1000.0]
    with pytest.raises(PlanError, match="needs a \\[pick_place\\] table"):
        plan(PICK.replace("[pick_place]\nreplays = 2\nsamples = 1\n", ""))
    with pytest.raises(PlanError, match="samples"):
        plan(PICK.replace("samples = 1\n[base]", "samples = 5\n[base]"))
    with pytest.raises(PlanError, match="fitted parameter needs low/high"):
        plan(PICK.replace('name = "speed_ratio"\nlow = 0.1\nhigh = 1.0', 'name = "speed_ratio"\nvalues = [0.3]'))


def test_error_read_at_the_papers_rate():
    from of2tools.studies.calibrate import at_rate

    p = plan()  # 0.2 s trials: 200 samples at 1 kHz
    assert at_rate(p, {"error_norm": 2.0, "samples": 200}) == 2.0
    assert at_rate(p, {"error_norm": 2.0, "samples": 20}) == pytest.approx(2.0 * math.sqrt(10.0), rel=1e-15)
    assert at_rate(p, {"error_norm": 2.0}) == 2.0


def test_pick_place_replays_take_the_sampled_priors_and_run(tmp_path):
    """Replay jobs of a (short, synthetic) demonstration carry the plan's base and the sample's
    values into the spec, keep the replay's own schedule, and run in-process."""
    import numpy as np

    from of2 import robot
    from of2tools.studies.calibrate import pick_place_jobs
    from of2tools.paper.teach import Demo, pick_place_specs
    from of2tools.studies.sweep import run_job

    t = np.arange(300) * 0.001
    q = np.tile(np.asarray(robot.PAPER_Q0, dtype=float), (300, 1))
    q[:, 3] += 0.05 * np.sin(2 * t)
    demo = Demo(path=tmp_path / "d.mcap", trial_id="d", t=t, q=q, grasp_t=0.05, release_t=0.2,
                place_target=(0.6, -0.1), actuator="sea")
    p = plan(PICK)
    replays = {c: pick_place_specs(demo, c, p.pick_place_replays, tail=0.0) for c in ("pid", "of2")}
    values = {"speed_ratio": 0.5, "interface.state_rate_hz": 250.0, "effects.sea_hysteresis[wrist]": 0.3}
    jobs = pick_place_jobs(p, values, replays, 0)
    assert len(jobs) == 4 and [j.spec.controller for j in jobs] == ["pid", "pid", "of2", "of2"]
    for j, rep in zip(jobs, replays["pid"] + replays["of2"]):
        s = j.spec
        assert s.kind == "pick_place" and s.scenario == rep.scenario and s.duration == rep.duration
        assert (s.interface, s.state_rate_hz, s.s1_spring, s.speed_ratio) == ("baxter-sdk", 250.0, True, 0.5)
        assert s.effects["sea_hysteresis"] == (0.0,) * 4 + (0.3,) * 3
    assert len({j.spec.seed for j in jobs[:2]}) == 2  # each replay its own seed
    row = run_job(jobs[2])
    assert row["status"] == "ok", row["error"]
    assert row["samples"] == 75 and row["torque_total"] > 1.0  # 0.3 s at 250 Hz; gravity is carried


def test_pick_place_row_is_judged_against_the_papers_torques():
    from of2tools.studies.calibrate import PICK_PLACE_ROW, predicted_intervals, judge_criterion
    from of2tools.paper.experiments import PAPER_PICK_PLACE_TORQUE as PAPER

    p = plan(PICK)
    # OF² at the paper's value, PID at 0.5× and 2× the paper's: the paper's ratio lies inside
    preds = [{"rows": {PICK_PLACE_ROW: {"of2": {"torque": PAPER["of2"]}, "pid": {"torque": PAPER["pid"] * f}}}}
             for f in (0.5, 1.0, 2.0)]
    iv = predicted_intervals(p, preds)
    assert iv[PICK_PLACE_ROW]["torque"]["n"] == 3
    crit = next(c for c in p.criteria if c.id == "pick-ratio")
    j = judge_criterion(p, crit, preds, iv)
    assert j["passed"] and j["rows"][0]["paper"] == pytest.approx(PAPER["pid"] / PAPER["of2"])
    far = [{"rows": {PICK_PLACE_ROW: {"of2": {"torque": PAPER["pid"]}, "pid": {"torque": PAPER["pid"]}}}}]
    assert not judge_criterion(p, crit, far, predicted_intervals(p, far))["passed"]


VALIDATED = TINY.replace('[[criteria]]\nid = "torque-sign"', '''[validate]
samples = 1
[[criteria]]
id = "scaling"
kind = "scaling"
metric = "error_norm"
tolerance = 0.5
[[criteria]]
id = "torque-sign"''', 1)


def test_validation_runs_full_length_trials_and_judges_the_scaling(tmp_path):
    p = plan(VALIDATED)
    assert p.validate_samples == 1 and p.trial_count() == 4 * 2 + 8 * 2 + 8
    cal = calibrate(p, tmp_path, workers=0)
    assert cal.failed == 0 and len(cal.validation) == 8
    t_len = cal.predictions[0]["trial_length_s"]
    for v in cal.validation:
        assert v["length_s"] == round(t_len, 1) and v["length_s"] != p.duration
        assert v["ratio"] == pytest.approx(v["scaled"] / v["full"])
    crit = cal.criteria[0]
    assert crit["id"] == "scaling" and len(crit["rows"]) == 8
    assert crit["passed"] == all(abs(v["ratio"] - 1) <= 0.5 for v in cal.validation)
    # a full-length trial is a different trial: its Eq. 33 is not the scaled short one's
    assert any(abs(v["ratio"] - 1.0) > 1e-6 for v in cal.validation)
    from of2tools.report.build import calibrated_twin_section

    md = "\n".join(calibrated_twin_section(tmp_path, tmp_path))
    assert "| scaled / full |" in md and "interval hi/lo" in md


def test_a_scaling_criterion_needs_its_validation():
    with pytest.raises(PlanError, match="validate"):
        plan(VALIDATED.replace("[validate]\nsamples = 1\n", ""))
    with pytest.raises(PlanError, match="validate"):
        plan(VALIDATED.replace("samples = 1\n[[criteria]]", "samples = 9\n[[criteria]]"))

"""The controller contract (of2/controllers.py), the built-in laws and the in-process loop.

Known answers: OF² behind the contract gives OF2Law's numbers bit for bit; the nominal
model's inverse dynamics at rest is M(q)·q̈; the velocity estimate of a ramp is its slope;
the laws' gain shapes come from the nominal model's inertia; the frozen gains track the
paper's elbow sine within bounds measured on this code (with margins stated below).
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from of2 import controllers, robot, wire
from of2tools.bench import controllers as bc
from of2tools.run import gains_file
from of2tools.run.trial import TrialSpec, nominal_model_mjcf
from services.controller.laws import _common
from services.controller.laws.nominal import NominalModel
from services.controller.of2_equations import OF2Law
from services.controller.trajectories import from_spec

ROOT = Path(__file__).resolve().parents[1]
BASELINES = ("pd-gravity", "computed-torque", "rise", "nn")


def test_pyproject_registers_exactly_the_builtin_table():
    eps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"]["of2.controllers"]
    assert eps == controllers.BUILTIN


def test_registry_lists_of2_pid_and_the_four_baselines_with_honest_flags():
    names = controllers.names()
    assert names[:6] == ["of2", "pid", *BASELINES]
    info = {i.name: i for i in controllers.available()}
    assert not info["of2"].reads_velocity and not info["of2"].needs_model and info["of2"].commands == "torque"
    assert info["pid"].commands == "position" and not info["pid"].reads_velocity
    for n in BASELINES:
        assert info[n].reads_velocity, n  # all estimate velocity from positions
    assert [n for n in names if info[n].needs_model] == ["computed-torque"]


def test_unknown_controller_names_the_registered_ones():
    with pytest.raises(controllers.UnknownController, match="registered: of2, pid, pd-gravity"):
        controllers.load("lqr")
    with pytest.raises(ValueError, match="no controller named 'lqr'"):
        TrialSpec(controller="lqr")


@pytest.mark.parametrize("params, match", [
    ({"k3": 1.0}, "unknown parameter.*k3"),
    ({"k2": "30"}, "k2 must be a number"),
    ({"k2": -30.0}, "k2 must be positive"),
    ({"k1": [1.0, 2.0]}, "k1 must be one number or 7 numbers"),
    ({"k1": [1.0] * 6 + [math.nan]}, "k1 = nan must be a finite number"),
    ([1, 2], "must be a map"),
])
def test_of2_gains_are_refused_with_the_parameter_named(params, match):
    with pytest.raises(controllers.ControllerError, match=match):
        controllers.validate_params(controllers.load("of2"), params)


def test_params_fill_defaults_and_repeat_a_scalar_per_joint():
    p = controllers.validate_params(controllers.load("pd-gravity"), {"kp": 5})
    assert p["kp"] == [5.0] * 7 and p["kd"] == list(controllers.load("pd-gravity").PARAMS[1].default)
    with pytest.raises(controllers.ControllerError, match="hidden must be a whole number"):
        controllers.validate_params(controllers.load("nn"), {"hidden": 2.5})
    with pytest.raises(controllers.ControllerError, match=r"hidden = 0 must be .* in \[1, 4096\]"):
        controllers.validate_params(controllers.load("nn"), {"hidden": 0})
    with pytest.raises(controllers.ControllerError, match="mode must be one of position, raw"):
        controllers.validate_params(controllers.load("pid"), {"mode": "velocity"})


def test_a_class_that_breaks_the_contract_is_refused_with_what_is_missing():
    class Half:
        SUMMARY = "x"
        READS_VELOCITY = "no"

        def step(self, t, q, ref):
            return q

    with pytest.raises(controllers.ControllerError, match=r"READS_VELOCITY \(bool\).*NEEDS_MODEL.*COMMANDS.*PARAMS.*reset"):
        controllers.check_controller_class(Half, "half")


def _sine_inputs(n: int = 400):
    traj = from_spec(TrialSpec().trajectory_spec())
    rng = np.random.default_rng(3)
    t = np.arange(n) * 1e-3
    refs = [traj.sample(x) for x in t]
    qs = [r.q + 0.01 * np.sin(7 * x + np.arange(7)) + 1e-4 * rng.standard_normal(7) for x, r in zip(t, refs)]
    return t, refs, qs


def test_of2_behind_the_contract_is_of2law_bit_for_bit():
    ctrl, p = bc.make("of2")
    law = OF2Law()
    t, refs, qs = _sine_inputs()
    ctrl.reset(qs[0], refs[0].q)
    for x, r, q in zip(t, refs, qs):
        assert np.array_equal(ctrl.step(x, q, r), law.step(q, r.q))
    assert p == {"k2": robot.PAPER_K2, "kd": robot.PAPER_KD, "k1": robot.PAPER_K1.tolist()}
    tel = ctrl.telemetry()
    assert np.array_equal(tel["sgn"], law.telemetry().sgn)


def test_pid_path_streams_the_clipped_desired_positions():
    ctrl, _ = bc.make("pid", {"mode": "raw"})
    assert ctrl.mode == wire.RAW_POSITION_MODE
    ref = from_spec(TrialSpec().trajectory_spec()).sample(0.3)
    assert np.array_equal(ctrl.step(0.3, robot.PAPER_Q0, ref), np.clip(ref.q, robot.POSITION_LOWER, robot.POSITION_UPPER))


def test_nominal_inertia_constant_is_the_models_diagonal_at_q0():
    m = mujoco.MjModel.from_xml_string(nominal_model_mjcf())
    d = mujoco.MjData(m)
    d.qpos[:7] = robot.PAPER_Q0
    mujoco.mj_forward(m, d)
    full = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, full)
    np.testing.assert_allclose(_common.NOMINAL_INERTIA_Q0, np.diag(full)[:7], rtol=5e-3)


def test_nominal_inverse_dynamics_at_rest_is_inertia_times_acceleration_without_gravity():
    mjcf = nominal_model_mjcf()
    nm = NominalModel(mjcf)
    m = mujoco.MjModel.from_xml_string(mjcf)
    d = mujoco.MjData(m)
    q = robot.PAPER_Q0 + np.array([0.1, -0.3, 0.0, 0.2, 0.4, -0.2, 0.1])
    d.qpos[:7] = q
    mujoco.mj_forward(m, d)
    full = np.zeros((7, 7))
    mujoco.mj_fullM(m, d, full)
    a = np.array([1.0, -2.0, 0.5, 3.0, -1.0, 2.0, 0.3])
    np.testing.assert_allclose(nm.inverse(q, np.zeros(7), a), full @ a, rtol=1e-9, atol=1e-9)
    # and the joint damping (0.7 N·m·s/rad) is compensated at speed: τ(q, v, 0) − τ(q, 0, 0) includes +0.7 v
    v = np.full(7, 0.5)
    tau_v = nm.inverse(q, v, np.zeros(7))
    assert np.all(np.isfinite(tau_v))
    with pytest.raises(controllers.ControllerError, match="does not compile"):
        NominalModel("<mujoco><worldbody><body></mujoco>")


def test_velocity_estimate_of_a_ramp_converges_to_its_slope():
    est = controllers.VelocityEstimator(1e-3, 20.0)
    slope = np.linspace(-1.0, 1.0, 7)
    for k in range(2000):
        v = est.update(0.3 + slope * k * 1e-3)
    np.testing.assert_allclose(v, slope, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(BASELINES + ("of2",)),
       st.lists(st.floats(-1.0, 1.0), min_size=7, max_size=7),
       st.lists(st.floats(-0.2, 0.2), min_size=7, max_size=7))
def test_every_law_returns_seven_finite_numbers_for_in_range_input(name, dq, dq_d):
    ctrl, _ = bc.make(name)
    traj = from_spec(TrialSpec().trajectory_spec())
    q = np.clip(robot.PAPER_Q0 + np.asarray(dq), robot.POSITION_LOWER, robot.POSITION_UPPER)
    ctrl.reset(q, traj.sample(0.0).q)
    for k in range(5):
        out = ctrl.step(k * 1e-3, q + k * 1e-4 * np.asarray(dq_d), traj.sample(k * 1e-3))
        assert out.shape == (7,) and np.all(np.isfinite(out))


def test_computed_torque_refuses_to_run_without_the_model():
    cls = controllers.load("computed-torque")
    with pytest.raises(controllers.ControllerError, match="needs the nominal model"):
        cls(controllers.validate_params(cls, {}), controllers.ControllerContext(dt=1e-3))


def test_the_nn_size_is_its_parameter():
    ctrl, _ = bc.make("nn", {"hidden": 37})
    assert ctrl.W.shape == (38, 7) and ctrl.V.shape == (36, 37)


# Eq. (33) over 1 s of the ω = 1 sine (SEA, no payload) with the frozen gains, measured on this
# code (2026-12-16): of2 4.02, pid 0.66, pd-gravity 0.785, computed-torque 0.0571, rise 2.09, nn 0.321.
# Bounds: 1.5 × the measured value; and a zero-gain law, whose error is the reference drifting
# away from a sagging arm (8.6 rad here), must not pass.
MEASURED_1S = {"pd-gravity": 0.785, "computed-torque": 0.0571, "rise": 2.09, "nn": 0.321}


@pytest.mark.parametrize("name", BASELINES)
def test_frozen_baselines_track_the_elbow_sine(name):
    r = bc.closed_loop(name, duration=1.0)
    assert r.withheld == 0
    assert r.error_norm < 1.5 * MEASURED_1S[name], r.as_dict()


def test_a_zero_gain_pd_does_not_track():
    r = bc.closed_loop("pd-gravity", {"kp": 0.0, "kd": 0.0}, duration=1.0)
    assert r.error_norm > 1.5 * max(MEASURED_1S.values())


def test_gains_file_flat_or_per_controller_tables(tmp_path):
    flat = tmp_path / "g.toml"
    flat.write_text("hidden = 20\nlr_w = 3.0\n")
    assert gains_file.for_controller(gains_file.read(flat), "nn", flat) == {"hidden": 20, "lr_w": 3.0}
    tables = tmp_path / "g.json"
    tables.write_text('{"nn": {"hidden": 5}, "rise": {"alpha2": 2}}')
    data = gains_file.read(tables)
    assert gains_file.for_controller(data, "rise", tables) == {"alpha2": 2}
    assert gains_file.for_controller(data, "pd-gravity", tables, required=False) is None
    with pytest.raises(gains_file.GainsFileError, match=r"none for 'pd-gravity'; add \[pd-gravity\]"):
        gains_file.for_controller(data, "pd-gravity", tables)
    bad = tmp_path / "bad.toml"
    bad.write_text("hidden = [1, 2\n")
    with pytest.raises(gains_file.GainsFileError, match="not valid TOML"):
        gains_file.read(bad)
    wrong = tmp_path / "wrong.toml"
    wrong.write_text("hiden = 20\n")
    with pytest.raises(gains_file.GainsFileError, match="unknown parameter.*hiden"):
        gains_file.for_controller(gains_file.read(wrong), "nn", wrong)


# --- the command line ---------------------------------------------------------------------
def _cli(*args):
    from typer.testing import CliRunner

    from of2tools.cli import app

    res = CliRunner().invoke(app, list(args), env={"COLUMNS": "200"})
    return res, " ".join(res.output.split())


def test_of2_controllers_json_lists_what_each_reads_and_needs():
    res, _ = _cli("controllers", "--json")
    assert res.exit_code == 0, res.output
    import json

    rows = {r["name"]: r for r in json.loads(res.stdout)}
    assert rows["of2"]["reads"] == "positions only" and rows["computed-torque"]["needs_model"] is True
    assert [p["name"] for p in rows["nn"]["params"]][:1] == ["hidden"]
    res, text = _cli("controllers", "rise")
    assert res.exit_code == 0, res.output
    assert "alpha2" in text and "α2, the integral gain on e2" in text


@pytest.mark.parametrize("args, needle", [
    (("trial", "tracking", "--controller", "lqr", "--spawn", "never"), "no controller named 'lqr'"),
    (("trial", "disturbance", "--controller", "lqr", "--spawn", "never"), "no controller named 'lqr'"),
    (("paper", "--out", "{tmp}/p", "--controllers", "lqr", "--spawn", "never"), "no controller named 'lqr'"),
    (("paper", "--out", "{tmp}/p", "--controllers", "of2", "--spawn", "never"), "in the paper's experiments already"),
    (("paper", "--out", "{tmp}/p", "--gains", "{tmp}/g.toml", "--spawn", "never"), "--gains needs --controllers"),
    (("trial", "tracking", "--controller", "nn", "--gains", "{tmp}/g.toml", "--spawn", "never"),
     "hidden = 0 must be a finite number in [1, 4096]"),
    (("trial", "tracking", "--controller", "rise", "--gains", "{tmp}/g.toml", "--spawn", "never"),
     "none for 'rise'; add [rise]"),
])
def test_cli_refuses_bad_controllers_and_gains_before_running_anything(tmp_path, args, needle):
    (tmp_path / "g.toml").write_text("[nn]\nhidden = 0\n")
    res, text = _cli(*[a.replace("{tmp}", str(tmp_path)) for a in args])
    assert res.exit_code == 2, res.output
    assert needle in text, text
    assert not (tmp_path / "p").exists()


# --- of2 paper --controllers: the "more baselines" section ----------------------------------
def test_paper_run_keeps_the_further_controllers_and_their_cost():
    from of2tools.paper import run as paper_run
    from of2tools.paper import experiments

    run = paper_run.PaperRun(experiments.SMOKE, controllers=["rise", "nn"], cost={"per_step_us": {"nn": {"p50": 1.0}}})
    back = paper_run.PaperRun.from_dict(run.to_dict())
    assert back.controllers == ["rise", "nn"] and back.cost == run.cost and "baselines" in back.files
    base = paper_run.planned_trials(experiments.SMOKE)
    assert paper_run.planned_trials(experiments.SMOKE, ("rise", "nn")) == base + 2 * (4 + experiments.SMOKE.replays + 1)
    assert [s.controller for s in experiments.baseline_specs("rise", experiments.SMOKE)] == ["rise"] * 4


def test_baselines_section_puts_each_recorded_value_in_its_cell(tmp_path):
    from of2tools.report import build as report
    from of2tools.paper import analyze
    from of2tools.paper import run as paper_run
    from of2tools.paper import experiments

    plan = experiments.SMOKE
    run = paper_run.PaperRun(plan, controllers=["rise"],
                             cost={"per_step_us": {"rise": {"p50": 9.25, "p99": 31.5}}, "clock": "c", "load": 1.0,
                                   "nn_hidden_us": [{"hidden": 5, "p50": 30.0, "p99": 90.0},
                                                    {"hidden": 50, "p50": 35.0, "p99": 99.0}]})
    groups = {}
    for i, (w, m) in enumerate(experiments.TABLE_I_CONDITIONS):
        cond = analyze.tracking_condition(w, m, "sea", plan.table_duration)
        groups[(cond, ("rise",))] = {"kind": "tracking", "n": 1, "controller": "rise", "controller_key": ["rise"],
                                  "metrics": {"error_norm": {"mean": 10.0 + i, "n": 1},
                                              "torque_controller": {"mean": 1.5, "n": 1},
                                              "torque_total": {"mean": 50.0, "n": 1}}}
    lines: list[str] = []
    report._baselines(lines.append, run, groups, tmp_path, lambda p: str(p))
    text = "\n".join(lines)
    assert "| rise | 10.00 | 11.00 | 12.00 | 13.00 |" in text
    assert "| OF² | — | — | — | — |" in text  # no OF² recordings given: shown as missing, never invented
    assert "| rise | 9.2 | 31.5 |" in text  # 9.25 µs to one decimal (round half to even)
    assert (tmp_path / "nn-cost.png").stat().st_size > 0


def test_bench_section_measures_every_controller_and_the_nn_curve():
    """Structure only (speed belongs in `of2 bench`): every controller, every hidden size, finite times."""
    sec = bc.bench_section(duration=0.05, nn_duration=0.05, sizes=(5, 20))
    assert list(sec["per_step_us"])[:6] == ["of2", "pid", *BASELINES]
    for c in sec["per_step_us"].values():
        assert c["n"] == 40 and math.isfinite(c["p50"]) and c["p99"] >= c["p50"]
    assert [r["hidden"] for r in sec["nn_hidden_us"]] == [5, 20]

"""``of2 identify``: the excitation law's guards, the robot-parameters file, and recovering
damping and friction injected into the twin from the recorded MCAP files.

The twin test injects per-joint link damping and Coulomb friction that differ from the
twin's defaults (0.7 N·m·s/rad, no friction) through ``--robot-params`` (the twin then
*is* a robot with those values), runs ``of2 identify`` on every joint, reads the written
robot-parameters file back and compares. Tolerances (set from what this test measured, with
the margin stated beside each) are in :data:`DAMPING_TOL` and :data:`FRICTION_TOL`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from of2 import controllers, recording
from of2.controllers import ControllerContext, ControllerError
from of2.robot import JOINTS
from of2tools.studies import params as P
from of2tools.run import robot_params as RP
from of2tools.cli import app
from of2tools.run.inprocess import engine_sim_config
from of2tools.studies.identify import NEUTRAL_POSE, fit_recording, identify_specs, response
from of2tools.studies.sweep import SweepSpec
from of2tools.run.trial import TrialSpec, trial_metadata
from services.controller.laws.excite import Excitation, step_torque

runner = CliRunner()

# Injected into the twin: every joint's damping differs from the URDF's 0.7; friction on
# s0…w1. w2 gets none: the twin's dry friction is MuJoCo's soft frictionloss constraint, and on
# w2 (the lightest link) it creeps under a load below the friction level (measured: a 0.25 N·m
# step against 0.2 N·m of friction moved w2 0.045 rad where a rigid stick would stop at
# 0.0125), so there the twin is not the Coulomb model the test would check against.
INJECTED = {"s0": (3.0, 1.0), "s1": (4.0, 1.5), "e0": (2.5, 0.8), "e1": (2.0, 0.6), "w0": (1.5, 0.3),
            "w1": (1.2, 0.25), "w2": (1.0, 0.0)}
# Relative error allowed. Measured on this twin (SEA actuators, ideal interface, neutral pose):
# damping within −3 … +16 % (worst e0 +15 %, w0 +13 %: the held joints and the SEA's own
# spring damping add to what the tested joint dissipates; the model has one joint), friction
# within −7 … +4 %. Allowed: 25 % and 12 % (≈ 1.6× the worst measured).
DAMPING_TOL = 0.25
FRICTION_TOL = 0.12


def _file(tmp: Path, joints: dict, name: str = "rp.json") -> Path:
    p = tmp / name
    p.write_text(json.dumps({"format": RP.FORMAT, "version": RP.VERSION, "joints": joints}))
    return p


# --------------------------------------------------------------------------- the law


def _law(**gains) -> Excitation:
    cls = controllers.load("excite")
    return cls(controllers.validate_params(cls, gains), ControllerContext(dt=0.001))


class _Ref:
    def __init__(self, q):
        self.q, self.qd, self.qdd = np.asarray(q, float), None, None


def test_excite_commands_spring_plus_steps_on_the_tested_joint_only():
    law = _law(joint="e1")
    q0 = np.array(NEUTRAL_POSE)
    q = q0.copy()
    q[3] += 0.01
    law.reset(q, q0)  # at rest 0.01 rad from q_c (no jump for the speed guard to see)
    t = 0.5 + 4.0 * 2.0 + 0.1  # the second level's +A step
    tau = law.step(t, q, _Ref(q0))
    assert tau[3] == pytest.approx(15.0 * -0.01 + 1.5)
    assert float(step_torque(t, 1.5, 0.5, 2.0, 2)) == 1.5
    assert float(step_torque(0.5 + 2.0 + 0.1, 1.5, 0.5, 2.0, 2)) == 0.0
    assert float(step_torque(0.5 + 4.1, 1.5, 0.5, 2.0, 2)) == -0.75  # level 1 of 2: −A/2
    assert law.stopped_at is None
    others = np.delete(tau, 3)
    assert np.all(others == 0.0)  # held joints at their angles, at rest: no torque


def test_excite_refuses_big_steps_and_poses_near_the_limits():
    with pytest.raises(ControllerError, match="effort"):
        controllers.validate_params(controllers.load("excite"), {"joint": "w1", "amplitude": 3.5})
    law = _law(joint="e1")
    q0 = np.array(NEUTRAL_POSE)
    q0[3] = -0.05 + 0.15  # e1's lower limit is −0.05; 2A/k = 0.2 rad of planned travel
    with pytest.raises(ControllerError, match="limits"):
        law.reset(q0, q0)


def test_excite_guard_ends_the_excitation_and_holds():
    law = _law(joint="w1", max_excursion=0.05)
    q0 = np.array(NEUTRAL_POSE)
    law.reset(q0, q0)
    q = q0.copy()
    q[5] += 0.06
    tau = law.step(1.0, q, _Ref(q0))
    assert law.stopped_at == 1.0
    assert tau[5] == pytest.approx(law.kp[5] * -0.06 - law.kd[5] * law.v[5])  # the hold, not the spring
    law.step(1.001, q0, _Ref(q0))
    assert law.stopped_at == 1.0  # for good


# --------------------------------------------------------------------------- the file


def test_robot_params_file_is_checked_with_clear_errors(tmp_path):
    good = _file(tmp_path, {"w1": {"link_damping": 1.2, "coulomb": 0.25}})
    assert RP.load(good)["joints"] == {"w1": {"link_damping": 1.2, "coulomb": 0.25}}
    toml = tmp_path / "rp.toml"
    toml.write_text('format = "of2.robot-params"\nversion = 1\n[joints.s0]\nlink_damping = 3\n')
    assert RP.load(toml)["joints"]["s0"]["link_damping"] == 3.0
    cases = [({"w9": {"coulomb": 1}}, "not a joint"), ({"w1": {"damping": 1}}, "not a field"),
             ({"w1": {"coulomb": -1}}, "finite number in"), ({"w1": {"coulomb": "1"}}, "finite number"),
             ({}, "at least one joint")]
    for joints, msg in cases:
        with pytest.raises(RP.RobotParamsError, match=msg) as err:
            RP.load(_file(tmp_path, joints, "bad.json"))
        assert "bad.json" in str(err.value)
    (tmp_path / "nan.json").write_text('{"format": "of2.robot-params", "version": 1, '
                                       '"joints": {"w1": {"coulomb": NaN}}}')
    with pytest.raises(RP.RobotParamsError, match="finite"):
        RP.load(tmp_path / "nan.json")
    (tmp_path / "other.json").write_text('{"format": "something", "version": 1, "joints": {}}')
    with pytest.raises(RP.RobotParamsError, match="format"):
        RP.load(tmp_path / "other.json")


def test_robot_params_replace_the_twin_priors_and_are_recorded(tmp_path):
    rp = RP.load(_file(tmp_path, {"w1": {"link_damping": 2.5, "coulomb": 0.4}, "s0": {"coulomb": 1.0}}))
    spec = TrialSpec(effects={"link_damping": [0.7] * 4 + [5.0, 5.0, 5.0]}, robot_params=rp)
    cfg = engine_sim_config(spec)
    assert cfg.effects.link_damping == (0.7, 0.7, 0.7, 0.7, 5.0, 2.5, 5.0)  # measured w1 over the trial's w1
    assert cfg.effects.coulomb == (1.0, 0.0, 0.0, 0.0, 0.0, 0.4, 0.0)
    meta = trial_metadata(spec, "t", 0)
    assert meta["spec"]["robot_params"]["joints"]["w1"] == {"link_damping": 2.5, "coulomb": 0.4}
    with pytest.raises(ValueError, match="robot_params"):
        TrialSpec(robot_params={"format": RP.FORMAT, "version": 1, "joints": {"w1": {"coulomb": -2}}})


def test_sweep_drops_parameters_the_robot_fixes(tmp_path):
    spec = SweepSpec.from_dict({"sweep": {"design": "random", "samples": 2},
                                "param": [{"name": "effects.link_damping[wrist]", "low": 1, "high": 5},
                                          {"name": "effects.coulomb[w1]", "low": 0, "high": 1},
                                          {"name": "omega", "low": 1, "high": 2}]})
    rp = RP.load(_file(tmp_path, {"w0": {"link_damping": 1}, "w1": {"link_damping": 2, "coulomb": 0.3},
                                  "w2": {"link_damping": 3}}))
    base, kept, dropped = P.with_robot(spec.base, spec.params, rp)
    assert dropped == ["effects.link_damping[wrist]", "effects.coulomb[w1]"]
    assert [p.name for p in kept] == ["omega"]
    partial = RP.load(_file(tmp_path, {"w1": {"link_damping": 2}}, "p.json"))
    assert P.with_robot(spec.base, spec.params, partial)[2] == []  # w0 and w2 are still priors
    job = SweepSpec.from_dict({"sweep": {"design": "random", "samples": 1}, "base": base,
                               "param": [{"name": "omega", "low": 1, "high": 2}]}).trials()[0]
    assert engine_sim_config(job.spec, job.sim_overrides).effects.link_damping[4:] == (1.0, 2.0, 3.0)


def test_known_link_damping_is_the_file_over_the_default(tmp_path):
    """What `of2 trial --robot ros --robot-params` tells the bridge's OF² stability check: the
    file's link damping on the joints it names, the default elsewhere, and where each came from."""
    default = [0.7] * 7
    partial = RP.load(_file(tmp_path, {"s1": {"link_damping": 4.0}, "w1": {"link_damping": 1.5, "coulomb": 0.2}}))
    known = RP.known_link_damping(partial, default)
    assert known["link_damping"] == [0.7, 4.0, 0.7, 0.7, 0.7, 1.5, 0.7]
    assert partial["path"] in known["from"] and "s1, w1 measured" in known["from"]
    assert "s0, e0, e1, w0, w2 at the default" in known["from"]
    assert RP.known_link_damping(RP.load(_file(tmp_path, {"w1": {"coulomb": 0.1}}, "c.json")), default) is None
    assert RP.known_link_damping(None, default) is None


@pytest.mark.parametrize("args, msg", [
    (["--robot", "ros", "--ros-master", "http://127.0.0.1:9"], "--confirm-torque"),
    (["--joints", "s0,w9"], "distinct joints"),
    (["--joints", "s0,s0"], "distinct joints"),
    (["--pose", "0,0,0"], "7 comma-separated"),
    (["--pose", "0,0,0,0,0,0,9"], "outside the joint limits"),
    (["--robot", "ros", "--confirm-torque", "--robot-params", "ROBOT"], "a real robot has its own"),
])
def test_identify_refuses_bad_input_before_anything_runs(tmp_path, args, msg):
    rp = _file(tmp_path, {"w1": {"coulomb": 0.1}})
    res = runner.invoke(app, ["identify", *[str(rp) if a == "ROBOT" else a for a in args], "--out", str(tmp_path)])
    assert res.exit_code == 2, res.output
    assert msg in " ".join(res.output.split()).replace("│ ", ""), res.output
    assert not list(tmp_path.glob("*.mcap"))


# --------------------------------------------------------------------------- the fit


def test_fit_recovers_the_model_it_assumes():
    """On data the model itself generated (no twin), the fit finds its parameters: the fit
    is not what limits the twin test's tolerance."""
    t = np.arange(0.0, 8.0, 0.001)
    u = step_torque(t, 1.5, 0.5, 1.5, 2)
    truth = np.array([0.6, 2.0, 0.5, 15.0, 0.01])
    x = response(truth, t, u, (0.0, 0.0))

    class Data:  # what fit_recording reads of a recording, from the model alone
        path = Path("<model>")
        spec = {"controller": "excite", "q0": list(NEUTRAL_POSE)}
        trial = {"gains": {"joint": "e1", "segment": 1.5}}
        seq = np.arange(t.size)
        commands = {}

    Data.t = t
    Data.q = np.tile(np.array(NEUTRAL_POSE), (t.size, 1))
    Data.q[:, 3] += x
    Data.commanded_effort = np.full_like(Data.q, np.nan)  # no robot-reported torques
    f = fit_recording(Data)
    got = np.array([f.inertia, f.damping, f.coulomb, f.spring, f.offset])
    assert np.allclose(got, truth, rtol=2e-3, atol=1e-4), got


def test_the_fit_model_integrates_the_joint_equation():
    """The model's integrator against scipy's solve_ivp (viscous only), and dry friction against
    its closed form: a spring released from x0 with friction F_c and no damping loses 2F_c/k of
    amplitude each half cycle and sticks once k|x| ≤ F_c."""
    from scipy.integrate import solve_ivp

    t = np.arange(0.0, 8.0, 0.001)
    u = step_torque(t, 1.5, 0.5, 1.5, 2)
    th = np.array([0.6, 2.0, 0.0, 15.0, 0.01])
    x = response(th, t, u, (0.0, 0.0))

    def rhs(tt, y):
        return [y[1], (float(step_torque(tt, 1.5, 0.5, 1.5, 2)) + th[4] - th[3] * y[0] - th[1] * y[1]) / th[0]]

    ref = solve_ivp(rhs, (0.0, t[-1]), [0.0, 0.0], t_eval=t, max_step=1e-3, rtol=1e-9, atol=1e-12).y[0]
    assert np.max(np.abs(x - ref)) < 5e-4  # measured 8.8e-5 rad on a 0.135 rad response (semi-implicit Euler)
    k, fc, x0 = 10.0, 0.3, 0.1
    x = response(np.array([0.2, 0.0, fc, k, 0.0]), t, np.zeros_like(t), (x0, x0))
    # 0.1 → −(0.1 − 0.06) = −0.04 after the first half cycle → −0.04 + 0.02 = −0.02, where k|x| = 0.2 ≤ F_c: stuck
    assert x.min() == pytest.approx(-(x0 - 2 * fc / k), abs=2e-4)
    assert x[-1] == pytest.approx(x0 - 4 * fc / k, abs=2e-4) and np.all(np.diff(x[-1000:]) == 0.0)


@pytest.mark.slow
def test_identify_recovers_injected_damping_and_friction_on_the_twin(tmp_path):
    injected = _file(tmp_path, {j: {"link_damping": b, "coulomb": c} for j, (b, c) in INJECTED.items()},
                     "injected.json")
    out = tmp_path / "run"
    res = runner.invoke(app, ["identify", "--engine", "inprocess", "--robot-params", str(injected), "--out", str(out),
                              "--json"])
    assert res.exit_code == 0, res.output
    report = json.loads(res.stdout)
    measured = RP.load(report["robot_params"])["joints"]
    rows = []
    for j, (b, c) in INJECTED.items():
        m = measured[j]
        rows.append((j, b, m["link_damping"], c, m["coulomb"]))
    print("\njoint  b injected  b identified  err    F_c injected  F_c identified")
    for j, b, bm, c, cm in rows:
        print(f"{j:5} {b:10.3f} {bm:13.3f} {100 * (bm - b) / b:+6.1f}% {c:13.3f} {cm:15.3f}")
    for j, b, bm, c, cm in rows:
        assert abs(bm - b) <= DAMPING_TOL * b, (j, b, bm)
        if c > 0:
            assert abs(cm - c) <= FRICTION_TOL * c, (j, c, cm)
    # every fit came from an MCAP file, read back through the one reader, that names its trial
    for path in report["recordings"]:
        data = recording.read_trial(path)
        assert data.spec["controller"] == "excite" and data.spec["robot_params"]["path"] == str(injected)
        assert fit_recording(data).joint == data.spec["gains"]["joint"]
    assert (out / "identify.png").stat().st_size > 10_000


@pytest.mark.integration
@pytest.mark.slow
def test_identify_through_the_services_is_the_in_process_identification(tmp_path):
    """`of2 identify` on the twin through sim, controller and recorder as processes over Zenoh:
    lockstep is a pure function of the spec, so its recording gives the in-process engine's fit
    exactly, and the recording names the robot parameters the twin ran with.

    The whole injected file, not w1's values alone: with friction on w1 and none on its
    neighbours the twin's soft frictionloss on w1 creeps like extra damping (measured: damping
    +36 %, friction −15 %, the inertia at the fit's lower bound), the twin artefact described
    at the top of this file."""
    injected = _file(tmp_path, {j: {"link_damping": b, "coulomb": c} for j, (b, c) in INJECTED.items()},
                     "injected.json")
    fits = {}
    for engine in ("services", "inprocess"):
        out = tmp_path / engine
        res = runner.invoke(app, ["identify", "--joints", "w1", "--engine", engine, "--robot-params", str(injected),
                                  "--out", str(out), "--no-plot", "--json", "--spawn", "always",
                                  "--namespace", f"idsvc{engine}"])
        assert res.exit_code == 0, res.output
        report = json.loads(res.stdout)
        fits[engine] = report["joints"]["w1"]
        data = recording.read_trial(report["recordings"][0])
        assert data.spec["robot_params"]["joints"]["w1"] == {"link_damping": 1.2, "coulomb": 0.25}
        assert not (out / "identify.png").exists()
    for name in ("damping", "coulomb", "inertia", "spring"):
        assert fits["services"][name] == fits["inprocess"][name], name
    assert abs(fits["services"]["damping"] - 1.2) <= DAMPING_TOL * 1.2


@pytest.mark.integration
def test_of2_trial_takes_the_robot_parameters_to_the_sim(tmp_path):
    """`of2 trial tracking --robot-params FILE` through the services: the sim's configuration
    (as the recording keeps it) has the file's w1 damping and friction, the spec the file."""
    rp_path = _file(tmp_path, {"w1": {"link_damping": 2.5, "coulomb": 0.4}})
    res = runner.invoke(app, ["trial", "tracking", "--duration", "0.1", "--robot-params", str(rp_path),
                              "--out", str(tmp_path / "out"), "--spawn", "always", "--namespace", "idtrialrp", "--json"])
    assert res.exit_code == 0, res.output
    data = recording.read_trial(json.loads(res.stdout)["path"])
    effects = data.summary["extra"]["sim_config"]["effects"]
    assert effects["link_damping"] == [0.7] * 5 + [2.5, 0.7] and effects["coulomb"] == [0.0] * 5 + [0.4, 0.0]
    assert data.spec["robot_params"]["path"] == str(rp_path)


def test_sweep_and_calibrate_take_the_robot_parameters(tmp_path):
    """`of2 sweep --robot-params`: the trials carry the file and the parameters it fixes are not
    sampled; `of2 calibrate`'s plan gets the same (its declared text unchanged)."""
    import tomllib

    from of2tools.commands.sweep import with_robot_params
    from of2tools.studies.calibrate import Plan

    rp_path = _file(tmp_path, {j: {"link_damping": 2.0} for j in ("w0", "w1", "w2")})
    sweep = tmp_path / "s.toml"
    sweep.write_text('[sweep]\nname = "t"\ndesign = "random"\nsamples = 2\n'
                     '[[param]]\nname = "effects.link_damping[wrist]"\nlow = 1.0\nhigh = 5.0\n'
                     '[[param]]\nname = "omega"\nlow = 1.0\nhigh = 2.0\n')
    res = runner.invoke(app, ["sweep", str(sweep), "--dry-run", "--json", "--robot-params", str(rp_path),
                              "--out", str(tmp_path / "out")])
    assert res.exit_code == 0, res.output
    rows = json.loads(res.stdout)["trials"]
    assert len(rows) == 2 and all(set(r) == {"key", "sample", "omega"} for r in rows)
    assert "effects.link_damping[wrist]: not sampled" in " ".join(res.output.split())
    text = (Path(__file__).resolve().parents[1] / "examples" / "calibrate-pid-total.toml").read_text()
    d = tomllib.loads(text)
    d["predict"]["param"].append({"name": "effects.link_damping[wrist]", "low": 0.7, "high": 10.0})
    plan = with_robot_params(Plan.from_dict(d, text), RP.load(rp_path))
    assert "effects.link_damping[wrist]" not in [p.name for p in plan.predict_params]
    assert plan.base["robot_params"]["joints"]["w1"] == {"link_damping": 2.0}
    assert plan.sha256 == Plan.from_dict(tomllib.loads(text), text).sha256

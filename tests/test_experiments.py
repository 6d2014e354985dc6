"""Experiment 3 and 4 building blocks: contact and placement metrics on hand-made signals,
the disturbance analysis, the simulated operator, the sim-side scenario on a real MuJoCo
sim, the demonstration → replay conversion and the gain condition Eq. (20)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from of2 import analysis, recording, robot, wire
from of2 import contact_metrics as cm
from of2.recording import TrialData
from of2tools.paper import gains, experiments
from of2tools.paper.teach import Demo, pick_place_specs, smooth
from services.controller.trajectories import Hold, from_spec
from services.sim.operator import Operator, OperatorSpec, Waypoint
from services.sim.scenario import GraspEvent, Push, ScenarioSpec


# --- contact and placement metrics -----------------------------------------------------------
def test_impulse_of_a_constant_force_is_force_times_time():
    t = np.arange(1000) * 0.001
    f = np.full(1000, 12.5)
    assert cm.contact_impulse(t, f) == pytest.approx(12.5 * 1.0)  # 1000 samples held 1 ms each
    assert cm.peak_force(f) == 12.5


def test_impulse_of_a_rectangular_pulse_and_a_triangle():
    t = np.arange(2000) * 0.001
    f = np.where((t >= 0.5) & (t < 0.7), 30.0, 0.0)  # 30 N for 200 samples
    assert cm.contact_impulse(t, f) == pytest.approx(30.0 * 0.2)
    tri = np.maximum(0.0, 10.0 - np.abs(t - 1.0) * 100.0)  # 10 N peak, 0.2 s base
    assert cm.contact_impulse(t, tri) == pytest.approx(0.5 * 10.0 * 0.2, rel=1e-3)
    assert cm.peak_force(tri) == pytest.approx(10.0)


def test_impulse_uses_each_step_length():
    t = np.array([0.0, 0.1, 0.3, 0.6])
    f = np.array([1.0, 2.0, 3.0, 4.0])
    # 1·0.1 + 2·0.2 + 3·0.3 + the last held for the median step (0.2)
    assert cm.contact_impulse(t, f) == pytest.approx(0.1 + 0.4 + 0.9 + 0.8)
    assert cm.contact_impulse(np.array([0.0]), np.array([5.0])) == 0.0


@pytest.mark.parametrize("t, f", [(np.zeros(3), np.zeros(4)), (np.array([0.0, -1.0]), np.zeros(2)),
                                  (np.zeros(2), np.array([0.0, np.nan])), (np.zeros((2, 2)), np.zeros((2, 2)))])
def test_impulse_rejects_bad_input(t, f):
    with pytest.raises(ValueError):
        cm.contact_impulse(t, f)


def test_place_success():
    target, rest = (0.62, -0.10), experiments.OBJECT_REST_Z
    assert cm.place_success((0.63, -0.09, rest), target, rest, grasping=False)
    assert cm.place_error((0.65, -0.14, rest + 0.002), target, rest) == pytest.approx((0.05, 0.002))
    assert not cm.place_success((0.65, -0.14, rest), target, rest, grasping=False)  # 5 cm off
    assert not cm.place_success((0.62, -0.10, rest + 0.05), target, rest, grasping=False)  # held above
    assert not cm.place_success((0.62, -0.10, rest), target, rest, grasping=True)  # never released
    assert not cm.place_success((0.62, -0.10, -0.9), target, rest, grasping=False)  # fell on the floor
    with pytest.raises(ValueError):
        cm.place_success((0.62, -0.10), target, rest, grasping=False)


# --- the disturbance analysis on hand-made signals -------------------------------------------
def _push_recording(tau_s0: float = 0.3) -> tuple[TrialData, float]:
    """s0 held at −π/6, pushed at t = 3 s: deviation 0.2·(1 − e^{−(t−3)/0.05}) during the 0.2 s
    push, then an exponential return with time constant ``tau_s0``."""
    dt, n = 0.001, 8000
    t = np.arange(n) * dt
    qd = np.tile(robot.PAPER_Q0, (n, 1))
    qd[:, 0] = -math.pi / 6
    dev = np.zeros(n)
    during = (t >= 3.0) & (t < 3.2)
    dev[during] = 0.2 * (1 - np.exp(-(t[during] - 3.0) / 0.05))
    peak = 0.2 * (1 - math.exp(-0.2 / 0.05))
    after = t >= 3.2
    dev[after] = peak * np.exp(-(t[after] - 3.2) / tau_s0)
    q = qd.copy()
    q[:, 0] += dev
    tau = np.zeros((n, 7))
    tau[:, 0] = -100.0 * dev
    force = np.zeros((n, 3))
    force[during, 1] = 30.0
    contacts = {"t": t, "external_force": force, "grasping": np.zeros(n, dtype=bool),
                **{k: np.zeros(n) for k in recording.CONTACT_FIELDS}}
    spec = {"kind": "disturbance", "controller": "of2", "duration": 8.0, "actuator": "sea", "omega": 1.0,
            "payload_kg": 0.0}
    data = TrialData(path=Path("synthetic.mcap"), namespace="of2", seq=np.arange(n), t=t, q=q, qdot=np.zeros((n, 7)),
                     effort=tau + 1.0, commanded_effort=tau, gravity=np.ones((n, 7)), q_d=qd,
                     holding=np.zeros(n, dtype=bool), trial={"spec": spec}, contacts=contacts,
                     events=[{"code": "push_start", "t": 3.0}, {"code": "push_end", "t": 3.2}])
    return data, peak


def test_disturbance_metrics_have_the_known_answers():
    rec, peak = _push_recording(tau_s0=0.3)
    m = analysis.disturbance_metrics(rec)
    assert m["push_time"] == 3.0
    assert m["push_force_peak"] == pytest.approx(30.0)
    assert m["push_impulse"] == pytest.approx(30.0 * 0.2)
    assert m["error_at_push"] == pytest.approx(0.0)
    assert m["peak_deviation"] == pytest.approx(peak, rel=1e-3)
    # back within 0.01 rad at 3.2 + 0.3·ln(peak/0.01) s, measured from the push's start
    assert m["time_to_return"] == pytest.approx(0.2 + 0.3 * math.log(peak / 0.01), abs=2e-3)
    assert m["s0_torque_peak_controller"] == pytest.approx(100.0 * peak, rel=1e-3)
    assert m["s0_torque_peak_total"] == pytest.approx(100.0 * peak - 1.0, rel=1e-3)  # |−100·dev + 1|


def test_a_joint_that_never_returns_has_no_return_time():
    rec, _ = _push_recording(tau_s0=100.0)
    assert analysis.disturbance_metrics(rec)["time_to_return"] is None


# --- the simulated operator (pure numpy) on a point mass ---------------------------------------
def test_operator_guides_a_point_mass_through_its_waypoints_within_its_force_limit():
    spec = OperatorSpec(waypoints=(Waypoint((0.2, 0.0, 0.0)), Waypoint((0.2, 0.1, 0.0), "grasp", 0.2),
                                   Waypoint((0.0, 0.1, 0.05), "release", 0.1, speed=0.05)),
                        max_force=20.0, settle=0.2)
    op = Operator(spec)
    mass, dt = 3.0, 0.001
    x, v = np.zeros(3), np.zeros(3)
    actions, t = [], 0.0
    peak = 0.0
    for _ in range(20000):
        out = op.step(t, x, np.diag([1.0, -1.0, -1.0]))  # gripper z pointing down: no torque
        peak = max(peak, float(np.linalg.norm(out.force)))
        assert np.allclose(out.torque, 0.0)
        if out.action:
            actions.append((out.action, x.copy()))
        if op.done:
            break
        v = v + out.force / mass * dt - 2.0 * v * dt  # a little viscous damping, as a real arm has
        x = x + v * dt
        t += dt
    assert op.done
    assert [a for a, _ in actions] == ["grasp", "release"]
    assert np.linalg.norm(actions[0][1] - [0.2, 0.1, 0.0]) <= spec.tolerance
    assert np.linalg.norm(actions[1][1] - [0.0, 0.1, 0.05]) <= spec.tolerance
    assert peak <= spec.max_force + 1e-9
    assert np.linalg.norm(x - [0.0, 0.1, 0.05]) < 0.02


def test_operator_turns_the_gripper_down():
    op = Operator(OperatorSpec(waypoints=(Waypoint((0.0, 0.0, 0.0)),)))
    tilted = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # gripper z along world −y
    out = op.step(0.0, np.zeros(3), tilted)
    # τ ∝ z × (−ẑ) = (−ŷ) × (−ẑ) = +x̂: a positive turn about x takes −ŷ to −ẑ; limited to max_torque
    assert out.torque[0] > 0 and abs(out.torque[1]) < 1e-12 and abs(out.torque[2]) < 1e-12
    assert np.linalg.norm(out.torque) <= op.spec.max_torque + 1e-12


# --- scenario specs ------------------------------------------------------------------------
def test_scenario_spec_round_trip_and_refusals():
    spec = ScenarioSpec(contacts=True, pushes=(Push(3.0, 0.2, magnitude=30.0),),
                        grasps=(GraspEvent(1.0, "grasp"), GraspEvent(2.0, "release")), place_target=(0.6, -0.1))
    assert ScenarioSpec.from_dict(spec.to_dict()) == spec
    teach = experiments.teach_scenario()
    assert ScenarioSpec.from_dict(teach.to_dict()) == teach
    for bad in ({"pushes": [{"t": 1.0}]}, {"pushes": [{"t": 1, "duration": 0.2, "body": "torso"}]},
                {"grasps": [{"t": 1.0, "action": "squeeze"}]}, {"surprise": 1},
                {"operator": teach.operator.to_dict()},  # an operator outside teaching mode
                {"pushes": [{"t": 1, "duration": 0.2, "force": [0, math.nan, 0]}]}):
        with pytest.raises(ValueError):
            ScenarioSpec.from_dict(bad)


# --- the scenario on a real sim (in-process MuJoCo, no bus) ---------------------------------------
@pytest.fixture(scope="module")
def sim():
    from services.sim.physics import BaxterSim, SimConfig

    return BaxterSim(SimConfig(pick_object=True))


def _run(sim, spec: ScenarioSpec, q0, steps: int, mode=wire.TORQUE_MODE, command=None):
    from services.sim.scenario import Scenario

    sim.reset(np.asarray(q0, dtype=float))
    events = []
    sc = Scenario(spec, sim, lambda level, text, code, t, data: events.append((code, t, data)))
    msgs = []
    for k in range(steps):
        msgs.append(sc.contact_message(k, sim.time, "test"))
        sc.before_step()
        sim.step(mode, np.zeros(7) if command is None else command)
        if sc.finished:
            break
    return sc, events, msgs


def test_the_rest_pose_points_the_gripper_down_beside_the_table(sim):
    sim.reset(np.array(experiments.TEACH_REST_POSE))
    pos, quat = sim.body_poses()["right_gripper"]
    assert np.allclose(pos, [0.55, -0.55, 0.10], atol=2e-3)
    from services.sim.scenario import _rotation

    assert _rotation(quat)[:, 2] @ [0.0, 0.0, -1.0] > 0.999


def test_a_push_is_applied_for_its_duration_and_recorded(sim):
    spec = ScenarioSpec(pushes=(Push(0.05, 0.02, magnitude=30.0),))
    sc, events, msgs = _run(sim, spec, robot.PAPER_Q0, 100, wire.POSITION_MODE, np.array(robot.PAPER_Q0))
    f = np.array([m["external_force"] for m in msgs])
    on = np.linalg.norm(f, axis=1) > 0
    t = np.array([m["t"] for m in msgs])
    assert on.sum() == 20 and t[on][0] == pytest.approx(0.051, abs=1.5e-3)  # from the first step after 0.05 s
    assert np.allclose(np.linalg.norm(f[on], axis=1), 30.0)
    assert abs(f[on][0][2]) < 1e-9  # horizontal
    codes = [c for c, _t, _d in events]
    assert codes == ["push_start", "push_end"]
    assert events[0][2]["force_applied"] == pytest.approx(f[on][0].tolist())
    assert sc.summary()["pushes"] == 1


def test_grasp_needs_the_gripper_at_the_object(sim):
    far = ScenarioSpec(grasps=(GraspEvent(0.0, "grasp"),))
    sc, events, _ = _run(sim, far, experiments.TEACH_REST_POSE, 5)
    assert [c for c, _t, _d in events] == ["grasp_missed"] and not sim.grasping
    near_pose = [0.677, -0.32, -0.065, 1.435, 0.138, 0.461, 0.513]  # gripper 3 cm above the cube's centre
    sc, events, msgs = _run(sim, ScenarioSpec(grasps=(GraspEvent(0.0, "grasp"), GraspEvent(0.002, "release"))),
                            near_pose, 5, wire.POSITION_MODE, np.array(near_pose))
    assert [c for c, _t, _d in events] == ["grasp", "release"]
    assert [m["grasping"] for m in msgs[:4]] == [False, True, True, False]
    assert events[0][2]["distance"] < experiments.GRASP_CLEARANCE + 0.03


@pytest.mark.slow
def test_the_operator_demonstrates_a_pick_and_place_in_zero_g(sim):
    sc, events, msgs = _run(sim, experiments.teach_scenario(), experiments.TEACH_REST_POSE, 40000)
    assert sc.finished
    codes = [c for c, _t, _d in events]
    assert codes[:2] == ["grasp", "release"] and "grasp_missed" not in codes
    final = np.array(msgs[-1]["object_position"])
    assert cm.place_success(final, experiments.PLACE_SPOT, experiments.OBJECT_REST_Z, grasping=msgs[-1]["grasping"])
    peak = max(np.linalg.norm(m["external_force"]) for m in msgs)
    assert peak <= experiments.teach_scenario().operator.max_force + 1e-9


# --- demonstration → replays --------------------------------------------------------------------
def _demo(n: int = 3000) -> Demo:
    t = np.arange(n) * 0.001
    q = np.tile(np.array(experiments.TEACH_REST_POSE), (n, 1))
    q[:, 3] += 0.2 * np.sin(t)
    return Demo(Path("demo.mcap"), "demo", t, q, grasp_t=1.0, release_t=2.0, place_target=(0.62, -0.1),
                actuator="sea")


def test_demo_becomes_a_smoothed_downsampled_trajectory_that_starts_and_ends_on_it():
    d = _demo()
    spec = d.trajectory_spec(50.0)
    times = np.array(spec["times"])
    assert times[0] == 0.0 and times[-1] == pytest.approx(d.t[-1])
    assert np.allclose(np.diff(times)[:-1], 0.02)
    traj = from_spec(spec)
    assert np.allclose(traj.q_d(0.0), d.q[0]) and np.allclose(traj.q_d(d.t[-1]), d.q[-1])
    assert np.max(np.abs(traj.q_d(d.t) - d.q)) < 1e-3
    assert np.allclose(smooth(np.ones((10, 7)), 4), 1.0)


def test_replays_are_distinct_reproducible_and_follow_the_demo_schedule():
    d = _demo()
    specs = pick_place_specs(d, "pid", 3)
    assert [s.seed for s in specs] == [experiments.REPLAY_SEED_BASE + i for i in range(3)]
    assert len({s.name() for s in specs}) == 3
    assert pick_place_specs(d, "pid", 3) == specs
    s = specs[0]
    assert s.pick_object and s.kind == "pick_place" and s.encoder_noise_std == experiments.REPLAY_ENCODER_NOISE
    sc = ScenarioSpec.from_dict(s.scenario)
    assert [(g.t, g.action) for g in sc.grasps] == [(1.0, "grasp"), (2.0, "release")]
    assert s.duration == pytest.approx(d.duration + experiments.FULL.replay_tail)
    assert np.allclose(s.q0, d.q[0])


# --- Eq. (20) ------------------------------------------------------------------------------
def test_holding_still_needs_nothing_from_the_controller():
    """At rest the robot's gravity compensation is exact for the nominal model: Y_d = 0, margin = K₁."""
    g = gains.check("hold", Hold(robot.PAPER_Q0), 0.1)
    assert np.allclose(g.yd_inf, 0.0, atol=1e-6) and np.allclose(g.yd_dot_inf, 0.0, atol=1e-3)
    assert np.allclose(g.margin, robot.PAPER_K1, atol=1e-3)


def test_a_payload_leaves_its_weight_in_y_d():
    import mujoco

    from services.sim.model import build_mjcf

    g = gains.check("hold 1 kg", Hold(robot.PAPER_Q0), 0.1, payload_kg=1.0)
    m = mujoco.MjModel.from_xml_string(build_mjcf("rigid", table=False))
    d = mujoco.MjData(m)
    d.qpos[[m.joint(f"right_{j}").qposadr[0] for j in robot.JOINTS]] = robot.PAPER_Q0
    mujoco.mj_forward(m, d)
    jac = np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jac, None, m.site("payload").id)
    expect = np.abs(jac[:, [m.joint(f"right_{j}").dofadr[0] for j in robot.JOINTS]].T @ [0.0, 0.0, 9.81])
    assert np.allclose(g.yd_inf, expect, atol=1e-6)


def test_the_elbow_sine_violates_eq_20_at_the_elbow():
    traj = {"kind": "elbow_sine", "q0": list(robot.PAPER_Q0), "amplitude": math.pi / 6, "omega": 2.0, "joint": 3}
    g = gains.check("w2", traj, 2 * math.pi / 2.0)
    # the 0.7 N·m·s/rad joint damping alone needs 0.7·(π/6)·2 ≈ 0.73 N·m at e1 > K₁ = 0.5
    assert g.yd_inf[3] > 0.7 * math.pi / 6 * 2.0 * 0.99
    assert not g.holds[3]
    assert g.as_dict()["all_hold"] is False

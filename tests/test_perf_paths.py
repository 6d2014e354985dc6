"""The fast paths (docs/performance.md) give the answers of the paths they replace.

* The sim's gravity compensation is the firmware's own GravityModel, compiled: it is MuJoCo's bias force of the
  rigid arm to ~1e-13 N·m (not bit for bit: a different summation order).
* Evenly spaced MuJoCo addresses become slices (views) on the step path.
* A trajectory sampled at a Python float skips the array checks: bit-identical output.
* The per-joint arithmetic of firmware, SEA loop, encoder, state checks and the OF² law is
  compiled with numba (of2/jit.py): the compiled code computes what the same functions
  compute interpreted (NUMBA_DISABLE_JIT=1), bit for bit; the law's step equals its matrix
  form to rounding; any array the public methods accepted before is still accepted.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from of2.jit import F64, kernel
from of2.robot import EFFORT_LIMIT, PAPER_Q0, POSITION_LOWER, POSITION_UPPER
from of2.wire import POSITION_MODE, RAW_POSITION_MODE, TORQUE_MODE
from services.controller.of2_equations import OF2Law
from services.controller.trajectories import ElbowSine, Hold, StepTo, as_times, shaped_sample
from services.sim.firmware import TUNED_PID_GAINS_SEA, Firmware, FirmwareOptions, GravityModel
from services.sim.model import build_mjcf
from services.sim.physics import BaxterSim, SimConfig, as_index


def _random_poses(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(POSITION_LOWER, POSITION_UPPER, (n, 7))


def test_gravity_model_is_the_bias_force_of_the_rigid_model():
    """The firmware's nominal g(q) (URDF arm, no payload) against MuJoCo's qfrc_bias at zero
    velocity of our rigid MJCF without table or payload, over 200 random poses."""
    m = mujoco.MjModel.from_xml_string(build_mjcf("rigid", payload_kg=0.0, table=False))
    d = mujoco.MjData(m)
    g = GravityModel()
    worst = 0.0
    for q in _random_poses(200, 3):
        d.qpos[:] = q
        d.qvel[:] = 0.0
        mujoco.mj_forward(m, d)
        a = g.torque(q)
        assert a.shape == (7,) and np.all(np.isfinite(a))
        worst = max(worst, float(np.max(np.abs(a - d.qfrc_bias))))
    # measured worst case 4.6e-14 N·m over 200 poses; 1e-11 leaves two decades of margin
    # and still fails on any modelling difference (a missing link mass moves it by > 1e-3)
    assert worst < 1e-11


def test_gravity_model_returns_fresh_arrays():
    g = GravityModel()
    a = g.torque(PAPER_Q0)
    b = g.torque(PAPER_Q0 + 0.1)
    assert not np.shares_memory(a, b)
    np.testing.assert_array_equal(a, g.torque(PAPER_Q0))


@pytest.mark.parametrize("actuator", ["sea", "rigid"])
def test_sim_reports_the_nominal_gravity_at_the_measured_angles(actuator):
    sim = BaxterSim(SimConfig(actuator=actuator, payload_kg=1.0))
    sim.reset(PAPER_Q0)
    ref = GravityModel()
    for k in range(50):
        sim.step(TORQUE_MODE, np.full(7, 0.5 if k % 2 else -0.5))
    # the reported gravity effort of the latest step was computed at the measured angles before it
    q_before = sim.state().position
    sim.step(TORQUE_MODE, np.zeros(7))
    # the payload is outside the firmware's model: nominal, not the 1 kg arm
    np.testing.assert_array_equal(sim.state().gravity_model_effort, ref.torque(q_before))
    assert sim.firmware.gravity_model.payload_kg == 0.0


def test_addresses_become_slices_only_when_evenly_spaced():
    assert as_index([1, 3, 5, 7]) == slice(1, 8, 2)
    assert as_index([0, 1, 2]) == slice(0, 3, 1)
    arr = as_index([0, 2, 3])
    assert isinstance(arr, np.ndarray) and arr.tolist() == [0, 2, 3]
    x = np.arange(20.0)
    for adr in ([1, 3, 5, 7, 9, 11, 13], [0, 1, 2, 3, 4, 5, 6], [4, 2, 9]):
        np.testing.assert_array_equal(x[as_index(adr)], x[np.array(adr)])


def test_sim_state_arrays_are_copies_not_views_of_mujoco():
    sim = BaxterSim(SimConfig())
    sim.reset(PAPER_Q0)
    st = sim.state()
    before = st.velocity.copy(), st.effort.copy()
    sim.step(TORQUE_MODE, np.full(7, 2.0))
    np.testing.assert_array_equal(st.velocity, before[0])
    np.testing.assert_array_equal(st.effort, before[1])
    for a in (st.position, st.velocity, st.effort, st.commanded_effort, st.gravity_model_effort):
        assert not np.shares_memory(a, sim.data.qpos) and not np.shares_memory(a, sim.data.qvel)


@pytest.mark.parametrize("actuator", ["sea", "rigid"])
def test_state_into_writes_what_state_returns_and_the_message_carries_it(actuator):
    from services.sim.service import STATE_ROWS_SHAPE, state_message

    sim = BaxterSim(SimConfig(actuator=actuator, encoder_noise_std=1e-4))
    sim.reset(PAPER_Q0)
    rng = np.random.default_rng(3)
    rows = np.full(STATE_ROWS_SHAPE, np.nan)
    for k in range(40):  # torque then position mode: every row moves
        sim.step(TORQUE_MODE, rng.normal(0.0, 5.0, 7)) if k < 20 else sim.step(POSITION_MODE, PAPER_Q0 + 0.05)
        sim.state_into(rows)
        # each row against where the sim keeps it (the effort: the spring kernel, or the applied torque)
        effort = sim.joint_effort() if actuator == "sea" else sim._last_applied
        expected = np.array([sim._meas_q, sim.data.qvel[sim._vadr], effort, sim._last_cmd, sim._last_grav])
        assert rows.tobytes() == expected.tobytes()
        st = sim.state()
        assert np.array([st.position, st.velocity, st.effort, st.commanded_effort,
                         st.gravity_model_effort]).tobytes() == expected.tobytes()
        msg = state_message(rows, sim.time, sim.firmware.mode, k, "t1", False)
        assert [msg[f] for f in ("position", "velocity", "effort", "commanded_effort", "gravity_model_effort")] \
            == expected.tolist()
        assert (msg["t"], msg["mode"], msg["seq"], msg["holding"]) == (st.t, st.mode, k, False)
    if actuator == "rigid":  # the applied torque: clip(commanded + gravity)
        np.testing.assert_array_equal(rows[2], np.clip(rows[3] + rows[4], -EFFORT_LIMIT, EFFORT_LIMIT))
    assert np.abs(rows[1]).max() > 1e-3 and np.abs(rows[3]).max() > 1e-3


@pytest.mark.parametrize("out", [np.zeros((4, 7)), np.zeros((5, 7), dtype=np.float32), np.zeros((7, 5)).T,
                                 np.zeros((5, 7)).tolist(), "rows"], ids=["shape", "dtype", "strided", "list", "str"])
def test_state_into_refuses_anything_but_a_writable_5_by_7_float64_array(out):
    sim = BaxterSim(SimConfig())
    sim.reset(PAPER_Q0)
    with pytest.raises(ValueError, match="5, 7"):
        sim.state_into(out)
    ro = np.zeros((5, 7))
    ro.flags.writeable = False
    with pytest.raises(ValueError, match="writable"):
        sim.state_into(ro)


def test_the_step_path_refuses_addresses_it_cannot_view():
    from services.sim.physics import SimError, view_of

    x = np.arange(10.0)
    v = view_of(x, slice(1, 8, 2))
    x[3] = -1.0
    assert v[1] == -1.0  # a view follows the data
    with pytest.raises(SimError, match="evenly spaced"):
        view_of(x, np.array([0, 1, 3]))


@pytest.mark.parametrize("traj", [ElbowSine(omega=1.0), ElbowSine(omega=2.0), Hold(PAPER_Q0),
                                  StepTo(PAPER_Q0, PAPER_Q0 - 0.1, 1.0, 2.0)], ids=repr)
def test_sampling_at_a_float_is_bit_identical_to_the_array_path(traj):
    for t in np.linspace(0.0, 20.0, 4001).tolist():
        fast = traj.sample(t)
        ts, scalar = as_times(np.float64(t))
        slow = shaped_sample(traj._evaluate(ts), scalar)
        for a, b in zip(fast, slow):
            assert a.shape == (7,)
            np.testing.assert_array_equal(a, b)


def test_sampling_at_a_non_finite_float_is_refused():
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError, match="finite"):
            ElbowSine().sample(bad)


# --- the compiled kernels (of2/jit.py) ----------------------------------------------------

def _trace_digest() -> str:
    """SHA-256 over everything a short run through every kernel produces: the firmware's
    three modes with the encoder velocity filter, the damp guard (overspeed) and noise, the
    rigid and SEA actuators, the OF² law on the elbow sine, the payload gravity model."""
    h = hashlib.sha256()
    rng = np.random.default_rng(7)
    cfg = SimConfig(velocity_guard="damp", encoder_noise_std=1e-4,
                    firmware=FirmwareOptions(pid_velocity="encoder", limiter_feedforward=False))
    for config in (cfg, SimConfig(actuator="rigid", payload_kg=1.0)):
        sim = BaxterSim(config)
        sim.reset(PAPER_Q0)
        for k in range(240):
            phase = k // 80
            if phase == 0:
                sim.step(POSITION_MODE, PAPER_Q0 + 0.3)
            elif phase == 1:
                sim.step(TORQUE_MODE, rng.normal(0.0, 30.0, 7))
            else:
                sim.step(RAW_POSITION_MODE, PAPER_Q0 - 0.05)
            st = sim.state()
            for a in (st.position, st.velocity, st.effort, st.commanded_effort, st.gravity_model_effort,
                      sim.firmware.setpoint, sim.firmware.velocity_estimate, sim.firmware.overspeed_peak):
                h.update(a.tobytes())
        h.update(str(sim.firmware.overspeed_steps).encode())
    sim, law, traj = BaxterSim(SimConfig(payload_kg=1.0)), OF2Law(), ElbowSine(omega=2.0)
    sim.reset(PAPER_Q0)
    for _ in range(150):
        st = sim.state()
        tau = law.step(st.position, traj.sample(st.t).q)
        sim.step(TORQUE_MODE, np.clip(tau, -50.0, 50.0))
        h.update(tau.tobytes())
        h.update(sim.state().position.tobytes())
    g = GravityModel(payload_kg=1.0)
    for q in _random_poses(20, 8):
        h.update(g.torque(q).tobytes())
    return h.hexdigest()


def test_compiled_kernels_compute_what_their_python_computes():
    # The same functions interpreted (numba off) in a fresh process: the compiled code is the
    # same arithmetic (no fastmath), so the digests agree bit for bit. This is also what
    # mutation testing runs (scripts/mutation.sh sets NUMBA_DISABLE_JIT=1).
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1"}
    code = "import sys; sys.path.insert(0, sys.argv[1]); import test_perf_paths as t; print(t._trace_digest())"
    out = subprocess.run([sys.executable, "-c", code, str(Path(__file__).parent)], env=env, capture_output=True,
                         text=True, timeout=600, check=True)
    assert out.stdout.strip() == _trace_digest()


def test_the_kernels_are_compiled_not_interpreted():
    from services.sim import firmware, physics
    from services.controller import answers, of2_equations
    for k in (firmware._firmware_tick, firmware._pid_joint, firmware._gravity_torque, physics._drive_sea,
              physics._check_state, physics._measure_into, physics._spring_torque_into, physics._check_and_measure,
              physics._state_into, of2_equations._advance, answers._clip_finite_into):
        assert len(k.signatures) == 1, k  # compiled once, for its one signature, at import


def test_firmware_step_accepts_any_7_vector_and_refuses_the_rest():
    def run(conv):
        fw = Firmware(TUNED_PID_GAINS_SEA)
        fw.reset(PAPER_Q0)
        out = []
        for k in range(6):
            mode = POSITION_MODE if k < 3 else TORQUE_MODE
            cmd = PAPER_Q0 + 0.01 * k if k < 3 else np.full(7, 3.0 * k)
            o = fw.step(mode, conv(cmd), conv(PAPER_Q0 + 0.001 * k), conv(np.full(7, 0.1)))
            out.append(np.concatenate([o.commanded_effort, o.gravity_effort, o.joint_torque, o.setpoint]))
        return np.array(out)

    def read_only(x):
        y = np.array(x, dtype=float)
        y.flags.writeable = False
        return y

    ref = run(lambda x: x)
    for conv in (list, read_only, lambda x: np.repeat(x, 2)[::2], lambda x: np.asfortranarray(x)):
        np.testing.assert_array_equal(run(conv), ref)
    fw = Firmware(TUNED_PID_GAINS_SEA)
    fw.reset(PAPER_Q0)
    for args, msg in (((np.zeros(6), PAPER_Q0, np.zeros(7)), "command must have shape"),
                      ((PAPER_Q0, PAPER_Q0[:6], np.zeros(7)), "q must have shape"),
                      ((PAPER_Q0, PAPER_Q0, np.zeros((1, 7))), "qd must have shape"),
                      ((np.full(7, np.inf), PAPER_Q0, np.zeros(7)), "finite")):
        before = fw.setpoint
        with pytest.raises(ValueError, match=msg):
            fw.step(POSITION_MODE, *args)
        np.testing.assert_array_equal(fw.setpoint, before)


def test_of2_step_equals_its_matrix_form_to_rounding():
    # The compiled step sums in index order; numpy's @ goes to BLAS (fused multiply-adds):
    # the same equations, so they agree to rounding (measured worst 2e-15 relative).
    law = OF2Law()
    ref = np.zeros((6, 7))
    rng = np.random.default_rng(11)
    q_d = PAPER_Q0.copy()
    worst = 0.0
    for k in range(2000):
        q = PAPER_Q0 + rng.normal(0.0, 0.05, 7)
        tau = law.step(q, q_d)
        e = q_d - q
        if k == 0:
            ref[3:] = e
            ref[0], ref[1], ref[2] = 0.0, law._k * e, 0.0
        else:
            ref[3] = ref[4]
            ref[4] = e
            ref[:3] = law._G @ ref
        y = law._C @ ref
        tau_ref = y[3] + np.sign(y[2]) * law.gains.k1
        np.testing.assert_allclose(law.state.z, ref, rtol=1e-12, atol=1e-12)
        ref[:] = law.state.z  # follow the law's own state: compare one step's arithmetic at a time
        worst = max(worst, float(np.max(np.abs(tau - tau_ref) / (1.0 + np.abs(tau_ref)))))
    assert worst < 1e-12
    assert law.step(list(PAPER_Q0), tuple(PAPER_Q0)).shape == (7,)  # sequences still accepted
    with pytest.raises(ValueError, match="finite"):
        law.step(np.full(7, np.nan), PAPER_Q0)
    with pytest.raises(ValueError, match="shape"):
        law.step(PAPER_Q0[:6], PAPER_Q0[:6])


def test_a_kernel_without_a_cache_location_is_compiled_uncached():
    namespace: dict = {}
    exec("def twice(x):\n    return 2.0 * x\n", namespace)  # no source file: numba cannot cache it
    # A handler on of2.jit itself: in a whole-suite run the CLI's logging set-up (an earlier
    # test) may stop "of2" records from propagating to the root logger that caplog watches.
    seen: list[str] = []
    handler = logging.Handler(logging.WARNING)
    handler.emit = lambda record: seen.append(record.getMessage())
    jit_log = logging.getLogger("of2.jit")
    level, jit_log.disabled = jit_log.level, False
    jit_log.addHandler(handler)
    jit_log.setLevel(logging.WARNING)
    try:
        twice = kernel(F64(F64))(namespace["twice"])
    finally:
        jit_log.removeHandler(handler)
        jit_log.setLevel(level)
    assert twice(1.5) == 3.0
    assert any("without a cache" in m for m in seen), seen


def test_the_compiled_effort_clip_is_np_clip_and_refuses_non_finite_commands():
    from services.controller.answers import clip_effort

    rng = np.random.default_rng(5)
    edge = np.array([0.0, -0.0, 50.0, -100.0, 50.0 + 1e-12, -50.0 - 1e-12, 15.0])
    for cmd in [rng.normal(0.0, 60.0, 7) for _ in range(200)] + [edge]:
        mine = cmd.copy()
        assert clip_effort(mine) is True
        want = np.clip(cmd, -EFFORT_LIMIT, EFFORT_LIMIT)
        assert mine.tobytes() == want.tobytes()  # bit for bit, signed zeros too
    for bad in (np.nan, np.inf, -np.inf):
        cmd = np.full(7, 200.0)
        cmd[3] = bad
        before = cmd.tobytes()
        assert clip_effort(cmd) is False and cmd.tobytes() == before  # refused, left alone
    # what the kernel does not take goes the numpy way, with the same answer or refusal
    strided = np.full(14, 80.0)[::2]
    assert clip_effort(strided) is True and strided.tolist() == np.minimum(80.0, EFFORT_LIMIT).tolist()
    single = np.full(7, -80.0, dtype=np.float32)
    assert clip_effort(single) is True and single.tolist() == (-np.minimum(80.0, EFFORT_LIMIT)).tolist()
    with pytest.raises(ValueError):
        clip_effort(np.zeros(3))
    ro = np.zeros(7)
    ro.flags.writeable = False
    with pytest.raises(ValueError):
        clip_effort(ro)

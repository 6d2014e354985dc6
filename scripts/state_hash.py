"""SHA-256 (first 16 hex digits) over every state of a few short in-process runs.

    PYTHONPATH=<tree> python scripts/state_hash.py

Run it with each tree on PYTHONPATH (before and after a change to the sim's or the law's
arithmetic) and compare the lines: equal digests mean bit-identical trials. The runs: 3 s
lockstep tracking trials at ω = 2 rad/s with 1 kg through the in-process engine, OF² and
the factory PID (every recorded array: t, q, q̇, effort, commanded effort, gravity, commands);
then 3,000 ticks through BaxterSim that cycle position, torque (random, overspeeding) and
raw position commands with three firmware configurations (encoder-velocity PID without
limiter feed-forward, damp guard and encoder noise; rigid actuators with 1 kg; the payload in
the robot's gravity model with the paper's e1 limit). docs/performance.md, issue 13.
"""

from __future__ import annotations

import hashlib

import numpy as np

from of2.robot import PAPER_Q0
from of2.wire import POSITION_MODE, RAW_POSITION_MODE, TORQUE_MODE
from of2tools.run.inprocess import run_inprocess
from of2tools.run.trial import TrialSpec
from services.sim.firmware import FirmwareOptions
from services.sim.physics import BaxterSim, SimConfig


def digest(arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def main() -> None:
    for controller in ("of2", "pid"):
        d = run_inprocess(TrialSpec(controller=controller, omega=2.0, payload_kg=1.0, duration=3.0)).data
        print(controller, digest([d.t, d.q, d.qdot, d.effort, d.commanded_effort, d.gravity, d.commands["command"]]))
    configs = {
        "enc-damp-sea": SimConfig(velocity_guard="damp", encoder_noise_std=1e-4,
                                  firmware=FirmwareOptions(pid_velocity="encoder", limiter_feedforward=False)),
        "rigid": SimConfig(actuator="rigid", payload_kg=1.0),
        "paper-grav": SimConfig(firmware=FirmwareOptions(gravity_payload=True, velocity_limits="paper"),
                                payload_kg=1.0),
    }
    for name, cfg in configs.items():
        sim = BaxterSim(cfg)
        sim.reset(PAPER_Q0)
        rng = np.random.default_rng(1)
        out = []
        for k in range(3000):
            phase = (k // 500) % 3
            if phase == 0:
                sim.step(POSITION_MODE, PAPER_Q0 + 0.3 * np.sin(k * 0.01))
            elif phase == 1:
                sim.step(TORQUE_MODE, rng.normal(0, 20, 7))
            else:
                sim.step(RAW_POSITION_MODE, PAPER_Q0 + 0.05)
            s = sim.state()
            fw = sim.firmware
            out += [s.position, s.velocity, s.effort, s.commanded_effort, s.gravity_model_effort, fw.setpoint,
                    fw.overspeed_peak, np.array([fw.overspeed_steps, s.mode, s.t])]
        print(name, digest(out))


if __name__ == "__main__":
    main()

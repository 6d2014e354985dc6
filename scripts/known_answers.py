"""The project's known-answer trials and the held-arm check, as JSON on stdout.

Run by scripts/try-newest.sh with each venv's python (the pinned one and the newest):
the default OF² and factory-PID tracking trials (20 s, ω = 1, seed 0, lockstep) through
the in-process engine, which is bit-identical to the services' lockstep path
(docs/sweeps.md), and the held arm of tests/test_sim_physics.py's hold test, per actuator.
Every float is printed with repr(), so "identical" means to the last bit.

    python scripts/known_answers.py [--duration S]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from importlib.metadata import version
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the project's tree: tests/ holds the hold check


def trials(duration: float) -> dict:
    from of2tools.engine import run_inprocess
    from of2tools.trial import TrialSpec

    out = {}
    for controller in ("of2", "pid"):
        res = run_inprocess(TrialSpec(controller=controller, duration=duration))
        m = res.metrics
        out[f"tracking {controller} {duration:g} s"] = {
            "error_norm": repr(m["error_norm"]), "torque_controller": repr(m["torque_controller"]),
            "torque_total": repr(m["torque_total"]), "samples": int(m["samples"])}
    return out


def held_arm() -> dict:
    """The hold test's two measured quantities after 1.5 s of hold (tests/test_sim_physics.py)."""
    from tests.test_sim_physics import hold_measurement

    out = {}
    for actuator in ("sea", "rigid"):
        drift, speed = hold_measurement(actuator)
        out[actuator] = {"max_abs_drift_rad": [float(x) for x in drift], "max_abs_velocity_rad_s": [float(x) for x in speed]}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="trial length (s); 20 = the README's first trial")
    a = ap.parse_args()
    versions = {d: version(d) for d in ("mujoco", "numpy", "numba", "llvmlite", "scipy", "eclipse-zenoh")}
    print(json.dumps({"machine": platform.machine(), "cpu": _cpu(), "versions": versions,
                      "trials": trials(a.duration), "hold": held_arm()}, indent=1))


def _cpu() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "?"


if __name__ == "__main__":
    main()

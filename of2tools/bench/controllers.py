"""Controllers in one process: the closed loop without the bus, per-step CPU cost, gain sweeps.

The loop is the lockstep trial's work exactly (the sim's state, the reference at its time,
one controller step on the measured positions, the service's clip, one firmware + physics
step), without Zenoh and the recorder, so a controller's Eq. (33) here equals its
recorded one (``tests/test_controllers.py`` checks that on the services).

* :func:`step_cost` — per-step CPU time of a controller (median and p99, µs), measured with
  the thread's CPU clock around each ``step`` call on the states of a real closed loop,
  minus the clock's own cost. CPU time, not wall time: on a shared machine other
  processes' load does not enter (cache effects still do).
* :func:`nn_cost_curve` — the same for the neuroadaptive controller over hidden sizes.
* :func:`tune` — the reproducible gain sweep of docs/controllers.md: one condition, one
  scalar per controller, the best by a stated rule, then frozen in the law's module.

Joint order [s0 … w2]; rad, N·m, s.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from of2 import controllers, metrics, robot, wire
from services.controller.laws import _common, rise
from services.controller.trajectories import from_spec
from services.sim.physics import BaxterSim, SimConfig

from of2tools.run.trial import TrialSpec, nominal_model_mjcf, sim_config

Progress = Callable[[str, float], None]
# NN hidden sizes of the compute-cost curve
NN_SIZES = (5, 10, 20, 50, 100, 200, 500, 1000)
# Which scalar each baseline's sweep moves, and over what (docs/controllers.md)
SWEEPS: dict[str, tuple[str, tuple[float, ...]]] = {
    "pd-gravity": ("omega_n", (5.0, 10.0, 20.0, 40.0, 80.0)),
    "computed-torque": ("omega_n", (5.0, 10.0, 20.0, 40.0, 80.0)),
    "rise": ("omega_n", (5.0, 10.0, 20.0, 40.0, 80.0)),
    # the NN's outer loop is the PD baseline's frozen one; a learning rate of 0 would be that PD
    "nn": ("lr", (0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0)),
}
TUNE_CONDITION = {"omega": 1.0, "payload": 0.0, "duration": 10.0, "actuator": "sea"}
SATURATION_LIMIT = 0.05  # a candidate is admissible if < 5 % of (step, joint) samples sit at the effort limit


def _quiet(_stage: str, _fraction: float) -> None:
    return None


def make(name: str, params: dict | None = None, dt: float = 0.001):
    """``(controller, validated params)`` for a registered controller, as the service builds it."""
    cls = controllers.load(name)
    p = controllers.validate_params(cls, params)
    ctx = controllers.ControllerContext(dt=dt, model_mjcf=nominal_model_mjcf() if cls.NEEDS_MODEL else None)
    ctrl = cls(p, ctx)
    controllers.check_mode(ctrl, name)
    return ctrl, p


@dataclass
class LoopResult:
    """One in-process trial: Eq. (33) (rad), Eq. (34) of the controller's torque (N·m), the
    share of torque samples at the effort limit, withheld (non-finite) commands, and the
    per-step CPU times of the controller (ns, after the clock's own cost) if asked."""

    error_norm: float
    torque_controller: float
    torque_total: float
    saturated: float
    withheld: int
    steps: int
    step_ns: np.ndarray | None = None

    def as_dict(self) -> dict[str, Any]:
        return {"error_norm": self.error_norm, "torque_controller": self.torque_controller,
                "torque_total": self.torque_total, "saturated": self.saturated, "withheld": self.withheld,
                "steps": self.steps}


def closed_loop(name: str, params: dict | None = None, *, omega: float = 1.0, payload: float = 0.0,
                duration: float = 4.0, actuator: str = "sea", time_steps: bool = False) -> LoopResult:
    """Track the paper's elbow sine with controller ``name`` in this process (no bus)."""
    spec = TrialSpec(controller=name, omega=omega, payload_kg=payload, duration=duration, actuator=actuator)
    sim = BaxterSim(SimConfig(**sim_config(spec)))
    sim.reset(np.asarray(spec.q0))
    traj = from_spec(spec.trajectory_spec())
    ctrl, _ = make(name, params, dt=sim.config.timestep)
    steps = int(round(duration / sim.config.timestep))
    lim, lo, hi = robot.EFFORT_LIMIT, robot.POSITION_LOWER, robot.POSITION_UPPER
    torque_mode = ctrl.mode == wire.TORQUE_MODE
    e = np.empty((steps, 7))
    cmd_eff = np.empty((steps, 7))
    eff = np.empty((steps, 7))
    ns = np.empty(steps, dtype=np.int64) if time_steps else None
    clock = time.thread_time_ns
    withheld = 0
    for k in range(steps):
        st = sim.state()
        ref = traj.sample(st.t)
        q = st.position
        if k == 0:
            ctrl.reset(q, ref.q)
        if ns is not None:
            c0 = clock()
            cmd = ctrl.step(st.t, q, ref)
            ns[k] = clock() - c0
        else:
            cmd = ctrl.step(st.t, q, ref)
        e[k] = ref.q - q
        cmd_eff[k] = st.commanded_effort
        eff[k] = st.effort
        if not np.isfinite(cmd).all():
            withheld += 1
            sim.step(wire.POSITION_MODE, sim.hold())
            continue
        cmd = np.clip(cmd, -lim, lim) if torque_mode else np.clip(cmd, lo, hi)
        sim.step(ctrl.mode, cmd)
    sat = float(np.mean(np.abs(cmd_eff[1:]) >= 0.999 * lim)) if torque_mode else 0.0
    if ns is not None:
        ns = ns - _clock_cost_ns()
    return LoopResult(metrics.total_error_norm(e), metrics.total_abs_avg_torque(cmd_eff),
                      metrics.total_abs_avg_torque(eff), sat, withheld, steps, ns)


def _clock_cost_ns(n: int = 2000) -> int:
    """Median cost of one pair of thread-CPU-clock reads (ns)."""
    clock = time.thread_time_ns
    d = np.empty(n, dtype=np.int64)
    for i in range(n):
        c0 = clock()
        d[i] = clock() - c0
    return int(np.median(d))


def step_cost(name: str, params: dict | None = None, duration: float = 2.0) -> dict[str, float]:
    """Per-step CPU time of ``name`` on a 1 kHz closed loop (ω = 1, no payload), µs.

    Returns ``{"p50": median, "p99": 99th percentile, "n": steps}``; the first 10 steps
    (allocation, first-call effects) are left out.
    """
    res = closed_loop(name, params, duration=duration, time_steps=True)
    us = res.step_ns[10:] / 1000.0
    return {"p50": float(np.percentile(us, 50)), "p99": float(np.percentile(us, 99)), "n": int(us.size)}


def all_step_costs(duration: float = 2.0, progress: Progress = _quiet) -> dict[str, dict[str, float]]:
    """:func:`step_cost` of every registered controller that loads, by name."""
    out = {}
    names = controllers.names()
    for i, name in enumerate(names):
        progress(f"controller step cost: {name}", i / len(names))
        try:
            out[name] = step_cost(name, duration=duration)
        except controllers.ControllerError as exc:
            out[name] = {"error": str(exc)}
    return out


def nn_cost_curve(sizes: tuple[int, ...] = NN_SIZES, duration: float = 1.0,
                  progress: Progress = _quiet) -> list[dict[str, float]]:
    """Per-step CPU time (µs) of the ``nn`` controller against its hidden-layer size."""
    rows = []
    for i, L in enumerate(sizes):
        progress(f"NN step cost, L = {L}", i / len(sizes))
        c = step_cost("nn", {"hidden": L}, duration=duration)
        rows.append({"hidden": L, **c})
    return rows


def bench_section(duration: float = 2.0, nn_duration: float = 1.0, sizes: tuple[int, ...] = NN_SIZES,
                  progress: Progress = _quiet) -> dict[str, Any]:
    """The ``controllers`` part of ``of2 bench``: per-step CPU cost of every controller and the NN curve.

    Returns ``{"per_step_us": {name: {"p50", "p99", "n"}}, "nn_hidden_us": [{"hidden", "p50", "p99", "n"}],
    "clock": "thread CPU time", "load": 1-min load average at the start}``.
    """
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    per = all_step_costs(duration, progress)
    curve = nn_cost_curve(sizes, nn_duration, progress)
    return {"per_step_us": per, "nn_hidden_us": curve, "clock": "thread CPU time (time.thread_time_ns)",
            "load": load}


def _sweep_params(name: str, value: float) -> dict:
    """The parameters of candidate ``value`` of ``name``'s sweep (the gain shapes of the laws)."""
    if name == "pd-gravity":
        kp, kd = _common.pd_gains(value)
        return {"kp": list(kp), "kd": list(kd)}
    if name == "computed-torque":
        return {"omega_n": value}
    if name == "rise":
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in rise.shaped(value).items()}
    if name == "nn":
        return {"lr_w": value, "lr_v": value}
    raise ValueError(f"no sweep is defined for {name!r}; sweeps: {', '.join(SWEEPS)}")


def tune(name: str, progress: Progress = _quiet, condition: dict | None = None) -> dict[str, Any]:
    """The gain sweep of docs/controllers.md for one baseline.

    Runs every candidate of :data:`SWEEPS` on :data:`TUNE_CONDITION` (tracking ω = 1 rad/s,
    no payload, SEA, 10 s) and picks the lowest Eq. (33) among the admissible ones (no
    withheld command, torque at the effort limit in < 5 % of samples).

    Returns ``{"name", "scalar", "condition", "candidates": [{value, error_norm, …}], "best"}``.
    """
    scalar, grid = SWEEPS[name]
    cond = dict(TUNE_CONDITION, **(condition or {}))
    rows = []
    for i, v in enumerate(grid):
        progress(f"tune {name}: {scalar} = {v:g}", i / len(grid))
        try:
            r = closed_loop(name, _sweep_params(name, v), omega=cond["omega"], payload=cond["payload"],
                            duration=cond["duration"], actuator=cond["actuator"]).as_dict()
        except Exception as exc:  # an unstable candidate may blow up the physics: it is inadmissible
            r = {"error": f"{type(exc).__name__}: {exc}"}
        r["value"] = v
        r["admissible"] = ("error" not in r and r["withheld"] == 0 and r["saturated"] < SATURATION_LIMIT
                           and math.isfinite(r["error_norm"]))
        rows.append(r)
    ok = [r for r in rows if r["admissible"]]
    best = min(ok, key=lambda r: r["error_norm"])["value"] if ok else None
    return {"name": name, "scalar": scalar, "condition": cond, "candidates": rows, "best": best}


def main(argv: list[str] | None = None) -> None:
    """``python -m of2tools.bench.controllers tune [NAME …]`` prints the sweep as JSON."""
    import argparse
    import json
    import sys

    ap = argparse.ArgumentParser(prog="python -m of2tools.bench.controllers")
    sub = ap.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("tune", help="run the gain sweeps of docs/controllers.md")
    t.add_argument("names", nargs="*", default=list(SWEEPS))
    c = sub.add_parser("cost", help="per-step CPU cost of every controller and the NN curve")
    c.add_argument("--duration", type=float, default=2.0)
    a = ap.parse_args(argv)
    if a.cmd == "tune":
        out = [tune(n, progress=lambda s, f: print(s, file=sys.stderr)) for n in a.names]
    else:
        out = {"controllers": all_step_costs(a.duration), "nn": nn_cost_curve()}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

"""``of2 bench --ros``: what the Baxter bridge adds to the loop, over a real roscore.

One realtime PID trial (position mode, so no torque confirmation is involved) through the
bridge and the sim posing as a Baxter on ROS, on a private roscore on 127.0.0.1. The
bridge times every command it relays (``time.perf_counter``, one clock, one process):

* ``ros_loop_rtt_us``: a robot state in on ROS (the bridge's rospy callback) → the
  command answering it out on ROS (``publish`` returned): the bridge's two crossings, both
  Zenoh hops and the controller, i.e. what a real Baxter sees beyond its own ~1.6 ms of
  ROS transport;
* ``ros_bridge_in_us``: state in on ROS → JointState handed to Zenoh (the bridge alone);
* ``ros_bridge_out_us``: JointCommand out of Zenoh → JointCommand written on ROS (the bridge alone);
* ``ros_late_ratio``: commands that reached the robot after a newer state had gone out;
* ``ros_state_rate_hz``: states per second of robot time the posing sim achieved (asked: 1000).

The direct path's figure to set beside it is the main bench's realtime ``loop_rtt_us``.
An optional section: where ROS 1 is not installed it reports why and measures nothing.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Callable

from of2 import wire
from of2.bus import Bus
from of2.errors import ServiceUnavailable

from of2tools.deploy.ros_local import RosServices, ros_available
from of2tools.run.trial import TrialSpec, run_trial

KEYS = ("ros_loop_rtt_us_p50", "ros_loop_rtt_us_p99", "ros_bridge_in_us_p50", "ros_bridge_in_us_p99",
        "ros_bridge_out_us_p50", "ros_bridge_out_us_p99", "ros_late_ratio", "ros_state_rate_hz", "ros_states")


def ros_bridge_bench(duration: float = 5.0, out_dir: Path | None = None,
                     progress: Callable[[str, float], None] | None = None) -> dict:
    """Run the bridge's latency measurement; a dict of :data:`KEYS` (or ``{"skipped": why}``)."""
    reason = ros_available()
    if reason:
        return {"skipped": reason}
    with tempfile.TemporaryDirectory(prefix="of2-bench-ros-") as tmp:
        out = Path(out_dir) if out_dir is not None else Path(tmp)
        if progress:
            progress("ROS bridge: roscore, Baxter sim, bridge", 0.0)
        with RosServices(namespace=f"of2benchros{os.getpid()}", out_dir=out) as local, Bus(local.bus) as bus:
            missing = bus.wait_alive(wire.SERVICES, timeout=90.0)
            if missing:
                raise ServiceUnavailable(f"bench services did not come up: {', '.join(sorted(missing))}")
            spec = TrialSpec(kind="tracking", controller="pid", duration=duration, timing="realtime",
                             label="bench-ros")
            if progress:
                progress("ROS bridge: realtime PID trial", 0.3)
            res = run_trial(spec, bus, out_dir=out, start_extra={"command_mode": "position"})
    s = res.sim_summary
    fig = {"ros_states": s["published"], "ros_late_ratio": s.get("late_ratio"),
           "ros_state_rate_hz": s["published"] / s["t"] if s.get("t") else None,
           "problems": res.problems, "load_avg_1min": os.getloadavg()[0]}
    for name in ("loop_rtt_us", "bridge_in_us", "bridge_out_us"):
        for p in ("p50", "p99"):
            fig[f"ros_{name}_{p}"] = (s.get(name) or {}).get(p)
    if progress:
        progress("ROS bridge: realtime PID trial", 1.0)
    return fig

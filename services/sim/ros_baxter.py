"""The sim posing as a Baxter on ROS 1: the same topics, types, rates and semantics as
the Baxter SDK, over a real roscore and real TCPROS (``of2 serve sim --ros``).

Nothing here speaks Zenoh: to the outside this process *is* a Baxter, so the bridge
(services/baxter_bridge) and any ROS tool (``rostopic hz``, ``rostopic echo``) talk to
it exactly as to the robot. It runs on the wall clock only (a robot does not wait).

Topics (Rethink's Baxter SDK, right limb; ``~`` = ``/robot/limb/right``):

===================================  ==============================  ===================================
topic                                type                            here
===================================  ==============================  ===================================
``/robot/joint_states``              sensor_msgs/JointState          published at ``/robot/joint_state_publish_rate``
                                                                     (default 100 Hz, at most 1000 Hz)
``~/gravity_compensation_torques``   baxter_core_msgs/SEAJointState  published with every joint state
``/robot/state``                     baxter_core_msgs/AssemblyState  published at 20 Hz
``~/joint_command``                  baxter_core_msgs/JointCommand   modes 1 position, 3 torque, 4 raw position
                                                                     (2 velocity is refused and counted)
``~/joint_command_timeout``          std_msgs/Float64                s; default 0.2: then hold current angles
``~/set_speed_ratio``                std_msgs/Float64                position-mode speed ratio, 0..1 (default 0.3)
``~/suppress_gravity_compensation``  std_msgs/Empty                  must keep arriving faster than 5 Hz
``/robot/set_super_enable``          std_msgs/Bool                   enable / disable (starts disabled, as Baxter)
``/robot/joint_state_publish_rate``  std_msgs/UInt16                 Hz, 1..1000
===================================  ==============================  ===================================

What differs from the real robot (docs/real-robot.md): free space by default (no table:
``--table`` adds it); only the right arm moves
(``head_pan`` and ``torso_t0`` are reported at 0; the left arm is absent); a
disabled arm holds its angles in position mode (the real one goes limp); the SEA
hysteresis and crosstalk model efforts are reported as 0 (this sim models neither).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import signal
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from of2 import robot, wire

from .effects import EffectParams
from .physics import BaxterSim, SimConfig

log = logging.getLogger("of2.sim.ros")

LIMB = "right"
RIGHT = list(robot.JOINT_NAMES)  # Baxter's order s0 s1 e0 e1 w0 w1 w2
# Baxter lists its joints by name; the sim reports the right arm and the two body joints,
# in alphabetical order like the robot, so a client must map by name, not by position.
STATE_NAMES = sorted(["head_pan", "torso_t0"] + RIGHT)
_RIGHT_IN_STATE = [STATE_NAMES.index(n) for n in RIGHT]
DEFAULT_PUBLISH_RATE = 100  # Hz, the SDK's default joint-state rate
MAX_PUBLISH_RATE = 1000
ASSEMBLY_STATE_PERIOD_S = 0.05
SUPPRESS_GRAVITY_WINDOW_S = 0.2  # a suppression message holds for this long (Baxter: keep it above 5 Hz)
MAX_COMMAND_TIMEOUT_S = 60.0


def topic(name: str) -> str:
    """The limb topic ``/robot/limb/right/<name>``."""
    return f"/robot/limb/{LIMB}/{name}"


@dataclass(frozen=True)
class RosBaxterConfig:
    """How the posing sim starts.

    Attributes:
        sim: the physics and firmware settings (services/sim/physics.py).
        q0: start angles (rad, 7, Baxter's order); default the paper's start pose.
        publish_rate: initial joint-state rate (Hz, 1..1000); clients change it on
            ``/robot/joint_state_publish_rate``.
        start_enabled: False (default) starts disabled, as a Baxter after boot.
        node_name: the ROS node name.
    """

    sim: SimConfig = field(default_factory=lambda: SimConfig(table=False))
    q0: tuple[float, ...] = tuple(robot.PAPER_Q0.tolist())
    publish_rate: int = DEFAULT_PUBLISH_RATE
    start_enabled: bool = False
    node_name: str = "baxter_sim"

    def __post_init__(self) -> None:
        q0 = np.asarray(self.q0, dtype=float)
        if q0.shape != (7,) or not np.all(np.isfinite(q0)) or np.any(q0 < robot.POSITION_LOWER) \
                or np.any(q0 > robot.POSITION_UPPER):
            raise ValueError(f"q0 {self.q0} must be 7 finite angles within the joint limits")
        if isinstance(self.publish_rate, bool) or not isinstance(self.publish_rate, int) \
                or not 1 <= self.publish_rate <= MAX_PUBLISH_RATE:
            raise ValueError(f"publish_rate must be an integer in 1..{MAX_PUBLISH_RATE} Hz, not {self.publish_rate!r}")
        if not self.node_name or not self.node_name.replace("_", "").isalnum():
            raise ValueError(f"node_name {self.node_name!r} must be letters, digits and _")


class RosBaxter:
    """One simulated Baxter right arm behind the Baxter SDK's ROS topics.

    ``run(stop)`` owns the ROS node and the 1 kHz physics loop until ``stop`` is set.
    Counters (``self.counts``) say what was applied, refused and held.
    """

    def __init__(self, config: RosBaxterConfig):
        self.config = config
        self.sim = BaxterSim(config.sim)
        self.sim.reset(np.asarray(config.q0, dtype=float))
        self.dt = config.sim.timestep
        self.enabled = config.start_enabled
        self.publish_every = self._every(config.publish_rate)
        self.command_timeout = robot.DEFAULT_COMMAND_TIMEOUT
        self.counts = {k: 0 for k in ("steps", "published", "commands", "applied_steps", "holding_steps",
                                      "refused", "ignored_disabled", "timeouts", "overruns")}
        self._latest: tuple[float, int, np.ndarray] | None = None  # (arrival, mode, command in Baxter's order)
        self._suppress_until = -math.inf
        self._hold_q: np.ndarray | None = None
        self._lock = threading.Lock()

    @staticmethod
    def _every(rate: int) -> int:
        return max(1, int(round(MAX_PUBLISH_RATE / rate)))

    # --- ROS input (rospy's threads) ----------------------------------------------
    def _refuse(self, what: str) -> None:
        self.counts["refused"] += 1
        if self.counts["refused"] <= 20 or self.counts["refused"] % 1000 == 0:
            log.warning("refused %s (%d refused so far)", what, self.counts["refused"])

    def on_command(self, msg) -> None:
        """baxter_core_msgs/JointCommand: all seven right-arm joints, by name, in any order."""
        now = time.perf_counter()
        names = list(msg.names)
        if msg.mode not in wire.ACCEPTED_MODES:
            return self._refuse(f"JointCommand mode {msg.mode} (this sim takes 1 position, 3 torque, 4 raw position)")
        if sorted(names) != sorted(RIGHT) or len(msg.command) != len(names):
            return self._refuse(f"JointCommand for joints {names[:9]} (needs each of {RIGHT} once, one value each)")
        cmd = np.empty(7)
        for name, value in zip(names, msg.command):
            cmd[RIGHT.index(name)] = value
        if not np.all(np.isfinite(cmd)):
            return self._refuse("a JointCommand with a non-finite value")
        if msg.mode != wire.TORQUE_MODE and (np.any(cmd < robot.POSITION_LOWER) or np.any(cmd > robot.POSITION_UPPER)):
            return self._refuse("a position JointCommand outside the joint limits")
        self.counts["commands"] += 1
        if not self.enabled:
            self.counts["ignored_disabled"] += 1
            return
        self._latest = (now, int(msg.mode), cmd)

    def on_speed_ratio(self, msg) -> None:
        v = float(msg.data)
        if not (math.isfinite(v) and 0.0 <= v <= 1.0):
            return self._refuse(f"speed ratio {v!r} (must be in 0..1)")
        with self._lock:
            self.sim.set_speed_ratio(v)

    def on_command_timeout(self, msg) -> None:
        v = float(msg.data)
        if not (math.isfinite(v) and 0.0 < v <= MAX_COMMAND_TIMEOUT_S):
            return self._refuse(f"joint command timeout {v!r} s (must be in (0, {MAX_COMMAND_TIMEOUT_S:g}])")
        self.command_timeout = v

    def on_suppress_gravity(self, msg) -> None:
        self._suppress_until = time.perf_counter() + SUPPRESS_GRAVITY_WINDOW_S

    def on_enable(self, msg) -> None:
        self.enabled = bool(msg.data)
        if not self.enabled:
            self._latest = None
        log.info("robot %s", "enabled" if self.enabled else "disabled")

    def on_publish_rate(self, msg) -> None:
        rate = int(msg.data)
        if not 1 <= rate <= MAX_PUBLISH_RATE:
            return self._refuse(f"joint state publish rate {rate} Hz (must be 1..{MAX_PUBLISH_RATE})")
        self.publish_every = self._every(rate)

    # --- the loop -------------------------------------------------------------------
    def _step(self, now: float) -> None:
        latest = self._latest
        fresh = latest is not None and self.enabled and now - latest[0] <= self.command_timeout
        if latest is not None and not fresh and self._hold_q is None:
            self.counts["timeouts"] += 1
        if fresh:
            self._hold_q = None
            mode, command = latest[1], latest[2]
            self.counts["applied_steps"] += 1
        else:
            if self._hold_q is None:  # the command timeout (or a disable): hold the current angles
                self._hold_q = self.sim.state().position.copy()
                self._latest = None
            mode, command = wire.POSITION_MODE, self._hold_q
            self.counts["holding_steps"] += 1
        with self._lock:
            self.sim.set_gravity_comp(self.config.sim.gravity_comp and now > self._suppress_until)
            self.sim.step(mode, command)
        self.counts["steps"] += 1

    def run(self, stop: threading.Event) -> None:
        """Start the node, publish and step until ``stop`` is set (rospy must be importable)."""
        # here, not at the top: rospy and the Baxter messages exist only on a ROS machine
        import rospy
        from baxter_core_msgs.msg import AssemblyState, JointCommand, SEAJointState
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Bool, Empty, Float64, UInt16

        rospy.init_node(self.config.node_name, anonymous=False, disable_signals=True)
        for name, lg in list(logging.root.manager.loggerDict.items()):  # rospy's logging config disabled ours
            if name.startswith("of2") and isinstance(lg, logging.Logger):
                lg.disabled = False
        if not any(type(h) is logging.StreamHandler for h in logging.root.handlers):
            handler = logging.StreamHandler()
            handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
            logging.root.addHandler(handler)
        pub_js = rospy.Publisher("/robot/joint_states", JointState, queue_size=100, tcp_nodelay=True)
        pub_sea = rospy.Publisher(topic("gravity_compensation_torques"), SEAJointState, queue_size=100,
                                  tcp_nodelay=True)
        pub_state = rospy.Publisher("/robot/state", AssemblyState, queue_size=10, latch=True)
        subs = [
            rospy.Subscriber(topic("joint_command"), JointCommand, self.on_command, queue_size=10, tcp_nodelay=True),
            rospy.Subscriber(topic("set_speed_ratio"), Float64, self.on_speed_ratio, queue_size=10),
            rospy.Subscriber(topic("joint_command_timeout"), Float64, self.on_command_timeout, queue_size=10),
            rospy.Subscriber(topic("suppress_gravity_compensation"), Empty, self.on_suppress_gravity, queue_size=10),
            rospy.Subscriber("/robot/set_super_enable", Bool, self.on_enable, queue_size=10),
            rospy.Subscriber("/robot/joint_state_publish_rate", UInt16, self.on_publish_rate, queue_size=10),
        ]
        js = JointState(name=list(STATE_NAMES))
        sea = SEAJointState(name=list(RIGHT))
        zeros7 = [0.0] * 7
        log.info("Baxter sim up on %s: /robot/joint_states at %d Hz, %s", os.environ.get("ROS_MASTER_URI"),
                 MAX_PUBLISH_RATE // self.publish_every, "enabled" if self.enabled else "disabled")
        t_start = time.perf_counter()
        epoch0 = time.time() - self.sim.time
        next_state = t_start
        k = 0
        try:
            while not stop.is_set():
                tick = t_start + k * self.dt
                now = time.perf_counter()
                if tick - now > 0.0002:
                    time.sleep(tick - now - 0.0001)
                elif now - tick > 0.05:  # the machine stalled: do not replay the gap at full speed
                    self.counts["overruns"] += 1
                    t_start += (now - tick)
                now = time.perf_counter()
                self._step(now)
                k += 1
                if k % self.publish_every == 0:
                    st = self.sim.state()
                    # The robot's clock is the physics' (from a wall epoch): when this process is
                    # starved and the physics falls behind the wall clock, time and motion still agree.
                    stamp = rospy.Time.from_sec(epoch0 + st.t)
                    pos, vel, eff = [0.0] * len(STATE_NAMES), [0.0] * len(STATE_NAMES), [0.0] * len(STATE_NAMES)
                    for i, j in enumerate(_RIGHT_IN_STATE):
                        pos[j], vel[j], eff[j] = st.position[i], st.velocity[i], st.effort[i]
                    js.header.stamp = stamp
                    js.position, js.velocity, js.effort = pos, vel, eff
                    pub_js.publish(js)
                    sea.header.stamp = stamp
                    setpoint = self.sim.firmware.setpoint
                    sea.commanded_position = (setpoint.tolist() if st.mode != wire.TORQUE_MODE else zeros7)
                    sea.commanded_velocity = sea.commanded_acceleration = zeros7
                    sea.commanded_effort = st.commanded_effort.tolist()
                    sea.actual_position, sea.actual_velocity = st.position.tolist(), st.velocity.tolist()
                    sea.actual_effort = st.effort.tolist()
                    sea.gravity_model_effort = sea.gravity_only = st.gravity_model_effort.tolist()
                    sea.hysteresis_model_effort = sea.crosstalk_model_effort = zeros7
                    sea.hystState = 0.0
                    pub_sea.publish(sea)
                    self.counts["published"] += 1
                if now >= next_state:
                    next_state = now + ASSEMBLY_STATE_PERIOD_S
                    pub_state.publish(AssemblyState(ready=True, enabled=self.enabled, stopped=False, error=False,
                                                    estop_button=AssemblyState.ESTOP_BUTTON_UNPRESSED,
                                                    estop_source=AssemblyState.ESTOP_SOURCE_NONE))
                if k % 10000 == 0:
                    log.info("counts %s", self.counts)
        finally:
            for s in subs:
                s.unregister()
            rospy.signal_shutdown("of2 sim stopping")
            log.info("Baxter sim down: %s", self.counts)


def serve(config: RosBaxterConfig, master_uri: str | None = None) -> None:
    """Run the posing sim in the foreground until SIGINT/SIGTERM."""
    if master_uri:
        os.environ["ROS_MASTER_URI"] = master_uri
    if "ROS_MASTER_URI" not in os.environ:
        raise ValueError("no ROS master: pass --ros-master http://127.0.0.1:11311 or set ROS_MASTER_URI")
    stop = threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    RosBaxter(config).run(stop)


def main(argv: list[str] | None = None) -> None:
    """``python -m services.sim.ros_baxter``: the same as ``of2 serve sim --ros``."""
    p = argparse.ArgumentParser(prog="python -m services.sim.ros_baxter", description=__doc__.split("\n\n")[0])
    p.add_argument("--ros-master", default=None, help="ROS master URI (default: $ROS_MASTER_URI)")
    p.add_argument("--actuator", choices=("sea", "rigid"), default="sea")
    p.add_argument("--payload", type=float, default=0.0, help="kg at the hand, outside the gravity model")
    p.add_argument("--publish-rate", type=int, default=DEFAULT_PUBLISH_RATE, help="initial joint-state rate, Hz")
    p.add_argument("--enabled", action="store_true", help="start enabled (a Baxter boots disabled)")
    p.add_argument("--table", action="store_true",
                   help="put the pick-and-place table in front of the arm (default: free space, as the tracking "
                        "experiments; an arm that a torque trial flings about would otherwise wedge on it)")
    p.add_argument("--effects", default=None, metavar="JSON",
                   help='the arm\'s physical effects as a JSON map of EffectParams fields (services/sim/effects.py), '
                        'e.g. \'{"link_damping": [3, 3, 3, 3, 1, 1, 1]}\': a posing robot whose damping and friction '
                        'are known, for `of2 identify --robot ros` to measure')
    p.add_argument("--q0", default=None, metavar="S0,S1,E0,E1,W0,W1,W2",
                   help="start angles, rad, comma-separated (default: the paper's start pose)")
    p.add_argument("--log-level", default="info", help="debug, info, warning or error")
    a = p.parse_args(argv)
    logging.basicConfig(level=getattr(logging, a.log_level.upper(), logging.INFO),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        effects = EffectParams(**_json_map(a.effects)) if a.effects else EffectParams()
        cfg = RosBaxterConfig(sim=SimConfig(actuator=a.actuator, payload_kg=a.payload, table=a.table, effects=effects),
                              publish_rate=a.publish_rate,
                              **({"q0": tuple(_floats(a.q0))} if a.q0 else {}),
                              start_enabled=a.enabled)
        serve(cfg, a.ros_master)
    except (ValueError, TypeError) as exc:
        p.error(str(exc))


def _floats(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",")]
    except ValueError:
        raise ValueError(f"--q0 must be comma-separated numbers, not {text!r}") from None


def _json_map(text: str) -> dict:
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"--effects is not JSON: {exc}") from None
    known = {f.name for f in dataclasses.fields(EffectParams)}
    if not isinstance(d, dict) or set(d) - known:
        raise ValueError(f"--effects must be a JSON map of EffectParams fields ({', '.join(sorted(known))}), not {text}")
    return d


if __name__ == "__main__":
    main()

"""The Baxter bridge service: the Zenoh contract onto the Baxter SDK's ROS 1 API.

On the Zenoh side the bridge *is the robot*: it serves the robot's control queryable
(``sim/control``: reset, start, status, stop, estop), publishes
``baxter/right/joint_states`` and takes ``baxter/right/joint_command``, so the
controller, the recorder, ``of2 trial`` and ``of2 estop`` work unchanged. It also
declares its own liveliness token ``alive/baxter_bridge``.

On the ROS side it is a Baxter SDK client (Rethink's documented topics):

* ``/robot/joint_states`` (sensor_msgs/JointState, by name, any order) → a JointState
  in Baxter's order s0…w2 with the bridge's own sequence number ``seq`` (0, 1, … per
  trial) and the robot's time ``t`` (header stamp since the trial's first state);
* ``baxter/right/joint_command`` → ``/robot/limb/right/joint_command``
  (baxter_core_msgs/JointCommand), validated first: names, finiteness, mode, joint and
  effort limits, the trial, the sequence (never an older command after a newer one);
* ``/robot/limb/right/gravity_compensation_torques`` (SEAJointState) → the
  ``baxter/right/robot_efforts`` key (recorded), and its commanded/gravity efforts into
  each JointState;
* settings: ``set_speed_ratio`` and ``joint_command_timeout`` (std_msgs/Float64),
  ``suppress_gravity_compensation`` (std_msgs/Empty, at 10 Hz while a trial asks for no
  gravity compensation: Baxter needs it above 5 Hz), ``/robot/joint_state_publish_rate``
  (std_msgs/UInt16), ``/robot/set_super_enable`` (std_msgs/Bool) and ``/robot/state``
  (baxter_core_msgs/AssemblyState).

Safety (docs/real-robot.md): realtime only (a robot does not wait for the controller);
a torque-mode trial starts only when the robot reports enabled *and* the operator passed
the explicit confirmation (``confirm_torque``); losing the ROS master or the robot's state
stream mid-trial holds the arm (position mode at its current angles, sent over the
TCPROS links that outlive the master) and ends the trial with a fault; ``estop`` holds,
then disables. ``dry_run`` subscribes and logs what it would send, and sends nothing.

Before an OF² torque trial the bridge looks the link up in OF²'s stability map (of2/stability.py;
the map and the robot's known parameters come in the start request, of2tools/deploy/ros_local.py)
and warns (an ``events`` warning, and ``stability`` in the start reply) when the link's latency
lies where OF² with the paper's gains enters a limit cycle on a twin with that damping. The
latency is the documented SDK path (≈4.6 ms, a controller answering at once) plus the
state → command time this bridge measured in its previous trial (its median), or a
``link_latency_s`` the request gives.
"""

from __future__ import annotations

import logging
import math
import os
import socket
import threading
import time
import urllib.parse
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from of2 import codec, robot, wire
from of2.bus import Bus
from of2.errors import InvalidMessage, ServiceUnavailable
from of2.service import Service, require_number, require_vector, serve_until_stopped

from .stability import of2_stability

log = logging.getLogger("of2.baxter_bridge")

NAMES = list(robot.JOINT_NAMES)
LIMB = "right"
COMMAND_CHANNEL_CAPACITY = 256
HOLD_PERIOD_S = 0.01  # position-mode hold commands go out at 100 Hz while the bridge holds
HOLD_AFTER_TRIAL_S = 0.5
GRAVITY_SUPPRESS_PERIOD_S = 0.1  # 10 Hz: Baxter drops the suppression below 5 Hz
WATCH_PERIOD_S = 0.01
DISABLE_AFTER_ESTOP_S = 0.3  # e-stop: hold first, then disable
REACHED_TOLERANCE = 0.01  # rad: reset's move to q0 is done within this of every joint
MOVE_TIMEOUT_S = 20.0  # the orchestrator waits 30 s for a reset
END_GRACE_S = 2.0  # after the last state, commands that answer states may still go out (until all have)
STALL_S = 0.05  # the watchdog woke this much later than asked: the process was not scheduled
COMMAND_MODES = {"position": wire.POSITION_MODE, "torque": wire.TORQUE_MODE, "raw_position": wire.RAW_POSITION_MODE}
# Sim options the orchestrator sends that a real robot cannot take over ROS, with their neutral values.
ROBOT_SIDE_DEFAULTS = {"actuator": "sea", "payload_kg": 0.0, "encoder_noise_std": 0.0, "seed": 0,
                       "pick_object": False, "encoder_resolution": None, "velocity_guard": None}


def topic(name: str) -> str:
    """The limb topic ``/robot/limb/right/<name>``."""
    return f"/robot/limb/{LIMB}/{name}"


@dataclass(frozen=True)
class BridgeConfig:
    """How the bridge joins ROS.

    Attributes:
        master_uri: the ROS master (``http://host:11311``); None: ``$ROS_MASTER_URI``.
        state_rate_hz: the joint-state rate the bridge asks the robot for (Hz, 1..1000;
            the OF² law's filters assume the 1 kHz of the paper).
        state_timeout_s: a trial without a robot state for this long holds and fails (s).
        master_poll_s: how often the ROS master is checked (s).
        auto_enable: a reset enables a disabled robot (as the SDK examples do); False:
            the operator enables it (``enable_robot.py -e``).
        dry_run: subscribe and log what would be sent; publish nothing on ROS.
        node_name: the bridge's ROS node name.
    """

    master_uri: str | None = None
    state_rate_hz: int = 1000
    state_timeout_s: float = 0.25
    master_poll_s: float = 0.1
    auto_enable: bool = True
    dry_run: bool = False
    node_name: str = "of2_baxter_bridge"

    def __post_init__(self) -> None:
        uri = self.resolved_master()
        parts = urllib.parse.urlparse(uri)
        if parts.scheme != "http" or not parts.hostname or not parts.port:
            raise ValueError(f"ROS master URI {uri!r} must look like http://127.0.0.1:11311")
        if isinstance(self.state_rate_hz, bool) or not isinstance(self.state_rate_hz, int) \
                or not 1 <= self.state_rate_hz <= 1000:
            raise ValueError(f"state_rate_hz must be an integer in 1..1000, not {self.state_rate_hz!r}")
        for name, lo, hi in (("state_timeout_s", 0.005, 5.0), ("master_poll_s", 0.01, 5.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
                raise ValueError(f"{name} must be in [{lo}, {hi}] s, not {v!r}")
        if not self.node_name or not self.node_name.replace("_", "").isalnum():
            raise ValueError(f"node_name {self.node_name!r} must be letters, digits and _")

    def resolved_master(self) -> str:
        uri = self.master_uri or os.environ.get("ROS_MASTER_URI", "")
        if not uri:
            raise ValueError("no ROS master: pass --ros-master http://<robot>:11311 or set ROS_MASTER_URI")
        return uri

    def master_address(self) -> tuple[str, int]:
        parts = urllib.parse.urlparse(self.resolved_master())
        return parts.hostname, parts.port


def keep_logging() -> None:
    """rospy.init_node configures logging from a file, which disables every logger that
    existed before; switch this project's back on."""
    for name, lg in list(logging.root.manager.loggerDict.items()):
        if name.startswith("of2") and isinstance(lg, logging.Logger):
            lg.disabled = False
    if not any(type(h) is logging.StreamHandler for h in logging.root.handlers):  # rospy's file handlers only
        handler = logging.StreamHandler()
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        logging.root.addHandler(handler)


def master_reachable(address: tuple[str, int], timeout: float = 0.2) -> bool:
    """True when the ROS master's XML-RPC port accepts a TCP connection."""
    try:
        with socket.create_connection(address, timeout=timeout):
            return True
    except OSError:
        return False


def _pct(us: np.ndarray) -> dict:
    if us.size == 0:
        return {"p50": 0.0, "p99": 0.0, "max": 0.0, "n": 0}
    return {"p50": float(np.percentile(us, 50)), "p99": float(np.percentile(us, 99)), "max": float(us.max()),
            "n": int(us.size)}


class BaxterBridge(Service):
    """The robot on the Zenoh contract, a Baxter SDK client on ROS (see the module doc)."""

    name = "sim"  # the robot's role on the contract: sim/control, alive/sim

    def __init__(self, bus: Bus, config: BridgeConfig):
        super().__init__(bus)
        import rospy  # the ROS side: present once scripts/install-ros.sh has run
        from baxter_core_msgs.msg import AssemblyState, JointCommand, SEAJointState
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Bool, Empty, Float64, UInt16

        self.config = config
        self._rospy = rospy
        self._JointCommand, self._Empty, self._Float64, self._Bool, self._UInt16 = (
            JointCommand, Empty, Float64, Bool, UInt16)
        self._master = config.master_address()
        os.environ["ROS_MASTER_URI"] = config.resolved_master()
        # Zenoh side
        self._state_pub = bus.publisher(wire.JOINT_STATES, express=True, realtime=True)
        self._efforts_pub = bus.publisher(wire.ROBOT_EFFORTS, express=False)
        self._cmd_sub = bus.channel(wire.JOINT_COMMAND, capacity=COMMAND_CHANNEL_CAPACITY)
        # Robot state as last seen (ROS threads write, everyone reads)
        self.robot_q: np.ndarray | None = None
        self.robot_qd: np.ndarray | None = None
        self.robot_enabled: bool | None = None
        self._last_state_rx = -math.inf
        self._sea_cmd = np.zeros(7)
        self._sea_grav = np.zeros(7)
        self._sea_seen = 0
        self._index: dict[tuple, list[int] | None] = {}
        self.master_ok = True
        # Trial
        self.trial: dict[str, Any] = {}
        self.summary: dict[str, Any] = {"done": True, "t": 0.0, "step": 0, "published": 0, "faults": []}
        self._tlock = threading.Lock()
        self._active = False
        self._end_at: float | None = None
        self._estop = False
        self._hold_q: np.ndarray | None = None
        self._hold_until = 0.0
        self._disable_at: float | None = None
        self._suppress_gravity = False
        self._rejected_mark = self.rejected.copy()
        self._last_loop_s: float | None = None  # median state → command time of the last trial (s)
        self._mode_sent = wire.POSITION_MODE
        self._logged_dry = 0
        self._max_stall = 0.0
        # ROS side
        rospy.init_node(config.node_name, anonymous=False, disable_signals=True)
        keep_logging()
        self._pubs: dict[str, Any] = {}
        if not config.dry_run:
            # queue_size=None: a synchronous write from the publishing thread, the least latency
            # (rospy warns about it on purpose; the choice is deliberate here).
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", SyntaxWarning)
                cmd_pub = rospy.Publisher(topic("joint_command"), JointCommand, queue_size=None, tcp_nodelay=True)
            self._pubs = {
                "cmd": cmd_pub,
                "speed": rospy.Publisher(topic("set_speed_ratio"), Float64, queue_size=10, latch=True),
                "timeout": rospy.Publisher(topic("joint_command_timeout"), Float64, queue_size=10, latch=True),
                "suppress": rospy.Publisher(topic("suppress_gravity_compensation"), Empty, queue_size=10),
                "enable": rospy.Publisher("/robot/set_super_enable", Bool, queue_size=10),
                "rate": rospy.Publisher("/robot/joint_state_publish_rate", UInt16, queue_size=10, latch=True),
            }
        self._subs = [
            rospy.Subscriber("/robot/joint_states", JointState, self._on_joint_states, queue_size=1000,
                             tcp_nodelay=True),
            rospy.Subscriber(topic("gravity_compensation_torques"), SEAJointState, self._on_sea, queue_size=1000,
                             tcp_nodelay=True),
            rospy.Subscriber("/robot/state", AssemblyState, self._on_assembly, queue_size=10),
        ]
        self._publish("rate", UInt16(data=config.state_rate_hz))
        self._threads = [threading.Thread(target=self._commands, name="bridge-commands", daemon=True),
                         threading.Thread(target=self._watch, name="bridge-watch", daemon=True)]
        for th in self._threads:
            th.start()
        self.start_serving()
        self._bridge_token = bus.declare_alive("baxter_bridge")

    # --- ROS output -------------------------------------------------------------------
    def _publish(self, which: str, msg) -> bool:
        """Send on a ROS topic; in a dry run only log it. False if rospy refused."""
        if self.config.dry_run:
            if self._logged_dry < 20:
                self._logged_dry += 1
                log.info("dry run: would send on %s: %s", which, str(msg).replace("\n", " ")[:300])
            self.counters[f"dry_run_{which}"] += 1
            return True
        try:
            self._pubs[which].publish(msg)
            return True
        except Exception as exc:  # rospy raises ROSException subclasses once shut down
            self.counters["ros_publish_errors"] += 1
            log.warning("could not publish on %s: %s", which, exc)
            return False

    def _send_command(self, mode: int, command: list[float]) -> bool:
        if not self.config.dry_run:
            self._mode_sent = mode  # what the robot was last told (JointState.mode)
        return self._publish("cmd", self._JointCommand(mode=mode, command=command, names=NAMES))

    # --- ROS input (rospy threads) -------------------------------------------------------
    def _right_arm(self, names, values, what: str) -> np.ndarray | None:
        key = tuple(names)
        idx = self._index.get(key, False)
        if idx is False:
            try:
                idx = [key.index(n) for n in NAMES]
            except ValueError:
                idx = None
            if len(self._index) < 64:
                self._index[key] = idx
        if idx is None or len(values) != len(names):
            self.reject(f"ros:{what}", f"{what} without each right-arm joint and one value per name")
            return None
        out = np.array([values[i] for i in idx], dtype=float)
        if not np.all(np.isfinite(out)):
            self.reject(f"ros:{what}", f"{what} with a non-finite value")
            return None
        return out

    def _on_joint_states(self, msg) -> None:
        rx = time.perf_counter()
        q = self._right_arm(msg.name, msg.position, "joint_states")
        if q is None:
            return
        qd = self._right_arm(msg.name, msg.velocity, "joint_states") if len(msg.velocity) else np.zeros(7)
        eff = self._right_arm(msg.name, msg.effort, "joint_states") if len(msg.effort) else np.zeros(7)
        if qd is None or eff is None:
            return
        self.robot_q, self.robot_qd = q, qd
        self._last_state_rx = rx
        self.counters["ros_states"] += 1
        stamp = msg.header.stamp.to_sec()
        with self._tlock:
            if not self._active or self._end_at is not None:
                return
            tr = self.trial
            k = tr["next_seq"]
            if k == 0:
                tr["stamp0"] = stamp
            t = max(0.0, stamp - tr["stamp0"])
            if k > 0 and t <= tr["last_t"]:
                self.reject("ros:joint_states", f"a robot state not after the previous one (t {t:.6f} s)")
                return
            tr["last_t"] = t
            tr["next_seq"] = k + 1
            holding = self._hold_q is not None
            state = {"seq": k, "t": t, "trial_id": tr["trial_id"], "names": NAMES, "position": q.tolist(),
                     "velocity": qd.tolist(), "effort": eff.tolist(), "commanded_effort": self._sea_cmd.tolist(),
                     "gravity_model_effort": self._sea_grav.tolist(), "mode": self._mode_sent, "holding": holding}
            payload = codec.encode(state)
            tr["rx"][k] = rx
            self._state_pub.put_bytes(payload)
            tr["zout"][k] = time.perf_counter()
            self.summary["published"] = k + 1
            self.summary["step"] = k + 1
            self.summary["t"] = t
            # The trial lasts its duration in robot time (a loaded robot PC may publish slower than
            # asked); the arrays hold 1.5x the states the asked rate gives, and end it when full.
            if t >= tr["duration"] - 0.5 / self.config.state_rate_hz or k + 1 >= tr["capacity"]:
                self._end_at = rx + END_GRACE_S

    def _on_sea(self, msg) -> None:
        names = msg.name
        cmd = self._right_arm(names, msg.commanded_effort, "gravity_compensation_torques")
        grav = self._right_arm(names, msg.gravity_model_effort, "gravity_compensation_torques")
        if cmd is None or grav is None:
            return
        fields = {}
        for f in ("actual_effort", "gravity_only", "hysteresis_model_effort", "crosstalk_model_effort"):
            v = self._right_arm(names, getattr(msg, f), "gravity_compensation_torques") if len(getattr(msg, f)) \
                else np.zeros(7)
            if v is None:
                return
            fields[f] = v.tolist()
        self._sea_cmd, self._sea_grav = cmd, grav
        self._sea_seen += 1
        with self._tlock:
            if not self._active or self._end_at is not None or "stamp0" not in self.trial:
                return
            tr = self.trial
            k = tr["efforts_seq"]
            tr["efforts_seq"] = k + 1
            t = max(0.0, msg.header.stamp.to_sec() - tr["stamp0"])
        self._efforts_pub.put({"seq": k, "t": t, "trial_id": tr["trial_id"], "names": NAMES,
                               "commanded_effort": cmd.tolist(), "gravity_model_effort": grav.tolist(), **fields})

    def _on_assembly(self, msg) -> None:
        self.robot_enabled = bool(msg.enabled) and not bool(msg.stopped) and not bool(msg.error)

    # --- Zenoh input: commands -----------------------------------------------------------
    def _decode_command(self, payload: bytes) -> dict | None:
        try:
            c = codec.decode("JointCommand", payload)
            if c["names"] != NAMES:
                raise InvalidMessage("JointCommand", f"names must be {NAMES} in this order")
            cmd = np.asarray(c["command"], dtype=float)
            if c["mode"] == wire.TORQUE_MODE:
                if np.any(np.abs(cmd) > robot.EFFORT_LIMIT):
                    raise InvalidMessage("JointCommand", "torque beyond Baxter's effort limits "
                                                         f"{robot.EFFORT_LIMIT.tolist()} N·m")
            elif np.any(cmd < robot.POSITION_LOWER) or np.any(cmd > robot.POSITION_UPPER):
                raise InvalidMessage("JointCommand", "position outside the joint limits")
        except InvalidMessage as exc:
            self.reject(wire.JOINT_COMMAND, exc)
            return None
        return c

    def _commands(self) -> None:
        """Relay every valid command of the running trial to ROS, newest only, until the bus closes."""
        for _key, payload in self._cmd_sub:
            zin = time.perf_counter()
            c = self._decode_command(payload)
            if c is None:
                continue
            with self._tlock:
                if not self._active:
                    self.counters["commands_while_idle"] += 1
                    continue
                tr = self.trial
                if c.get("trial_id") not in (None, tr["trial_id"]):
                    self.summary["stale"] += 1
                    self.reject(wire.JOINT_COMMAND, f"command for trial {str(c.get('trial_id'))[:40]!r}, not this one")
                    continue
                k = c["seq"]
                if k >= tr["next_seq"]:
                    self.summary["future"] += 1
                    self.reject(wire.JOINT_COMMAND, f"command seq {k} answers no state yet (latest {tr['next_seq'] - 1})")
                    continue
                if k <= tr["last_cmd_seq"]:
                    self.summary["stale"] += 1  # a newer command already went out: never send an older one
                    continue
                if c["mode"] != tr["mode"]:
                    self.reject(wire.JOINT_COMMAND, f"mode {c['mode']} in a trial started for mode {tr['mode']} "
                                                    f"({tr['command_mode']})")
                    continue
                if self._hold_q is not None:
                    self.summary["withheld"] += 1  # holding (fault or e-stop): nothing else goes to the robot
                    continue
                tr["last_cmd_seq"] = k
                self.summary["received"] += 1
                if k < tr["next_seq"] - 1:
                    self.summary["late"] += 1  # a newer state is out already: the robot used the older command longer
                ok = self._send_command(c["mode"], c["command"])
                rout = time.perf_counter()
                if ok:
                    n = tr["n_lat"]
                    tr["lat_total"][n] = rout - tr["rx"][k]
                    tr["lat_in"][n] = tr["zout"][k] - tr["rx"][k]
                    tr["lat_out"][n] = rout - zin
                    tr["n_lat"] = n + 1
                    self.summary["commands_forwarded"] += 1

    # --- watchdog: master, state stream, holds, trial end ------------------------------------
    def _watch(self) -> None:
        next_master = 0.0
        next_hold = 0.0
        next_suppress = 0.0
        prev = time.perf_counter()
        while not self._stop.is_set():
            now = time.perf_counter()
            # A watchdog that woke far too late means this process was not scheduled: the ROS
            # threads have not run either, so a stale robot state proves nothing this round.
            stalled = now - prev > WATCH_PERIOD_S + STALL_S
            if stalled:
                self.counters["bridge_stalls"] += 1
                self._max_stall = max(self._max_stall, now - prev)
            prev = now
            if now >= next_master:
                next_master = now + self.config.master_poll_s
                ok = master_reachable(self._master, timeout=min(0.2, self.config.master_poll_s))
                if ok != self.master_ok:
                    self.master_ok = ok
                    if not ok:
                        self.bus.event("error", f"ROS master at {self.config.resolved_master()} lost",
                                       code="ros_master_lost")
                        self._fault(f"ROS master {self.config.resolved_master()} lost")
                    else:
                        self.bus.event("info", "ROS master back", code="ros_master_back")
            with self._tlock:
                active, end_at = self._active, self._end_at
            if stalled:
                pass
            elif active and end_at is None and now - self._last_state_rx > self.config.state_timeout_s \
                    and self.trial.get("next_seq", 0) > 0:
                self._fault(f"no robot state on /robot/joint_states for {now - self._last_state_rx:.3f} s")
            elif active and end_at is None and self.trial.get("next_seq", 0) == 0 \
                    and now - self.trial["started"] > 1.0:
                self._fault("no robot state on /robot/joint_states within 1 s of the start")
            elif active and end_at is not None and (now >= end_at or self._all_answered()):
                self._finish(None)
            if self._hold_q is not None and now < self._hold_until and now >= next_hold:
                next_hold = now + HOLD_PERIOD_S
                self._send_command(wire.POSITION_MODE, self._hold_q.tolist())
            if self._disable_at is not None and now >= self._disable_at:
                self._disable_at = None
                self._publish("enable", self._Bool(data=False))
                self.bus.event("warning", "robot disabled after the e-stop hold", code="estop_disabled")
            if self._suppress_gravity and now >= next_suppress:
                next_suppress = now + GRAVITY_SUPPRESS_PERIOD_S
                self._publish("suppress", self._Empty())
            time.sleep(WATCH_PERIOD_S)

    def _all_answered(self) -> bool:
        with self._tlock:
            s = self.summary
            return s["received"] + s["stale"] + s["withheld"] >= s["published"]

    def _hold(self, until: float) -> None:
        """Hold the robot's current angles in position mode until ``until`` (perf_counter s)."""
        q = self.robot_q
        if q is None:
            return
        self._hold_q = np.clip(q, robot.POSITION_LOWER, robot.POSITION_UPPER)
        self._hold_until = until
        self._send_command(wire.POSITION_MODE, self._hold_q.tolist())

    def _fault(self, why: str) -> None:
        """Hold the arm and, during a trial, end it with a fault."""
        self._hold(math.inf)
        with self._tlock:
            running = self._active
        if running:
            self.bus.event("error", f"{why}: holding the arm, trial failed", code="bridge_fault",
                           trial_id=self.trial.get("trial_id"), t=self.summary.get("t"))
            self._finish(f"{why} at t≈{self.summary.get('t', 0.0):.3f} s; the arm was held")
        else:
            log.warning("%s (no trial running): holding the arm", why)

    def _finish(self, fault: str | None) -> None:
        """End the running trial (normally or with a fault) and hold the arm."""
        with self._tlock:
            if not self._active:
                return
            self._active = False
            tr = self.trial
            n = tr["n_lat"]
            s = self.summary
            if fault is not None:
                s["faults"].append(fault)
            s["missed"] = max(0, s["published"] - s["received"] - s["stale"] - s["withheld"])
            s["late_ratio"] = s["late"] / max(1, s["received"])
            s["loop_rtt_us"] = _pct(tr["lat_total"][:n] * 1e6)
            if n:
                self._last_loop_s = float(np.median(tr["lat_total"][:n]))
            s["bridge_in_us"] = _pct(tr["lat_in"][:n] * 1e6)
            s["bridge_out_us"] = _pct(tr["lat_out"][:n] * 1e6)
            s["wall_s"] = time.perf_counter() - tr["started"]
            s["efforts_published"] = tr["efforts_seq"]
            s["rejected"] = self.rejected_since(self._rejected_mark)
            s["counters"] = dict(self.counters)
            s["bridge_stalls"] = self.counters["bridge_stalls"] - tr["stalls0"]
            s["max_stall_s"] = self._max_stall
            s["done"] = True
        if self._hold_q is None:
            self._hold(time.perf_counter() + HOLD_AFTER_TRIAL_S)
        self._suppress_gravity = False
        self.bus.event("info" if fault is None else "error",
                       f"trial {tr['trial_id']} finished after {s['published']} states" + (f": {fault}" if fault else ""),
                       code="trial_finished", t=s["t"], trial_id=tr["trial_id"],
                       data={k: v for k, v in s.items() if k in ("published", "received", "late", "missed", "faults")})

    # --- control ops -----------------------------------------------------------------------------
    def _need_robot(self, timeout: float = 2.0) -> np.ndarray:
        t_end = time.perf_counter() + timeout
        while time.perf_counter() < t_end:
            if self.robot_q is not None and time.perf_counter() - self._last_state_rx < 0.5:
                return self.robot_q
            time.sleep(0.01)
        raise ValueError(f"no /robot/joint_states from the robot at {self.config.resolved_master()}: is the robot "
                         "on, its SDK running and ROS_IP / ROS_HOSTNAME set so that it can reach this machine?")

    def op_reset(self, params: dict) -> dict:
        if self._active:
            raise ValueError("a trial is running; stop it before reset")
        if not self.master_ok:
            raise ValueError(f"the ROS master at {self.config.resolved_master()} does not answer")
        q0 = np.array(require_vector(params, "q0", default=list(robot.PAPER_Q0)))
        if np.any(q0 < robot.POSITION_LOWER) or np.any(q0 > robot.POSITION_UPPER):
            raise ValueError(f"q0 {q0.tolist()} is outside the joint limits")
        cfg = params.get("config", {})
        if not isinstance(cfg, dict):
            raise ValueError("config must be a map")
        unknown = set(cfg) - set(ROBOT_SIDE_DEFAULTS) - {"speed_ratio", "gravity_comp"}
        if unknown:
            raise ValueError(f"unknown robot option(s): {', '.join(sorted(unknown))}")
        speed = require_number(cfg, "speed_ratio", robot.DEFAULT_SPEED_RATIO, lo=0.0, hi=1.0)
        gravity = cfg.get("gravity_comp", True)
        if not isinstance(gravity, bool):
            raise ValueError("gravity_comp must be true or false")
        not_applied = {k: v for k, v in cfg.items() if k in ROBOT_SIDE_DEFAULTS and v != ROBOT_SIDE_DEFAULTS[k]
                       and ROBOT_SIDE_DEFAULTS[k] is not None}
        if not_applied:
            self.bus.event("warning", f"robot-side settings the bridge cannot apply over ROS: {not_applied} "
                           "(set them on the robot or the posing sim)", code="not_applied")
        q = self._need_robot()
        self._hold_q = None
        self._publish("speed", self._Float64(data=speed))
        self._publish("rate", self._UInt16(data=self.config.state_rate_hz))
        self._suppress_gravity = False
        self._gravity_comp = gravity
        if self.config.dry_run:
            return {"q0": q0.tolist(), "config": self._config_reply(speed, gravity, not_applied),
                    "dry_run": True, "distance_to_q0": float(np.max(np.abs(q - q0)))}
        if self._estop:
            raise ValueError("the emergency stop is engaged; release it first (of2 estop --release)")
        if not self.robot_enabled and self.config.auto_enable:
            # Repeated: a message published before the robot's subscription is connected is lost.
            t_end = time.perf_counter() + 5.0
            while not self.robot_enabled and time.perf_counter() < t_end:
                self._publish("enable", self._Bool(data=True))
                time.sleep(0.1)
        if not self.robot_enabled:
            raise ValueError("the robot reports disabled: enable it (rosrun baxter_tools enable_robot.py -e) and "
                             "check its e-stop, then reset again")
        self._move_to(q0)
        return {"q0": q0.tolist(), "config": self._config_reply(speed, gravity, not_applied)}

    def _config_reply(self, speed: float, gravity: bool, not_applied: dict) -> dict:
        return {"robot": "baxter_ros", "ros_master": self.config.resolved_master(), "speed_ratio": speed,
                "gravity_comp": gravity, "state_rate_hz": self.config.state_rate_hz,
                "dry_run": self.config.dry_run, "not_applied": not_applied}

    def _move_to(self, q0: np.ndarray) -> None:
        """Position mode toward ``q0`` (at the speed ratio) until within REACHED_TOLERANCE."""
        t_end = time.perf_counter() + MOVE_TIMEOUT_S
        while True:
            q = self.robot_q
            err = float(np.max(np.abs(q - q0)))
            if err < REACHED_TOLERANCE:
                return
            if time.perf_counter() > t_end:
                raise ValueError(f"the arm did not reach q0 within {MOVE_TIMEOUT_S:g} s (still {err:.3f} rad away); "
                                 "reset again to keep moving, or move it closer first")
            if not self.master_ok:
                raise ValueError("the ROS master was lost while moving to q0")
            self._send_command(wire.POSITION_MODE, q0.tolist())
            time.sleep(0.01)

    def op_start(self, params: dict) -> dict:
        if self._active:
            raise ValueError("a trial is already running")
        if self._estop:
            raise ValueError("the emergency stop is engaged; release it first (of2 estop --release)")
        timing = params.get("timing", "realtime")
        if timing != "realtime":
            raise ValueError(f"timing {timing!r}: a real robot does not wait for the controller; "
                             "run the trial with --timing realtime")
        duration = require_number(params, "duration", 20.0, lo=1e-3, hi=3600.0)
        timeout = require_number(params, "command_timeout", robot.DEFAULT_COMMAND_TIMEOUT, lo=1e-3, hi=60.0)
        command_mode = params.get("command_mode", "torque")  # unknown: as strict as torque
        if command_mode not in COMMAND_MODES:
            raise ValueError(f"command_mode must be one of {tuple(COMMAND_MODES)}, not {command_mode!r}")
        confirm = params.get("confirm_torque", False)
        if not isinstance(confirm, bool):
            raise ValueError("confirm_torque must be true or false")
        if not self.master_ok:
            raise ValueError(f"the ROS master at {self.config.resolved_master()} does not answer")
        self._need_robot()
        if not self.config.dry_run:
            if not self.robot_enabled:
                raise ValueError("refusing to start: the robot reports disabled (/robot/state); reset enables it, "
                                 "or enable it by hand")
            if command_mode == "torque" and not confirm:
                raise ValueError("refusing a torque-mode trial without the operator's confirmation: clear the "
                                 "workspace, keep the e-stop in hand and pass --confirm-torque "
                                 "(docs/real-robot.md)")
        check = None
        trial_id = str(params.get("trial_id", ""))[:128]
        if command_mode == "torque" and params.get("controller") == "of2":
            check = of2_stability(params, self._last_loop_s, self.config.state_rate_hz)
            # recorded either way: what the check looked up, and where each number came from
            said = {k: check.get(k) for k in ("stable", "status", "latency_s", "latency_from", "link_damping",
                                              "link_damping_from", "state_rate_hz")}
            if check["warning"]:
                self.bus.event("warning", check["warning"], code="of2_unstable_link", trial_id=trial_id, data=said)
            else:
                self.bus.event("info", f"OF² stability check: {check['status']} (latency {check['latency_s'] * 1e3:.1f} ms "
                               f"from {check['latency_from']}; link damping from {check['link_damping_from']})",
                               code="of2_stability", trial_id=trial_id, data=said)
        steps = max(1, int(round(duration * self.config.state_rate_hz)))
        capacity = int(steps * 1.5) + 10
        self._publish("timeout", self._Float64(data=timeout))
        self._publish("rate", self._UInt16(data=self.config.state_rate_hz))
        now = time.perf_counter()
        with self._tlock:
            self._rejected_mark = self.rejected.copy()
            self.trial = {"trial_id": trial_id, "timing": "realtime", "duration": duration, "steps": steps,
                          "capacity": capacity,
                          "command_timeout": timeout, "command_mode": command_mode,
                          "mode": COMMAND_MODES[command_mode], "confirm_torque": confirm, "started": now,
                          "next_seq": 0, "last_cmd_seq": -1, "last_t": -1.0, "efforts_seq": 0,
                          "rx": np.zeros(capacity), "zout": np.zeros(capacity), "n_lat": 0,
                          "lat_total": np.zeros(capacity), "lat_in": np.zeros(capacity),
                          "lat_out": np.zeros(capacity),
                          "dry_run": self.config.dry_run, "stalls0": self.counters["bridge_stalls"]}
            self._max_stall = 0.0
            self.summary = {"trial_id": trial_id, "done": False, "step": 0, "t": 0.0, "published": 0, "received": 0,
                            "commands_forwarded": 0, "missed": 0, "late": 0, "stale": 0, "future": 0, "withheld": 0,
                            "faults": [], "estop": False, "timing": "realtime", "robot": "baxter_ros",
                            "dry_run": self.config.dry_run, "state_rate_hz": self.config.state_rate_hz}
            self._end_at = None
            self._hold_q = None
            self._active = True
        self._suppress_gravity = not getattr(self, "_gravity_comp", True)
        self.bus.event("info", f"trial {trial_id} started over ROS: {command_mode} mode, {duration:g} s"
                       + (" (dry run: nothing is sent)" if self.config.dry_run else ""), code="trial_started",
                       trial_id=trial_id)
        return {"steps": steps, **({"stability": check} if check is not None else {})}

    def op_stop(self, params: dict) -> dict:
        self._finish("stopped by request" if self._active else None)
        return self._public_summary()

    def op_status(self, params: dict) -> dict:
        base = super().op_status(params)
        q = self.robot_q
        base.update({"running": self._active, "estop": self._estop,
                     "trial": {k: v for k, v in self.trial.items() if not isinstance(v, np.ndarray)},
                     "summary": self._public_summary(),
                     "robot": {"ros_master": self.config.resolved_master(), "master_ok": self.master_ok,
                               "enabled": self.robot_enabled, "position": None if q is None else q.tolist(),
                               "state_age_s": time.perf_counter() - self._last_state_rx
                               if math.isfinite(self._last_state_rx) else None,
                               "holding": self._hold_q is not None, "estop": self._estop,
                               "dry_run": self.config.dry_run, "efforts_seen": self._sea_seen}})
        return base

    def _public_summary(self) -> dict:
        with self._tlock:
            s = dict(self.summary)
        if not s.get("done"):
            s["rejected"] = self.rejected_since(self._rejected_mark)
        return s

    def op_estop(self, params: dict) -> dict:
        """Hold the current angles at once, then disable the robot; ``{"release": true}`` clears
        the latch (it does not enable: the next reset does, or the operator)."""
        release = params.get("release", False)
        if not isinstance(release, bool):
            raise ValueError(f"release must be true or false, not {release!r}")
        was = self._estop
        running = self._active
        tid = self.trial.get("trial_id", "") if running else ""
        t = float(self.summary.get("t", 0.0)) if running else 0.0
        if release:
            self._estop = False
            self.bus.event("warning", "emergency stop released: a reset enables the robot again",
                           code="estop_released")
        else:
            self._estop = True
            self._hold(math.inf)
            self._disable_at = time.perf_counter() + DISABLE_AFTER_ESTOP_S
            self.bus.event("warning", "emergency stop: holding current angles, then disabling the robot",
                           code="estop", trial_id=tid or None, t=t if running else None)
            if running:
                with self._tlock:
                    self.summary["estop"] = True
                self._finish(f"emergency stop at t≈{t:.3f} s")
        return {"estop": self._estop, "was_engaged": was, "running": running, "trial_id": tid, "t": t,
                "disable_after_s": 0.0 if release else DISABLE_AFTER_ESTOP_S}

    def close(self) -> None:
        self.stop()
        for s in getattr(self, "_subs", []):
            try:
                s.unregister()
            except Exception:
                pass
        try:
            self._bridge_token.undeclare()
        except Exception:
            pass
        try:
            self._rospy.signal_shutdown("of2 bridge stopping")
        except Exception:
            pass
        super().close()


MASTER_WAIT_S = 10.0


def main(config: BridgeConfig, bus: Bus) -> None:
    """Serve the bridge on ``bus`` until SIGINT/SIGTERM.

    Raises ServiceUnavailable when no ROS master answers within MASTER_WAIT_S or ROS 1 is
    not importable (``scripts/install-ros.sh``)."""
    t_end = time.monotonic() + MASTER_WAIT_S
    while not master_reachable(config.master_address()):
        if time.monotonic() > t_end:
            raise ServiceUnavailable(f"no ROS master answers at {config.resolved_master()} (waited "
                                     f"{MASTER_WAIT_S:g} s); start roscore, or check the robot's network and "
                                     "ROS_MASTER_URI")
        time.sleep(0.2)
    try:
        import rospy  # noqa: F401
        import baxter_core_msgs.msg  # noqa: F401
    except ImportError as exc:
        raise ServiceUnavailable(f"{exc}: ROS 1 is not set up for this Python; run scripts/install-ros.sh") from exc
    serve_until_stopped(BaxterBridge(bus, config))

"""Trials on a Baxter over ROS 1: the bridge, and (for the sim) roscore and the posing sim.

``of2 trial tracking --robot ros`` runs the trial through the Baxter bridge
(services/baxter_bridge). With ``--ros-master URI`` the robot is whatever answers there
(a real Baxter, or a posing sim started by hand); without it this module starts a
private roscore on a free 127.0.0.1 port and the sim posing as a Baxter
(``of2 serve sim --ros``), and stops them afterwards. The controller and the recorder
are the usual ones; the bridge takes the robot's place on the Zenoh contract.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
import xmlrpc.client
from pathlib import Path

from of2 import stability, wire
from of2.bus import BusConfig, free_tcp_port
from of2.errors import ServiceUnavailable

from of2tools.deploy.local import LocalServices

ROS_PACKAGES_HINT = "scripts/install-ros.sh (Debian's ROS 1: roscore, rospy, rostopic)"
MASTER_START_S = 90.0  # roslaunch runs rosversion etc. first: slow on a loaded machine


def stability_start_params(spec, robot_params: dict | None = None, map_path: Path | None = None) -> dict:
    """The start request's extras for OF²'s stability check on the bridge: the controller's
    name, OF²'s stability map (docs/data/stability-map.json, when present) and the robot's
    known parameters (``link_damping``); nothing for another controller."""
    if spec.controller != "of2":
        return {"controller": spec.controller}
    smap = stability.load_map(map_path)
    return {"controller": "of2", **({"stability_map": smap} if smap is not None else {}),
            **({"robot_params": dict(robot_params)} if robot_params else {})}


def ros_available() -> str | None:
    """None when ROS 1 is usable from this Python, else the reason it is not."""
    if shutil.which("roscore") is None:
        return f"roscore is not installed; run {ROS_PACKAGES_HINT}"
    try:
        import rospy  # noqa: F401
        import baxter_core_msgs.msg  # noqa: F401
    except ImportError as exc:
        return f"{exc} in {sys.executable}; run {ROS_PACKAGES_HINT}"
    return None


def ros_env(master_uri: str, log_dir: Path | None = None) -> dict[str, str]:
    """Environment for ROS processes on this machine: the master, loopback addresses, logs."""
    env = {"ROS_MASTER_URI": master_uri, "ROS_IP": os.environ.get("ROS_IP", "127.0.0.1"), "PYTHONUNBUFFERED": "1"}
    if log_dir is not None:
        env["ROS_HOME"] = str(log_dir / "ros")
        env["ROS_LOG_DIR"] = str(log_dir / "ros" / "log")
    return env


def _master_answers(uri: str) -> bool:
    try:
        code, _, _ = xmlrpc.client.ServerProxy(uri).getPid("/of2")
        return code == 1
    except (OSError, xmlrpc.client.Error):
        return False


def _published(uri: str, topic: str) -> bool:
    try:
        code, _, topics = xmlrpc.client.ServerProxy(uri).getPublishedTopics("/of2", "")
        return code == 1 and any(t == topic for t, _ in topics)
    except (OSError, xmlrpc.client.Error):
        return False


class RosCore:
    """A private roscore on 127.0.0.1 (a free port), in its own process group."""

    def __init__(self, log_dir: Path, port: int | None = None):
        self.port = port or free_tcp_port()
        self.uri = f"http://127.0.0.1:{self.port}"
        self.log_dir = Path(log_dir)
        self.proc: subprocess.Popen | None = None

    def __enter__(self) -> "RosCore":
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log = open(self.log_dir / "roscore.log", "ab")
        self.proc = subprocess.Popen(["roscore", "-p", str(self.port)], stdout=log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, env={**os.environ, **ros_env(self.uri, self.log_dir)},
                                     start_new_session=True)
        log.close()
        t_end = time.monotonic() + MASTER_START_S
        while not _master_answers(self.uri):
            if self.proc.poll() is not None or time.monotonic() > t_end:
                self.kill()
                raise ServiceUnavailable(f"roscore did not start on {self.uri}; see {self.log_dir / 'roscore.log'}")
            time.sleep(0.1)
        return self

    def descendants(self) -> list[int]:
        """Process ids roscore started (rosmaster, rosout: roslaunch gives each its own session)."""
        out: list[int] = []
        todo = [self.proc.pid] if self.proc is not None else []
        while todo:
            pid = todo.pop()
            try:
                for task in os.listdir(f"/proc/{pid}/task"):
                    with open(f"/proc/{pid}/task/{task}/children") as f:
                        kids = [int(x) for x in f.read().split()]
                    out += kids
                    todo += kids
            except (FileNotFoundError, ProcessLookupError, PermissionError):
                continue
        return out

    def kill(self, sig: int = signal.SIGINT) -> None:
        """Stop roscore and what it started (by process id, nothing else). SIGINT lets roslaunch
        shut its master and rosout down; any other signal goes to each of them directly (roscore
        dies at once, as when its machine loses power or someone kills it)."""
        p = self.proc
        if p is None or p.poll() is not None:
            return
        kids = self.descendants()
        for pid in ([] if sig == signal.SIGINT else kids) + [p.pid]:
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            kids = self.descendants() or kids
            for pid in kids + [p.pid]:
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            p.wait()
        for pid in kids:  # reap nothing (not our children), but make sure none is left running
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                continue
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass

    def __exit__(self, *exc: object) -> None:
        self.kill()


class RosServices(LocalServices):
    """The trial's services for a robot over ROS: the Baxter bridge (listening, in the sim's
    place), controller and recorder, and, without ``master_uri``, a private roscore and the
    posing sim. ``bus`` reaches them as LocalServices' does."""

    def __init__(self, namespace: str = wire.DEFAULT_NAMESPACE, out_dir: Path = Path("runs"),
                 log_dir: Path | None = None, *, master_uri: str | None = None, dry_run: bool = False,
                 sim_args: tuple[str, ...] = (), bridge_args: tuple[str, ...] = ()):
        super().__init__(namespace, out_dir, log_dir, services=("baxter_bridge", "controller", "recorder"))
        self.master_uri = master_uri
        self.dry_run = dry_run
        self.sim_args = tuple(sim_args)
        self.bridge_args = tuple(bridge_args)  # e.g. ("--state-timeout", "1.0")
        self.core: RosCore | None = None

    def _config_for(self, name: str) -> BusConfig:
        if name == "baxter_bridge":
            return BusConfig(mode="peer", listen=(self.endpoint,), namespace=self.namespace)
        return super()._config_for(name)

    def _spawn(self, name: str, argv: list[str], env: dict[str, str]) -> subprocess.Popen:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log = open(self.log_dir / f"{name}.log", "ab")
        proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env={**os.environ, **self.extra_env, "PYTHONUNBUFFERED": "1", **env})
        log.close()
        self.procs[name] = proc
        return proc

    def start(self, name: str) -> subprocess.Popen:
        env = ros_env(self.master_uri, self.log_dir) if self.master_uri else {}
        if name == "baxter_bridge":
            cfg = self._config_for(name)
            argv = [sys.executable, "-m", "services.baxter_bridge", "--namespace", self.namespace,
                    "--ros-master", self.master_uri] + [f"--listen={ep}" for ep in cfg.listen]
            return self._spawn(name, argv + (["--dry-run"] if self.dry_run else []) + list(self.bridge_args), env)
        if name == "ros_sim":
            argv = [sys.executable, "-m", "services.sim.ros_baxter", "--ros-master", self.master_uri, *self.sim_args]
            return self._spawn(name, argv, env)
        return super().start(name)

    def __enter__(self) -> "RosServices":
        reason = ros_available()
        if reason:
            raise ServiceUnavailable(f"cannot run over ROS: {reason}")
        try:
            if self.master_uri is None:
                self.core = RosCore(self.log_dir).__enter__()
                self.master_uri = self.core.uri
                self.start("ros_sim")
                t_end = time.monotonic() + 60.0
                while not _published(self.master_uri, "/robot/joint_states"):
                    if self.procs["ros_sim"].poll() is not None or time.monotonic() > t_end:
                        raise ServiceUnavailable("the Baxter sim did not come up on ROS:\n"
                                                 + self.log_tail("ros_sim"))
                    time.sleep(0.2)
            for name in self.services:
                self.start(name)
        except BaseException:
            self.stop()
            raise
        return self

    def stop(self, timeout: float = 10.0) -> None:
        super().stop(timeout)
        if self.core is not None:
            self.core.kill()

"""Start the three services as separate OS processes on loopback.

This is the embedded default of ``of2 trial``: with nothing running, it starts
sim, controller and recorder, each its own Python process and Zenoh peer, on a
free 127.0.0.1 port (the sim listens, the others connect; Zenoh's gossip makes
the peers meet directly), and stops them afterwards.
"""

from __future__ import annotations

import importlib.util
import os
import pkgutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Sequence

import services

from of2 import wire
from of2.bus import BusConfig, free_tcp_port


def available_services() -> tuple[str, ...]:
    """Every service package that can run as ``python -m services.<name>`` (has a ``__main__``)."""
    found = []
    for mod in pkgutil.iter_modules(services.__path__):
        if mod.ispkg and importlib.util.find_spec(f"services.{mod.name}.__main__") is not None:
            found.append(mod.name)
    return tuple(sorted(found))


def service_args(out_dir: Path) -> dict[str, list[str]]:
    """Each service's own flags for a run whose recordings go to ``out_dir``."""
    return {"recorder": ["--out", str(out_dir)]}


def service_command(name: str, bus: BusConfig, extra_args: Sequence[str] = ()) -> list[str]:
    """argv that runs one service (``python -m services.<name>``) with this bus configuration;
    ``extra_args`` are the service's own flags (the recorder's ``--out DIR``)."""
    cmd = [sys.executable, "-m", f"services.{name}", "--mode", bus.mode, "--namespace", bus.namespace]
    for ep in bus.connect:
        cmd += ["--connect", ep]
    for ep in bus.listen:
        cmd += ["--listen", ep]
    if bus.config_file:
        cmd += ["--config", str(bus.config_file)]
    return cmd + list(extra_args)


def warm_kernels() -> None:
    """Load (or, the first time on this machine, compile) the services' numerical kernels
    (of2/jit.py) in this process, before the services start: a cold cache is then
    compiled once, here, with one line saying so and how long it took, and the services
    load the kernels from the cache instead of each compiling its own while the CLI waits."""
    # Imported here: they pull in MuJoCo and numba, which the rest of this module does not need.
    from of2 import jit

    before, t0 = jit.compiled["kernels"], time.perf_counter()
    import services.controller.of2_equations  # noqa: F401
    import services.sim.physics  # noqa: F401

    if jit.compiled["kernels"] > before:
        print(f"of2: {jit.compiled['kernels']} numerical kernels compiled and cached in "
              f"{time.perf_counter() - t0:.1f} s; the services load them from the cache", file=sys.stderr, flush=True)


class LocalServices:
    """Context manager owning the service processes it started.

    ``bus`` is the BusConfig a client should use to reach them. Service logs
    go to ``log_dir/<service>.log``.
    """

    def __init__(self, namespace: str = wire.DEFAULT_NAMESPACE, out_dir: Path = Path("runs"),
                 log_dir: Path | None = None, services: tuple[str, ...] = wire.SERVICES,
                 extra_env: dict[str, str] | None = None):
        self.port = free_tcp_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.namespace = namespace
        self.out_dir = Path(out_dir)
        self.log_dir = Path(log_dir) if log_dir else self.out_dir / "logs"
        self.services = services
        self.procs: dict[str, subprocess.Popen] = {}
        self.extra_env = extra_env or {}
        self.bus = BusConfig(mode="peer", connect=(self.endpoint,), namespace=namespace)
        self.service_args = service_args(self.out_dir)

    def _config_for(self, name: str) -> BusConfig:
        if name == "sim":
            return BusConfig(mode="peer", listen=(self.endpoint,), namespace=self.namespace)
        return BusConfig(mode="peer", connect=(self.endpoint,), namespace=self.namespace)

    def start(self, name: str) -> subprocess.Popen:
        """Start (or restart) one service process."""
        self.log_dir.mkdir(parents=True, exist_ok=True)
        env = {**os.environ, **self.extra_env, "PYTHONUNBUFFERED": "1"}
        log = open(self.log_dir / f"{name}.log", "ab")
        proc = subprocess.Popen(service_command(name, self._config_for(name), self.service_args.get(name, ())),
                                stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env)
        log.close()
        self.procs[name] = proc
        return proc

    def __enter__(self) -> "LocalServices":
        warm_kernels()
        # The sim listens, so it goes first; the others retry their connect until it is up.
        for name in self.services:
            self.start(name)
        return self

    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        proc = self.procs.get(name)
        if proc is not None and proc.poll() is None:
            proc.send_signal(sig)
            proc.wait(timeout=10)

    def dead(self) -> dict[str, int]:
        """Services whose process has exited, with their exit codes."""
        return {n: p.returncode for n, p in self.procs.items() if p.poll() is not None}

    def log_tail(self, name: str, lines: int = 20) -> str:
        path = self.log_dir / f"{name}.log"
        if not path.exists():
            return ""
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])

    def stop(self, timeout: float = 10.0) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout
        for proc in self.procs.values():
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()

    def __exit__(self, *exc: object) -> None:
        self.stop()

"""What the bench reads from Linux's /proc: CPU time per process and per thread, peak
memory, real-time neighbours on the loop's CPUs, and the machine's description."""

from __future__ import annotations

import os
import platform
import threading
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any


def machine_info() -> dict[str, Any]:
    """cpu_count, cpu_model and a one-line description of this machine."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        load = "load average %.2f %.2f %.2f at start" % os.getloadavg()
    except OSError:
        load = "load average unknown"
    def ver(dist: str) -> str:
        try:
            return version(dist)
        except PackageNotFoundError:
            return "?"

    desc = (f"{platform.system()} {platform.release()} {platform.machine()}, {os.cpu_count()} CPU(s) {model}, "
            f"Python {platform.python_version()}, eclipse-zenoh {ver('eclipse-zenoh')}, "
            f"mujoco {ver('mujoco')}, {load}")
    return {"cpu_count": os.cpu_count(), "cpu_model": model, "machine": desc}



def cpu_s(pid: int) -> float | None:
    """CPU time (user + system, s) a process has used so far, from /proc (Linux)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def thread_cpu_s(pid: int) -> dict[str, float]:
    """CPU time (s) per thread name of a process so far, from /proc/<pid>/task/*/schedstat
    (ns) and .../comm (Linux; {} elsewhere). Threads of one name are summed; a thread that
    ends takes its time with it (the recorder's threads all live through its blast)."""
    out: dict[str, float] = {}
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tasks:
        try:
            name = Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()
            ns = int(Path(f"/proc/{pid}/task/{tid}/schedstat").read_text().split()[0])
        except (OSError, IndexError, ValueError):  # the thread ended meanwhile
            continue
        out[name] = out.get(name, 0.0) + ns / 1e9
    return out


def cpu_threads_s(pid: int) -> float | None:
    """CPU time (s) the live threads of a process have used (:func:`thread_cpu_s` summed;
    ns resolution, where /proc/<pid>/stat counts 10 ms ticks, too coarse for an idle service
    over a few seconds); None when the process is gone. A thread that ends between two
    readings takes its time with it, so this is for windows in which no thread ends (idle
    services); trials, whose loop threads end with them, use :func:`cpu_s`."""
    threads = thread_cpu_s(pid)
    return sum(threads.values()) if threads else None  # a live process has at least one thread


def rss_peak_mb(pid: int) -> float | None:
    """Peak resident set size of a process (MB, VmHWM from /proc; Linux)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return None


def cpu_per_step(procs: dict, before: dict, steps: int) -> dict[str, float]:
    """CPU µs each service process spent per simulated step since ``before``."""
    out = {}
    for name, proc in procs.items():
        now = cpu_s(proc.pid)
        if now is not None and before.get(name) is not None and steps:
            out[name] = (now - before[name]) / steps * 1e6
    return out



_RT_POLICIES = {1: "SCHED_FIFO", 2: "SCHED_RR", 6: "SCHED_DEADLINE"}


def rt_neighbours(cpus: set[int], exclude: set[int]) -> dict[int, dict]:
    """User processes other than ``exclude`` whose main thread runs under a real-time policy
    (SCHED_FIFO/RR/DEADLINE) and may run on one of ``cpus``: ``{pid: {"comm", "policy",
    "priority", "cpus"}}`` (Linux /proc; kernel threads, which have no command line, are
    left out). At the same or a higher priority such a process delays the realtime loop's
    ticks by as long as it runs, and its load counts against the CPU's real-time budget
    (``sched_rt_runtime_us``): on a shared machine, the first thing to look at when the
    realtime figures are far above their floor."""
    found: dict[int, dict] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) in exclude:
            continue
        pid = int(entry)
        try:
            if not Path(f"/proc/{pid}/cmdline").read_bytes():
                continue  # a kernel thread
            stat = Path(f"/proc/{pid}/stat").read_text()
            comm = stat[stat.index("(") + 1:stat.rindex(")")]
            fields = stat.rsplit(")", 1)[1].split()
            priority, policy = int(fields[37]), int(fields[38])  # stat fields 40 and 41
            if policy not in _RT_POLICIES:
                continue
            allowed = os.sched_getaffinity(pid)
        except (OSError, ValueError, IndexError):  # gone meanwhile, or not ours to read
            continue
        if allowed & cpus:
            found[pid] = {"comm": comm, "policy": _RT_POLICIES[policy], "priority": priority,
                          "cpus": sorted(allowed)}
    return found


class NeighbourWatch:
    """Samples :func:`rt_neighbours` every ``every_s`` on a thread while open; ``seen`` is the union."""

    def __init__(self, cpus: set[int], exclude: set[int], every_s: float = 0.5):
        self.cpus, self.exclude, self.every_s = cpus, exclude, every_s
        self.seen: dict[int, dict] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bench-rt-watch", daemon=True)

    def _run(self) -> None:
        while True:
            try:
                self.seen.update(rt_neighbours(self.cpus, self.exclude))
            except OSError:  # no /proc: nothing to say
                return
            if self._stop.wait(self.every_s):
                return

    def __enter__(self) -> "NeighbourWatch":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)



"""The bench's trials through the services: idle cost, the lockstep trial, the realtime
trial with its two floors just before it, and the scale trials (extra viewers, contacts,
ping-pong payload sizes), on one set of service processes."""

from __future__ import annotations

import json
import os
import subprocess
import time
from pathlib import Path
from typing import Any

from mcap.records import Metadata

from of2 import recording
from of2.bus import BusConfig
from of2.service import scheduling_of

from of2tools.bench.config import SCALE_PAYLOADS, SCALE_VIEWERS, BenchConfig, Progress
from of2tools.bench.helpers import FLOOR_MAX_S, FLOOR_RTT_MAX_S, launch_helper, tick_floor, zenoh_rtt
from of2tools.bench.procfs import NeighbourWatch, cpu_per_step, cpu_s, cpu_threads_s, rss_peak_mb
from of2tools.run.trial import Session, TrialSpec


def _recorded_extra(path: Path) -> dict[str, Any]:
    """The ``extra`` the trial stored in the recording's summary metadata (sim and
    controller stop reports), or {}."""
    try:
        for rec in recording.records(path):
            if isinstance(rec, Metadata) and rec.name == recording.METADATA_SUMMARY:
                extra = recording.decode_metadata(rec).get("extra")
                return extra if isinstance(extra, dict) else {}
    except Exception:  # a detail for the table only
        pass
    return {}


def service_trials(cfg: BenchConfig, out: Path, progress: Progress) -> dict[str, Any]:
    """Idle cost, the lockstep and the realtime trial, and the scale trials, on one set of
    service processes."""
    res: dict[str, Any] = {}
    bus_cfg = BusConfig(namespace=f"bench-{os.getpid()}")
    with Session(bus_cfg, out, spawn="always") as session:
        procs = session.local.procs if session.local is not None else {}
        res["scheduling"] = {n: scheduling_of(p.pid) for n, p in procs.items()}
        if procs:
            # Services up, no trial: what they cost doing nothing (one core = 100 %).
            progress("idle services", 0.0)
            _settle(procs)
            cpu0 = {n: cpu_threads_s(p.pid) for n, p in procs.items()}
            t0 = time.monotonic()
            time.sleep(cfg.idle_s)
            wall = time.monotonic() - t0
            cpu1 = {n: cpu_threads_s(p.pid) for n, p in procs.items()}
            res["idle"] = {n: 100.0 * (cpu1[n] - cpu0[n]) / wall for n in procs
                           if cpu0.get(n) is not None and cpu1.get(n) is not None}
        if "lockstep" in cfg.parts:
            spec = TrialSpec(controller="of2", duration=cfg.lockstep_s, label="bench-lockstep")
            cpu0 = {n: cpu_s(p.pid) for n, p in procs.items()}
            r = session.run(spec, progress=lambda t, d: progress("lockstep trial (3 processes)", t / d))
            s = r.sim_summary
            res["lockstep"] = {"realtime_factor": spec.duration / s["wall_s"], "loop_rtt_us": s["loop_rtt_us"],
                               "publish_us": s.get("publish_us"), "physics_us": s.get("physics_us"),
                               "answer_us": _recorded_extra(r.path).get("controller", {}).get("answer_us"),
                               "cpu_us_per_step": cpu_per_step(procs, cpu0, s["step"]),
                               "end_to_end_factor": spec.duration / r.wall_s, "problems": r.problems,
                               "path": str(r.path)}
        if "realtime" in cfg.parts:
            # The machine's floor first, with the services up and idle, as they are just before the trial.
            progress("bare tick loop (the realtime floor)", 0.0)
            loop_cpu_set = set((res["scheduling"].get("sim") or {}).get("cpus") or os.sched_getaffinity(0))
            ours = {os.getpid(), *(p.pid for p in procs.values())}
            with NeighbourWatch(loop_cpu_set, ours) as watch:
                res["realtime_floor"] = tick_floor(min(cfg.realtime_s, FLOOR_MAX_S), log=out / "bench-helpers.log",
                                                   pids=ours)
                # ... and the bare transport at the loop's pace: a paced ping-pong with the loop's scheduling
                progress("paced ping-pong (the realtime floor)", 0.0)
                res["realtime_floor_rtt"] = zenoh_rtt(
                    int(min(cfg.realtime_s, FLOOR_RTT_MAX_S) * 1000), log=out / "bench-helpers.log",
                    period_s=0.001, pids=ours,
                    progress=lambda _s, f: progress("paced ping-pong (the realtime floor)", f))
                spec = TrialSpec(controller="of2", duration=cfg.realtime_s, timing="realtime",
                                 label="bench-realtime")
                cpu0 = {n: cpu_s(p.pid) for n, p in procs.items()}
                r = session.run(spec, progress=lambda t, d: progress("realtime trial (1 kHz)", t / d))
            res["realtime_rt_neighbours"] = {pid: v for pid, v in watch.seen.items() if pid not in ours}
            s = r.sim_summary
            res["realtime"] = {"deadline_miss_ratio": s["deadline_miss_ratio"], "jitter_us": s["jitter_us"],
                               "loop_rtt_us": s.get("loop_rtt_us"), "missed": s["missed"], "steps": s["step"],
                               "overruns": s.get("overruns"),
                               "cpu_us_per_step": cpu_per_step(procs, cpu0, s["step"]),
                               "problems": r.problems, "path": str(r.path)}
        if "scale" in cfg.parts and session.local is not None:
            res["scale_trials"] = _scale_trials(cfg, session, procs, out, progress)
        res["rss_peak_mb"] = {n: rss_peak_mb(p.pid) for n, p in procs.items()}
    return res


def _settle(procs: dict, limit_s: float = 20.0) -> None:
    """Wait (at most ``limit_s``) until start-up work (imports, model compiles) is over: every
    process used under 2 % of a core over the last half second."""
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        before = {n: cpu_threads_s(p.pid) for n, p in procs.items()}
        time.sleep(0.5)
        now = {n: cpu_threads_s(p.pid) for n, p in procs.items()}
        if all(before[n] is None or now[n] is None or now[n] - before[n] < 0.01 for n in procs):
            return


def _short_trial(session, procs: dict, spec, progress: Progress, stage: str) -> dict[str, Any]:
    """One lockstep trial: its speed, loop round trip and CPU per step per service."""
    cpu0 = {n: cpu_s(p.pid) for n, p in procs.items()}
    r = session.run(spec, progress=lambda t, d: progress(stage, t / d))
    s = r.sim_summary
    cpu = cpu_per_step(procs, cpu0, s["step"])
    return {"realtime_factor": spec.duration / s["wall_s"], "loop_rtt_us_p50": s["loop_rtt_us"]["p50"],
            "loop_rtt_us_p99": s["loop_rtt_us"]["p99"], "cpu_us_per_step": cpu,
            "cpu_us_per_step_total": sum(cpu.values()) if cpu else None, "problems": r.problems}


def _scale_trials(cfg: BenchConfig, session, procs: dict, out: Path, progress: Progress) -> dict[str, Any]:
    """Short lockstep OF² trials with 0, 1 and 4 extra viewers on ``<ns>/**`` (separate
    processes, each a Zenoh peer pulling every message), and one with the sim's
    ContactState published every step (a larger state: two messages a step)."""
    ns = session.local.namespace
    endpoint = session.local.endpoint
    viewers_out: dict[str, Any] = {}
    for n_viewers in SCALE_VIEWERS:
        viewers = [launch_helper("viewer", endpoint, ns, log=out / "logs" / "viewers.log", stdin=subprocess.PIPE)
                   for _ in range(n_viewers)]
        try:
            for v in viewers:  # each viewer says when its subscription is declared
                line = v.stdout.readline()
                if not line:
                    raise RuntimeError(f"a viewer helper ended before it subscribed (exit code {v.wait()})")
            time.sleep(0.3)  # let the subscriptions reach every peer
            spec = TrialSpec(controller="of2", duration=cfg.scale_s, label=f"bench-scale-v{n_viewers}")
            r = _short_trial(session, procs, spec, progress, f"scale: {n_viewers} extra viewer(s)")
        finally:
            received = []
            for v in viewers:
                v.stdin.close()
                try:
                    tail = v.communicate(timeout=10)[0].decode().strip().splitlines()
                    received.append(json.loads(tail[-1]).get("received") if tail else None)
                except (subprocess.TimeoutExpired, ValueError):
                    v.kill()
                    v.wait()
                    received.append(None)
        r["viewer_received"] = received
        viewers_out[str(n_viewers)] = r
    spec = TrialSpec(controller="of2", duration=cfg.scale_s, label="bench-scale-contacts",
                     scenario={"contacts": True})
    contacts = _short_trial(session, procs, spec, progress, "scale: state with contacts")
    return {"viewers": viewers_out, "contacts": contacts}


def scale_payloads(cfg: BenchConfig, out: Path, progress: Progress) -> dict[str, Any]:
    """Bare ping-pong at each of :data:`SCALE_PAYLOADS` bytes: round trip and CPU per round trip."""
    n = max(200, cfg.rtt_samples // 5)
    res = {}
    for size in SCALE_PAYLOADS:
        z = zenoh_rtt(n, lambda stage, f, size=size: progress(f"scale: ping-pong {size} B", f),
                      log=out / "bench-helpers.log", payload_bytes=size)
        res[str(size)] = {"rtt_us_p50": z["p50"], "rtt_us_p99": z["p99"], "cpu_us_per_rtt": z.get("cpu_us_per_rtt")}
    return res



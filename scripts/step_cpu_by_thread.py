"""Where a lockstep step's CPU goes, per service and per thread.

Starts the three services on loopback (as `of2 trial` does), runs a short warm-up trial, then
one OF² lockstep trial of DURATION simulated seconds (default 5), and prints for each service
its CPU time per simulated step from /proc/<pid>/stat (every thread, those that ended
included) and its split by thread name from /proc/<pid>/task/*/schedstat: ``python`` is the
Python threads together, ``tx-*``, ``rx-*``, ``net-*``, ``acc-*`` Zenoh's; ``ended threads``
is the part of threads that ended during the trial (the sim's trial loop). Also each
service's peak resident memory. Linux only; a profiling aid beside `of2 bench`
(docs/performance.md), not a benchmark: run it several times, alternated with the code it is
compared with, and compare medians.

    python scripts/step_cpu_by_thread.py [DURATION] [--json]
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

from of2 import wire
from of2.bus import Bus
from of2tools.bench.procfs import cpu_s, rss_peak_mb, thread_cpu_s
from of2tools.deploy.local import LocalServices
from of2tools.run.trial import TrialSpec, run_trial


def profile(duration: float) -> dict:
    """{service: {"cpu_us_per_step", "by_thread", "rss_peak_mb"}, "total_us_per_step", "wall_s"}."""
    with tempfile.TemporaryDirectory() as tmp, \
            LocalServices(namespace=f"prof-{time.time_ns() % 10**9}", out_dir=Path(tmp)) as local, \
            Bus(local.bus) as bus:
        missing = bus.wait_alive(wire.SERVICES, timeout=60.0)
        if missing:
            raise SystemExit(f"services did not come up: {missing}")
        run_trial(TrialSpec(duration=0.5), bus, out_dir=Path(tmp))  # compiled, connected, warm
        pids = {n: local.procs[n].pid for n in wire.SERVICES}
        threads0 = {n: thread_cpu_s(p) for n, p in pids.items()}
        cpu0 = {n: cpu_s(p) for n, p in pids.items()}
        result = run_trial(TrialSpec(duration=duration), bus, out_dir=Path(tmp))
        threads1 = {n: thread_cpu_s(p) for n, p in pids.items()}
        cpu1 = {n: cpu_s(p) for n, p in pids.items()}
        steps = duration / 0.001
        out: dict = {"duration_s": duration, "wall_s": result.wall_s, "problems": result.problems}
        total = 0.0
        for n in wire.SERVICES:
            by = Counter({th: (v - threads0[n].get(th, 0.0)) * 1e6 / steps for th, v in threads1[n].items()})
            per_step = (cpu1[n] - cpu0[n]) * 1e6 / steps
            by["ended threads"] = max(per_step - sum(by.values()), 0.0)
            out[n] = {"cpu_us_per_step": per_step, "rss_peak_mb": rss_peak_mb(pids[n]),
                      "by_thread": {k: round(v, 1) for k, v in by.most_common() if v >= 0.5}}
            total += per_step
        out["total_us_per_step"] = total
        return out


def main(argv: list[str]) -> None:
    args = [a for a in argv if a != "--json"]
    res = profile(float(args[0]) if args else 5.0)
    if "--json" in argv:
        print(json.dumps(res))
        return
    for n in wire.SERVICES:
        r = res[n]
        threads = ", ".join(f"{k} {v:.0f}" for k, v in r["by_thread"].items())
        print(f"{n}: {r['cpu_us_per_step']:.0f} µs a step ({threads}); peak RSS {r['rss_peak_mb']:.0f} MB")
    print(f"total {res['total_us_per_step']:.0f} µs a step; {res['duration_s'] / res['wall_s']:.2f}× real time; "
          f"problems: {res['problems'] or 'none'}")


if __name__ == "__main__":
    main(sys.argv[1:])

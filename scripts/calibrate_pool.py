"""Run a calibration plan on a local process pool instead of Ray.

    python scripts/calibrate_pool.py PLAN.toml OUT [WORKERS]

For a shared machine where something else stops every Ray now and then (another suite's
Ray tests kill raylets by name): the same plan, the same trials and rows
(of2tools' run_job in each worker process), the backend recorded as ``process-pool``.
"""

from __future__ import annotations

import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

try:
    from of2tools.studies import calibrate as cb
    from of2tools.studies.sweep import run_job
except ImportError:  # before the tools were grouped by job
    from of2tools import calibrate as cb
    from of2tools.sweep import run_job


class PoolRunner:
    """The sweep Runner's interface (run, map, backend, workers) on a ProcessPoolExecutor."""

    def __init__(self, address=None, workers=None):
        self.workers = int(workers or 2)
        self.backend = "process-pool"
        self.restarts = 0

    def __enter__(self):
        self._pool = ProcessPoolExecutor(self.workers)
        return self

    def __exit__(self, *exc):
        self._pool.shutdown(cancel_futures=True)

    def run(self, jobs, record_paths=None):
        futures = {self._pool.submit(run_job, job, None): job for job in jobs}
        for f in as_completed(futures):
            yield futures[f], f.result()

    def map(self, jobs):
        by_key = {j.key: r for j, r in self.run(jobs)}
        return [by_key[j.key] for j in jobs]


def main() -> None:
    plan, out = cb.Plan.load(Path(sys.argv[1])), Path(sys.argv[2])
    workers = int(sys.argv[3]) if len(sys.argv) > 3 else 2
    cb.Runner = PoolRunner
    cal = cb.calibrate(plan, out / plan.name, workers=workers, log=lambda s: print(s, flush=True))
    print({c["id"]: c["passed"] for c in cal.criteria}, cal.trials, cal.failed, round(cal.wall_s), flush=True)


if __name__ == "__main__":
    main()

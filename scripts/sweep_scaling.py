"""Sweep throughput per added CPU, on Ray's own multi-node harness (docs/sweeps.md).

Runs the same grid of TRIALS lockstep trials (seeds 0..TRIALS-1, DURATION simulated seconds
each) on a `ray.cluster_utils.Cluster` of one node with 1 CPU, then of two nodes with 1 CPU
each, alternating ROUNDS times, and prints one JSON line per run: nodes, wall seconds,
trials a second, the CPU seconds and wall seconds of a trial (from the rows), how many
nodes the rows name, and the load average at the start. On one machine, a second node adds
CPU only if the machine has a core free for it: run it on a quiet machine.

    python scripts/sweep_scaling.py [TRIALS] [DURATION] [ROUNDS]
"""

from __future__ import annotations

import json
import os
import statistics
import sys
import tempfile
import time

from ray.cluster_utils import Cluster

from of2tools.studies.sweep import SweepSpec, load_rows, run_sweep


def one_run(nodes: int, spec: SweepSpec, out: str) -> dict:
    load = os.getloadavg()
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    try:
        for _ in range(nodes - 1):
            cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        t0 = time.monotonic()
        run_sweep(spec, out, address=cluster.address)
        wall = time.monotonic() - t0
    finally:
        cluster.shutdown()
    rows = load_rows(out)
    ok = [r for r in rows if r.get("status") == "ok"]
    return {"nodes": nodes, "cpus": nodes, "trials": len(rows), "ok": len(ok), "wall_s": round(wall, 2),
            "trials_per_s": round(len(ok) / wall, 4),
            "cpu_s_a_trial": round(statistics.median(r["cpu_s"] for r in ok), 3) if ok and "cpu_s" in ok[0] else None,
            "wall_s_a_trial": round(statistics.median(r["wall_s"] for r in ok), 3) if ok and "wall_s" in ok[0] else None,
            "nodes_in_rows": len({r.get("ray_node") for r in ok}), "load_at_start": [round(x, 2) for x in load]}


def main(argv: list[str]) -> None:
    trials = int(argv[0]) if argv else 8
    duration = float(argv[1]) if len(argv) > 1 else 10.0
    rounds = int(argv[2]) if len(argv) > 2 else 2
    spec = SweepSpec.from_dict({"sweep": {"name": "scaling", "design": "grid"}, "base": {"duration": duration},
                                "param": [{"name": "seed", "values": list(range(trials))}]}, text="scaling")
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(rounds):
            for nodes in (1, 2):
                print(json.dumps(one_run(nodes, spec, f"{tmp}/run-{r}-{nodes}")), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])

"""The recorder's sustained rate: a recorder process recording a blast of JointStates that a
helper process (:mod:`of2tools.bench.helpers` ``blast``) sends over Zenoh."""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

from of2 import recording, wire
from of2.bus import Bus, BusConfig

from of2tools.bench.config import Progress, quiet
from of2tools.bench.helpers import BLAST_RATE, launch_helper
from of2tools.bench.procfs import thread_cpu_s


def recorder_throughput(n: int = 100_000, out: Path | None = None, progress: Progress = quiet,
                        rate: float = BLAST_RATE) -> dict[str, Any]:
    """Sustained recording rate (msg/s) and loss for ``n`` JointStates sent to a recorder
    process by another process over Zenoh, with the sim's publisher settings (express,
    real-time priority, reliable, BLOCK) at an even offered load of ``rate`` msg/s
    (0: as fast as it can put them).

    The rate is the messages recorded over the time from the first publication to the
    last message written; lost = sent minus distinct sequence numbers in the MCAP (the
    recorder's own gap count is reported beside it)."""
    from of2tools.deploy.local import LocalServices  # deferred: only this part starts a service of its own

    out = Path(out or tempfile.mkdtemp(prefix="of2-bench-"))
    ns = f"bench-rec-{os.getpid()}"
    trial_id = f"bench-recorder-{os.getpid()}-{time.time_ns()}"  # a file of its own in each run of --repeat
    name = f"{trial_id}.mcap"
    with LocalServices(namespace=ns, out_dir=out, services=("recorder",)) as local:
        # The recorder connects to this endpoint: this process listens, as the sim would.
        with Bus(BusConfig(mode="peer", listen=(local.endpoint,), namespace=ns), source="bench") as bus:
            if bus.wait_alive(["recorder"], timeout=60.0):
                raise RuntimeError(f"the recorder did not come up:\n{local.log_tail('recorder')}")
            bus.request("recorder", "open", {"name": name, "t0_ns": time.time_ns(), "trial_id": trial_id,
                                             "metadata": {"bench": "recorder throughput", "messages": n}})
            rec_pid = local.procs["recorder"].pid if "recorder" in local.procs else None
            cpu0 = thread_cpu_s(rec_pid) if rec_pid else {}
            blaster = launch_helper("blast", local.endpoint, ns, str(n), trial_id, str(rate),
                              log=out / "logs" / "blast.log")
            t_done = None
            last, last_change = -1, time.monotonic()
            while True:
                st = bus.request("recorder", "status", {}, timeout=10.0)
                count = st["channels"].get(wire.JOINT_STATES, {}).get("count", 0)
                now = time.monotonic()
                if count >= n:
                    t_done = time.time()
                    break
                if count != last:
                    last, last_change = count, now
                elif now - last_change > 15.0 and blaster.poll() is not None:
                    break  # nothing more is coming
                progress("recorder blast", count / n)
                time.sleep(0.02)
            cpu1 = thread_cpu_s(rec_pid) if rec_pid else {}
            report, _ = blaster.communicate(timeout=60)
            closed = bus.request("recorder", "close", {"expected": {wire.JOINT_STATES: n}, "wait_s": 5.0},
                                 timeout=60.0)
    sent = json.loads(report.decode().strip().splitlines()[-1])
    seqs = {msg["seq"] for _suffix, _t, msg in recording.iter_messages(closed["path"], (wire.JOINT_STATES,))}
    end = t_done if t_done is not None else time.time()
    recorded = len(seqs)
    # CPU of the recorder process from just before the blast to its last message recorded (all
    # threads: the writer thread's decode, validation and writing, Zenoh's receive threads, the
    # bench's status polls), per message recorded; per thread name beside it.
    threads = {name: cpu1[name] - cpu0.get(name, 0.0) for name in cpu1}
    cpu_us = 1e6 * sum(threads.values()) / recorded if recorded and threads else None
    return {"msgs_per_s": recorded / (end - sent["t_first"]), "lost": sent["sent"] - recorded,
            "publish_msgs_per_s": sent["sent"] / (sent["t_last"] - sent["t_first"]),
            "gaps": closed["channels"][wire.JOINT_STATES]["gaps"], "path": closed["path"],
            "cpu_us_per_msg": cpu_us,
            "cpu_us_per_msg_by_thread": {k: 1e6 * v / recorded for k, v in sorted(threads.items()) if v > 0}
            if recorded else {}}



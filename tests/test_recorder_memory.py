"""The recorder's memory over many trials, in one process and cheaply: the soak's question
(does a long-running recorder grow with every trial?) asked of the recorder alone.

One RecorderService on a real Zenoh session records many short trials (open with the
trial's metadata and the arm model, so the Foxglove 3D channels are derived; JointStates
and the controller's ControllerOutput batches, as wire version 2 sends them, from a second
session; close). After a warm-up, neither Python's heap
(tracemalloc) nor the C heap in use (glibc's mallinfo2, which sums every arena: Zenoh's
Rust side, MuJoCo, zstd) may grow with the trials."""

from __future__ import annotations

import ctypes
import gc
import time
import tracemalloc

import pytest

from of2 import codec, wire
from of2.bus import Bus, BusConfig, free_tcp_port
from of2tools.run.trial import TrialSpec, plan_trial
from services.recorder.service import RecorderService

from .kit import unique_ns, wait_for
from .kit import EXAMPLES, joint_state

WARM_UP, MEASURED, STEPS = 6, 16, 200
# A recorder that keeps 0.2 MB a trial would add 3.2 MB over the measured trials; a fixed
# one stays within these (measured at load 30–40 over 24 trials: Python's heap +19 KiB, the C heap +0.22 MB).
PYTHON_GROWTH_MAX_KIB = 256
C_HEAP_GROWTH_MAX_MB = 1.5


class _MallInfo2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                                 "fsmblks", "uordblks", "fordblks", "keepcost")]


def _c_heap_in_use_mb() -> float | None:
    """Bytes the C allocator has handed out and not had back (all arenas), MB; None off glibc."""
    try:
        fn = ctypes.CDLL("libc.so.6").mallinfo2
    except (OSError, AttributeError):
        return None
    fn.restype = _MallInfo2
    m = fn()
    return (m.uordblks + m.hblkhd) / 2**20


@pytest.mark.slow
def test_the_recorder_does_not_grow_with_the_trials_it_records(tmp_path):
    port = free_tcp_port()
    ns = unique_ns("recmem")
    plan = plan_trial(TrialSpec(duration=0.2, label="recmem"))
    assert plan.model_mjcf, "the trial's arm model is what makes the recorder derive 3D channels"
    rbus = Bus(BusConfig(listen=(f"tcp/127.0.0.1:{port}",), namespace=ns), source="recorder")
    rec = RecorderService(rbus, tmp_path)
    pbus = Bus(BusConfig(connect=(f"tcp/127.0.0.1:{port}",), namespace=ns), source="sim")
    try:
        states, output = pbus.publisher(wire.JOINT_STATES), pbus.publisher(wire.CONTROLLER_OUTPUT)
        sample = dict(EXAMPLES["ControllerOutput"]["samples"][1])  # telemetry and reference of a step
        marks: dict[str, tuple[float, float | None]] = {}
        for trial in range(WARM_UP + MEASURED):
            tid = f"recmem-{trial}"
            rec.op_open({"name": f"{tid}.mcap", "t0_ns": time.time_ns(), "trial_id": tid,
                         "metadata": plan.metadata, "model": plan.model_mjcf})
            for k0 in range(0, STEPS, wire.OUTPUT_BATCH):
                ks = range(k0, min(k0 + wire.OUTPUT_BATCH, STEPS))
                for k in ks:
                    states.put_bytes(codec.encode(joint_state(k, k * 0.001, tid)))
                output.put_bytes(codec.encode({"trial_id": tid,
                                               "samples": [{**sample, "seq": k, "t": k * 0.001} for k in ks]}))
            writer = rec._writer
            assert wait_for(lambda: all(writer.stats[c].count >= STEPS
                                        for c in (wire.JOINT_STATES, wire.TELEMETRY, wire.REFERENCE)), 60.0)
            del writer  # the test must not be what keeps a trial's writer alive
            closed = rec.op_close({"wait_s": 0})
            assert closed["channels"][wire.JOINT_STATES]["count"] == STEPS
            (tmp_path / f"{tid}.mcap").unlink()
            if trial + 1 == WARM_UP:
                gc.collect()
                tracemalloc.start()
                marks["start"] = (tracemalloc.get_traced_memory()[0], _c_heap_in_use_mb())
        gc.collect()
        marks["end"] = (tracemalloc.get_traced_memory()[0], _c_heap_in_use_mb())
    finally:
        tracemalloc.stop()
        rec.close()
        pbus.close()
        rbus.close()
    python_kib = (marks["end"][0] - marks["start"][0]) / 1024
    assert python_kib <= PYTHON_GROWTH_MAX_KIB, f"Python's heap grew {python_kib:.0f} KiB over {MEASURED} trials"
    if marks["start"][1] is None:
        pytest.skip("no glibc mallinfo2 here: the C heap was not measured")
    c_mb = marks["end"][1] - marks["start"][1]
    assert c_mb <= C_HEAP_GROWTH_MAX_MB, f"the C heap in use grew {c_mb:.2f} MB over {MEASURED} trials"

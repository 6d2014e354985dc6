"""What ``of2 bench`` measures and for how long: its parts and :class:`BenchConfig`."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable

PARTS = ("steps", "inprocess", "zenoh", "lockstep", "realtime", "recorder", "controllers", "scale")
SERVICE_NAMES = ("sim", "controller", "recorder")
# The scale part: extra viewers subscribed to <ns>/** beside a short lockstep trial, and
# ping-pong payload sizes (bytes; 541 is a JointState).
SCALE_VIEWERS = (0, 1, 4)
SCALE_PAYLOADS = (541, 2048, 8192, 32768)
# A 20 s trial (the paper's length) for the in-process engine's trials per hour per core.
TRIAL_S = 20.0


@dataclass(frozen=True)
class BenchConfig:
    """What to measure and for how long.

    Attributes:
        lockstep_s: simulated length of the lockstep and in-process trials (s).
        realtime_s: length of the realtime trial (s of wall and sim time).
        rtt_samples: ping-pong round trips timed (after a warm-up).
        recorder_messages: JointStates blasted at the recorder.
        step_samples: law steps per timing batch (5 batches; the median is reported).
        parts: which of :data:`PARTS` to run; the others report None.
        out_dir: where trial recordings and service logs go (default: a temporary folder).
        rt_priority: run the loop's processes (sim, controller and the ping-pong pair)
            under SCHED_FIFO at this priority (``OF2_RT_PRIORITY``, see
            :func:`of2.service.realtime_priority`); None: the services' default
            (SCHED_FIFO :data:`of2.service.DEFAULT_RT_PRIORITY` where permitted); 0:
            ordinary scheduling.
        cpu_affinity: ``OF2_CPU_AFFINITY`` for the services and helpers (``auto``, ``off`` or a
            CPU list, see :func:`of2.service.cpu_affinity`); None: the default (auto).
        scale_s: simulated length of each short lockstep trial of the scale part (s).
        idle_s: how long the idle services are watched for ``idle_cpu_percent`` (s).
    """

    lockstep_s: float = 20.0
    realtime_s: float = 60.0
    rtt_samples: int = 5000
    recorder_messages: int = 100_000
    step_samples: int = 20_000
    parts: tuple[str, ...] = PARTS
    out_dir: Path | None = None
    rt_priority: int | None = None
    cpu_affinity: str | None = None
    scale_s: float = 2.0
    idle_s: float = 10.0

    def __post_init__(self) -> None:
        if self.rt_priority is not None and not (isinstance(self.rt_priority, int) and 0 <= self.rt_priority <= 98):
            raise ValueError(f"rt_priority must be an integer in 0..98 (0: ordinary scheduling), not {self.rt_priority!r}")
        if self.cpu_affinity is not None and not isinstance(self.cpu_affinity, str):
            raise ValueError(f"cpu_affinity must be 'auto', 'off' or a CPU list, not {self.cpu_affinity!r}")
        unknown = set(self.parts) - set(PARTS)
        if unknown:
            raise ValueError(f"unknown bench part(s) {sorted(unknown)}; known: {', '.join(PARTS)}")
        for name in ("lockstep_s", "realtime_s", "scale_s", "idle_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.01 <= v <= 3600):
                raise ValueError(f"{name} must be a duration in [0.01, 3600] s, not {v!r}")
        for name in ("rtt_samples", "recorder_messages", "step_samples"):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 10):
                raise ValueError(f"{name} must be an integer ≥ 10, not {v!r}")

    @classmethod
    def quick(cls, **changes: Any) -> "BenchConfig":
        """Shorter runs for a smoke test (CI): 5 s lockstep, 10 s realtime."""
        return replace(cls(lockstep_s=5.0, realtime_s=10.0, rtt_samples=2000, recorder_messages=20_000,
                           step_samples=5000, scale_s=1.0, idle_s=5.0), **changes)


Progress = Callable[[str, float], None]  # (stage description, fraction done 0..1)


def quiet(_stage: str, _fraction: float) -> None:
    pass


"""Following a running trial: the sim's progress, the services' tokens and health signal.

:func:`follow_trial` is what :class:`of2tools.run.trial.TrialLifecycle` does between starting
a trial and closing its recording (docs/design.md, "Timing", says what it decides in each mode).
"""

from __future__ import annotations

import queue
import time
from typing import Callable

from of2 import vocab, wire
from of2.bus import Bus
from of2.errors import ControlError, ServiceUnavailable, TrialFailed
from of2.health import HEALTH_DEADLINE_S, HealthWatch

# Realtime: the controller is declared hung (a fault of the trial) after this long without
# answering a status request within health.HEALTH_DEADLINE_S, its liveliness token still up;
# when it answers again it is re-armed. (Lockstep waits on it instead: see _follow.)
HUNG_AFTER_S = 2.0
# The orchestrator backs up the lockstep sim's own judgement of the controller: it stops the
# trial when the controller has been silent this long beyond the health limit (a probe in
# flight takes up to HEALTH_DEADLINE_S, the sim's own decision comes first).
BACKUP_MARGIN_S = 2.0

def follow_trial(bus: Bus, duration: float, progress, service_check, *, rearm: Callable[[], None] | None = None,
            watch: dict | None = None, services: tuple[str, ...] = wire.SERVICES) -> dict:
    """Poll the sim until its trial is done; return the sim's summary.

    Meanwhile it watches the services' liveliness tokens and their health signal
    (:mod:`of2.health`: a ``status`` answered within its deadline) of the controller and the
    recorder. What happens depends on the timing (``watch["timing"]``; docs/design.md, "Timing"):

    * **lockstep**: the sim waits for each command as long as the controller is alive and
      answers, and judges it itself; this backs it up (a sim must not wait on a dead
      controller, and a sim whose orchestrator died does not). A controller whose token
      goes fails the trial at once; one silent for ``watch["health_limit"]`` plus
      :data:`BACKUP_MARGIN_S` too. A trial the sim failed (its summary's ``failed``) fails here.
    * **realtime**: the sim's own watchdog holds the arm. A controller that goes, or stays
      silent for :data:`HUNG_AFTER_S` with its token up, is a fault of the trial, noted in
      ``watch["faults"]``; when it is back or answers again, ``rearm()`` configures and starts
      it again for this trial and the sim leaves its hold at its first valid command.

    In every mode a recorder that goes (its token, or silent past the health limit) or
    reports ``write_failed`` (disk full) stops the trial at once, the arm holding: the data
    would be lost. The sim itself must keep answering its status requests (within the
    health limit). ``watch["present"]`` says whether the controller is there at the end;
    ``watch["recorder_lost"]`` is set when the recorder went.

    Raises:
        TrialFailed: the recording failed or its recorder went, a lockstep controller was lost,
            the sim failed the trial or stopped answering.
    """
    watch = watch if watch is not None else {"faults": [], "present": True}
    seen: "queue.SimpleQueue[tuple[str, bool, float]]" = queue.SimpleQueue()
    token_sub = bus.watch_alive(lambda name, up: seen.put((name, up, time.monotonic())))
    try:
        with HealthWatch(bus, [s for s in ("controller", "recorder") if s in services]) as health:
            return _follow_sim(bus, duration, progress, service_check, rearm, watch, seen, health)
    finally:
        try:
            token_sub.undeclare()
        except Exception:
            pass


def _stop_sim(bus: Bus) -> None:
    try:
        bus.request("sim", "stop", {}, timeout=5.0)
    except (ServiceUnavailable, ControlError):
        pass  # the lifecycle's abort path tries again


def _rearm(rearm: Callable[[], None] | None, note: str, t_sim: float) -> str:
    if rearm is None:
        return note
    try:
        rearm()
        return note + f"; configured and started again at t≈{t_sim:.3f} s"
    except (ServiceUnavailable, ControlError) as exc:
        return note + f"; could not re-arm it: {exc}"


def _fail(bus: Bus, t_sim: float, why: str, then: str) -> TrialFailed:
    """Stop the sim (the arm holds) and the error that says why."""
    _stop_sim(bus)
    return TrialFailed(f"the trial was stopped at t≈{t_sim:.3f} s (sim time), the arm holding its angles, "
                       f"because {why}. {then}")


def recording_failed(bus: Bus, t_sim: float, failed: dict) -> TrialFailed:
    """The error of a recorder that reports ``write_failed`` (its status: text, folder)."""
    return _fail(bus, t_sim, failed["text"], f"Free space in {failed['folder']} (or choose another --out) and run "
                 "the trial again.")


def _recorder_lost(bus: Bus, watch: dict, t_sim: float, why: str) -> TrialFailed:
    watch["recorder_lost"] = True
    watch["faults"].append(f"recorder lost at t≈{t_sim:.3f} s: {why}")
    return _fail(bus, t_sim, f"the recorder {why}", "Nothing more of this trial can be recorded: recover the "
                 "partial file with `of2 recover IN OUT` once the recorder's folder is reachable, restart the "
                 "recorder (of2 up, or docker compose up) and run the trial again.")


def _follow_sim(bus: Bus, duration: float, progress, service_check, rearm, watch: dict, seen,
                health: HealthWatch) -> dict:
    lockstep = watch.get("timing", "lockstep") == "lockstep"
    limit = float(watch.get("health_limit", vocab.HEALTH_LIMIT.default))
    gone: dict[str, float] = {}
    hung_at: float | None = None  # realtime: when the controller was declared hung (monotonic)
    sim_ok = time.monotonic()  # when the sim last answered status
    t_sim = 0.0
    while True:
        if service_check is not None:
            service_check()
        failed = health.reply("recorder").get("write_failed") if health.watches("recorder") else None
        if failed:  # data is being lost: stop now, the arm holds
            watch["faults"].append(f"recording failed at t≈{t_sim:.3f} s: {failed['text']}")
            raise recording_failed(bus, t_sim, failed)
        if health.watches("recorder") and "recorder" not in gone and health.silent_for("recorder") > limit:
            raise _recorder_lost(bus, watch, t_sim, f"has not answered a health probe for "
                                 f"{health.silent_for('recorder'):.1f} s (health limit {limit:g} s)")
        if health.watches("controller") and watch["present"] and "controller" not in gone:
            silent = health.silent_for("controller")
            if lockstep:
                if silent > limit + BACKUP_MARGIN_S:
                    raise _fail(bus, t_sim, f"the controller has not answered a health probe for {silent:.1f} s "
                                f"(health limit {limit:g} s; its process is alive but stopped, deadlocked or "
                                "stalled)", "Check the controller (of2 status), restart it if need be, and run "
                                "the trial again.")
            elif hung_at is None and silent >= HUNG_AFTER_S:
                hung_at = time.monotonic() - silent
                watch["faults"].append(f"controller stopped answering at t≈{t_sim:.3f} s (sim time): no reply to "
                                       f"status for {silent:.1f} s while its liveliness token stayed up "
                                       "(stopped, deadlocked or stalled); the sim's watchdog holds the arm")
            elif hung_at is not None and silent < HUNG_AFTER_S:
                note = _rearm(rearm, f"controller answering again after {time.monotonic() - hung_at:.1f} s", t_sim)
                watch["faults"].append(note)
                hung_at = None
        while True:
            try:
                name, up, when = seen.get_nowait()
            except queue.Empty:
                break
            if not up and name not in gone and name in wire.SERVICES:
                gone[name] = when
                if name == "recorder":
                    raise _recorder_lost(bus, watch, t_sim, "is gone (its liveliness token went away: the process "
                                         "was killed or lost the bus)")
                watch["faults"].append(f"{name} lost at t≈{t_sim:.3f} s (sim time)")
                if name == "controller":
                    watch["present"] = False
                    if lockstep:
                        raise _fail(bus, t_sim, "the controller is gone (its liveliness token went away: the "
                                    "process exited or lost the bus)", "Restart it (of2 up, or docker compose "
                                    "up) and run the trial again.")
            elif up and name in gone:
                away = when - gone.pop(name)
                if name == "controller":
                    watch["present"] = True
                    hung_at = None
                    if health.watches("controller"):
                        health.restart_clock("controller")
                    watch["faults"].append(_rearm(rearm, f"controller back after {away:.1f} s", t_sim))
                else:
                    watch["faults"].append(f"{name} back after {away:.1f} s")
        try:
            st = bus.request("sim", "status", {}, timeout=HEALTH_DEADLINE_S)
        except ServiceUnavailable:
            if time.monotonic() - sim_ok > limit:
                raise _fail(bus, t_sim, f"the sim has not answered a status request for "
                            f"{time.monotonic() - sim_ok:.1f} s (health limit {limit:g} s)",
                            "Check the sim (of2 status) and run the trial again.") from None
            continue
        sim_ok = time.monotonic()
        summ = st["summary"]
        t_sim = float(summ.get("t", 0.0))
        if progress is not None:
            progress(summ.get("t", 0.0), duration)
        if summ.get("done"):
            if summ.get("failed"):
                raise TrialFailed(f"the sim stopped the trial at t≈{t_sim:.3f} s (sim time), the arm holding "
                                  f"its angles, because {summ['failed']}. Check the controller (of2 status), "
                                  "restart it if need be, and run the trial again.")
            return summ
        time.sleep(0.1)

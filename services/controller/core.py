"""The controller's configure and per-state answer, without the bus.

The controller service (services/controller/service.py) and the tools' in-process trial
engine (of2tools/run/inprocess.py) both call these, so a trial gives the same commands whichever
ran it: :func:`configure` turns a ``configure`` request's params into a ready law, and
:class:`Answerer` answers one state after another (the law's reset at the first state, the
reference at the state's time with its prefetch, the clip to the effort or joint limits,
the telemetry).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from of2 import controllers, robot, vocab, wire
from of2.jit import BOOL, VEC, kernel

from .trajectories import from_spec

# The law signals ControllerTelemetry carries (schemas/ControllerTelemetry.json); others are dropped.
TELEMETRY_SIGNALS = frozenset(("e", "e_f", "r_f", "p", "tau_d_hat", "sgn"))
MAX_MODEL_CHARS = 1 << 20  # a nominal model's MJCF text (≈ 10 kB for the arm)
_NEG_EFFORT_LIMIT = -robot.EFFORT_LIMIT
_SHAPE = (robot.N_JOINTS,)


def _clip_finite_into(x, lo, hi):
    """False, with ``x`` unchanged, if any element of ``x`` is not finite; else clip ``x`` to
    [``lo``, ``hi``] element-wise in place (np.minimum(np.maximum(x, lo), hi) for finite x)
    and True. All (7,) float64."""
    n = x.shape[0]
    for j in range(n):
        if not math.isfinite(x[j]):
            return False
    for j in range(n):
        v = x[j]
        if v < lo[j]:
            v = lo[j]
        if v > hi[j]:
            v = hi[j]
        x[j] = v
    return True


_clip_finite_into = kernel(BOOL(VEC, VEC, VEC))(_clip_finite_into)


def clip_effort(cmd: np.ndarray) -> bool:
    """A torque command clipped to ±of2.robot.EFFORT_LIMIT (N·m) in place, if it is finite.

    Returns False, leaving ``cmd`` alone, when any element is NaN or infinite (never send it),
    else True. A (7,) float64 C-contiguous writable array takes one compiled call; anything
    else the numpy path (which refuses any shape but (7,) with a ValueError).
    """
    if type(cmd) is np.ndarray and cmd.shape == _SHAPE:
        try:
            return _clip_finite_into(cmd, _NEG_EFFORT_LIMIT, robot.EFFORT_LIMIT)
        except TypeError:  # another dtype or layout, or read-only: the numpy path below
            pass
    # cmd·cmd is finite for any sane command (one dot product); only when it is not does
    # the exact element-wise test decide.
    if not math.isfinite(cmd.dot(cmd)) and not np.isfinite(cmd).all():
        return False
    # = np.clip for a finite command, in place (it is ours); out= also refuses any shape but (7,)
    np.maximum(cmd, _NEG_EFFORT_LIMIT, out=cmd)
    np.minimum(cmd, robot.EFFORT_LIMIT, out=cmd)
    return True


@dataclass(frozen=True)
class Configured:
    """A configured controller.

    Attributes:
        kind: the plug-in's registered name.
        law: the law (an :class:`of2.controllers.Controller`).
        mode: the JointCommand mode it commands in (``wire.*_MODE``).
        trajectory: the reference it follows.
        dt: its control period (s).
        trial_id: the trial it answers states of.
        reply: what ``configure`` answers (gains, trajectory spec, mode names, …).
    """

    kind: str
    law: Any
    mode: int
    trajectory: Any
    dt: float
    trial_id: str
    reply: dict


def configure(params: dict) -> Configured:
    """The law a ``configure`` request asks for (``controller``, ``gains``, ``trajectory``,
    ``pid_mode``, ``dt``, ``model`` for a law that needs the nominal model, ``trial_id``).

    Raises:
        ValueError (of2.controllers.ControllerError among them): an unknown controller,
            refused gains, a missing model, or a plug-in that fails to configure.
    """
    kind = params.get("controller", vocab.CONTROLLER.default)
    cls = controllers.load(kind)  # UnknownController / ControllerError: a ValueError, answered as such
    traj = from_spec(params.get("trajectory") or {"kind": "elbow_sine"})
    pid_mode = vocab.PID_MODE.check(params.get("pid_mode", vocab.PID_MODE.default))
    gains = params.get("gains") or {}
    if kind == "pid" and isinstance(gains, dict) and "mode" not in gains:
        gains = {**gains, "mode": pid_mode}  # configure's pid_mode is the PID's mode unless its gains name one
    gains = controllers.validate_params(cls, gains)
    model = params.get("model")
    if cls.NEEDS_MODEL:
        if not isinstance(model, str) or not 0 < len(model) <= MAX_MODEL_CHARS:
            raise ValueError(f"controller {kind!r} needs the nominal model: pass its MJCF text "
                             f"(at most {MAX_MODEL_CHARS} characters) as 'model'")
    else:
        model = None
    ctx = controllers.ControllerContext(dt=params.get("dt", 0.001), model_mjcf=model)
    try:
        law = cls(gains, ctx)  # refused params change nothing
        mode = controllers.check_mode(law, kind)
    except controllers.ControllerError:
        raise
    except Exception as exc:  # a plug-in's own failure, answered with its name
        raise controllers.ControllerError(f"controller {kind!r} could not be configured: "
                                          f"{type(exc).__name__}: {exc}") from exc
    reply = {"controller": kind, "gains": gains, "trajectory": traj.to_spec(), "pid_mode": pid_mode,
             "mode": wire.MODE_NAMES[mode], "reads_velocity": cls.READS_VELOCITY, "needs_model": cls.NEEDS_MODEL}
    return Configured(kind=kind, law=law, mode=mode, trajectory=traj, dt=ctx.dt,
                      trial_id=str(params.get("trial_id", ""))[:128], reply=reply)


class Answerer:
    """Answers the states of one trial with a configured law.

    Per state: :meth:`command` (the critical path: reference, the law's step, the clip),
    then, once the command is out, :meth:`sample` (telemetry and reference) and
    :meth:`prefetch` (the reference for the next state's time). :meth:`start` arms it for a new trial (the law is reset
    with the first state's q and q_d).
    """

    __slots__ = ("kind", "law", "mode", "torque", "trajectory", "dt", "_step", "_fresh", "_tel_ok", "_next_ref")

    def __init__(self, cfg: Configured):
        self.kind, self.law, self.mode = cfg.kind, cfg.law, cfg.mode
        self.torque = cfg.mode == wire.TORQUE_MODE
        self.trajectory, self.dt = cfg.trajectory, cfg.dt
        self._step = cfg.law.step  # its bound step method, looked up once
        self._fresh = True
        self._tel_ok = False
        self._next_ref = None  # (t, TrajectorySample) prepared for the next state

    def start(self) -> None:
        """A new trial: reset the law at its first state, check the telemetry names again."""
        self._fresh = True
        self._tel_ok = False
        self._next_ref = None

    def command(self, t: float, q: np.ndarray):
        """(reference, command) for the state at ``t`` (s) with joint positions ``q`` (rad, (7,)).

        The command is the law's (7,) float64 array clipped to the effort limits (torque
        mode, in place) or to the joint limits (position modes); None when the law gave a
        non-finite command (never send it). A plug-in's exception propagates.
        """
        nxt = self._next_ref
        # The reference for this t was computed after the previous answer, off the critical
        # path, if t is exactly the time predicted then; otherwise compute it now.
        ref = nxt[1] if nxt is not None and nxt[0] == t else self.trajectory.sample(t)
        if self._fresh:
            self.law.reset(q, ref.q)
            self._fresh = False
        cmd = self._step(t, q, ref)
        if self.torque:
            return (ref, cmd) if clip_effort(cmd) else (ref, None)
        # cmd·cmd is finite for any sane command (one dot product); only when it is not does
        # the exact element-wise test decide.
        if not math.isfinite(cmd.dot(cmd)) and not np.isfinite(cmd).all():
            return ref, None
        if cmd.shape != (7,):
            raise ValueError(f"step() returned shape {cmd.shape}, not (7,)")
        return ref, np.clip(cmd, robot.POSITION_LOWER, robot.POSITION_UPPER)

    def telemetry(self, q: np.ndarray, q_d: np.ndarray, cmd_l: list) -> dict:
        """The ControllerTelemetry fields of the answer just given (without seq, t, trial_id)."""
        try:
            tel = self.law.telemetry()
            if not self._tel_ok:  # checked on the first step: a law whose names all fit is trusted after
                if tel.keys() <= TELEMETRY_SIGNALS:
                    self._tel_ok = True
                else:
                    tel = {n: v for n, v in tel.items() if n in TELEMETRY_SIGNALS}
        except Exception:  # a plug-in's telemetry is optional; its command has gone out already
            tel = {}
        if "e" not in tel:
            tel = {"e": (q_d - q).tolist(), **tel}
        if self.torque:
            return {"controller": self.kind, **tel, "tau": cmd_l, "mode": self.mode, "command": cmd_l}
        return {"controller": self.kind, **tel, "mode": self.mode, "command": cmd_l}

    def sample(self, k: int, t: float, q: np.ndarray, ref, cmd_l: list) -> dict:
        """The ControllerOutput sample of the answer just given to state ``k`` at ``t``: its
        telemetry, then the reference's ``q_d`` and, where the trajectory gives it, ``qd_d``
        (absent, not null, otherwise: Foxglove-compatible viewers cannot parse a null)."""
        sample = {"seq": k, "t": t, **self.telemetry(q, ref.q, cmd_l), "q_d": ref.q.tolist()}
        if ref.qd is not None:
            sample["qd_d"] = ref.qd.tolist()
        return sample

    def prefetch(self, t: float) -> None:
        """Evaluate the reference for the next state's time while the sim steps.

        The sim's clock advances by ``t + dt`` in float64 (MuJoCo: ``time += timestep``),
        so the prediction is exact; :meth:`command` uses it only when the state's t is
        equal to it, bit for bit, so the result never differs from evaluating afresh.
        """
        t_next = t + self.dt
        try:
            self._next_ref = (t_next, self.trajectory.sample(t_next))
        except ValueError:  # outside what the trajectory can say: leave it to the next answer
            self._next_ref = None

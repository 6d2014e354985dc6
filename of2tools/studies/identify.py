"""``of2 identify``: measure a joint's damping, dry friction, spring and inertia from a recording.

The experiment is the ``excite`` controller (services/controller/laws/excite.py): torque
steps u(t) on one joint in zero-G torque mode against a virtual spring of known stiffness
k_v toward its start angle q_c, the other joints held. One trial per tested joint, run
through the same services (or the in-process engine) and recorded to MCAP like any trial.

The model of the tested joint, x = q − q_c (rad), v = ẋ (rad/s), is one rigid body

    J ẍ = u(t) + d − k x − b v − F_c sgn(v)           (stuck while v = 0 and |u + d − k x| ≤ F_c)

with J the joint's effective inertia at the pose (kg·m², the link's and the motor's as the
torque loop lets it through), b the viscous damping (N·m·s/rad), F_c the Coulomb friction
(N·m), k the effective spring (N·m/rad: the virtual spring k_v plus whatever the robot's
gravity model leaves over, whose share k − k_v is reported as the residual spring) and d
a constant torque offset (N·m). Everything the robot adds in zero-G besides friction and
damping (gravity-model error, the S1 spring) enters k and d.

The fit: a linear equation-error regression on Savitzky–Golay derivatives gives the start,
then :func:`scipy.optimize.least_squares` (trust-region reflective, bounds J > 0, b ≥ 0,
F_c ≥ 0) fits the *simulated* response (output error) to the measured angles of the whole
schedule, from the recorded initial state, integrated on the recording's own time stamps
with the stick–slip rule above. Output error rather than equation error because the
regression's derivatives amplify the encoder's quantisation and its friction column is
ill-defined near v = 0; scipy rather than an identification library because the model is
five physical parameters of one nonlinear ODE with a discontinuity, which general
system-identification packages (linear ARX/state-space or SINDy-style sparse regressions)
do not fit as such, and least_squares gives bounds and the Jacobian for standard errors.
Standard errors are the formal ones, s²(JᵀJ)⁻¹ with s² the residual variance: they assume
white residuals and so are a lower bound.

Joint order [s0, s1, e0, e1, w0, w1, w2]; rad, rad/s, N·m, N·m/rad, N·m·s/rad, kg·m², s.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import savgol_filter

from of2 import controllers
from of2.jit import F64, VEC, VOID, kernel
from of2.recording import TrialData
from of2.robot import JOINTS
# AMPLITUDE: the default steps, which `of2 identify --amplitude-scale` scales
from services.controller.laws.excite import AMPLITUDE, schedule_times, step_torque  # noqa: F401

from of2tools.run.trial import TrialSpec

CONTROLLER = "excite"
# Baxter's neutral pose (baxter_interface Limb.move_to_neutral: "the center of their joint ranges").
NEUTRAL_POSE = (0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0)
TAIL_S = 0.5  # the trial runs this long past the schedule's end
PARAM_NAMES = ("inertia", "damping", "coulomb", "spring", "offset")
UNITS = {"inertia": "kg·m²", "damping": "N·m·s/rad", "coulomb": "N·m", "spring": "N·m/rad", "offset": "N·m"}
MOVED_MIN_RAD = 0.005  # a tested joint that never moved this far tells nothing of its damping
_BOUNDS = (np.array([1e-5, 0.0, 0.0, 1e-3, -50.0]), np.array([100.0, 200.0, 50.0, 1e4, 50.0]))


class IdentifyError(ValueError):
    """An identification that cannot be planned or fitted."""


def identify_specs(joints: tuple[str, ...], *, pose: tuple[float, ...] = NEUTRAL_POSE, gains: dict | None = None,
                   base: dict | None = None) -> list[TrialSpec]:
    """One trial per tested joint: the ``excite`` controller holding ``pose``.

    Args:
        joints: tested joints, names from ``s0 … w2``.
        pose: start angles (rad, 7), held by every joint but the tested one.
        gains: ``excite`` parameters other than ``joint`` (stiffness, amplitude, …).
        base: further TrialSpec fields (actuator, timing, interface, effects, robot_params, …).

    Raises:
        IdentifyError: an unknown joint, or parameters/fields the controller or TrialSpec refuses.
    """
    if not joints:
        raise IdentifyError("name at least one joint to identify (s0 … w2)")
    bad = [j for j in joints if j not in JOINTS]
    if bad or len(set(joints)) != len(joints):
        raise IdentifyError(f"joints must be distinct names from {', '.join(JOINTS)}, not {', '.join(joints)}")
    gains = dict(gains or {})
    if "joint" in gains:
        raise IdentifyError("the tested joint is chosen by `joints`, not by the gains")
    specs = []
    cls = controllers.load(CONTROLLER)
    for j in joints:
        g = {**gains, "joint": j}
        try:
            full = controllers.validate_params(cls, g)
        except controllers.ControllerError as exc:
            raise IdentifyError(str(exc)) from None
        t_end = float(schedule_times(full["lead_in"], full["segment"], full["levels"])[-1])
        try:
            specs.append(TrialSpec(**{"kind": "identify", "controller": CONTROLLER, "gains": g, "q0": tuple(pose),
                                      "trajectory": {"kind": "hold", "q": list(pose)},
                                      "duration": round(t_end + TAIL_S, 6), "label": f"identify-{j}",
                                      **(base or {})}))
        except ValueError as exc:
            raise IdentifyError(str(exc)) from None
    return specs


# --------------------------------------------------------------------------- the model

def _simulate(inertia: float, damping: float, coulomb: float, spring: float, offset: float,
              t: np.ndarray, u: np.ndarray, x: np.ndarray) -> None:
    """Integrate the joint model on the time stamps ``t`` (s) with torque ``u`` (N·m) held
    over each interval; ``x[0]`` (and ``x[1]``, for the initial velocity) are the initial
    angles; writes the angles into ``x`` (semi-implicit Euler: the damping implicit, the
    stick–slip rule of the module docstring)."""
    n = t.shape[0]
    if n < 2:
        return
    v = (x[1] - x[0]) / (t[1] - t[0]) if t[1] > t[0] else 0.0
    for i in range(n - 1):
        dt = t[i + 1] - t[i]
        if dt <= 0.0:
            x[i + 1] = x[i]
            continue
        f = u[i] + offset - spring * x[i]
        if v == 0.0:
            if abs(f) <= coulomb:
                x[i + 1] = x[i]
                continue
            s = 1.0 if f > 0.0 else -1.0
            vn = dt * (f - coulomb * s) / (inertia + dt * damping)
        else:
            s = 1.0 if v > 0.0 else -1.0
            vn = (inertia * v + dt * (f - coulomb * s)) / (inertia + dt * damping)
            if vn * s < 0.0:
                vn = 0.0
        v = vn
        x[i + 1] = x[i] + dt * v


simulate = kernel(VOID(F64, F64, F64, F64, F64, VEC, VEC, VEC))(_simulate)


def response(theta: np.ndarray, t: np.ndarray, u: np.ndarray, x01: tuple[float, float]) -> np.ndarray:
    """The model's angles x(t) (rad, (N,)) for parameters ``theta`` (:data:`PARAM_NAMES`)."""
    x = np.zeros(t.shape[0])
    x[0], x[1] = x01
    simulate(*(float(v) for v in theta), np.ascontiguousarray(t, dtype=float), np.ascontiguousarray(u, dtype=float), x)
    return x


# --------------------------------------------------------------------------- the fit

@dataclass
class JointFit:
    """The identified parameters of one joint, with what they came from.

    Attributes:
        joint: name (``s0`` … ``w2``).
        inertia, damping, coulomb, spring, offset: the fitted values (units in :data:`UNITS`).
        stderr: formal standard error of each (same keys).
        virtual_spring: k_v the controller applied (N·m/rad); ``spring − virtual_spring`` is
            the residual spring of the robot at this pose.
        rms_rad: RMS of the output error (rad); ``travel_rad`` the largest |x| measured.
        samples: points fitted; ``window`` (t_start, t_end) s.
        stopped_at: sim time at which a guard ended the excitation, or None.
        moved: the joint travelled at least :data:`MOVED_MIN_RAD`; when not, nothing but a lower
            bound on friction is known and the values are not usable.
        pose: the start angles (rad, 7); ``recording`` the MCAP it was fitted from.
        command_lag_s, applied_share: how late the robot applied the commands (the lag at which the
            torque the robot reports applying best matches one sent, s) and the share of states whose
            reported torque is one sent; None where the recording has no reported torques. The model
            applies each command at once: a lag of tens of ms (a loaded workstation) biases the fit.
    """

    joint: str
    inertia: float
    damping: float
    coulomb: float
    spring: float
    offset: float
    stderr: dict[str, float]
    virtual_spring: float
    rms_rad: float
    travel_rad: float
    samples: int
    window: tuple[float, float]
    stopped_at: float | None
    moved: bool
    pose: list[float]
    recording: str = ""
    command_lag_s: float | None = None
    applied_share: float | None = None
    curves: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    @property
    def inertia_at_bound(self) -> bool:
        """The inertia sits on the fit's lower bound: the response looked first-order, and damping
        and dry friction may have traded off against each other (a soft, creeping friction does that)."""
        return self.inertia <= 1.01 * float(_BOUNDS[0][0])

    @property
    def residual_spring(self) -> float:
        return self.spring - self.virtual_spring

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("curves")
        d["residual_spring"] = self.residual_spring
        d["inertia_at_bound"] = self.inertia_at_bound
        d["window"] = list(self.window)
        return d


def excitation_params(data: TrialData) -> dict[str, Any]:
    """The ``excite`` controller's parameters of a recording (defaults filled in).

    Raises:
        IdentifyError: the recording is not an identification trial.
    """
    spec = data.spec or {}
    if spec.get("controller") != CONTROLLER:
        raise IdentifyError(f"{data.path}: not an identification trial (controller {spec.get('controller')!r}, "
                            f"not {CONTROLLER!r}); record one with `of2 identify`")
    gains = data.trial.get("gains") or spec.get("gains") or {}
    try:
        return controllers.validate_params(controllers.load(CONTROLLER), gains)
    except controllers.ControllerError as exc:
        raise IdentifyError(f"{data.path}: {exc}") from None


def _stop_time(data: TrialData, j: int, p: dict, q_c: float, t_sched: np.ndarray) -> float | None:
    """When the recorded commands of joint ``j`` stop following k(q_c − q) + u(t): a guard tripped."""
    cmd = data.commands.get("command")
    seq = data.commands.get("seq")
    if cmd is None or len(cmd) == 0:
        return None
    idx = np.searchsorted(data.seq, seq)
    ok = (idx < len(data.seq))
    idx, cmd = idx[ok], cmd[ok]
    t = data.t[idx]
    expect = p["stiffness"][j] * (q_c - data.q[idx, j]) + step_torque(t, p["amplitude"][j], p["lead_in"],
                                                                         p["segment"], p["levels"])
    inside = (t >= t_sched[0]) & (t < t_sched[-1])
    off = inside & (np.abs(cmd[:, j] - expect) > 1e-6 * (1.0 + np.abs(expect)))
    return float(t[np.argmax(off)]) if off.any() else None


def fit_recording(data: TrialData) -> JointFit:
    """Fit the joint model to one identification trial (see the module docstring).

    Raises:
        IdentifyError: not an identification trial, or too few samples to fit.
    """
    p = excitation_params(data)
    j = JOINTS.index(p["joint"])
    pose = [float(v) for v in (data.spec or {}).get("q0", NEUTRAL_POSE)]
    q_c = pose[j]
    t_sched = schedule_times(p["lead_in"], p["segment"], p["levels"])
    amp, k_v = float(p["amplitude"][j]), float(p["stiffness"][j])
    stopped = _stop_time(data, j, p, q_c, t_sched)
    t_hi = stopped if stopped is not None else float(t_sched[-1])
    sel = (data.t >= t_sched[0] - 0.05) & (data.t <= t_hi)
    t = np.ascontiguousarray(data.t[sel], dtype=float)
    if t.size < 50:
        raise IdentifyError(f"{data.path}: only {t.size} joint states inside the excitation of {p['joint']}; "
                            "the trial ended (or a guard tripped) before the schedule ran")
    x = np.ascontiguousarray(data.q[sel, j] - q_c, dtype=float)
    u_t = step_torque(t, amp, p["lead_in"], p["segment"], p["levels"])
    # u over [t_i, t_{i+1}) is the command answering state i: the schedule at t_i
    u = np.ascontiguousarray(u_t, dtype=float)
    travel = float(np.max(np.abs(x)))
    theta0 = _initial_guess(t, x, u, k_v)
    x01 = (float(x[0]), float(x[1]))

    def residual(theta: np.ndarray) -> np.ndarray:
        return response(theta, t, u, x01) - x

    scale = np.maximum(np.abs(theta0), [1e-3, 1e-2, 1e-2, 1e-1, 1e-2])
    sol = least_squares(residual, theta0, bounds=_BOUNDS, x_scale=scale, diff_step=1e-4, method="trf",
                        xtol=1e-10, ftol=1e-10, max_nfev=400)
    # A second start from the other side of dry friction (none, and twice the first fit's) keeps a
    # stuck start from trapping the solver: the better of the fits is kept.
    for fc in (0.0, 2.0 * sol.x[2] + 0.05 * amp):
        alt = np.array(sol.x)
        alt[2] = min(fc, _BOUNDS[1][2])
        s2 = least_squares(residual, alt, bounds=_BOUNDS, x_scale=scale, diff_step=1e-4, method="trf",
                           xtol=1e-10, ftol=1e-10, max_nfev=400)
        if s2.cost < sol.cost:
            sol = s2
    r = sol.fun
    dof = max(1, r.size - sol.x.size)
    s2 = float(r @ r) / dof
    try:
        cov = np.linalg.pinv(sol.jac.T @ sol.jac) * s2
        se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        se = np.full(sol.x.size, math.nan)
    theta = sol.x
    lag, share = _command_lag(data, j, sel)
    return JointFit(command_lag_s=lag, applied_share=share, joint=p["joint"], **{n: float(v) for n, v in zip(PARAM_NAMES, theta)},
                    stderr={n: float(v) for n, v in zip(PARAM_NAMES, se)}, virtual_spring=k_v,
                    rms_rad=float(np.sqrt(np.mean(r * r))), travel_rad=travel, samples=int(t.size),
                    window=(float(t[0]), float(t[-1])), stopped_at=stopped, moved=travel >= MOVED_MIN_RAD,
                    pose=pose, recording=str(data.path),
                    curves={"t": t, "measured": x, "fitted": x + r, "u": u})


def _command_lag(data: TrialData, j: int, sel: np.ndarray) -> tuple[float | None, float | None]:
    """(lag s, share) of the robot's reported commanded torque of joint ``j`` against the commands sent."""
    reported = np.asarray(data.commanded_effort[:, j], dtype=float)
    cmd = data.commands.get("command")
    if cmd is None or len(cmd) != len(reported) or not np.all(np.isfinite(reported[sel])):
        return None, None
    sent = np.asarray(cmd[:, j], dtype=float)
    best, share = 0, -1.0
    for lag in range(0, min(20, len(sent) - 1)):
        s = float(np.mean(np.isclose(reported[lag:], sent[:len(sent) - lag], rtol=0.0, atol=1e-9)))
        if s > share:
            best, share = lag, s
    dt = float(np.median(np.diff(data.t))) if len(data.t) > 1 else 0.0
    in_sent = np.isin(np.round(reported[sel], 12), np.round(sent, 12))
    return best * dt, float(np.mean(in_sent))


def _initial_guess(t: np.ndarray, x: np.ndarray, u: np.ndarray, k_v: float) -> np.ndarray:
    """Equation-error least squares on smoothed derivatives: u = J a + b v + F_c sgn(v) + k x − d."""
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.001
    win = max(5, int(round(0.03 / dt)) | 1)
    if win >= x.size:
        return np.array([0.1, 1.0, 0.0, k_v, 0.0])
    v = savgol_filter(x, win, 3, deriv=1, delta=dt)
    a = savgol_filter(x, win, 3, deriv=2, delta=dt)
    moving = np.abs(v) > 0.02 * (np.max(np.abs(v)) + 1e-12)
    A = np.column_stack([a, v, np.sign(v), x, -np.ones_like(x)])[moving]
    y = u[moving]
    if y.size < 10:
        return np.array([0.1, 1.0, 0.0, k_v, 0.0])
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    lo, hi = _BOUNDS
    coef = np.clip(coef, lo, hi)
    coef[0] = max(coef[0], 1e-3)
    coef[3] = max(coef[3], 0.5 * k_v)
    return coef


# --------------------------------------------------------------------------- the run

def robot_params_from(fits: list[JointFit], source: dict[str, Any]) -> tuple[dict[str, dict[str, float]], dict]:
    """The robot-parameters file's ``joints`` and ``source`` of a set of fits. A joint that did
    not move gives no values (it is listed in ``source.unidentified``)."""
    joints, skipped = {}, []
    for f in fits:
        if not f.moved:
            skipped.append(f.joint)
            continue
        joints[f.joint] = {"link_damping": round(f.damping, 6), "coulomb": round(f.coulomb, 6),
                           "inertia": round(f.inertia, 6), "spring": round(f.spring, 6)}
    src = {**source, "method": "of2 identify: torque steps against a virtual spring in zero-G torque mode, "
                               "output-error least squares (of2tools/studies/identify.py)",
           "fits": {f.joint: f.as_dict() for f in fits}, **({"unidentified": skipped} if skipped else {})}
    return joints, src


def plot_fits(fits: list[JointFit], path: str | Any) -> Any:
    """Measured and fitted travel x(t) of each tested joint, with the step torque u(t): a PNG."""
    import matplotlib  # the plot is optional and matplotlib slow to import: only when asked for

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after the backend is chosen, as matplotlib requires

    fig, axes = plt.subplots(len(fits), 1, figsize=(10, 2.4 * len(fits)), squeeze=False)
    for ax, f in zip(axes[:, 0], fits):
        c = f.curves
        ax.plot(c["t"], c["measured"], lw=1.6, label="measured")
        ax.plot(c["t"], c["fitted"], lw=1.0, ls="--", label="fitted model")
        ax.set_ylabel(f"{f.joint}: q − q_c (rad)")
        ax.set_title(f"{f.joint}: b = {f.damping:.3g} N·m·s/rad, F_c = {f.coulomb:.3g} N·m, "
                     f"J = {f.inertia:.3g} kg·m², k = {f.spring:.3g} N·m/rad (k_v {f.virtual_spring:g}); "
                     f"RMS {f.rms_rad * 1e3:.2f} mrad", fontsize=9)
        tw = ax.twinx()
        tw.step(c["t"], c["u"], where="post", color="0.6", lw=0.8)
        tw.set_ylabel("step u (N·m)", color="0.4")
        ax.legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

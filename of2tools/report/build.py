"""``report.md`` and the figures of ``of2 paper``, computed from the recordings alone.

:func:`write_report` reads every recording once (:func:`of2tools.paper.compare.compare_files`,
the same function ``of2 compare`` prints), evaluates the gain condition from the stored
trajectories (:func:`of2tools.paper.gains.check_recording`, as ``of2 gains check FILES``), draws
the paper's Figures 2–6 with matplotlib (Agg) and writes the report. Numbers are printed
only through :func:`of2tools.paper.compare.fmt`; the paper's values are labelled *paper*.
Statements such as "OF² error < PID error at ω = 2" are computed, never typed.
"""

from __future__ import annotations

import json
import math
import os
import platform
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from of2tools.studies import calibrate as cb
from of2tools.studies import global_sensitivity as sa
from of2 import analysis, controllers
from of2.recording import TrialData
from services.sim import priors

from of2tools.paper import analyze, compare, gains, experiments
from of2tools.paper.analyze import Recording
from of2tools.paper.compare import fmt
from of2tools.paper.run import PaperRun
from of2 import robot

FIG_JOINTS = (1, 3, 5)  # s1, e1, w1: the joints the paper plots
JOINT_LABELS = ("s0", "s1", "e0", "e1", "w0", "w1", "w2")
FIGURES = {
    "fig2": "Figure 2 — tracking of s1, e1, w1, no payload, ω = 1 rad/s",
    "fig3": "Figure 3 — torques of s1, e1, w1, no payload, ω = 1 rad/s",
    "fig4": "Figure 4 — tracking of s1, e1, w1, 1 kg payload, ω = 2 rad/s",
    "fig5": "Figure 5 — torques of s1, e1, w1, 1 kg payload, ω = 2 rad/s",
    "fig6": "Figure 6 — s0 against an external push (experiment 4)",
    "fig7": "Pick and place — contact forces of one replay per controller (no figure in the paper)",
}


def _yes(b: bool | None) -> str:
    return "—" if b is None else ("yes" if b else "no")


def _cell(g: dict | None, metric: str) -> str:
    """A group's mean ± sd of one metric as table text (``—`` when there is no such group)."""
    return fmt(None if g is None else g["metrics"].get(metric))


def _mean(g: dict | None, metric: str) -> float | None:
    if g is None:
        return None
    agg = g["metrics"].get(metric)
    return None if agg is None else agg["mean"]


# --- the Table I pattern ---------------------------------------------------------------------
def table_values(groups: dict, actuator: str, duration: float, pid: tuple = analyze.pid_key(),
                 variant: str = "") -> dict:
    """(ω, m) → {"of2"|"pid": {metric: mean}} for one robot-model setting; ``pid`` is the PID
    variant's :func:`analyze.controller_key` (groups are looked up by structure, not label);
    ``variant`` the :func:`analyze.variant_label` of a moved prior ("" = nominal)."""
    out = {}
    for (w, m) in experiments.TABLE_I_CONDITIONS:
        cond = analyze.tracking_condition(w, m, actuator, duration, variant)
        row = {}
        for key, ctl in (("of2", analyze.OF2_KEY), ("pid", pid)):
            g = groups.get((cond, ctl))
            row[key] = {metric: _mean(g, metric) for metric in ("error_norm", "torque_controller", "torque_total")}
            row[key + "_group"] = g
        out[(w, m)] = row
    return out


def _lt(a: float | None, b: float | None) -> bool | None:
    return None if a is None or b is None else a < b


def pattern(values: dict, torque: str | None = "torque_controller") -> list[tuple[str, bool | None]]:
    """The paper's Table I pattern as computed statements about ``values`` ((ω, m) → of2/pid → metric).

    ``torque`` names the torque metric compared in the torque statement.
    """
    def v(w, m, c, metric="error_norm"):
        return values.get((w, m), {}).get(c, {}).get(metric)

    def all_of(items):
        items = list(items)
        return None if any(x is None for x in items) else all(items)

    out = [
        ("OF² error < PID error at ω = 2 rad/s without payload", _lt(v(2.0, 0.0, "of2"), v(2.0, 0.0, "pid"))),
        ("OF² error < PID error at ω = 2 rad/s with 1 kg", _lt(v(2.0, 1.0, "of2"), v(2.0, 1.0, "pid"))),
        ("OF² error < PID error at ω = 1 rad/s without payload", _lt(v(1.0, 0.0, "of2"), v(1.0, 0.0, "pid"))),
        ("OF² error < PID error at ω = 1 rad/s with 1 kg", _lt(v(1.0, 1.0, "of2"), v(1.0, 1.0, "pid"))),
        ("PID error grows more than OF²'s from ω = 1 to ω = 2 (both payloads)",
         all_of(None if None in (v(2.0, m, "pid"), v(1.0, m, "pid"), v(2.0, m, "of2"), v(1.0, m, "of2"))
                else (v(2.0, m, "pid") - v(1.0, m, "pid")) > (v(2.0, m, "of2") - v(1.0, m, "of2"))
                for m in (0.0, 1.0))),
    ]
    if torque is not None:
        view = {"torque_controller": "controller torque", "torque_total": "total torque"}[torque]
        out.append((f"OF² torque < PID torque in all four conditions ({view}; *paper*: its one torque)",
                    all_of(_lt(v(w, m, "of2", torque), v(w, m, "pid", torque)) for (w, m) in experiments.TABLE_I_CONDITIONS)))
    return out


def paper_values() -> dict:
    """The paper's Table I in the shape :func:`pattern` reads (torque under both names)."""
    out = {}
    for key, row in experiments.PAPER_TABLE_I.items():
        out[key] = {c: {"error_norm": row["error_norm"][c], "torque_controller": row["torque"][c],
                        "torque_total": row["torque"][c]} for c in ("of2", "pid")}
    return out


# --- figures ------------------------------------------------------------------------------------
def _fig_joints(path: Path, recs: dict[str, Recording], title: str, torque: bool,
                flags: dict[str, list[list[str]]] | None = None) -> None:
    """Figures 2–5: s1, e1, w1 of each controller (columns) over time; positions or torques;
    and, in a last row, every joint's tracking error e = q_d − q (the per-joint error panel),
    each line labelled with its Eq. (33) share and the flags of its cell (limit cycle,
    saturation) in words."""
    joint_figure(path, {label: rec.data for label, rec in recs.items()}, title, kinds=("tau",) if torque else ("q",),
                 error_panel=flags or {})


def joint_figure(path: Path, trials: dict[str, TrialData], title: str, **kw: Any) -> Path:
    """:func:`draw_joint_figure` written to ``path`` (a PNG; its folder must exist)."""
    import matplotlib.pyplot as plt  # Agg where there is no display; a notebook keeps its own backend

    fig = draw_joint_figure(trials, title, **kw)
    try:
        fig.savefig(path, dpi=110)
    finally:
        plt.close(fig)
    return Path(path)


def draw_joint_figure(trials: dict[str, TrialData], title: str, *, joints: Sequence[int] = FIG_JOINTS,
                      kinds: Sequence[str] = ("q", "tau"), stride: int = 5,
                      error_panel: dict[str, list[list[str]]] | None = None, share_y: bool = True) -> Any:
    """Tracking and/or torque of some joints of one or more recordings: a matplotlib Figure.

    One column per recording (its label as the column title), one row per joint and kind:
    ``"q"`` plots desired q_d (dashed) against measured q (rad), ``"tau"`` the total joint
    torque (with the robot's gravity compensation) and the controller's own torque (N·m),
    over simulated time (s). The report's Figures 2–5 and ``of2 plot`` both draw with it.
    The columns of a row share its y-scale (one look compares recordings), tick labels are
    plain values (no "+3.05" offset) and each row's legend sits right of the last column,
    off the data.

    Args:
        trials: label → the recording's arrays (:func:`of2.recording.read_trial`).
        joints: joint indices in the order [s0 … w2]; default s1, e1, w1 as in the paper.
        kinds: which rows to draw for each joint, among ``"q"`` and ``"tau"``.
        stride: plot every ``stride``-th sample (1 kHz recordings need no more to be seen).
        error_panel: when given, a last row with every joint's tracking error e = q_d − q,
            each line labelled with its share of Σ‖eᵢ‖₂ and, from this map (label → per-joint
            list of words), the flags of that recording's cell.
        share_y: one y-scale per row across the columns; False gives each plot its own.
    """
    import matplotlib.pyplot as plt  # Agg where there is no display; a notebook keeps its own backend

    if not trials:
        raise ValueError("joint_figure needs at least one recording")
    bad = [k for k in kinds if k not in ("q", "tau")]
    if bad or not kinds:
        raise ValueError(f"kinds must be among 'q' and 'tau', got {list(kinds)}")
    if not joints or any(not 0 <= j < len(JOINT_LABELS) for j in joints):
        raise ValueError(f"joints must be indices 0–{len(JOINT_LABELS) - 1}, got {list(joints)}")
    rows = [(j, k) for j in joints for k in kinds]
    n_rows = len(rows) + (1 if error_panel is not None else 0)
    ncol = len(trials)
    fig, axes = plt.subplots(n_rows, ncol, figsize=(5.5 * ncol, max(3.0, 2.33 * n_rows)), sharex=True,
                             sharey="row" if share_y else False, squeeze=False, layout="constrained")
    letters = "abcdefghijklmnopqrstuvwxyz"
    for col, (label, d) in enumerate(trials.items()):
        s = slice(None, None, max(1, int(stride)))
        if error_panel is not None:
            ok = ~np.isnan(d.q_d).any(axis=1)
            err = np.where(ok[:, None], d.q_d - d.q, np.nan)
            norms = np.sqrt(np.nansum(err * err, axis=0))
            total = float(norms.sum()) or 1.0
            ax = axes[n_rows - 1][col]
            words = error_panel.get(label) or [[] for _ in JOINT_LABELS]
            for j, name in enumerate(JOINT_LABELS):
                tag = f"{name} {100 * norms[j] / total:.0f} %" + (f" — {'; '.join(words[j])}" if words[j] else "")
                ax.plot(d.t[s], err[s, j], lw=0.8, label=tag)
            ax.set_ylabel("error e (rad)" if col == 0 or not share_y else "")
            ax.set_xlabel("t (s)")
            ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0, fontsize=6,
                      title="joint: share of Σ‖eᵢ‖₂", title_fontsize=6)
        for row, (j, kind) in enumerate(rows):
            ax = axes[row][col]
            if kind == "tau":
                ax.plot(d.t[s], d.effort[s, j], lw=1.0, label="total joint torque (with gravity comp.)")
                ax.plot(d.t[s], d.commanded_effort[s, j], lw=1.0, label="controller torque")
                ax.set_ylabel(f"{JOINT_LABELS[j]} (N·m)" if col == 0 or not share_y else "")
            else:
                ax.plot(d.t[s], d.q_d[s, j], "k--", lw=1.0, label="desired q_d")
                ax.plot(d.t[s], d.q[s, j], lw=1.2, label="measured q")
                ax.set_ylabel(f"{JOINT_LABELS[j]} (rad)" if col == 0 or not share_y else "")
            if row == 0:
                ax.set_title(f"({letters[col % 26]}) {label}")
            if row == len(rows) - 1 and error_panel is None:
                ax.set_xlabel("t (s)")
    for row in range(min(len(kinds), len(rows))):  # one legend per kind of row, right of the last column
        axes[row][-1].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0, fontsize=8)
    for ax in axes.flat:
        ax.yaxis.get_major_formatter().set_useOffset(False)  # e0 at 3.05 ± 0.001 reads as 3.050, not "+3.05"
    fig.suptitle(title)
    return fig


def _fig_disturbance(path: Path, recs: dict[str, tuple[Recording, dict]]) -> None:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    for label, (rec, m) in recs.items():
        d = rec.data
        axes[0].plot(d.t, d.q[:, 0], lw=1.2, label=f"{label}: q_s0")
        axes[1].plot(d.t, d.commanded_effort[:, 0], lw=1.0, label=f"{label}: controller τ_s0")
    any_rec, m0 = next(iter(recs.values()))
    d = any_rec.data
    axes[0].plot(d.t, d.q_d[:, 0], "k--", lw=1.0, label="desired q_d,s0")
    tol = analysis.RETURN_TOLERANCE
    axes[0].fill_between(d.t, d.q_d[:, 0] - tol, d.q_d[:, 0] + tol, color="0.85", label=f"±{tol:g} rad")
    push = (any_rec.spec.get("scenario") or {}).get("pushes", [{}])[0]
    t0 = m0.get("push_time")
    if t0 is not None:
        for ax in axes:
            ax.axvspan(t0, t0 + float(push.get("duration", 0.0)), color="tab:red", alpha=0.15, label="push")
    axes[0].set_ylabel("s0 (rad)")
    axes[1].set_ylabel("τ_s0 (N·m)")
    axes[1].set_xlabel("t (s)")
    for ax in axes:
        ax.legend(fontsize=8, loc="best")
    fig.suptitle(FIGURES["fig6"])
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fig_contacts(path: Path, recs: dict[str, Recording]) -> None:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(recs), 1, figsize=(8, 3 * len(recs)), sharex=True, squeeze=False)
    for row, (label, rec) in enumerate(recs.items()):
        c = rec.contacts
        ax = axes[row][0]
        held = c["grasping"]
        ax.plot(c["t"], c["arm_table"] + np.where(held, c["object_table"], 0.0), lw=1.0, label="table (arm, held object)")
        ax.plot(c["t"], np.where(held, 0.0, c["arm_object"]), lw=1.0, label="object (arm, not held)")
        ax.fill_between(c["t"], 0, 1, where=held, transform=ax.get_xaxis_transform(), color="0.9", label="holding")
        ax.set_ylabel("normal force (N)")
        ax.set_title(label)
        ax.legend(fontsize=8, loc="upper right")
    axes[-1][0].set_xlabel("t (s)")
    fig.suptitle(FIGURES["fig7"])
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --- the report ------------------------------------------------------------------------------------
class _Keep:
    """Collects, while compare_files reads, the recordings the figures and gain table need."""

    def __init__(self, run: PaperRun):
        p = run.plan
        self.run = run
        self.recs: dict[str, Recording] = {}
        self.metrics: dict[str, dict] = {}
        self.trials: dict[str, dict] = {}
        self.want = {str(f) for f in run.files["table_i"] + run.files["disturbance"] + run.files["teach"]}
        self.want |= {str(f) for f in run.files["pick_place"][:1] + run.files["pick_place"][p.replays:p.replays + 1]}
        rigid = [f for f, name in run.sensitivity.items() if name.startswith("rigid")]
        self.want |= set(rigid[:1])  # for the rigid actuators' PID gains

    def __call__(self, rec: Recording | None, fr: compare.FileResult) -> None:
        key = str(fr.path)
        self.metrics[key] = fr.metrics
        if rec is not None:
            self.recs[key] = rec
            self.trials[key] = rec.data.trial

    def table_rec(self, controller: str, w: float, m: float) -> Recording | None:
        for f in self.run.files["table_i"]:
            r = self.recs.get(str(f))
            if r and r.spec.get("controller") == controller and r.spec["omega"] == w and r.spec["payload_kg"] == m:
                return r
        return None


def write_report(out: Path, run: PaperRun, *, command: str = "of2 paper",
                 prefetch: compare.Prefetch | None = None, calibration: Path | None = None,
                 sweeps: tuple[Path, ...] = (), stability: Path | None = None) -> Path:
    """Compute everything from ``run``'s recordings and write ``out/report.md`` and ``out/figures/``.

    ``prefetch`` holds the recordings already analysed while the trials ran. ``calibration``:
    a calibration folder (``of2 calibrate``) for the "Calibrated twin" section; ``sweeps``:
    sweep folders whose SALib indices get a section; ``stability``: OF²'s stability map
    (docs/data/stability-map.json) for its section.
    """
    out = Path(out)
    figdir = out / "figures"
    figdir.mkdir(parents=True, exist_ok=True)
    files = run.all_files()
    keep = _Keep(run)
    own = None
    if prefetch is None and len(files) > 4:  # read in worker processes: one per core, up to two
        own = prefetch = compare.Prefetch(workers=max(1, min(2, os.cpu_count() or 1)))
        for f in files:
            prefetch.submit(f, str(f) in keep.want)
    try:
        result = compare.compare_files(files, on_loaded=keep, keep=keep.want, prefetch=prefetch, strict=True)
    finally:
        if own is not None:
            own.close()
    groups = compare.group_index(result)
    plan = run.plan

    def rel(p: Path | str) -> str:
        try:
            return str(Path(p).resolve().relative_to(out.resolve()))
        except ValueError:
            return str(p)

    L: list[str] = []
    w = L.append
    w("# OF² against the factory PID on a simulated Baxter: the paper's experiments")
    w("")
    w(f"Generated by `{command}` on {time.strftime('%Y-%m-%d %H:%M')} with the **{plan.name}** plan: "
      f"{len(files)} recordings" + (f", made in {run.wall_s['total']:.0f} s of wall time (services started once)"
                                    if run.wall_s.get("total") else "") + ".")
    w("")
    w("Every number below that is not marked *paper* was computed from the MCAP recordings listed at the "
      "end, from the files alone: `of2 compare FILES --json` prints each of them again (the gain table: "
      "`of2 gains check FILES --json`). The paper's values are typed in from its Section III and labelled.")
    w("")
    any_trial = next(iter(keep.trials.values()), {})
    sw = any_trial.get("software", {})
    w(f"Machine: {platform.platform()}, {os.cpu_count()} CPUs, Python {platform.python_version()}; "
      f"software (from the recordings): {', '.join(f'{k} {v}' for k, v in sw.items())}.")
    w("")
    _durations(w, run)
    _readings(w, keep)
    tv = table_values(groups, "sea", plan.table_duration)
    _table_i(w, tv, plan)
    _which_torque(w, tv)
    _differences(w, tv, plan)
    _pick_place(w, run, groups, keep, rel)
    _disturbance(w, run, groups, keep)
    _sensitivity(w, groups, plan)
    for sweep_dir in sweeps:
        L.extend(sensitivity_section(sweep_dir, figdir, rel))
    if calibration is not None:
        L.extend(calibrated_twin_section(calibration, figdir, rel))
    if stability is not None:
        L.extend(stability_section(stability, figdir, rel))
    _variants(w, groups, plan)
    _priors(w)
    if run.controllers:
        _baselines(w, run, groups, figdir, rel)
    gain_rows = _gain_table(w, keep, run, rel)
    _figures(w, figdir, keep, run, rel)
    _problems(w, run, rel)
    w("## Files")
    w("")
    w("Recordings (paths relative to this report):")
    w("")
    for section in ("teach", "table_i", "pick_place", "disturbance", "sensitivity", "baselines"):
        fs = run.files[section]
        if fs:
            w(f"* {section.replace('_', ' ')}: " + ", ".join(f"`{rel(f)}`" for f in dict.fromkeys(fs)))
    w("")
    w("Regenerate the numbers:")
    w("")
    w("```sh")
    w(f"of2 compare {' '.join(rel(f) for f in files)} --json")
    w(f"of2 gains check {' '.join(rel(f) for f in gain_rows)} --json")
    w("```")
    w("")
    path = out / "report.md"
    path.write_text("\n".join(L) + "\n", encoding="utf-8")
    return path


def _durations(w, run: PaperRun) -> None:
    p = run.plan
    n_sens = len(run.files["sensitivity"])
    w("## What was run")
    w("")
    w("| part | recordings | simulated length of each | wall time |")
    w("|---|---|---|---|")
    w(f"| teaching demonstration (exp. 3) | {len(run.files['teach'])} | until the operator lets go (≤ {p.teach_max_duration:g} s) | {run.wall_s.get('teach', 0):.0f} s |")
    w(f"| Table I (exp. 1–2) | {len(run.files['table_i'])} | {p.table_duration:g} s | {run.wall_s.get('table_i', 0):.0f} s |")
    w(f"| pick-and-place replays (exp. 3) | {len(run.files['pick_place'])} ({p.replays} per controller) | the demonstration + {p.replay_tail:g} s | {run.wall_s.get('pick_place', 0):.0f} s |")
    w(f"| disturbance (exp. 4) | {len(run.files['disturbance'])} | {p.disturbance_duration:g} s | {run.wall_s.get('disturbance', 0):.0f} s |")
    w(f"| sensitivity to the robot model | {n_sens} | {p.sensitivity_duration:g} s | {run.wall_s.get('sensitivity', 0):.0f} s |")
    w("")
    if p.table_duration != 20.0:
        w(f"**Shortened run.** Table I trials last {p.table_duration:g} s instead of the paper's 20 s. Eq. (33) "
          "sums errors over samples without normalising (it grows like √N), so its values are not comparable "
          "with the paper's; the OF²-against-PID comparison within a row still is.")
        w("")
    if p.sensitivity_duration != p.table_duration:
        w(f"The sensitivity trials last {p.sensitivity_duration:g} s (to fit the time budget); every setting, the "
          "default one included, was run at that length, so OF² and PID are compared at equal length in each.")
        w("")


def _readings(w, keep: _Keep) -> None:
    pid = {}
    for rec in keep.recs.values():
        cfg = ((rec.data.summary.get("extra") or {}).get("sim_config") or {})
        if cfg.get("pid") and cfg.get("actuator") not in pid:
            pid[cfg["actuator"]] = cfg["pid"]
    w("## Our readings of the paper")
    w("")
    w("* Start pose: the paper's `[0, 0, 3.14, 0.872, 0, 0]` has six entries and e0 = 3.14 lies past e0's "
      "limit (±3.054 rad); we use q0 = [0, 0, 3.05, 0.872, 0, 0, 0].")
    w("* \"Speed\" 1 and 2 rad/s is the angular frequency ω of q_d,e1(t) = 0.872 + (π/6) sin(ωt); the other "
      "joints hold q0.")
    w("* Eq. (33) Σᵢ‖eᵢ‖₂ is taken over the 1 kHz samples without normalisation; Eq. (34) Σᵢ|avg τᵢ| is "
      "reported two ways: the controller's own torque (what OF² commands; the PID's output) and the total "
      "joint torque, which includes the robot's gravity compensation. The paper gives one torque per "
      "controller without saying which; see \"Which torque\" below.")
    w("* The 1 kg payload sits at the gripper, outside the robot's gravity model.")
    w("* The PID baseline is the sim firmware's position controller with Baxter's speed-ratio limiter "
      "(0.3 by default), with the firmware's gains as documented in services/sim/firmware.py: "
      + "; ".join(f"{a}: P {v.get('p')}, I {v.get('i')}, D {v.get('d')}" for a, v in sorted(pid.items()))
      + ". OF² uses the paper's gains k₂ = 30, K_d = 1, K₁ = diag(0.9, 1, 1, 0.5, 0.5, 0.5, 0.2).")
    w("* Teach by demonstration: zero-G teaching mode is torque mode with no controller torque (the robot's "
      "gravity compensation only). A simulated person (services/sim/operator.py) pulls the gripper along "
      "waypoints with a force-limited spring-damper (≤ 30 N) and keeps it pointing down (≤ 3 N·m), slows "
      "down for the last 3 cm, grasps when the gripper has arrived and settled, carries the 0.2 kg cube "
      f"25 cm and releases it. The demonstrated joint path is replayed downsampled to {experiments.DEMO_RATE_HZ:g} Hz, "
      "with the sim grasping and releasing at the demonstration's times; a grasp succeeds only if the "
      "gripper is within 4.5 cm of the cube's centre. Each replay has its own encoder-noise seed "
      f"(σ = {experiments.REPLAY_ENCODER_NOISE:g} rad).")
    w("* Robustness: s0 moves to −π/6 from q0 (quintic step), then a horizontal push along the tangent of "
      "s0's rotation at the forearm's centre of mass.")
    w("")


def _table_i(w, tv: dict, plan: experiments.Plan) -> None:
    w("## Table I — experiments 1 and 2 (series-elastic actuators, PID speed ratio 0.3)")
    w("")
    w(f"Ours: {plan.table_duration:g} s trials. *Paper*: Table I of the paper (20 s, real Baxter).")
    w("")
    w("| ω rad/s | payload kg | Σ‖eᵢ‖₂ PID | Σ‖eᵢ‖₂ OF² | *paper* PID | *paper* OF² | Σ\\|avg τᵢ\\| ctrl PID | ctrl OF² "
      "| total PID | total OF² | *paper* τ PID | *paper* τ OF² |")
    w("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for (om, m), row in tv.items():
        pp = experiments.PAPER_TABLE_I[(om, m)]
        gp, go = row["pid_group"], row["of2_group"]


        w(f"| {om:g} | {m:g} | {_cell(gp, 'error_norm')} | {_cell(go, 'error_norm')} | {pp['error_norm']['pid']} | "
          f"{pp['error_norm']['of2']} | {_cell(gp, 'torque_controller')} | {_cell(go, 'torque_controller')} | "
          f"{_cell(gp, 'torque_total')} | {_cell(go, 'torque_total')} | {pp['torque']['pid']} | {pp['torque']['of2']} |")
    w("")
    _dominated(w, tv)
    ours_c = dict(pattern(tv, "torque_controller"))
    ours_t = dict(pattern(tv, "torque_total"))
    paper = dict(pattern(paper_values(), "torque_controller"))
    w("The paper's pattern, checked on our numbers (computed):")
    w("")
    w("| statement | ours | *paper* |")
    w("|---|---|---|")
    for s, v in ours_c.items():
        w(f"| {s} | {_yes(v)} | {_yes(paper[s])} |")
    total, paper_torque = list(ours_t)[-1], list(paper)[-1]  # the torque statement comes last
    w(f"| {total} | {_yes(ours_t[total])} | {_yes(paper[paper_torque])} |")
    w("")


def _dominated(w, tv: dict) -> None:
    """Per joint Eq. (33) of every Table I cell, each value with its flags in words; and, per
    cell, how much of Σ‖eᵢ‖₂ the joints in a limit cycle carry (of2.metrics.joint_diagnostics)."""
    w("What each cell's Σ‖eᵢ‖₂ is made of (computed per joint; a joint is flagged when its spectral peak "
      "above 5 Hz carries at least half of its varying error's energy — *limit cycle* — or its controller "
      "torque sits at the effort limit at least 20 % of the time — *saturated*):")
    w("")
    w("| ω | kg | controller | " + " | ".join(f"‖e_{j}‖₂" for j in JOINT_LABELS)
      + " | Σ without wrists | what dominates |")
    w("|---|---|---|" + "---|" * (len(JOINT_LABELS) + 2))
    for (om, m), row in tv.items():
        for c, name in (("pid", "PID"), ("of2", "OF²")):
            g = row[c + "_group"]
            if g is None or f"error_norm_{JOINT_LABELS[0]}" not in g["metrics"]:
                continue
            flags = compare.joint_flags(g["metrics"])
            cells = []
            for j, jn in enumerate(JOINT_LABELS):
                text = _cell(g, f"error_norm_{jn}")
                cells.append(text + (f" (**{'; '.join(flags[j])}**)" if flags[j] else ""))
            share = _mean(g, "limit_cycle_error_norm_share")
            cyc = [j for j, f in enumerate(flags) if any(x.startswith("limit cycle") for x in f)]
            total = _mean(g, "error_norm") or 0.0
            if share is not None and share >= 0.5 and cyc and total > 0.0:
                norms = {j: _mean(g, f"error_norm_{JOINT_LABELS[j]}") or 0.0 for j in cyc}
                top = sorted(cyc, key=lambda j: -norms[j])[:2]
                hz = [_mean(g, f"cycle_hz_{JOINT_LABELS[j]}") or 0.0 for j in top]
                verdict = (f"**a limit cycle is the main part of this cell's error**: joints in it carry "
                           f"{100 * share:.0f} % of Σ‖eᵢ‖₂, most "
                           + ", ".join(f"{JOINT_LABELS[j]} ({100 * norms[j] / total:.0f} %, {f:.0f} Hz)"
                                       for j, f in zip(top, hz)))
            elif share:
                verdict = f"joints in a limit cycle carry {100 * share:.0f} % of Σ‖eᵢ‖₂"
            else:
                verdict = "no limit cycle"
            w(f"| {om:g} | {m:g} | {name} | " + " | ".join(cells)
              + f" | {_cell(g, 'error_norm_without_wrists')} | {verdict} |")
    w("")
    w("N (samples per joint) in every cell: the trial length × the state rate (1 kHz); RMS error per joint "
      "is ‖eᵢ‖₂/√N (`of2 compare --json`: `error_rms_<joint>`).")
    w("")


def _mrad(g: dict | None, metric: str) -> str:
    """A group's mean ± sd of a metric in rad, printed in mrad (through fmt)."""
    agg = None if g is None else g["metrics"].get(metric)
    if agg is None or agg.get("mean") is None:
        return "—"
    return fmt({**agg, "mean": 1e3 * agg["mean"], "sd": None if agg.get("sd") is None else 1e3 * agg["sd"]}, 1)


def _priors(w) -> None:
    """The priors table (services/sim/priors.py), as docs/design.md carries it."""
    w("## Priors: every model number that is not a published fact")
    w("")
    w("The twin's results depend on these (nominal = what every trial above used unless its setting says "
      "otherwise). Source: `services/sim/priors.py`, the one table the code's defaults are checked against.")
    w("")
    w(priors.markdown_table())


def _which_torque(w, tv: dict) -> None:
    w("## Which torque do the paper's numbers count?")
    w("")
    w("For each controller and condition, the ratio of the paper's Eq. (34) value to ours in each view "
      "(1 = equal); the view nearer 1 on a log scale is the one the paper's number resembles.")
    w("")
    w("| ω | kg | controller | *paper* | ours ctrl | ours total | paper/ctrl | paper/total | nearer |")
    w("|---|---|---|---|---|---|---|---|---|")
    count = {"of2": {"controller": 0, "total": 0}, "pid": {"controller": 0, "total": 0}}
    for (om, m), row in tv.items():
        for c, name in (("pid", "PID"), ("of2", "OF²")):
            p = experiments.PAPER_TABLE_I[(om, m)]["torque"][c]
            g = row[c + "_group"]
            tc, tt = _mean(g, "torque_controller"), _mean(g, "torque_total")
            if not tc or not tt:
                w(f"| {om:g} | {m:g} | {name} | {p} | — | — | — | — | — |")
                continue
            rc, rt = p / tc, p / tt
            near = "controller" if abs(math.log(rc)) < abs(math.log(rt)) else "total"
            count[c][near] += 1
            w(f"| {om:g} | {m:g} | {name} | {p} | {fmt(g['metrics']['torque_controller'])} | "
              f"{fmt(g['metrics']['torque_total'])} | {rc:.2f} | {rt:.2f} | {near} |")
    w("")
    po = [r["torque"]["of2"] for r in experiments.PAPER_TABLE_I.values()]
    pp = [r["torque"]["pid"] for r in experiments.PAPER_TABLE_I.values()]
    w(f"Our data: the paper's OF² torques are nearer our OF² controller torque in "
      f"{count['of2']['controller']} of 4 conditions and nearer the total in {count['of2']['total']}; the "
      f"paper's PID torques are nearer our PID controller torque in {count['pid']['controller']} and nearer "
      f"the total in {count['pid']['total']}. (The paper's OF² values, {min(po):g}–{max(po):g} N·m, look like "
      f"controller torque without gravity compensation, and its PID values, {min(pp):g}–{max(pp):g} N·m, like "
      "total torque: this table says whether our data agrees.)")
    w("")


def _differences(w, tv: dict, plan: experiments.Plan) -> None:
    """Where and why our Table I differs from the paper's: ratios of the numbers above,
    and the robot constants that explain them."""

    w("## Differences from the paper, and why")
    w("")
    e1 = robot.JOINTS.index("e1")
    cap = robot.DEFAULT_SPEED_RATIO * float(robot.VELOCITY_LIMIT[e1])
    peaks = {om: math.pi / 6 * om for om in (1.0, 2.0)}
    w(f"* **The PID's speed limit.** In position mode Baxter moves the PID's setpoint at most speed ratio × the "
      f"joint's velocity limit: {robot.DEFAULT_SPEED_RATIO:g} × {robot.VELOCITY_LIMIT[e1]:g} = {cap:.2f} rad/s for e1, "
      f"while the elbow sine needs up to {peaks[1.0]:.2f} rad/s at ω = 1 and {peaks[2.0]:.2f} rad/s at ω = 2: the "
      "setpoint falls behind q_d, more at ω = 2. The sensitivity study measures what this limiter does to the PID's "
      "error (PID r=1.0 and raw settings; \"What decides the comparison\").")
    if plan.table_duration == 20.0:
        parts = []
        for (om, m), row in tv.items():
            pp = experiments.PAPER_TABLE_I[(om, m)]["error_norm"]
            o, p = row["of2"]["error_norm"], row["pid"]["error_norm"]
            if o and p:
                parts.append(f"ω = {om:g}, {m:g} kg: PID {p / pp['pid']:.2f}, OF² {o / pp['of2']:.2f}")
        w("* **Error magnitudes** (ours ÷ *paper*, 20 s trials both): " + "; ".join(parts) + ".")
    ratios = []
    for c, name in (("pid", "PID"), ("of2", "OF²")):
        for om in (1.0, 2.0):
            a, b = tv[(om, 1.0)][c]["error_norm"], tv[(om, 0.0)][c]["error_norm"]
            pa, pb = experiments.PAPER_TABLE_I[(om, 1.0)]["error_norm"][c], experiments.PAPER_TABLE_I[(om, 0.0)]["error_norm"][c]
            if a and b:
                ratios.append(f"{name} at ω = {om:g}: ours ×{a / b:.2f}, *paper* ×{pa / pb:.2f}")
    w("* **The payload** (error with 1 kg ÷ error without): " + "; ".join(ratios) + ". The payload's weight is "
      "outside the robot's gravity model; the PID's integral term and stiff gains absorb it, OF² has only its "
      "K₁ sgn term and the slowly adapting τ̂_d (K_d = 1), and the gain table below shows K₁ is far below what "
      "Eq. (20) asks for with a payload.")
    o = [tv[k]["of2"]["torque_total"] for k in tv]
    p = [tv[k]["pid"]["torque_total"] for k in tv]
    if all(o) and all(p):
        worst = max(abs(a - b) / b for a, b in zip(o, p))
        pr = [r["torque"]["pid"] / r["torque"]["of2"] for r in experiments.PAPER_TABLE_I.values()]
        lo, hi = min(pr), max(pr)
        w(f"* **Total torque.** Our total Eq. (34) torques of the two controllers differ by at most "
          f"{worst * 100:.0f} % in any condition"
          + (": both carry the arm's weight through the robot's gravity compensation, which Eq. (34)'s |average| "
             "keeps, while the controllers' own oscillating torques largely average out. A difference of the "
             f"paper's size (*paper*: PID ÷ OF² = ×{lo:.1f}–{hi:.1f}) does not appear between like views in our data; it appears between "
             "OF²'s controller torque and the PID's total torque (see the table above)." if worst < 0.5 else "."))
    w("")


def _pick_place(w, run: PaperRun, groups: dict, keep: _Keep, rel) -> None:
    w("## Experiment 3 — teach by demonstration, pick and place")
    w("")
    for f in run.files["teach"]:
        m = keep.metrics.get(str(f), {})
        w(f"Demonstration `{rel(f)}`: {_num(m.get('duration_s'))} s long; grasp at {_num(m.get('grasp_time'))} s, "
          f"release at {_num(m.get('release_time'))} s; the cube ended {_num(m.get('place_error_m'), 3)} m from "
          f"the place spot; the operator's largest force {_num(m.get('operator_force_peak'))} N; contact with "
          f"the table peaked at {_num(m.get('contact_table_peak'))} N and with the cube (not held) at "
          f"{_num(m.get('contact_object_peak'))} N.")
    w("")
    w("Replays (mean ± sd over the replays; contact with the table counts the arm and the held cube, "
      "contact with the cube counts the arm while it is not held; *paper*: Eq. (34) averaged over ten replays):")
    w("")
    w("| controller | replays | Σ‖eᵢ‖₂ rad | Σ\\|avg τᵢ\\| ctrl N·m | Σ\\|avg τᵢ\\| total N·m | *paper* Σ\\|avg τᵢ\\| | "
      "table peak N | table impulse N·s | cube peak N | cube impulse N·s | placed (fraction) |")
    w("|---|---|---|---|---|---|---|---|---|---|---|")
    paper = {analyze.OF2_KEY: experiments.PAPER_PICK_PLACE_TORQUE["of2"],
             analyze.pid_key(): experiments.PAPER_PICK_PLACE_TORQUE["pid"]}
    for row in _group_rows(groups, "pick_place", lambda g, mm: [
            str(g["n"]), fmt(mm["error_norm"]), fmt(mm["torque_controller"]), fmt(mm["torque_total"]),
            str(paper.get(tuple(g["controller_key"]), "—")), fmt(mm["contact_table_peak"]),
            fmt(mm["contact_table_impulse"]), fmt(mm["contact_object_peak"]), fmt(mm["contact_object_impulse"]),
            fmt(mm["placed"])]):
        w(row)
    w("")
    pp = {ctl: g for (_cond, ctl), g in groups.items() if g["kind"] == "pick_place"}
    o, p = pp.get(analyze.OF2_KEY), pp.get(analyze.pid_key())
    if o and p:
        w("Computed: OF² needs less controller torque than the PID: "
          f"{_yes(_lt(_mean(o, 'torque_controller'), _mean(p, 'torque_controller')))}; less total torque: "
          f"{_yes(_lt(_mean(o, 'torque_total'), _mean(p, 'torque_total')))}; a smaller peak contact force with the "
          f"table: {_yes(_lt(_mean(o, 'contact_table_peak'), _mean(p, 'contact_table_peak')))}; with the cube: "
          f"{_yes(_lt(_mean(o, 'contact_object_peak'), _mean(p, 'contact_object_peak')))}; tracks the demonstration "
          f"more closely (Eq. 33): {_yes(_lt(_mean(o, 'error_norm'), _mean(p, 'error_norm')))}.")
        w("")


def _group_rows(groups: dict, kind: str, cells: Callable[[dict, dict], list[str]]) -> list[str]:
    """One markdown table row per group of ``kind``: its controller, then ``cells(group, metrics)``."""
    return ["| " + " | ".join([g["controller"], *cells(g, g["metrics"])]) + " |"
            for g in groups.values() if g["kind"] == kind]


def _num(v: float | None, digits: int = 2) -> str:
    return "—" if v is None else f"{v:.{digits}f}"


def _disturbance(w, run: PaperRun, groups: dict, keep: _Keep) -> None:
    w("## Experiment 4 — robustness to a push")
    w("")
    for g in groups.values():
        if g["kind"] == "disturbance":
            w(f"Condition: {g['condition']}.")
            break
    w("")
    w("| controller | \\|e_s0\\| at the push rad | peak deviation rad | time to return within 0.01 rad s | push impulse N·s "
      "| s0 peak τ ctrl N·m | s0 peak τ total N·m | s0 mean \\|τ\\| ctrl, 1 s N·m | Σ\\|avg τᵢ\\| ctrl N·m | Σ\\|avg τᵢ\\| total N·m |")
    w("|---|---|---|---|---|---|---|---|---|---|")
    for row in _group_rows(groups, "disturbance", lambda g, mm: [
            fmt(mm["error_at_push"], 4), fmt(mm["peak_deviation"], 4), fmt(mm["time_to_return"], 3),
            fmt(mm["push_impulse"]), fmt(mm["s0_torque_peak_controller"]), fmt(mm["s0_torque_peak_total"]),
            fmt(mm["s0_torque_mean_controller"]), fmt(mm["torque_controller"]), fmt(mm["torque_total"])]):
        w(row)
    w("")
    w("\"—\" for the time to return means the joint was not back within 0.01 rad of q_d at the end of the record "
      "(or never was before the push: see the first column).")
    w("")


def _baselines(w, run: PaperRun, groups: dict, figdir: Path, rel) -> None:
    """The "more baselines" section: Table I, pick and place, the push, and the per-step cost of
    every controller, from the recordings (and the bench figures stored in run.json)."""
    plan = run.plan
    keys = [analyze.OF2_KEY, analyze.pid_key(), *((c,) for c in run.controllers)]
    w("## More baselines: the controllers the paper argues against")
    w("")
    w("The same experiments with further controllers (plug-ins of `of2.controllers`; docs/controllers.md): "
      "each commands torque on top of the robot's own gravity compensation, and each baseline that needs a "
      "velocity estimates it from the encoder positions (filtered backward difference), as an observer-free "
      "law would have to. Gains were chosen once by the sweep of docs/controllers.md (tracking ω = 1 rad/s, "
      "no payload) and frozen, never per condition; the parameters each recording used are in its metadata.")
    w("")
    w("| controller | reads | needs model |")
    w("|---|---|---|")
    for c in run.controllers:
        try:
            info = controllers.describe(c)
            w(f"| {c} | {getattr(controllers.load(c), 'READS', '') or ('positions, estimated velocity' if info.reads_velocity else 'positions')} "
              f"| {'nominal rigid model, no payload' if info.needs_model else 'no'} |")
        except controllers.ControllerError as exc:
            w(f"| {c} | (not installed here: {exc}) | |")
    w("")
    conds = [(wv, mv, analyze.tracking_condition(wv, mv, "sea", plan.table_duration))
             for (wv, mv) in experiments.TABLE_I_CONDITIONS]
    for metric, head in (("error_norm", "Σ‖eᵢ‖₂ rad, Eq. (33)"), ("torque_controller", "Σ\\|avg τᵢ\\| controller N·m, Eq. (34)"),
                         ("torque_total", "Σ\\|avg τᵢ\\| total (with gravity compensation) N·m, Eq. (34)")):
        w(f"Table I, {head}, {plan.table_duration:g} s trials:")
        w("")
        w("| controller | " + " | ".join(f"ω = {wv:g}, {mv:g} kg" for wv, mv, _ in conds) + " |")
        w("|---|" + "---|" * len(conds))
        for key in keys:
            w(f"| {analyze.controller_label(key)} | "
              + " | ".join(_cell(groups.get((cond, key)), metric) for _, _, cond in conds) + " |")
        w("")
    w("Pick and place (replays of the same demonstration) and the push of experiment 4:")
    w("")
    w("| controller | replays | Σ‖eᵢ‖₂ rad | Σ\\|avg τᵢ\\| ctrl N·m | Σ\\|avg τᵢ\\| total N·m | table peak N | "
      "push: peak deviation rad | time to return s |")
    w("|---|---|---|---|---|---|---|---|")
    pp = {ctl: g for (_cond, ctl), g in groups.items() if g["kind"] == "pick_place"}
    dist = {ctl: g for (_cond, ctl), g in groups.items() if g["kind"] == "disturbance"}
    for key in keys:
        p, d = pp.get(key), dist.get(key)
        w(f"| {analyze.controller_label(key)} | {p['n'] if p else 0} | {_cell(p, 'error_norm')} | {_cell(p, 'torque_controller')} | "
          f"{_cell(p, 'torque_total')} | {_cell(p, 'contact_table_peak')} | {_cell(d, 'peak_deviation')} | "
          f"{_cell(d, 'time_to_return')} |")
    w("")
    cost = run.cost or {}
    per = cost.get("per_step_us", {})
    if per:
        w(f"Per-step CPU time of each controller (`of2 bench`'s controllers part, {cost.get('clock', '')}, "
          f"1-minute load average {cost.get('load') or 0:.1f} on {os.cpu_count()} CPUs while measured):")
        w("")
        w("| controller | median µs | p99 µs |")
        w("|---|---|---|")
        for c, v in per.items():
            if "p50" in v:
                w(f"| {c} | {v['p50']:.1f} | {v['p99']:.1f} |")
        w("")
    curve = cost.get("nn_hidden_us", [])
    if curve:
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 3.2))
        hs = [r["hidden"] for r in curve]
        ax.loglog(hs, [r["p50"] for r in curve], "o-", label="median")
        ax.loglog(hs, [r["p99"] for r in curve], "s--", label="p99")
        if "of2" in per and "p50" in per["of2"]:
            ax.axhline(per["of2"]["p50"], color="k", lw=0.8, label="OF² median")
        ax.axhline(1000.0, color="r", lw=0.8, label="1 ms period")
        ax.set_xlabel("hidden-layer size L")
        ax.set_ylabel("CPU µs per step")
        ax.set_title("NN controller: cost of one 1 kHz step")
        ax.legend(fontsize=7)
        fig.tight_layout()
        path = figdir / "nn-cost.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        w(f"![NN cost against hidden size]({rel(path)})")
        w("")
        w("| hidden size L | " + " | ".join(str(r["hidden"]) for r in curve) + " |")
        w("|---|" + "---|" * len(curve))
        w("| median µs | " + " | ".join(f"{r['p50']:.1f}" for r in curve) + " |")
        w("| p99 µs | " + " | ".join(f"{r['p99']:.1f}" for r in curve) + " |")
        w("")
    w("Not repeated per baseline here: the model-realism diagnostics (wrist limit cycle, saturation) and the "
      "sensitivity study, which are run for OF² and the PID above; the baselines' verdicts depend on the same "
      "unpublished priors (the series-elastic wrist spring above all).")
    w("")


def _sensitivity(w, groups: dict, plan: experiments.Plan) -> None:
    w("## Sensitivity to the robot model")
    w("")
    w(f"Table I again ({plan.sensitivity_duration:g} s trials) under each setting. OF² does not use the PID's "
      "position-mode settings, so the last two settings compare the PID variant against the series-elastic OF² "
      "trials of the default setting.")
    w("")
    verdicts = []
    for name, (actuator, mode, ratio, _with_of2) in experiments.SENSITIVITY_SETTINGS.items():
        tv = table_values(groups, actuator, plan.sensitivity_duration, analyze.pid_key(mode, ratio))
        w(f"### {name}")
        w("")
        w("| ω rad/s | payload kg | Σ‖eᵢ‖₂ PID | Σ‖eᵢ‖₂ OF² | ctrl τ PID | ctrl τ OF² | total τ PID | total τ OF² | OF² error < PID error |")
        w("|---|---|---|---|---|---|---|---|---|")
        for (om, m), row in tv.items():
            gp, go = row["pid_group"], row["of2_group"]

            w(f"| {om:g} | {m:g} | {_cell(gp, 'error_norm')} | {_cell(go, 'error_norm')} | {_cell(gp, 'torque_controller')} | "
              f"{_cell(go, 'torque_controller')} | {_cell(gp, 'torque_total')} | {_cell(go, 'torque_total')} | "
              f"{_yes(_lt(row['of2']['error_norm'], row['pid']['error_norm']))} |")
        w("")
        stm = pattern(tv, None)
        paper = dict(pattern(paper_values(), None))
        agree = all(v == paper[s] for s, v in stm)
        undefined = any(v is None for _s, v in stm)
        free = [(s, v) for s, v in stm if "without payload" in s]
        agree_free = None if any(v is None for _s, v in free) else all(v == paper[s] for s, v in free)
        verdicts.append((name, None if undefined else agree, agree_free))
        for s, v in stm:
            w(f"* {s}: **{_yes(v)}** (*paper*: {_yes(paper[s])})")
        w("")
    w("Which settings reproduce the paper's tracking pattern (every statement above answered as in the paper):")
    w("")
    for name, ok, ok_free in verdicts:
        w(f"* {name}: **{_yes(ok)}**; the statements without payload alone: **{_yes(ok_free)}**")
    w("")
    _decides(w, groups, plan)


def _variants(w, groups: dict, plan: experiments.Plan) -> None:
    """Table I under each issue-11 variant (one prior or setting moved), beside the nominal, and
    the three-value wrist-stiffness sweep of OF²."""
    d = plan.sensitivity_duration
    nominal = table_values(groups, "sea", d)
    w("## What the unpublished numbers move")
    w("")
    w(f"Table I cells ({d:g} s trials) with one prior or documented setting moved from its nominal value "
      "(the priors table below gives each range). Δ = variant − nominal, Σ‖eᵢ‖₂ in rad. Eq. (33) is not "
      "normalised: with the baxter-sdk interface a trial has 10× fewer samples (100 Hz), so compare "
      "Σᵢ RMS(eᵢ) = Σᵢ ‖eᵢ‖₂/√N (in mrad), which does not depend on the sample count.")
    w("")
    w("| variant | ω | kg | controller | Σ‖eᵢ‖₂ nominal | Σ‖eᵢ‖₂ variant | Δ | Σ RMS mrad nominal | Σ RMS mrad variant "
      "| what dominates the variant |")
    w("|---|---|---|---|---|---|---|---|---|---|")
    for name, (over, which) in experiments.SENSITIVITY_VARIANTS.items():
        tv = table_values(groups, "sea", d, variant=analyze.variant_label(over))
        for (om, m), row in tv.items():
            for c, label in (("pid", "PID"), ("of2", "OF²")):
                if c not in which:
                    continue
                g, g0 = row[c + "_group"], nominal[(om, m)][c + "_group"]
                v, v0 = _mean(g, "error_norm"), _mean(g0, "error_norm")
                delta = "—" if v is None or v0 is None else f"{v - v0:+.2f}"
                flags = compare.flag_sentence(g) if g is not None else ""
                w(f"| {name} | {om:g} | {m:g} | {label} | {_cell(g0, 'error_norm')} | {_cell(g, 'error_norm')} | "
                  f"{delta} | {_mrad(g0, 'error_rms_sum')} | {_mrad(g, 'error_rms_sum')} | {flags or '—'} |")
    w("")
    w("Wrist-stiffness sweep (OF², Σ‖eᵢ‖₂ in rad; the wrist springs' stiffness is unpublished, nominal "
      f"{experiments.WRIST_SWEEP[1]:g} N·m/rad):")
    w("")
    w("| ω | kg | " + " | ".join(f"{k:.0f} N·m/rad" for k in experiments.WRIST_SWEEP) + " | spread (max − min) |")
    w("|---|---|" + "---|" * (len(experiments.WRIST_SWEEP) + 1))
    for (om, m) in experiments.TABLE_I_CONDITIONS:
        vals, cells = [], []
        for k in experiments.WRIST_SWEEP:
            over = {} if k == experiments.WRIST_SWEEP[1] else {"wrist_stiffness": k}
            g = table_values(groups, "sea", d, variant=analyze.variant_label(over))[(om, m)]["of2_group"]
            cells.append(_cell(g, "error_norm"))
            if _mean(g, "error_norm") is not None:
                vals.append(_mean(g, "error_norm"))
        spread = f"{max(vals) - min(vals):.2f}" if len(vals) == len(experiments.WRIST_SWEEP) else "—"
        w(f"| {om:g} | {m:g} | " + " | ".join(cells) + f" | {spread} |")
    w("")


def _ratio_range(pairs: list[tuple[float | None, float | None]]) -> str:
    r = [a / b for a, b in pairs if a is not None and b]
    if not r:
        return "—"
    lo, hi = min(r), max(r)
    return f"×{lo:.2f}" if abs(hi - lo) < 0.005 else f"×{lo:.2f} to ×{hi:.2f}"


def _decides(w, groups: dict, plan: experiments.Plan) -> None:
    """Which robot properties decide the comparison: ratios of the sensitivity means above."""
    d = plan.sensitivity_duration
    sea = table_values(groups, "sea", d)
    rigid = table_values(groups, "rigid", d)
    fast = table_values(groups, "sea", d, analyze.pid_key("position", 1.0))
    raw = table_values(groups, "sea", d, analyze.pid_key("raw"))
    free = [(1.0, 0.0), (2.0, 0.0)]

    def e(tv, key, c):
        return tv[key][c]["error_norm"]

    w("What decides the comparison (ratios of the Σ‖eᵢ‖₂ means above, per condition):")
    w("")
    w(f"* Series elasticity (SEA ÷ rigid, no payload): OF² {_ratio_range([(e(sea, k, 'of2'), e(rigid, k, 'of2')) for k in free])}, "
      f"PID {_ratio_range([(e(sea, k, 'pid'), e(rigid, k, 'pid')) for k in free])}.")
    w(f"* The PID's speed-ratio limiter (r = 0.3 ÷ r = 1.0, SEA): "
      f"{_ratio_range([(e(sea, k, 'pid'), e(fast, k, 'pid')) for k in experiments.TABLE_I_CONDITIONS])}; "
      f"(r = 0.3 ÷ raw): {_ratio_range([(e(sea, k, 'pid'), e(raw, k, 'pid')) for k in experiments.TABLE_I_CONDITIONS])}.")
    w(f"* The 1 kg payload (with ÷ without, SEA): OF² "
      f"{_ratio_range([(e(sea, (om, 1.0), 'of2'), e(sea, (om, 0.0), 'of2')) for om in (1.0, 2.0)])}, PID "
      f"{_ratio_range([(e(sea, (om, 1.0), 'pid'), e(sea, (om, 0.0), 'pid')) for om in (1.0, 2.0)])}.")
    w("")


def _gain_table(w, keep: _Keep, run: PaperRun, rel) -> list[Path]:
    """Eq. (20) along the desired trajectory of one recording per experiment; returns those files."""
    picks: list[tuple[str, Path]] = []
    for f in run.files["table_i"]:
        t = keep.trials.get(str(f), {})
        s = t.get("spec", {})
        if s.get("controller") == "of2":
            picks.append((f"Table I ω={s['omega']:g}, {s['payload_kg']:g} kg", f))
    for f in run.files["disturbance"][:1]:
        picks.append(("disturbance (s0 → −π/6)", f))
    for f in run.files["pick_place"][:1]:
        picks.append(("pick-place demonstration (sampled)", f))
    w("## Gain condition Eq. (20)")
    w("")
    w("K₁ᵢ > ‖Y_dᵢ‖∞ + ‖Ẏ_dᵢ‖∞ with Y_d from inverse dynamics of the rigid nominal model along (q_d, q̇_d, q̈_d) "
      "minus the gravity compensation the robot adds (so with payload, the payload's weight remains). Margin "
      "K₁ᵢ − (‖Y_dᵢ‖∞ + ‖Ẏ_dᵢ‖∞) per joint, N·m; negative = Eq. (20) fails. Ẏ_d is differenced at 1 ms, except "
      "for the sampled demonstration, whose q̈_d steps at every interpolation knot: there it is differenced at the "
      "knot spacing (20 ms).")
    w("")
    w("| trajectory | " + " | ".join(JOINT_LABELS) + " | Eq. (20) holds for every joint |")
    w("|---|" + "---|" * 8)
    used = []
    for name, f in picks:
        t = keep.trials.get(str(f))
        if not t:
            continue
        g = gains.check_recording(name, t)
        used.append(f)
        w(f"| {name} (`{rel(f)}`) | " + " | ".join(f"{v:.2f}" for v in g.margin) + f" | {_yes(bool(g.holds.all()))} |")
    w("")
    return used


def _figures(w, figdir: Path, keep: _Keep, run: PaperRun, rel) -> None:
    w("## Figures")
    w("")
    made = []
    for fig, (wv, mv), kind in (("fig2", (1.0, 0.0), "q"), ("fig3", (1.0, 0.0), "tau"),
                                ("fig4", (2.0, 1.0), "q"), ("fig5", (2.0, 1.0), "tau")):
        recs = {lab: r for lab, c in (("OF²", "of2"), ("PID", "pid")) if (r := keep.table_rec(c, wv, mv))}
        if not recs:
            continue
        path = figdir / f"{fig}_{'tracking' if kind == 'q' else 'torque'}_w{wv:g}_m{mv:g}.png"
        flags = {lab: compare.joint_flags({k: {"mean": v} for k, v in keep.metrics.get(str(r.path), {}).items()})
                 for lab, r in recs.items()}
        _fig_joints(path, recs, FIGURES[fig], torque=kind == "tau", flags=flags)
        made.append((fig, path))
    dist = {}
    for f in run.files["disturbance"]:
        r = keep.recs.get(str(f))
        if r is not None:
            dist["OF²" if r.spec.get("controller") == "of2" else "PID"] = (r, keep.metrics[str(f)])
    if dist:
        path = figdir / "fig6_disturbance.png"
        _fig_disturbance(path, dist)
        made.append(("fig6", path))
    pp = {}
    for f in run.files["pick_place"]:
        r = keep.recs.get(str(f))
        if r is not None and r.contacts is not None:
            pp["OF²" if r.spec.get("controller") == "of2" else "PID"] = r
    if pp:
        path = figdir / "fig7_pick_place_contacts.png"
        _fig_contacts(path, pp)
        made.append(("fig7", path))
    for fig, path in made:
        w(f"**{FIGURES[fig]}** (from the recordings of the same condition)")
        w("")
        w(f"![{FIGURES[fig]}]({rel(path)})")
        w("")


def _problems(w, run: PaperRun, rel) -> None:
    w("## Problems seen while recording")
    w("")
    if not run.problems:
        w("None: every recording is complete (no sequence gaps, shortfalls, rejected messages or missed commands).")
    for f, probs in run.problems.items():
        w(f"* `{rel(f)}`: " + "; ".join(probs))
    w("")


# --------------------------------------------------------------------------- sweeps and the calibrated twin
# (issue 12: sections that read a sweep's sensitivity.json and a calibration.json; nothing typed in)


def _v(x: float | None, digits: int = 2) -> str:
    return fmt(None if x is None else {"mean": float(x), "n": 1}, digits)


def sensitivity_section(sweep_dir: Path, figdir: Path, rel=str) -> list[str]:
    """Markdown lines: the SALib indices of a morris / saltelli sweep (table and heat map)."""
    d = sa.load(sweep_dir)
    if d is None:
        return []
    res = sa.Sensitivity(d["method"], d["params"], d["indices"], d["points"], d["skipped"])
    fig = sa.plot(res, Path(figdir) / f"sensitivity-{Path(sweep_dir).name}.png")
    key = "μ*" if res.method == "morris" else ("total Sobol index ST ± its 95 % bootstrap confidence, with the "
                                               "first-order index S1 in brackets,")
    L = [f"## Sensitivity to the priors ({res.method}, sweep `{Path(sweep_dir).name}`)", "",
         f"Each cell is the {key} of an output (a Table I cell of one controller, or PID − OF²) for one prior, "
         "from the sweep's rows (SALib). Outputs whose design points were incomplete are listed as skipped.", ""]
    L += sa.table_markdown(res, fmt=lambda v: _v(v, 3))
    L += ["", f"![sensitivity]({rel(fig)})", ""]
    for o in sorted(res.indices):
        if o.startswith("PID−OF²"):
            top = res.ranking(o)[:2]
            L.append(f"* {o}: decided most by " + ", ".join(f"`{p}` ({_v(v, 3)})" for p, v in top))
    L.append("")
    return L


def stability_section(map_path: Path, figdir: Path, rel=str) -> list[str]:
    """Markdown lines: OF²'s stability map (heat maps of Eq. 33 with each point's status, the
    k₂ map, and the edges read off them), from the map file alone."""
    from ..studies import stability as st  # the map's plots (matplotlib): only when the section is asked for

    m = json.loads(Path(map_path).read_text(encoding="utf-8"))
    figs = st.plot(m, figdir)
    n = st.counts(m)
    t = m["trial"]
    L = ["## OF²'s stability map", "",
         f"One in-process trial per point ({m['run']['trials']} in all, {m['run']['failed']} failed): OF² with the "
         f"paper's gains, ω = {t['omega']:g} rad/s, {t['payload_kg']:g} kg, {t['duration']:g} s, on the twin through "
         f"the Baxter SDK interface without jitter, the same link damping on every joint, every other parameter at "
         f"its nominal. A point is a **limit cycle** when {m['limit_cycle_rule']}. Cells: Eq. 33 read at 1 kHz; "
         f"LC = limit cycle, ✕ = diverged. Of the {len(m['points'])} damping × latency × rate points "
         f"{n['stable']} are stable, {n['limit_cycle']} cycle and {n['failed']} diverged.", "",
         f"![stability map]({rel(figs[0])})", "", f"![k2 map]({rel(figs[1])})", ""]
    L += ["| state rate | latency | least stable-making damping (N·m·s/rad) | Eq. 33 there |", "|---|---|---|---|"]
    for rate in m["axes"]["state_rate_hz"]:
        for lat in m["axes"]["latency_s"]:
            pts = sorted((p for p in m["points"] if p["state_rate_hz"] == rate and p["latency_s"] == lat),
                         key=lambda p: p["link_damping"])
            # the smallest damping from which every larger grid damping is stable too
            edge = next((p for i, p in enumerate(pts) if all(q["status"] == "stable" for q in pts[i:])), None)
            L.append(f"| {rate:g} Hz | {lat * 1e3:g} ms | {_v(edge['link_damping'], 1) if edge else 'none ≤ ' + _v(pts[-1]['link_damping'], 1)} "
                     f"| {_v(edge['error_norm']) if edge else '—'} |")
    k = m["k2_map"]
    L += ["", f"k₂ map (link damping {k['link_damping']:g}, {k['state_rate_hz']:g} Hz): the largest k₂ that is "
          "stable at each latency (the paper's is 30):", "", "| latency | largest stable k₂ | Eq. 33 there |",
          "|---|---|---|"]
    for lat in k["axes"]["latency_s"]:
        ok = [p for p in k["points"] if p["latency_s"] == lat and p["status"] == "stable"]
        best = max(ok, key=lambda p: p["k2"]) if ok else None
        L.append(f"| {lat * 1e3:g} ms | {_v(best['k2'], 0) if best else 'none'} | {_v(best['error_norm']) if best else '—'} |")
    L.append("")
    return L


def interval_widths(cal: dict) -> list[str]:
    """Markdown lines: how wide OF²'s predicted Eq. 33 interval is in each Table I row (hi/lo)
    and where its ends lie against the paper's OF² value (× the paper's), so that a pass
    that comes from wide priors says so."""
    L = ["How wide the predicted OF² error intervals are (a criterion passed by a wide interval is a weak "
         "pass):", "", "| row (ω, m) | interval hi/lo | low end / paper | high end / paper |", "|---|---|---|---|"]
    ends = []
    for (w, m) in experiments.TABLE_I_CONDITIONS:
        q = cal["intervals"][f"{w:g},{m:g}"]["error_norm"]["of2"]
        paper = experiments.PAPER_TABLE_I[(w, m)]["error_norm"]["of2"]
        if not q:
            L.append(f"| {w:g},{m:g} | — | — | — |")
            continue
        ends += [q[0] / paper, q[2] / paper]
        L.append(f"| {w:g},{m:g} | {_v(q[2] / q[0])}× | {_v(q[0] / paper)}× | {_v(q[2] / paper)}× |")
    if ends:
        L += ["", f"Across the rows the interval ends lie at {_v(min(ends))}–{_v(max(ends))}× the paper's OF² error."]
    return L


def prediction_drivers(cal: dict, row: str = "1,0", top: int = 3) -> list[str]:
    """Markdown lines: each controller's predicted Eq. 33 range in ``row`` over the samples and
    the sampled priors it follows most (Spearman rank correlation, scipy), so that what decides a
    prediction is read off the run itself; none with fewer than 6 samples."""
    from scipy.stats import spearmanr  # only where a calibration section is written

    fitted = set(cal["best"]["values"])
    preds = [p for p in cal["predictions"] if p["rows"].get(row)]
    if len(preds) < 6:
        return []
    names = [k for k in preds[0]["values"] if k not in fitted]
    L = [f"What the predicted Eq. 33 follows in row {row} (Spearman ρ over the {len(preds)} samples; few samples "
         "in many dimensions: indicative, not a sensitivity analysis):", ""]
    for c in ("of2", "pid"):
        ys = [p["rows"][row][c]["error_norm"] for p in preds]
        rho = []
        for k in names:
            xs = [p["values"][k] for p in preds]
            r = float(spearmanr(xs, ys).statistic) if len(set(xs)) > 1 else float("nan")
            if math.isfinite(r):
                rho.append((abs(r), k, r))
        rho.sort(reverse=True)
        L.append(f"* {c.upper()}: {_v(min(ys))}–{_v(max(ys))}; " + ", ".join(f"`{k}` ρ = {_v(r)}" for _, k, r in rho[:top]))
    return L


def validation_table(cal: dict) -> list[str]:
    """Markdown lines: the √(T/D) reading of Eq. 33 against full-length trials (``[validate]``)."""
    L = ["Eq. 33 read by √(T/D) from the D-second trials beside full-length trials of the same sample "
         "(the plan's `[validate]`):", "",
         "| sample | row (ω, m) | controller | T (s) | scaled | full length | scaled / full |", "|---|---|---|---|---|---|---|"]
    for v in cal["validation"]:
        if v.get("failed"):
            L.append(f"| {v['sample']} | {v['row']} | {v['controller']} | — | — | — | trial failed |")
        else:
            L.append(f"| {v['sample']} | {v['row']} | {v['controller'].upper()} | {_v(v['length_s'], 1)} | "
                     f"{_v(v['scaled'])} | {_v(v['full'])} | {_v(v['ratio'], 3)} |")
    ratios = [v["ratio"] for v in cal["validation"] if "ratio" in v]
    if ratios:
        L += ["", f"scaled / full: {_v(min(ratios), 3)}–{_v(max(ratios), 3)} over {len(ratios)} trial pairs."]
    return L


def calibrated_twin_section(cal_dir: Path, figdir: Path, rel=str) -> list[str]:
    """Markdown lines: "Calibrated twin" from ``cal_dir/calibration.json`` (residuals of the
    PID fit, OF²'s predicted intervals beside the paper's values, each criterion)."""
    cal = cb.load(cal_dir)
    if cal is None:
        return []
    fig = cb.plot(cal, Path(figdir) / "calibrated-twin.png")
    best = cal["best"]
    L = ["## Calibrated twin", "",
         f"Plan `{cal['plan']}` (SHA-256 `{cal['plan_sha256'][:16]}…`, declared before the run in "
         f"`plan.lock.json`), {cal['trials']} in-process trials ({cal['failed']} failed) in "
         f"{_v(cal['wall_s'], 0)} s on {cal['backend']} ({cal['workers']} CPUs, load {cal['load_avg']}). "
         "Only PID-side parameters were fitted, to the paper's eight PID numbers; OF² keeps the paper's gains. "
         "Eq. 33 is read at the fitted or fixed trial length T by √(T/D) scaling of the simulated D-second trial"
         " (and at the paper's 1 kHz by √(1 kHz/rate) for a trial whose states came slower); the paper's Eq. 34 is "
         f"read as our `{cal.get('torque_reading', 'torque_controller')}`.", "",
         f"Best fit: {', '.join(f'`{k}` = {_v(v, 4)}' for k, v in best['values'].items())}; "
         f"T = {_v(best['trial_length_s'], 1)} s; objective (Σ log² ratio) {_v(best['objective'], 3)}.", "",
         "| row (ω, m) | PID error twin | paper | log ratio | PID torque twin | paper | log ratio |",
         "|---|---|---|---|---|---|---|"]
    for row, r in best["residuals"].items():
        e, t = r["error_norm"], r["torque"]
        L.append(f"| {row} | {_v(e[0])} | {_v(e[1], 1)} *paper* | {_v(e[2], 3)} | {_v(t[0])} | {_v(t[1], 1)} *paper* "
                 f"| {_v(t[2], 3)} |")
    L += ["", "Predicted OF² rows (median and interval over the unconstrained priors and the kept fits) beside "
          "the paper:", "",
          "| row (ω, m) | OF² error | paper | OF² torque | paper | PID−OF² error | PID/OF² torque |",
          "|---|---|---|---|---|---|---|"]
    for (w, m) in experiments.TABLE_I_CONDITIONS:
        row = f"{w:g},{m:g}"
        iv = cal["intervals"][row]
        p = experiments.PAPER_TABLE_I[(w, m)]

        def q(x):
            return "—" if not x else f"{_v(x[1])} [{_v(x[0])}, {_v(x[2])}]"
        L.append(f"| {row} | {q(iv['error_norm']['of2'])} | {_v(p['error_norm']['of2'], 1)} *paper* | "
                 f"{q(iv['torque']['of2'])} | {_v(p['torque']['of2'], 1)} *paper* | {q(iv['error_norm']['diff'])} | "
                 f"{q(iv['torque']['ratio'])} |")
    L += ["", *interval_widths(cal)]
    drivers = prediction_drivers(cal)
    if drivers:
        L += ["", *drivers]
    if cal.get("validation"):
        L += ["", *validation_table(cal)]
    pp = cal["intervals"].get(cb.PICK_PLACE_ROW)
    if pp:
        t = pp["torque"]
        paper = experiments.PAPER_PICK_PLACE_TORQUE
        L += ["", f"Predicted pick-and-place torques (Eq. 34 averaged over each sample's replays, {t['n']} samples; "
              "the paper averages ten replays):", "",
              "| controller | twin | paper |", "|---|---|---|",
              f"| OF² | {q(t['of2'])} | {_v(paper['of2'], 1)} *paper* |",
              f"| PID | {q(t['pid'])} | {_v(paper['pid'], 1)} *paper* |",
              f"| PID/OF² | {q(t['ratio'])} | {_v(paper['pid'] / paper['of2'], 2)} *paper* |"]
    L += ["", "Criteria (declared in the plan before the run):", ""]
    for c in cal["criteria"]:
        L.append(f"* **{c['id']}** ({c['kind']}, {c['metric']}): **{'passed' if c['passed'] else 'failed'}** — "
                 f"{c.get('text') or ''} " + "; ".join(
                     f"{r['row']}: {'ok' if r['passed'] else 'no'}"
                     + (f" (share {_v(r['share'])})" if "share" in r else "")
                     + (f" (paper {_v(r['paper'])} in [{_v(r['interval'][0])}, {_v(r['interval'][1])}]?)"
                        if "interval" in r else "")
                     + (f" (scaled/full {_v(r['ratio'], 3)})" if "ratio" in r else "") for r in c["rows"]))
    L += ["", f"![calibrated twin]({rel(fig)})", ""]
    return L

"""The report's figures (matplotlib, Agg): the paper's Figures 2–6, the pick-and-place
contacts and the NN controller's cost; ``of2 plot`` draws with :func:`joint_figure` too.

Rendering only: each function draws the arrays or figures it is given into one PNG.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from of2 import analysis, robot
from of2.recording import TrialData
from of2tools.paper.analyze import Recording

FIG_JOINTS = (1, 3, 5)  # s1, e1, w1: the joints the paper plots
JOINT_LABELS = robot.JOINTS
FIGURES = {
    "fig2": "Figure 2 — tracking of s1, e1, w1, no payload, ω = 1 rad/s",
    "fig3": "Figure 3 — torques of s1, e1, w1, no payload, ω = 1 rad/s",
    "fig4": "Figure 4 — tracking of s1, e1, w1, 1 kg payload, ω = 2 rad/s",
    "fig5": "Figure 5 — torques of s1, e1, w1, 1 kg payload, ω = 2 rad/s",
    "fig6": "Figure 6 — s0 against an external push (experiment 4)",
    "fig7": "Pick and place — contact forces of one replay per controller (no figure in the paper)",
}


def fig_joints(path: Path, recs: dict[str, Recording], title: str, torque: bool,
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


def fig_disturbance(path: Path, recs: dict[str, tuple[Recording, dict]]) -> None:
    """Figure 6: s0 and its controller torque against the push, per controller (label →
    (recording, its metrics))."""
    import matplotlib.pyplot as plt  # here, not at the top: matplotlib loads only when a figure is drawn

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


def fig_contacts(path: Path, recs: dict[str, Recording]) -> None:
    """The pick-and-place contact forces of one replay per controller (label → recording)."""
    import matplotlib.pyplot as plt  # here, not at the top: matplotlib loads only when a figure is drawn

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


def nn_cost_figure(path: Path, curve: list[dict], of2_p50: float | None) -> Path:
    """The NN controller's CPU µs per step against its hidden-layer size (``curve``: rows of
    ``hidden``, ``p50``, ``p99``), with OF²'s median (``of2_p50``) and the 1 ms period."""
    import matplotlib.pyplot as plt  # here, not at the top: matplotlib loads only when a figure is drawn

    fig, ax = plt.subplots(figsize=(5, 3.2))
    hs = [r["hidden"] for r in curve]
    ax.loglog(hs, [r["p50"] for r in curve], "o-", label="median")
    ax.loglog(hs, [r["p99"] for r in curve], "s--", label="p99")
    if of2_p50 is not None:
        ax.axhline(of2_p50, color="k", lw=0.8, label="OF² median")
    ax.axhline(1000.0, color="r", lw=0.8, label="1 ms period")
    ax.set_xlabel("hidden-layer size L")
    ax.set_ylabel("CPU µs per step")
    ax.set_title("NN controller: cost of one 1 kHz step")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)

"""OF²'s stability map: link damping × command latency × state rate, and k₂ × latency.

One in-process trial per grid point (of2tools/run/inprocess.py through the sweep runner): OF² with
the paper's gains, ω = 1 rad/s, no payload, on the twin through the Baxter SDK interface
with no jitter (the latency axis is then the whole delay, in whole 1 ms ticks), the link
damping the same on every joint. Each point is classified as of2/stability.py says
(``stable``, ``limit_cycle``, ``failed``) and carries Eq. 33 read at 1 kHz (a 100 Hz
trial's is scaled by √10, as the calibration reads it). The k₂ map holds the damping at
the URDF's 0.7 and the rate at 1 kHz.

    python -m of2tools.studies.stability run  [--out docs/data/stability-map.json] [--workers 2]
    python -m of2tools.studies.stability plot [--map docs/data/stability-map.json] [--figdir docs/figures]

The map is the data ``of2.stability.assess`` reads (the Baxter bridge's warning, of2tools/deploy/ros_local.py).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from of2 import metrics as eq
from of2 import robot
from of2.stability import MAP_PATH, STATUSES, load_map

from of2tools.run.trial import software_versions
from of2tools.studies import params as P
from of2tools.studies.sweep import Runner, TrialJob

ROOT = MAP_PATH.parents[2]
DAMPING = (0.7, 1.0, 2.0, 3.0, 5.0, 10.0)  # N·m·s/rad, every joint
LATENCY = (0.0, 0.001, 0.002, 0.003, 0.005, 0.008)  # s (the documented SDK path 4.6 ms acts as 5 ticks)
RATES = (100.0, 1000.0)  # Hz
K2 = (10.0, 20.0, 30.0, 40.0)  # the paper's k₂ is 30
K2_DAMPING = 0.7
K2_RATE = 1000.0
BASE = {"controller": "of2", "omega": 1.0, "payload_kg": 0.0, "duration": 5.0, "interface": "baxter-sdk",
        "interface_jitter_s": 0.0}


def jobs() -> tuple[list[TrialJob], list[TrialJob]]:
    """(the damping × latency × rate trials, the k₂ × latency trials)."""
    main, k2 = [], []
    for b in DAMPING:
        for lat in LATENCY:
            for rate in RATES:
                spec, sim = P.apply(BASE, {"effects.link_damping[all]": b, "interface.latency_s": lat,
                                           "interface.state_rate_hz": rate})
                main.append(TrialJob(sample=len(main), values={"link_damping": b, "latency_s": lat,
                                                               "state_rate_hz": rate}, spec=spec, sim_overrides=sim))
    for k in K2:
        for lat in LATENCY:
            spec, sim = P.apply({**BASE, "gains": {"k2": k}},
                                {"effects.link_damping[all]": K2_DAMPING, "interface.latency_s": lat,
                                 "interface.state_rate_hz": K2_RATE})
            k2.append(TrialJob(sample=len(k2), values={"k2": k, "latency_s": lat}, spec=spec, sim_overrides=sim))
    return main, k2


def classify(row: dict) -> dict[str, Any]:
    """A sweep row as a map point: ``status``, ``cycle_joints`` (the joints in a saturated limit
    cycle: both of of2.metrics.joint_diagnostics' flags, the error's peak above a few Hz and the
    torque at its limit), ``oscillating`` (the peak flag alone: a small periodic residual of a
    well-tracking joint raises it too), each flagged joint's peak (Hz, amplitude rad) and
    saturation, and ``error_norm`` (Eq. 33 at 1 kHz)."""
    if row.get("status") != "ok":
        return {"status": "failed", "cycle_joints": [], "error_norm": None, "error": str(row.get("error"))[:200]}
    osc = [j for j in robot.JOINTS if row[f"cycle_share_varying_{j}"] >= eq.LIMIT_CYCLE_DOMINANT_SHARE]
    cyc = [j for j in osc if row[f"saturation_{j}"] >= eq.SATURATION_DOMINANT_FRACTION]
    expected = BASE["duration"] * 1000.0
    err = float(row["error_norm"]) * math.sqrt(expected / float(row["samples"]))
    return {"status": "limit_cycle" if cyc else "stable", "cycle_joints": cyc, "oscillating": osc,
            "error_norm": err,
            "peaks": {j: {"hz": float(row[f"cycle_hz_{j}"]), "amplitude": float(row[f"cycle_amplitude_{j}"]),
                          "saturation": float(row[f"saturation_{j}"])} for j in osc}}


def run(out: Path = MAP_PATH, workers: int | None = 2, address: str | None = None) -> dict:
    """Run both maps and write ``out``; returns the map."""
    main, k2 = jobs()
    t0 = time.perf_counter()
    with Runner(address, workers) as runner:
        rows = runner.map(main + k2)
        backend = runner.backend
    wall = time.perf_counter() - t0
    points = [{**j.values, **classify(r)} for j, r in zip(main, rows[:len(main)])]
    k2_points = [{**j.values, **classify(r)} for j, r in zip(k2, rows[len(main):])]
    m = {"about": "OF² (the paper's gains) on the twin through the Baxter SDK interface: one in-process trial per "
                  "point; of2/stability.py reads it, of2tools/studies/stability.py made it.",
         "trial": {**BASE, "gains": "paper (k2 30, kd 1, K1 of2.robot.PAPER_K1)",
                   "other_parameters": "the twin's defaults (services/sim/priors.py nominals)"},
         "limit_cycle_rule": f"a joint's error has a spectral peak ≥ {eq.LIMIT_CYCLE_MIN_HZ:g} Hz holding ≥ "
                             f"{eq.LIMIT_CYCLE_DOMINANT_SHARE:g} of its varying energy and its torque sits at the "
                             f"effort limit ≥ {eq.SATURATION_DOMINANT_FRACTION:.0%} of the time (both flags of "
                             "of2.metrics.joint_diagnostics)",
         "error_norm": "Eq. 33 of the trial at 1 kHz (rad)",
         "axes": {"link_damping": list(DAMPING), "latency_s": list(LATENCY), "state_rate_hz": list(RATES)},
         "points": points,
         "k2_map": {"axes": {"k2": list(K2), "latency_s": list(LATENCY)}, "link_damping": K2_DAMPING,
                    "state_rate_hz": K2_RATE, "points": k2_points},
         "run": {"trials": len(rows), "failed": sum(1 for r in rows if r.get("status") != "ok"),
                 "wall_s": wall, "cpu_s": sum(float(r.get("cpu_s") or 0.0) for r in rows), "backend": backend,
                 "versions": software_versions()}}
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    Path(out).write_text(json.dumps(m, indent=1) + "\n")
    return m


def _grid(points: list[dict], xs: list[float], ys: list[float], xkey: str, ykey: str):
    val = np.full((len(ys), len(xs)), np.nan)
    status = [["" for _ in xs] for _ in ys]
    for p in points:
        i, j = ys.index(p[ykey]), xs.index(p[xkey])
        val[i, j] = p["error_norm"] if p["error_norm"] is not None else np.nan
        status[i][j] = p["status"]
    return val, status


def _panel(ax, val, status, xs, ys, xlabel, title, norm):
    im = ax.imshow(val, origin="lower", aspect="auto", cmap="viridis", norm=norm)
    for i in range(len(ys)):
        for j in range(len(xs)):
            s = status[i][j]
            mark = {"stable": "", "limit_cycle": "LC", "failed": "✕"}[s] if s else "?"
            txt = "—" if math.isnan(val[i, j]) else f"{val[i, j]:.0f}"
            light = not math.isnan(val[i, j]) and norm(val[i, j]) > 0.6  # viridis turns yellow at the top
            ax.text(j, i, f"{txt}\n{mark}" if mark else f"{txt}\nok", ha="center", va="center", fontsize=6,
                    color="black" if light else "white", fontweight="bold" if s == "stable" else "normal")
    ax.set_xticks(range(len(xs)), [f"{x:g}" for x in xs], fontsize=7)
    ax.set_yticks(range(len(ys)), [f"{y * 1e3:g}" for y in ys], fontsize=7)
    ax.set_xlabel(xlabel, fontsize=8)
    ax.set_ylabel("command latency (ms)", fontsize=8)
    ax.set_title(title, fontsize=8)
    return im


def plot(m: dict, figdir: Path) -> list[Path]:
    """Heat maps of Eq. 33 with each point's status: damping × latency per rate, and k₂ × latency."""
    import matplotlib  # only when a map is drawn: matplotlib is slow to import and the runs need none

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after the backend is chosen, as matplotlib requires
    from matplotlib.colors import LogNorm  # (with pyplot)

    figdir = Path(figdir)
    figdir.mkdir(parents=True, exist_ok=True)
    errs = [p["error_norm"] for p in m["points"] + m["k2_map"]["points"] if p["error_norm"]]
    norm = LogNorm(vmin=min(errs), vmax=max(errs))
    ax_d, ax_l, rates = m["axes"]["link_damping"], m["axes"]["latency_s"], m["axes"]["state_rate_hz"]
    fig, axes = plt.subplots(1, len(rates), figsize=(4.6 * len(rates), 3.8), squeeze=False)
    for ax, rate in zip(axes[0], rates):
        pts = [p for p in m["points"] if p["state_rate_hz"] == rate]
        val, status = _grid(pts, ax_d, ax_l, "link_damping", "latency_s")
        im = _panel(ax, val, status, ax_d, ax_l, "link viscous damping, every joint (N·m·s/rad)",
                    f"state rate {rate:g} Hz", norm)
    fig.colorbar(im, ax=axes[0].tolist(), label=f"Eq. 33 (rad, {m['trial']['duration']:g} s at 1 kHz)")
    fig.suptitle("OF² (paper gains) on the twin, SDK interface: Eq. 33; ok = stable, LC = limit cycle, ✕ = diverged", fontsize=9)
    p1 = figdir / "stability-map.png"
    fig.savefig(p1, dpi=120)
    plt.close(fig)
    k = m["k2_map"]
    fig, ax = plt.subplots(figsize=(5.2, 3.8))
    val, status = _grid(k["points"], k["axes"]["k2"], k["axes"]["latency_s"], "k2", "latency_s")
    im = _panel(ax, val, status, k["axes"]["k2"], k["axes"]["latency_s"], "k₂ (paper: 30)",
                f"link damping {k['link_damping']:g} N·m·s/rad, {k['state_rate_hz']:g} Hz", norm)
    fig.colorbar(im, ax=ax, label=f"Eq. 33 (rad, {m['trial']['duration']:g} s at 1 kHz)")
    fig.tight_layout()
    p2 = figdir / "stability-map-k2.png"
    fig.savefig(p2, dpi=120)
    plt.close(fig)
    return [p1, p2]


def counts(m: dict) -> dict[str, int]:
    """How many map points (damping × latency × rate) have each status."""
    return {s: sum(1 for p in m["points"] if p["status"] == s) for s in STATUSES}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m of2tools.studies.stability", description="OF²'s stability map")
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run the trials and write the map")
    r.add_argument("--out", type=Path, default=MAP_PATH)
    r.add_argument("--workers", type=int, default=2)
    r.add_argument("--address")
    p = sub.add_parser("plot", help="draw the heat maps")
    p.add_argument("--map", type=Path, default=MAP_PATH)
    p.add_argument("--figdir", type=Path, default=ROOT / "docs" / "figures")
    args = ap.parse_args(argv)
    if args.cmd == "run":
        m = run(args.out, args.workers, args.address)
        print(json.dumps({"counts": counts(m), **m["run"]}, indent=1, default=str))
    else:
        for f in plot(json.loads(args.map.read_text()), args.figdir):
            print(f)


if __name__ == "__main__":
    main()

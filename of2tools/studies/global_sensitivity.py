"""Global sensitivity of the Table I metrics (and of PID − OF²) to the priors, with SALib.

A sweep with ``design = "morris"`` (screening: μ*, σ of the elementary effects) or
``design = "saltelli"`` (Sobol indices S1, ST) and a ``[cross]`` over ``controller``,
``omega`` and ``payload_kg`` gives, per design point, the Table I cells. The outputs
analysed are, for each condition (ω, m): the error (Eq. 33) and the controller torque
(Eq. 34) of each controller, and their differences PID − OF². A design point with a
failed trial leaves those outputs out (SALib needs every point); the result says how
many points each output used.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from of2tools.studies.sweep import SweepError, SweepSpec, load_rows

OUTPUT_METRICS = ("error_norm", "torque_controller")


@dataclass
class Sensitivity:
    """Indices per output. ``method`` ``morris`` (``mu_star``, ``sigma``, ``mu_star_conf``) or
    ``sobol`` (``S1``, ``ST``, ``S1_conf``, ``ST_conf``); ``indices[output][name][param]``;
    ``points[output]``: design points used; ``skipped``: outputs that could not be analysed."""

    method: str
    params: list[str]
    indices: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict)
    points: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"method": self.method, "params": self.params, "indices": self.indices, "points": self.points,
                "skipped": self.skipped}

    def ranking(self, output: str) -> list[tuple[str, float]]:
        key = "mu_star" if self.method == "morris" else "ST"
        d = self.indices.get(output, {}).get(key, {})
        return sorted(d.items(), key=lambda kv: -kv[1])


def outputs_by_point(rows: list[dict], n_points: int) -> dict[str, np.ndarray]:
    """{output name: (n_points,) values (NaN where a trial is missing or failed)}."""
    out: dict[str, np.ndarray] = {}

    def put(name: str, i: int, v: float) -> None:
        out.setdefault(name, np.full(n_points, np.nan))[i] = v

    cells: dict[tuple, dict] = {}
    for r in rows:
        if r["status"] != "ok":
            continue
        w, m, c = r.get("omega"), r.get("payload_kg"), r.get("controller")
        cells.setdefault((r["sample"], w, m), {})[c] = r
    for (i, w, m), by_c in cells.items():
        for metric in OUTPUT_METRICS:
            for c, r in by_c.items():
                put(f"{c} {metric} ω={w:g} m={m:g}", i, r[metric])
            if "pid" in by_c and "of2" in by_c:
                put(f"PID−OF² {metric} ω={w:g} m={m:g}", i, by_c["pid"][metric] - by_c["of2"][metric])
    return out


def analyse(spec: SweepSpec, out: Path) -> Sensitivity:
    """Morris or Sobol indices of every output of the sweep in ``out``.

    Raises:
        SweepError: the sweep is not a morris / saltelli design, or has no rows.
    """
    if spec.design not in ("morris", "saltelli"):
        raise SweepError(f"sensitivity needs a morris or saltelli design, not {spec.design}")
    rows = load_rows(out)
    if not rows:
        raise SweepError(f"{out}: no rows; run the sweep first")
    x = spec.unit_points()
    problem = spec.problem()
    res = Sensitivity("morris" if spec.design == "morris" else "sobol", [p.name for p in spec.params])
    for name, y in sorted(outputs_by_point(rows, len(x)).items()):
        if np.isnan(y).any():
            res.skipped[name] = f"{int(np.isnan(y).sum())} of {len(y)} design points missing"
            continue
        if spec.design == "morris":
            from SALib.analyze import morris

            si = morris.analyze(problem, x, y, num_levels=4, seed=spec.seed)
            keys = ("mu_star", "sigma", "mu_star_conf")
        else:
            from SALib.analyze import sobol

            si = sobol.analyze(problem, y, calc_second_order=False, seed=spec.seed)
            keys = ("S1", "ST", "S1_conf", "ST_conf")
        res.indices[name] = {k: {p: float(v) for p, v in zip(res.params, si[k])} for k in keys}
        res.points[name] = len(y)
    (Path(out) / "sensitivity.json").write_text(json.dumps(res.to_dict(), indent=1))
    return res


def plot(res: Sensitivity, path: Path, outputs: list[str] | None = None) -> Path:
    """A bar chart of μ* (Morris) or ST (Sobol) per parameter for each output (a heat map
    when there are many outputs)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    key = "mu_star" if res.method == "morris" else "ST"
    outs = outputs or sorted(res.indices)
    mat = np.array([[res.indices[o][key][p] for p in res.params] for o in outs]) if outs else np.zeros((0, 0))
    if res.method == "morris" and mat.size:  # μ* in each output's own units: normalise per row
        mat = mat / np.maximum(mat.max(axis=1, keepdims=True), 1e-300)
    fig, ax = plt.subplots(figsize=(max(6.5, 3.2 + 1.1 * len(res.params)), 0.9 + 0.28 * len(outs)))
    im = ax.imshow(mat, aspect="auto", cmap="viridis", vmin=0, vmax=1)
    ax.set_xticks(range(len(res.params)), res.params, rotation=30, ha="right", fontsize=7)
    ax.set_yticks(range(len(outs)), outs, fontsize=7)
    fig.colorbar(im, ax=ax, label="μ* / max μ* of the row" if res.method == "morris" else "total Sobol index ST")
    ax.set_title(f"Sensitivity of the Table I outputs to the priors ({res.method})", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def table_markdown(res: Sensitivity, fmt=lambda v: f"{v:.3g}") -> list[str]:
    """Markdown lines: one row per output, one column per parameter (μ*; or ST ± its 95 %
    confidence with S1 beside it)."""
    key = "mu_star" if res.method == "morris" else "ST"
    lines = ["| output | " + " | ".join(f"`{p}`" for p in res.params) + " | points |",
             "|---|" + "---|" * len(res.params) + "---|"]
    def cell(o: str, p: str) -> str:
        ix = res.indices[o]
        if key == "ST" and "S1" in ix:  # Sobol: ST ± its bootstrap confidence, and the first-order S1
            return f"{fmt(ix['ST'][p])} ± {fmt(ix['ST_conf'][p])} (S1 {fmt(ix['S1'][p])})"
        return fmt(ix[key][p])

    for o in sorted(res.indices):
        lines.append(f"| {o} | " + " | ".join(cell(o, p) for p in res.params) + f" | {res.points[o]} |")
    for o, why in sorted(res.skipped.items()):
        lines.append(f"| {o} | " + " | ".join("—" for _ in res.params) + f" | skipped: {why} |")
    return lines


def load(out: Path) -> dict[str, Any] | None:
    p = Path(out) / "sensitivity.json"
    return json.loads(p.read_text()) if p.exists() else None

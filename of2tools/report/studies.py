"""The report's study sections: the robot-model sensitivity and the moved priors of the
paper run, a sweep's SALib indices and the calibrated twin.

Rendering: the groups come from :func:`of2tools.paper.compare.group_index`, the statements and
ratios from :mod:`of2tools.report.values`; a sweep's indices and a calibration are read with
their own modules' loaders (:mod:`of2tools.studies.global_sensitivity`,
:mod:`of2tools.studies.calibrate`), nothing typed in.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from of2tools.paper import analyze, compare, experiments
from of2tools.report.markdown import cell, mrad, ratio_range, single, yes
from of2tools.report.values import lt, mean, setting_agreement, table_values
from of2tools.studies import calibrate as cb
from of2tools.studies import global_sensitivity as sa


def robot_model_sensitivity(w, groups: dict, plan: experiments.Plan) -> None:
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

            w(f"| {om:g} | {m:g} | {cell(gp, 'error_norm')} | {cell(go, 'error_norm')} | {cell(gp, 'torque_controller')} | "
              f"{cell(go, 'torque_controller')} | {cell(gp, 'torque_total')} | {cell(go, 'torque_total')} | "
              f"{yes(lt(row['of2']['error_norm'], row['pid']['error_norm']))} |")
        w("")
        stm, paper, agree, agree_free = setting_agreement(tv)
        verdicts.append((name, agree, agree_free))
        for s, v in stm:
            w(f"* {s}: **{yes(v)}** (*paper*: {yes(paper[s])})")
        w("")
    w("Which settings reproduce the paper's tracking pattern (every statement above answered as in the paper):")
    w("")
    for name, ok, ok_free in verdicts:
        w(f"* {name}: **{yes(ok)}**; the statements without payload alone: **{yes(ok_free)}**")
    w("")
    decides(w, groups, plan)


def variants(w, groups: dict, plan: experiments.Plan) -> None:
    """Table I under each variant (one prior or realism setting moved), beside the nominal, and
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
                v, v0 = mean(g, "error_norm"), mean(g0, "error_norm")
                delta = "—" if v is None or v0 is None else f"{v - v0:+.2f}"
                flags = compare.flag_sentence(g) if g is not None else ""
                w(f"| {name} | {om:g} | {m:g} | {label} | {cell(g0, 'error_norm')} | {cell(g, 'error_norm')} | "
                  f"{delta} | {mrad(g0, 'error_rms_sum')} | {mrad(g, 'error_rms_sum')} | {flags or '—'} |")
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
            cells.append(cell(g, "error_norm"))
            if mean(g, "error_norm") is not None:
                vals.append(mean(g, "error_norm"))
        spread = f"{max(vals) - min(vals):.2f}" if len(vals) == len(experiments.WRIST_SWEEP) else "—"
        w(f"| {om:g} | {m:g} | " + " | ".join(cells) + f" | {spread} |")
    w("")


def decides(w, groups: dict, plan: experiments.Plan) -> None:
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
    w(f"* Series elasticity (SEA ÷ rigid, no payload): OF² {ratio_range([(e(sea, k, 'of2'), e(rigid, k, 'of2')) for k in free])}, "
      f"PID {ratio_range([(e(sea, k, 'pid'), e(rigid, k, 'pid')) for k in free])}.")
    w(f"* The PID's speed-ratio limiter (r = 0.3 ÷ r = 1.0, SEA): "
      f"{ratio_range([(e(sea, k, 'pid'), e(fast, k, 'pid')) for k in experiments.TABLE_I_CONDITIONS])}; "
      f"(r = 0.3 ÷ raw): {ratio_range([(e(sea, k, 'pid'), e(raw, k, 'pid')) for k in experiments.TABLE_I_CONDITIONS])}.")
    w(f"* The 1 kg payload (with ÷ without, SEA): OF² "
      f"{ratio_range([(e(sea, (om, 1.0), 'of2'), e(sea, (om, 0.0), 'of2')) for om in (1.0, 2.0)])}, PID "
      f"{ratio_range([(e(sea, (om, 1.0), 'pid'), e(sea, (om, 0.0), 'pid')) for om in (1.0, 2.0)])}.")
    w("")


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
    L += sa.table_markdown(res, fmt=lambda v: single(v, 3))
    L += ["", f"![sensitivity]({rel(fig)})", ""]
    for o in sorted(res.indices):
        if o.startswith("PID−OF²"):
            top = res.ranking(o)[:2]
            L.append(f"* {o}: decided most by " + ", ".join(f"`{p}` ({single(v, 3)})" for p, v in top))
    L.append("")
    return L


def stability_section(map_path: Path, figdir: Path, rel=str) -> list[str]:
    """Markdown lines: OF²'s stability map (heat maps of Eq. 33 with each point's status, the
    k₂ map, and the edges read off them), from the map file alone."""
    from of2tools.studies import stability as st  # the map's plots (matplotlib): only when the section is asked for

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
            L.append(f"| {rate:g} Hz | {lat * 1e3:g} ms | {single(edge['link_damping'], 1) if edge else 'none ≤ ' + single(pts[-1]['link_damping'], 1)} "
                     f"| {single(edge['error_norm']) if edge else '—'} |")
    k = m["k2_map"]
    L += ["", f"k₂ map (link damping {k['link_damping']:g}, {k['state_rate_hz']:g} Hz): the largest k₂ that is "
          "stable at each latency (the paper's is 30):", "", "| latency | largest stable k₂ | Eq. 33 there |",
          "|---|---|---|"]
    for lat in k["axes"]["latency_s"]:
        ok = [p for p in k["points"] if p["latency_s"] == lat and p["status"] == "stable"]
        best = max(ok, key=lambda p: p["k2"]) if ok else None
        L.append(f"| {lat * 1e3:g} ms | {single(best['k2'], 0) if best else 'none'} | {single(best['error_norm']) if best else '—'} |")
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
        L.append(f"| {w:g},{m:g} | {single(q[2] / q[0])}× | {single(q[0] / paper)}× | {single(q[2] / paper)}× |")
    if ends:
        L += ["", f"Across the rows the interval ends lie at {single(min(ends))}–{single(max(ends))}× the paper's OF² error."]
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
        L.append(f"* {c.upper()}: {single(min(ys))}–{single(max(ys))}; " + ", ".join(f"`{k}` ρ = {single(r)}" for _, k, r in rho[:top]))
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
            L.append(f"| {v['sample']} | {v['row']} | {v['controller'].upper()} | {single(v['length_s'], 1)} | "
                     f"{single(v['scaled'])} | {single(v['full'])} | {single(v['ratio'], 3)} |")
    ratios = [v["ratio"] for v in cal["validation"] if "ratio" in v]
    if ratios:
        L += ["", f"scaled / full: {single(min(ratios), 3)}–{single(max(ratios), 3)} over {len(ratios)} trial pairs."]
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
         f"{single(cal['wall_s'], 0)} s on {cal['backend']} ({cal['workers']} CPUs, load {cal['load_avg']}). "
         "Only PID-side parameters were fitted, to the paper's eight PID numbers; OF² keeps the paper's gains. "
         "Eq. 33 is read at the fitted or fixed trial length T by √(T/D) scaling of the simulated D-second trial"
         " (and at the paper's 1 kHz by √(1 kHz/rate) for a trial whose states came slower); the paper's Eq. 34 is "
         f"read as our `{cal.get('torque_reading', 'torque_controller')}`.", "",
         f"Best fit: {', '.join(f'`{k}` = {single(v, 4)}' for k, v in best['values'].items())}; "
         f"T = {single(best['trial_length_s'], 1)} s; objective (Σ log² ratio) {single(best['objective'], 3)}.", "",
         "| row (ω, m) | PID error twin | paper | log ratio | PID torque twin | paper | log ratio |",
         "|---|---|---|---|---|---|---|"]
    for row, r in best["residuals"].items():
        e, t = r["error_norm"], r["torque"]
        L.append(f"| {row} | {single(e[0])} | {single(e[1], 1)} *paper* | {single(e[2], 3)} | {single(t[0])} | {single(t[1], 1)} *paper* "
                 f"| {single(t[2], 3)} |")
    L += ["", "Predicted OF² rows (median and interval over the unconstrained priors and the kept fits) beside "
          "the paper:", "",
          "| row (ω, m) | OF² error | paper | OF² torque | paper | PID−OF² error | PID/OF² torque |",
          "|---|---|---|---|---|---|---|"]
    for (w, m) in experiments.TABLE_I_CONDITIONS:
        row = f"{w:g},{m:g}"
        iv = cal["intervals"][row]
        p = experiments.PAPER_TABLE_I[(w, m)]

        def q(x):
            return "—" if not x else f"{single(x[1])} [{single(x[0])}, {single(x[2])}]"
        L.append(f"| {row} | {q(iv['error_norm']['of2'])} | {single(p['error_norm']['of2'], 1)} *paper* | "
                 f"{q(iv['torque']['of2'])} | {single(p['torque']['of2'], 1)} *paper* | {q(iv['error_norm']['diff'])} | "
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
              f"| OF² | {q(t['of2'])} | {single(paper['of2'], 1)} *paper* |",
              f"| PID | {q(t['pid'])} | {single(paper['pid'], 1)} *paper* |",
              f"| PID/OF² | {q(t['ratio'])} | {single(paper['pid'] / paper['of2'], 2)} *paper* |"]
    L += ["", "Criteria (declared in the plan before the run):", ""]
    for c in cal["criteria"]:
        L.append(f"* **{c['id']}** ({c['kind']}, {c['metric']}): **{'passed' if c['passed'] else 'failed'}** — "
                 f"{c.get('text') or ''} " + "; ".join(
                     f"{r['row']}: {'ok' if r['passed'] else 'no'}"
                     + (f" (share {single(r['share'])})" if "share" in r else "")
                     + (f" (paper {single(r['paper'])} in [{single(r['interval'][0])}, {single(r['interval'][1])}]?)"
                        if "interval" in r else "")
                     + (f" (scaled/full {single(r['ratio'], 3)})" if "ratio" in r else "") for r in c["rows"]))
    L += ["", f"![calibrated twin]({rel(fig)})", ""]
    return L

"""The report's sections on the paper's experiments: what was run, our readings, Table I
and what makes up its errors, which torque the paper counts, the differences, pick and
place, the push, more baselines, the gain condition, the figures, the problems.

Rendering: each section writes markdown lines through ``w`` from values computed in
:mod:`of2tools.report.values` and the groups of :func:`of2tools.paper.compare.group_index`;
numbers go through :func:`of2tools.paper.compare.fmt`.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

from of2 import controllers, robot
from of2tools.paper import analyze, compare, experiments, gains
from of2tools.paper.compare import fmt
from of2tools.paper.run import PaperRun
from of2tools.report.figures import (FIGURES, JOINT_LABELS, fig_contacts, fig_disturbance, fig_joints,
                                     nn_cost_figure)
from of2tools.report.markdown import cell, group_rows, num, yes
from of2tools.report.values import (Kept, error_makeup, lt, mean, paper_values, pattern, torque_views)
from services.sim import priors

NAMES = {"pid": "PID", "of2": "OF²"}  # a controller key's name in the tables


def durations(w, run: PaperRun) -> None:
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


def readings(w, keep: Kept) -> None:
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


def table_i(w, tv: dict, plan: experiments.Plan) -> None:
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


        w(f"| {om:g} | {m:g} | {cell(gp, 'error_norm')} | {cell(go, 'error_norm')} | {pp['error_norm']['pid']} | "
          f"{pp['error_norm']['of2']} | {cell(gp, 'torque_controller')} | {cell(go, 'torque_controller')} | "
          f"{cell(gp, 'torque_total')} | {cell(go, 'torque_total')} | {pp['torque']['pid']} | {pp['torque']['of2']} |")
    w("")
    dominated(w, tv)
    ours_c = dict(pattern(tv, "torque_controller"))
    ours_t = dict(pattern(tv, "torque_total"))
    paper = dict(pattern(paper_values(), "torque_controller"))
    w("The paper's pattern, checked on our numbers (computed):")
    w("")
    w("| statement | ours | *paper* |")
    w("|---|---|---|")
    for s, v in ours_c.items():
        w(f"| {s} | {yes(v)} | {yes(paper[s])} |")
    total, paper_torque = list(ours_t)[-1], list(paper)[-1]  # the torque statement comes last
    w(f"| {total} | {yes(ours_t[total])} | {yes(paper[paper_torque])} |")
    w("")


def dominated(w, tv: dict) -> None:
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
            made = error_makeup(g)
            flags, share = made["flags"], made["share"]
            cells = []
            for j, jn in enumerate(JOINT_LABELS):
                text = cell(g, f"error_norm_{jn}")
                cells.append(text + (f" (**{'; '.join(flags[j])}**)" if flags[j] else ""))
            if made["dominant"]:
                total = made["total"]
                verdict = (f"**a limit cycle is the main part of this cell's error**: joints in it carry "
                           f"{100 * share:.0f} % of Σ‖eᵢ‖₂, most "
                           + ", ".join(f"{JOINT_LABELS[j]} ({100 * norm / total:.0f} %, {f:.0f} Hz)"
                                       for j, norm, f in made["top"]))
            elif share:
                verdict = f"joints in a limit cycle carry {100 * share:.0f} % of Σ‖eᵢ‖₂"
            else:
                verdict = "no limit cycle"
            w(f"| {om:g} | {m:g} | {name} | " + " | ".join(cells)
              + f" | {cell(g, 'error_norm_without_wrists')} | {verdict} |")
    w("")
    w("N (samples per joint) in every cell: the trial length × the state rate (1 kHz); RMS error per joint "
      "is ‖eᵢ‖₂/√N (`of2 compare --json`: `error_rms_<joint>`).")
    w("")


def priors_section(w) -> None:
    """The priors table (services/sim/priors.py), as docs/design.md carries it."""
    w("## Priors: every model number that is not a published fact")
    w("")
    w("The twin's results depend on these (nominal = what every trial above used unless its setting says "
      "otherwise). Source: `services/sim/priors.py`, the one table the code's defaults are checked against.")
    w("")
    w(priors.markdown_table())


def which_torque(w, tv: dict) -> None:
    w("## Which torque do the paper's numbers count?")
    w("")
    w("For each controller and condition, the ratio of the paper's Eq. (34) value to ours in each view "
      "(1 = equal); the view nearer 1 on a log scale is the one the paper's number resembles.")
    w("")
    w("| ω | kg | controller | *paper* | ours ctrl | ours total | paper/ctrl | paper/total | nearer |")
    w("|---|---|---|---|---|---|---|---|---|")
    rows, count = torque_views(tv)
    for r in rows:
        om, m, p, g = r["omega"], r["payload"], r["paper"], r["group"]
        name = NAMES[r["controller"]]
        if r["near"] is None:
            w(f"| {om:g} | {m:g} | {name} | {p} | — | — | — | — | — |")
            continue
        w(f"| {om:g} | {m:g} | {name} | {p} | {fmt(g['metrics']['torque_controller'])} | "
          f"{fmt(g['metrics']['torque_total'])} | {r['ratio_controller']:.2f} | {r['ratio_total']:.2f} | {r['near']} |")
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


def differences(w, tv: dict, plan: experiments.Plan) -> None:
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


def pick_place(w, run: PaperRun, groups: dict, keep: Kept, rel) -> None:
    w("## Experiment 3 — teach by demonstration, pick and place")
    w("")
    for f in run.files["teach"]:
        m = keep.metrics.get(str(f), {})
        w(f"Demonstration `{rel(f)}`: {num(m.get('duration_s'))} s long; grasp at {num(m.get('grasp_time'))} s, "
          f"release at {num(m.get('release_time'))} s; the cube ended {num(m.get('place_error_m'), 3)} m from "
          f"the place spot; the operator's largest force {num(m.get('operator_force_peak'))} N; contact with "
          f"the table peaked at {num(m.get('contact_table_peak'))} N and with the cube (not held) at "
          f"{num(m.get('contact_object_peak'))} N.")
    w("")
    w("Replays (mean ± sd over the replays; contact with the table counts the arm and the held cube, "
      "contact with the cube counts the arm while it is not held; *paper*: Eq. (34) averaged over ten replays):")
    w("")
    w("| controller | replays | Σ‖eᵢ‖₂ rad | Σ\\|avg τᵢ\\| ctrl N·m | Σ\\|avg τᵢ\\| total N·m | *paper* Σ\\|avg τᵢ\\| | "
      "table peak N | table impulse N·s | cube peak N | cube impulse N·s | placed (fraction) |")
    w("|---|---|---|---|---|---|---|---|---|---|---|")
    paper = {analyze.OF2_KEY: experiments.PAPER_PICK_PLACE_TORQUE["of2"],
             analyze.pid_key(): experiments.PAPER_PICK_PLACE_TORQUE["pid"]}
    for row in group_rows(groups, "pick_place", lambda g, mm: [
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
          f"{yes(lt(mean(o, 'torque_controller'), mean(p, 'torque_controller')))}; less total torque: "
          f"{yes(lt(mean(o, 'torque_total'), mean(p, 'torque_total')))}; a smaller peak contact force with the "
          f"table: {yes(lt(mean(o, 'contact_table_peak'), mean(p, 'contact_table_peak')))}; with the cube: "
          f"{yes(lt(mean(o, 'contact_object_peak'), mean(p, 'contact_object_peak')))}; tracks the demonstration "
          f"more closely (Eq. 33): {yes(lt(mean(o, 'error_norm'), mean(p, 'error_norm')))}.")
        w("")


def disturbance(w, run: PaperRun, groups: dict, keep: Kept) -> None:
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
    for row in group_rows(groups, "disturbance", lambda g, mm: [
            fmt(mm["error_at_push"], 4), fmt(mm["peak_deviation"], 4), fmt(mm["time_to_return"], 3),
            fmt(mm["push_impulse"]), fmt(mm["s0_torque_peak_controller"]), fmt(mm["s0_torque_peak_total"]),
            fmt(mm["s0_torque_mean_controller"]), fmt(mm["torque_controller"]), fmt(mm["torque_total"])]):
        w(row)
    w("")
    w("\"—\" for the time to return means the joint was not back within 0.01 rad of q_d at the end of the record "
      "(or never was before the push: see the first column).")
    w("")


def baselines(w, run: PaperRun, groups: dict, figdir: Path, rel) -> None:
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
              + " | ".join(cell(groups.get((cond, key)), metric) for _, _, cond in conds) + " |")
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
        w(f"| {analyze.controller_label(key)} | {p['n'] if p else 0} | {cell(p, 'error_norm')} | {cell(p, 'torque_controller')} | "
          f"{cell(p, 'torque_total')} | {cell(p, 'contact_table_peak')} | {cell(d, 'peak_deviation')} | "
          f"{cell(d, 'time_to_return')} |")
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
        path = nn_cost_figure(figdir / "nn-cost.png", curve,
                              per["of2"]["p50"] if "of2" in per and "p50" in per["of2"] else None)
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


def gain_table(w, keep: Kept, run: PaperRun, rel) -> list[Path]:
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
        w(f"| {name} (`{rel(f)}`) | " + " | ".join(f"{v:.2f}" for v in g.margin) + f" | {yes(bool(g.holds.all()))} |")
    w("")
    return used


def figures(w, figdir: Path, keep: Kept, run: PaperRun, rel) -> None:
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
        fig_joints(path, recs, FIGURES[fig], torque=kind == "tau", flags=flags)
        made.append((fig, path))
    dist = {}
    for f in run.files["disturbance"]:
        r = keep.recs.get(str(f))
        if r is not None:
            dist["OF²" if r.spec.get("controller") == "of2" else "PID"] = (r, keep.metrics[str(f)])
    if dist:
        path = figdir / "fig6_disturbance.png"
        fig_disturbance(path, dist)
        made.append(("fig6", path))
    pp = {}
    for f in run.files["pick_place"]:
        r = keep.recs.get(str(f))
        if r is not None and r.contacts is not None:
            pp["OF²" if r.spec.get("controller") == "of2" else "PID"] = r
    if pp:
        path = figdir / "fig7_pick_place_contacts.png"
        fig_contacts(path, pp)
        made.append(("fig7", path))
    for fig, path in made:
        w(f"**{FIGURES[fig]}** (from the recordings of the same condition)")
        w("")
        w(f"![{FIGURES[fig]}]({rel(path)})")
        w("")


def problems(w, run: PaperRun, rel) -> None:
    w("## Problems seen while recording")
    w("")
    if not run.problems:
        w("None: every recording is complete (no sequence gaps, shortfalls, rejected messages or missed commands).")
    for f, probs in run.problems.items():
        w(f"* `{rel(f)}`: " + "; ".join(probs))
    w("")

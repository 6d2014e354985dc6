"""Run every experiment of the paper in one session of services.

:func:`run_all` records, in order: the teaching demonstration (experiment 3's first half),
Table I (experiments 1–2), the pick-and-place replays, the disturbance trials
(experiment 4) and Table I again under each robot-model setting of the sensitivity study.
Each trial is one MCAP file in ``out``; the returned :class:`PaperRun` only says which file
belongs to which section and how long things took: every number of the report is then
computed from the files (:mod:`of2tools.paper.compare`).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from of2tools.run.trial import Session, TrialSpec

from of2tools.paper import experiments
from of2tools.paper.compare import Prefetch
from of2tools.paper.teach import TeachSpec, load_demo, pick_place_specs, run_teach

SECTIONS = ("teach", "table_i", "pick_place", "disturbance", "sensitivity", "baselines")


class Progress(Protocol):
    """What :func:`run_all` reports as it goes (the CLI draws a progress bar from it)."""

    def start(self, label: str, duration: float) -> None: ...
    def advance(self, t: float, duration: float) -> None: ...
    def done(self, label: str, path: Path, problems: list[str]) -> None: ...


@dataclass
class PaperRun:
    """Which recording belongs to which part of the report.

    Attributes:
        plan: the durations and counts used.
        files: section name → recordings, in the order they were made.
        sensitivity: recording → sensitivity setting name.
        wall_s: section name → wall time (s).
        problems: recording → what :func:`of2tools.run.trial.find_problems` found (empty lists omitted).
        controllers: the further controllers of the "more baselines" section (``--controllers``).
    """

    plan: experiments.Plan
    files: dict[str, list[Path]] = field(default_factory=lambda: {s: [] for s in SECTIONS})
    sensitivity: dict[str, str] = field(default_factory=dict)
    wall_s: dict[str, float] = field(default_factory=dict)
    problems: dict[str, list[str]] = field(default_factory=dict)
    controllers: list[str] = field(default_factory=list)
    cost: dict = field(default_factory=dict)  # of2tools.bench.controllers.bench_section(), with the baselines

    def to_dict(self) -> dict:
        return {"plan": self.plan.name, "files": {s: [str(p) for p in fs] for s, fs in self.files.items()},
                "sensitivity": self.sensitivity, "wall_s": self.wall_s, "problems": self.problems,
                "controllers": self.controllers, "cost": self.cost}

    @classmethod
    def from_dict(cls, d: dict) -> "PaperRun":
        """Read back :meth:`to_dict` (``DIR/run.json``), e.g. to rewrite a report."""
        plan = experiments.PLANS.get(d.get("plan"))
        if plan is None:
            raise ValueError(f"unknown plan {d.get('plan')!r}; known: {', '.join(experiments.PLANS)}")
        run = cls(plan)
        for s in SECTIONS:
            run.files[s] = [Path(p) for p in d.get("files", {}).get(s, [])]
        run.sensitivity = dict(d.get("sensitivity", {}))
        run.wall_s = dict(d.get("wall_s", {}))
        run.problems = dict(d.get("problems", {}))
        run.controllers = list(d.get("controllers", []))
        run.cost = dict(d.get("cost", {}))
        return run

    def all_files(self) -> list[Path]:
        seen, out = set(), []
        for s in SECTIONS:
            for p in self.files[s]:
                if p not in seen:
                    seen.add(p)
                    out.append(p)
        return out


def planned_trials(plan: experiments.Plan, controllers: tuple[str, ...] = ()) -> int:
    """How many recordings :func:`run_all` makes for ``plan`` (and the further ``controllers``)."""
    table = 8
    sens = len(experiments.sensitivity_specs(plan.sensitivity_duration))
    if plan.sensitivity_duration == plan.table_duration:
        sens -= 8  # the default setting reuses Table I
    return (1 + table + 2 * plan.replays + 2 + sens + len(experiments.variant_specs(plan.sensitivity_duration))
            + len(controllers) * (4 + plan.replays + 1))


def kept(section: str, label: str) -> bool:
    """Whether the report needs a recording's arrays (figures, gain table), not just its metrics."""
    return section in ("teach", "table_i", "disturbance") or (section == "pick_place" and label.endswith("-r00"))


def run_all(session: Session, plan: experiments.Plan, progress: Progress, prefetch: Prefetch | None = None,
            controllers: tuple[str, ...] = (), gains: dict[str, dict] | None = None) -> PaperRun:
    """Run every trial of ``plan`` on ``session``'s services (started once).

    With ``prefetch``, each recording is analysed in a worker process while the next
    trial runs. Each of the further ``controllers`` (the "more baselines" section) then
    runs Table I, the pick-and-place replays and the disturbance trial, with its
    parameters from ``gains[name]`` (frozen defaults otherwise).
    """
    run = PaperRun(plan, controllers=list(controllers))

    def done(section: str, label: str, path: Path, problems: list[str]) -> Path:
        run.files[section].append(path)
        if problems:
            run.problems[str(path)] = problems
        if prefetch is not None:
            prefetch.submit(path, kept(section, label))
        progress.done(label, path, problems)
        return path

    def trial(section: str, spec: TrialSpec) -> Path:
        progress.start(spec.name(), spec.duration)
        res = session.run(spec, progress=progress.advance)
        return done(section, spec.name(), res.path, res.problems)

    t0 = time.monotonic()
    teach = TeachSpec(duration=plan.teach_max_duration)
    progress.start("teach-demo", teach.duration)
    demo_res = run_teach(teach, session.bus, out_dir=session.out_dir, progress=progress.advance,
                         service_check=session.check_local)
    done("teach", "teach-demo", demo_res.path, demo_res.problems)
    run.wall_s["teach"] = time.monotonic() - t0

    t0 = time.monotonic()
    table_files = {}
    for spec in experiments.table_i_specs(plan.table_duration):
        table_files[(spec.controller, spec.omega, spec.payload_kg)] = trial("table_i", spec)
    run.wall_s["table_i"] = time.monotonic() - t0

    t0 = time.monotonic()
    demo = load_demo(demo_res.path)
    for controller in ("pid", "of2"):
        for spec in pick_place_specs(demo, controller, plan.replays, tail=plan.replay_tail):
            trial("pick_place", spec)
    run.wall_s["pick_place"] = time.monotonic() - t0

    t0 = time.monotonic()
    for controller in ("pid", "of2"):
        trial("disturbance", experiments.disturbance_spec(controller, plan))
    run.wall_s["disturbance"] = time.monotonic() - t0

    t0 = time.monotonic()
    reuse = plan.sensitivity_duration == plan.table_duration
    for name, spec in experiments.sensitivity_specs(plan.sensitivity_duration):
        if reuse and name == experiments.SENSITIVITY_OF2_FROM:
            path = table_files[(spec.controller, spec.omega, spec.payload_kg)]
            run.files["sensitivity"].append(path)
        else:
            path = trial("sensitivity", spec)
        run.sensitivity[str(path)] = name
    for name, spec in experiments.variant_specs(plan.sensitivity_duration):  # issue 11: one prior moved at a time
        run.sensitivity[str(trial("sensitivity", spec))] = name
    run.wall_s["sensitivity"] = time.monotonic() - t0

    t0 = time.monotonic()
    for c in controllers:
        g = (gains or {}).get(c)
        specs = experiments.baseline_specs(c, plan) + pick_place_specs(demo, c, plan.replays, tail=plan.replay_tail)
        for spec in specs:
            trial("baselines", dataclasses.replace(spec, gains=g))
        trial("baselines", dataclasses.replace(experiments.disturbance_spec(c, plan), gains=g))
    if controllers:
        run.wall_s["baselines"] = time.monotonic() - t0
    return run

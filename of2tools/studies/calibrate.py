"""``of2 calibrate PLAN.toml``: fit the twin's PID side to the paper's eight PID numbers,
then predict OF²'s Table I rows as intervals, judged by criteria declared in the plan.

The plan file (TOML; ``examples/calibrate-pid.toml``) is declared before anything runs:
its text and SHA-256 are written to ``OUT/plan.lock.json`` before the first trial, and
every result names that hash. It says:

* ``[plan]`` ``name``, ``duration`` (simulated s per trial);
* ``[units]`` how the paper's numbers are read: ``sample_rate_hz`` (N = T × rate; the
  paper states 1 kHz), ``trial_length`` (the paper's unstated T: a number of seconds,
  fixed, or ``"fit"``, a nuisance fitted within ``trial_length_bounds``), ``torque``
  (which of our Eq. 34 torques the paper's number is: ``torque_controller`` or
  ``torque_total``);
* ``[fit]`` the optimiser's ``trials`` and ``seed``, ``keep`` (the best fits carried into
  the prediction, so that the fit's own spread reaches the intervals) and
  ``[[fit.param]]`` the PID-side parameters with bounds (names as in sweeps,
  of2tools/studies/params.py). No OF² parameter can be named: OF²'s gains are not sweep
  parameters, and the fit runs PID trials only;
* ``[predict]`` ``samples`` (Sobol points), ``interval`` (quantiles, e.g. [0.05, 0.95])
  and ``[[predict.param]]`` the priors the PID rows do not constrain, with ranges;
  A predicted parameter may instead list ``values`` (a discrete prior, e.g. the SDK's
  state rates, which must divide 1 kHz): the Sobol coordinate picks one of them evenly;
* ``[pick_place]`` (optional) the pick-and-place prediction: ``replays`` per controller
  and prediction sample (replays of one demonstration recorded in-process, zero-G with
  the simulated operator, seed ``teach_seed``; the replays' own seeds as in ``of2 paper``),
  ``samples`` (the first that many prediction samples also run them; default all). The
  paper's pick-and-place torques (Eq. 34 averaged over ten replays) become a row
  ``pick_place``;
* ``[validate]`` (optional) the check of that reading: the first ``samples`` prediction
  samples also run their Table I trials at full length (the sample's fitted T, rounded to
  0.1 s), and ``validation`` in the result holds, per row and controller, the scaled
  D-second Eq. 33 beside the full-length one;
* ``[[criteria]]`` what decides, each with ``id``, ``kind`` and ``metric``
  (``error_norm``, ``torque``, or ``pick_place_torque`` for the pick-and-place row):
  ``sign`` — the share of predictions where PID − OF² has the paper's sign is at least
  ``min_share`` in every row; ``ratio`` — the paper's PID/OF² ratio lies in the
  predicted interval of the ratio in every row; ``contains`` — the paper's OF² value
  lies in the predicted OF² interval in every row; ``scaling`` (``metric = "error_norm"``,
  needs ``[validate]``) — every validated trial's scaled Eq. 33 lies within ``tolerance``
  (relative, default 0.1) of its full-length value.

Reading Eq. 33 at another trial length: Σᵢ‖eᵢ‖₂ grows as √N for a steady periodic error,
so a trial of D simulated seconds is read at length T as error × √(T/D) (an
approximation that ignores the start transient; stated in the report). With
``trial_length = "fit"`` the T that best matches the four PID error rows is found in
closed form for each candidate (the mean log-ratio), within its bounds. Eq. 34 (an
average) does not depend on T.

The objective is the sum of squared log-ratios of our eight PID numbers to the paper's
(scale-free: errors and torques weigh alike). Optuna's TPE sampler, seeded.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from of2tools.studies import params as P
from of2tools.paper.experiments import PAPER_PICK_PLACE_TORQUE, PAPER_TABLE_I, TABLE_I_CONDITIONS
from of2tools.studies.sweep import Param, Runner, SweepError, TrialJob

KINDS = ("sign", "ratio", "contains", "scaling")
METRICS = ("error_norm", "torque", "pick_place_torque")
PICK_PLACE_ROW = "pick_place"
TORQUES = ("torque_controller", "torque_total")


class PlanError(SweepError):
    """A calibration plan that cannot be used."""


@dataclass(frozen=True)
class Criterion:
    id: str
    kind: str
    metric: str
    min_share: float = 0.9
    text: str = ""
    tolerance: float = 0.1  # kind "scaling": relative

    @classmethod
    def from_dict(cls, d: dict) -> "Criterion":
        bad = set(d) - {"id", "kind", "metric", "min_share", "text", "tolerance"}
        if bad:
            raise PlanError(f"[[criteria]] {d.get('id')!r}: unknown key(s) {sorted(bad)}")
        c = cls(str(d.get("id", "")), d.get("kind", ""), d.get("metric", ""), float(d.get("min_share", 0.9)),
                str(d.get("text", "")), float(d.get("tolerance", 0.1)))
        if not c.id or c.kind not in KINDS or c.metric not in METRICS:
            raise PlanError(f"[[criteria]] {d}: needs id, kind in {KINDS}, metric in {METRICS}")
        if not 0 < c.min_share <= 1:
            raise PlanError(f"[[criteria]] {c.id}: min_share must be in (0, 1]")
        if c.kind == "scaling" and (c.metric != "error_norm" or not 0 < c.tolerance < 1):
            raise PlanError(f"[[criteria]] {c.id}: a scaling criterion judges error_norm, 0 < tolerance < 1")
        return c


@dataclass(frozen=True)
class Plan:
    """A parsed calibration plan (see the module docstring)."""

    name: str
    duration: float
    sample_rate_hz: float
    trial_length: float | None  # None: fitted
    trial_length_bounds: tuple[float, float]
    torque: str
    fit_params: tuple[Param, ...]
    fit_trials: int
    fit_seed: int
    keep: int
    predict_params: tuple[Param, ...]
    samples: int
    interval: tuple[float, float]
    criteria: tuple[Criterion, ...]
    base: dict = field(default_factory=dict)
    text: str = ""
    pick_place_replays: int = 0  # 0: no pick-and-place prediction
    pick_place_samples: int = 0
    teach_seed: int = 0
    validate_samples: int = 0  # 0: no full-length check of the √(T/D) reading

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()

    @classmethod
    def load(cls, path: Path) -> "Plan":
        path = Path(path)
        text, d = P.read_toml(path, PlanError)
        try:
            return cls.from_dict(d, text)
        except (PlanError, SweepError, ValueError, TypeError) as exc:
            raise PlanError(f"{path}: {exc}") from None

    @classmethod
    def from_dict(cls, d: dict, text: str = "") -> "Plan":
        bad = set(d) - {"plan", "units", "fit", "predict", "criteria", "base", "pick_place", "validate"}
        if bad:
            raise PlanError(f"unknown table(s) {sorted(bad)}")
        pl, un, fi, pr = (d.get(k, {}) for k in ("plan", "units", "fit", "predict"))
        tl = un.get("trial_length", "fit")
        bounds = tuple(float(v) for v in un.get("trial_length_bounds", (5.0, 120.0)))
        if tl != "fit":
            tl = P.finite_number("units.trial_length", tl)
            if tl <= 0:
                raise PlanError("units.trial_length must be > 0 s or \"fit\"")
        if len(bounds) != 2 or not 0 < bounds[0] < bounds[1]:
            raise PlanError("units.trial_length_bounds must be [low, high] s with 0 < low < high")
        torque = un.get("torque", "torque_controller")
        if torque not in TORQUES:
            raise PlanError(f"units.torque must be one of {TORQUES}, not {torque!r}")
        fit_params = tuple(Param.from_dict(p) for p in fi.get("param", []))
        pred_params = tuple(Param.from_dict(p) for p in pr.get("param", []))
        for p in fit_params:
            if p.values is not None:
                raise PlanError(f"{p.name}: a fitted parameter needs low/high bounds, not values")
        for p in fit_params + pred_params:
            if P.resolve(p.name).field in ("controller", "gains", "omega", "payload_kg", "duration"):
                raise PlanError(f"{p.name}: not a model parameter (the controllers, their gains and the "
                                "paper's conditions are fixed)")
        names = [p.name for p in fit_params + pred_params]
        if len(set(names)) != len(names):
            raise PlanError("a parameter is both fitted and sampled")
        interval = tuple(float(v) for v in pr.get("interval", (0.05, 0.95)))
        if len(interval) != 2 or not 0 <= interval[0] < interval[1] <= 1:
            raise PlanError("predict.interval must be two quantiles [lo, hi] in [0, 1]")
        plan = cls(name=str(pl.get("name", "calibration")), duration=P.finite_number("plan.duration",
                                                                                      pl.get("duration", 20.0)),
                   sample_rate_hz=P.finite_number("units.sample_rate_hz", un.get("sample_rate_hz", 1000.0)),
                   trial_length=None if tl == "fit" else tl, trial_length_bounds=bounds, torque=torque,
                   fit_params=fit_params, fit_trials=int(fi.get("trials", 30)), fit_seed=int(fi.get("seed", 0)),
                   keep=int(fi.get("keep", 3)), predict_params=pred_params, samples=int(pr.get("samples", 16)),
                   interval=interval, criteria=tuple(Criterion.from_dict(c) for c in d.get("criteria", [])),
                   base=dict(d.get("base", {})), text=text)
        pp = d.get("pick_place")
        if pp is not None:
            bad = set(pp) - {"replays", "samples", "teach_seed"}
            if bad:
                raise PlanError(f"[pick_place]: unknown key(s) {sorted(bad)}")
            replays, n = int(pp.get("replays", 1)), int(pp.get("samples", plan.samples))
            if not 1 <= replays <= 100 or not 1 <= n <= plan.samples:
                raise PlanError("[pick_place]: 1 ≤ replays ≤ 100 and 1 ≤ samples ≤ predict.samples")
            plan = dataclasses.replace(plan, pick_place_replays=replays, pick_place_samples=n,
                                       teach_seed=int(pp.get("teach_seed", 0)))
        if any(c.metric == "pick_place_torque" for c in plan.criteria) and not plan.pick_place_replays:
            raise PlanError("a pick_place_torque criterion needs a [pick_place] table")
        va = d.get("validate")
        if va is not None:
            bad = set(va) - {"samples"}
            n = va.get("samples", 1)
            if bad or isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= plan.samples:
                raise PlanError("[validate]: only samples, 1 ≤ samples ≤ predict.samples")
            plan = dataclasses.replace(plan, validate_samples=n)
        if any(c.kind == "scaling" for c in plan.criteria) and not plan.validate_samples:
            raise PlanError("a scaling criterion needs a [validate] table")
        if plan.sample_rate_hz != 1000.0:
            raise PlanError("units.sample_rate_hz: the twin samples at its 1 kHz loop; the paper states 1 kHz")
        if not (1 <= plan.keep <= plan.fit_trials) or plan.fit_trials < 1 or plan.samples < 1:
            raise PlanError("fit.trials ≥ 1, 1 ≤ fit.keep ≤ fit.trials and predict.samples ≥ 1 are needed")
        if not 0.1 <= plan.duration <= 3600:
            raise PlanError("plan.duration must be in [0.1, 3600] s")
        if not plan.fit_params:
            raise PlanError("[[fit.param]]: at least one PID-side parameter to fit")
        if not plan.criteria:
            raise PlanError("[[criteria]]: declare at least one criterion before running")
        return plan

    def trial_count(self) -> int:
        return (4 * self.fit_trials + 8 * self.samples + 2 * self.pick_place_replays * self.pick_place_samples
                + 8 * self.validate_samples)


def sample_values(params: tuple[Param, ...], u: np.ndarray) -> dict[str, Any]:
    """The parameter values of one unit-cube point ``u`` (a range: uniform or log-uniform;
    ``values``: one of them, the unit interval split evenly)."""
    out: dict[str, Any] = {}
    for p, x in zip(params, u):
        if p.values is not None:
            out[p.name] = p.values[min(int(x * len(p.values)), len(p.values) - 1)]
        elif p.log:
            out[p.name] = math.exp(math.log(p.low) + x * (math.log(p.high) - math.log(p.low)))
        else:
            out[p.name] = p.low + x * (p.high - p.low)
    return out


def _jobs(plan: Plan, values: dict[str, Any], controllers: tuple[str, ...], sample: int,
          duration: float | None = None) -> list[TrialJob]:
    jobs = []
    for (w, m) in TABLE_I_CONDITIONS:
        for c in controllers:
            spec, sim = P.apply({"duration": duration or plan.duration, **plan.base},
                                {**values, "controller": c, "omega": w, "payload_kg": m})
            jobs.append(TrialJob(sample=sample, values=dict(values), spec=spec, sim_overrides=sim))
    return jobs


def _pick_place_replays(plan: Plan, log: Callable[[str], None]) -> dict[str, list]:
    """The replay specs per controller: one demonstration recorded in-process (zero-G, the
    simulated operator, as ``of2 paper`` records it through the services), replayed."""
    # here, not at the top: the pick-and-place rows alone need the teaching engine
    from of2tools.run.inprocess import run_teach_inprocess
    from of2tools.paper.teach import TeachSpec, demo_from_data, pick_place_specs

    res = run_teach_inprocess(TeachSpec(seed=plan.teach_seed))
    demo = demo_from_data(res.data, res.trial_id, TeachSpec(seed=plan.teach_seed))
    if demo.grasp_t is None or demo.release_t is None:
        raise PlanError("the in-process demonstration did not grasp and release the object; "
                        "see of2tools/paper/experiments.py teach_scenario")
    log(f"demonstration: {demo.duration:.1f} s, grasp at {demo.grasp_t:.2f} s, release at {demo.release_t:.2f} s")
    return {c: pick_place_specs(demo, c, plan.pick_place_replays) for c in ("pid", "of2")}


def pick_place_jobs(plan: Plan, values: dict[str, Any], replays: dict[str, list], sample: int) -> list[TrialJob]:
    jobs = []
    for c, specs in replays.items():
        for rep in specs:
            spec, sim = P.apply({**rep.to_dict(), **plan.base}, {**values, "controller": c})
            jobs.append(TrialJob(sample=sample, values=dict(values), spec=spec, sim_overrides=sim))
    return jobs


def _torque(plan: Plan, row: dict) -> float:
    return float(row[plan.torque])


def fit_length(plan: Plan, sim_errors: list[float]) -> float:
    """The trial length T (s) under which the four simulated PID errors (of ``plan.duration``
    s) best match the paper's in log terms (or the plan's fixed T)."""
    if plan.trial_length is not None:
        return plan.trial_length
    paper = [PAPER_TABLE_I[c]["error_norm"]["pid"] for c in TABLE_I_CONDITIONS]
    mean = float(np.mean([math.log(p / e) for p, e in zip(paper, sim_errors)]))
    t = plan.duration * math.exp(2.0 * mean)  # error ∝ √T
    lo, hi = plan.trial_length_bounds
    return min(max(t, lo), hi)


def full_length(fit_t: float) -> float:
    """The duration (s) a validation trial runs for a fitted length ``fit_t``: rounded to 0.1 s."""
    return round(float(fit_t), 1)


def at_rate(plan: Plan, row: dict, duration: float | None = None) -> float:
    """A row's Eq. 33 read at the paper's sample rate: a trial whose states came at another
    rate (the SDK interface at 100 Hz has a tenth of the samples) is scaled by
    √(D × rate / samples), the same √N reading; at 1 kHz the factor is exactly 1.
    ``duration``: the trial's D (s), default the plan's."""
    err = float(row["error_norm"])
    n = row.get("samples")
    expected = (duration or plan.duration) * plan.sample_rate_hz
    return err if n is None or n == expected else err * math.sqrt(expected / float(n))


def scale_error(plan: Plan, err: float, t_len: float) -> float:
    """Eq. 33 of a ``plan.duration`` s trial read at length ``t_len`` s (√N scaling)."""
    return err * math.sqrt(t_len / plan.duration)


def residuals(plan: Plan, rows: list[dict]) -> tuple[dict, float, float]:
    """({(ω, m): {"error_norm": (ours, paper, log-ratio), "torque": …}}, T, objective)."""
    errs = [at_rate(plan, r) for r in rows]
    t_len = fit_length(plan, errs)
    out, obj = {}, 0.0
    for cond, r, err in zip(TABLE_I_CONDITIONS, rows, errs):
        e = scale_error(plan, err, t_len)
        tq = _torque(plan, r)
        pe, pt = PAPER_TABLE_I[cond]["error_norm"]["pid"], PAPER_TABLE_I[cond]["torque"]["pid"]
        le, lt = math.log(e / pe), math.log(max(tq, 1e-9) / pt)
        obj += le * le + lt * lt
        out[cond] = {"error_norm": (e, pe, le), "torque": (tq, pt, lt)}
    return out, t_len, obj


@dataclass
class Calibration:
    """The outcome (also OUT/calibration.json)."""

    plan: str
    plan_sha256: str
    fits: list[dict]
    best: dict
    predictions: list[dict]
    intervals: dict
    criteria: list[dict]
    trials: int
    failed: int
    failures: list[dict]
    wall_s: float
    fit_wall_s: float
    backend: str
    workers: int
    load_avg: tuple
    torque_reading: str = "torque_controller"  # the plan's reading of the paper's Eq. 34
    robot_params: dict | None = None  # a measured robot's parameters the twin used (--robot-params)
    validation: list = field(default_factory=list)  # the √(T/D) reading against full-length trials

    def to_dict(self) -> dict:
        return self.__dict__.copy()


Log = Callable[[str], None]


def calibrate(plan: Plan, out: Path, *, address: str | None = None, workers: int | None = None,
              log: Log = lambda s: None, progress: Callable[[int, int], None] | None = None) -> Calibration:
    """Fit, predict, judge; everything into ``out`` (plan.lock.json first)."""
    # here, not at the top: optuna loads only for a calibration run
    import optuna

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    robot = plan.base.get("robot_params")  # a measured robot (of2 calibrate --robot-params) changes the design
    (out / "plan.lock.json").write_text(json.dumps({"plan": plan.name, "sha256": plan.sha256, "text": plan.text,
                                                     "declared_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                                                     **({"robot_params": robot} if robot else {})}, indent=1))
    total = plan.trial_count()
    done = [0]
    failed = [0]

    def tick(n: int) -> None:
        done[0] += n
        if progress is not None:
            progress(done[0], total)

    t0 = time.perf_counter()
    with Runner(address, workers) as runner:
        fits: list[dict] = []
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        study = optuna.create_study(direction="minimize", sampler=optuna.samplers.TPESampler(seed=plan.fit_seed))

        def objective(trial: "optuna.Trial") -> float:
            values = {}
            for p in plan.fit_params:
                values[p.name] = trial.suggest_float(p.name, p.low, p.high, log=p.log)
            rows = runner.map(_jobs(plan, values, ("pid",), trial.number))
            tick(len(rows))
            bad = [r for r in rows if r["status"] != "ok"]
            if bad:
                failed[0] += len(bad)
                fits.append({"number": trial.number, "values": values, "failed": bad[0]["error"]})
                return float("inf")
            res, t_len, obj = residuals(plan, rows)
            fits.append({"number": trial.number, "values": values, "trial_length_s": t_len, "objective": obj,
                         "residuals": {f"{w:g},{m:g}": v for (w, m), v in res.items()}})
            log(f"fit {trial.number + 1}/{plan.fit_trials}: objective {obj:.3f}, T = {t_len:.1f} s")
            return obj

        study.optimize(objective, n_trials=plan.fit_trials)
        fit_wall = time.perf_counter() - t0
        ok = sorted((f for f in fits if "objective" in f), key=lambda f: f["objective"])
        if not ok:
            raise PlanError("every fit trial failed; see calibration.json's fits")
        kept = ok[:plan.keep]
        # --- prediction: the kept fits × Sobol points of the unconstrained priors
        if plan.predict_params:
            # here, not at the top: scipy.stats loads only for a Sobol design
            from scipy.stats import qmc

            d = len(plan.predict_params)
            u = qmc.Sobol(d, scramble=True, seed=plan.fit_seed).random(plan.samples)
        else:
            u = np.zeros((plan.samples, 0))
        jobs, meta = [], []
        replays = _pick_place_replays(plan, log) if plan.pick_place_replays else {}
        for i in range(plan.samples):
            fit = kept[i % len(kept)]
            vals = {**fit["values"], **sample_values(plan.predict_params, u[i])}
            meta.append({"sample": i, "fit": fit["number"], "trial_length_s": fit["trial_length_s"], "values": vals})
            jobs.extend(_jobs(plan, vals, ("pid", "of2"), i))
            if i < plan.pick_place_samples:
                jobs.extend(pick_place_jobs(plan, vals, replays, i))
            if i < plan.validate_samples:
                jobs.extend(_jobs(plan, vals, ("pid", "of2"), i, full_length(fit["trial_length_s"])))
        rows = []
        for job, row in runner.run(jobs):
            rows.append((job, row))
            tick(1)
        backend, n_workers = runner.backend, runner.workers
    by = {(j.sample, j.spec.controller, j.spec.omega, j.spec.payload_kg): r for j, r in rows
          if j.spec.kind != "pick_place" and j.spec.duration == plan.duration}
    full = {(j.sample, j.spec.controller, j.spec.omega, j.spec.payload_kg): (j.spec.duration, r) for j, r in rows
            if j.spec.kind != "pick_place" and j.spec.duration != plan.duration}
    pp: dict[tuple[int, str], list[dict]] = {}
    for j, r in rows:
        if j.spec.kind == "pick_place":
            pp.setdefault((j.sample, j.spec.controller), []).append(r)
    failed[0] += sum(1 for _, r in rows if r["status"] != "ok")
    failures = [{"stage": "predict" if j.spec.kind != "pick_place" else "pick_place", "sample": j.sample,
                 "controller": j.spec.controller, "omega": j.spec.omega, "payload_kg": j.spec.payload_kg,
                 "values": j.values, "error": r["error"]}
                for j, r in rows if r["status"] != "ok"]
    failures += [{"stage": "fit", "number": f["number"], "values": f["values"], "error": f["failed"]}
                 for f in fits if "failed" in f]
    preds = []
    for m in meta:
        pred = {**m, "rows": {}}
        for (w, pm) in TABLE_I_CONDITIONS:
            cell = {}
            for c in ("pid", "of2"):
                r = by.get((m["sample"], c, w, pm))
                if r is None or r["status"] != "ok":
                    cell = None
                    break
                cell[c] = {"error_norm": scale_error(plan, at_rate(plan, r), m["trial_length_s"]),
                           "torque": _torque(plan, r)}
            pred["rows"][f"{w:g},{pm:g}"] = cell
        if m["sample"] < plan.pick_place_samples:
            cell = {}
            for c in ("pid", "of2"):
                rs = pp.get((m["sample"], c), [])
                if len(rs) != plan.pick_place_replays or any(r["status"] != "ok" for r in rs):
                    cell = None
                    break
                # the paper's number is Eq. 34 averaged over its replays: so is ours, per sample
                cell[c] = {"torque": float(np.mean([_torque(plan, r) for r in rs]))}
            pred["rows"][PICK_PLACE_ROW] = cell
        preds.append(pred)
    intervals = predicted_intervals(plan, preds)
    validation = scale_validation(plan, meta, by, full)
    crit = [judge_criterion(plan, c, preds, intervals, validation) for c in plan.criteria]
    cal = Calibration(plan=plan.name, plan_sha256=plan.sha256, fits=fits, best=kept[0], predictions=preds,
                      intervals=intervals, criteria=crit, trials=total, failed=failed[0], failures=failures,
                      validation=validation,
                      wall_s=time.perf_counter() - t0, fit_wall_s=fit_wall, backend=backend, workers=n_workers,
                      load_avg=tuple(round(x, 2) for x in __import__("os").getloadavg()),
                      torque_reading=plan.torque, robot_params=robot)
    (out / "calibration.json").write_text(json.dumps(cal.to_dict(), indent=1, default=float))
    return cal


def _q(vals: list[float], q: tuple[float, float]) -> list[float]:
    a = np.asarray(vals, dtype=float)
    return [float(np.quantile(a, q[0])), float(np.median(a)), float(np.quantile(a, q[1]))] if a.size else []


def predicted_intervals(plan: Plan, preds: list[dict]) -> dict:
    """{row: {metric: {"of2": [lo, median, hi], "pid": …, "diff": …, "ratio": …, "n": …}}}."""
    out = {}
    for (w, m) in TABLE_I_CONDITIONS:
        row = f"{w:g},{m:g}"
        cells = [p["rows"][row] for p in preds if p["rows"].get(row)]
        out[row] = {}
        for metric in ("error_norm", "torque"):
            of2 = [c["of2"][metric] for c in cells]
            pid = [c["pid"][metric] for c in cells]
            out[row][metric] = {"of2": _q(of2, plan.interval), "pid": _q(pid, plan.interval),
                                "diff": _q([a - b for a, b in zip(pid, of2)], plan.interval),
                                "ratio": _q([a / b for a, b in zip(pid, of2) if b > 0], plan.interval),
                                "n": len(cells)}
    if plan.pick_place_replays:
        cells = [p["rows"][PICK_PLACE_ROW] for p in preds if p["rows"].get(PICK_PLACE_ROW)]
        of2 = [c["of2"]["torque"] for c in cells]
        pid = [c["pid"]["torque"] for c in cells]
        out[PICK_PLACE_ROW] = {"torque": {"of2": _q(of2, plan.interval), "pid": _q(pid, plan.interval),
                                          "diff": _q([a - b for a, b in zip(pid, of2)], plan.interval),
                                          "ratio": _q([a / b for a, b in zip(pid, of2) if b > 0], plan.interval),
                                          "n": len(cells)}}
    return out


def scale_validation(plan: Plan, meta: list[dict], by: dict, full: dict) -> list[dict]:
    """Per validated sample, row and controller: the D-second trial's Eq. 33 read at T by
    √(T/D) beside the T-second trial's own (both at the paper's rate)."""
    out = []
    for m in meta[:plan.validate_samples]:
        for (w, pm) in TABLE_I_CONDITIONS:
            for c in ("pid", "of2"):
                key = (m["sample"], c, w, pm)
                short, (dur, long_row) = by.get(key), full.get(key, (None, None))
                if short is None or long_row is None or short["status"] != "ok" or long_row["status"] != "ok":
                    out.append({"sample": m["sample"], "row": f"{w:g},{pm:g}", "controller": c, "failed": True})
                    continue
                scaled = scale_error(plan, at_rate(plan, short), dur)
                measured = at_rate(plan, long_row, dur)
                out.append({"sample": m["sample"], "row": f"{w:g},{pm:g}", "controller": c, "length_s": dur,
                            "scaled": scaled, "full": measured, "ratio": scaled / measured})
    return out


def judge_criterion(plan: Plan, c: Criterion, preds: list[dict], iv: dict, validation: list[dict] | None = None) -> dict:
    rows = []
    if c.kind == "scaling":
        for v in validation or []:
            ok = not v.get("failed") and abs(v["ratio"] - 1.0) <= c.tolerance
            rows.append({"row": f"{v['row']} {v['controller']} #{v['sample']}", "passed": ok,
                         **({"ratio": v["ratio"]} if "ratio" in v else {"why": "trial failed"})})
        if not rows:
            rows.append({"row": "validation", "passed": False, "why": "no validated trial"})
        return {"id": c.id, "kind": c.kind, "metric": c.metric, "text": c.text,
                "passed": all(r["passed"] for r in rows), "rows": rows}
    if c.metric == "pick_place_torque":
        table = [(PICK_PLACE_ROW, "torque", PAPER_PICK_PLACE_TORQUE)]
    else:
        table = [(f"{w:g},{m:g}", c.metric, PAPER_TABLE_I[(w, m)][c.metric]) for (w, m) in TABLE_I_CONDITIONS]
    for row, metric, paper in table:
        cells = [p["rows"][row] for p in preds if p["rows"].get(row)]
        if not cells:
            rows.append({"row": row, "passed": False, "why": "no prediction"})
            continue
        if c.kind == "sign":
            want = math.copysign(1.0, paper["pid"] - paper["of2"])
            share = float(np.mean([math.copysign(1.0, x["pid"][metric] - x["of2"][metric]) == want
                                   for x in cells]))
            rows.append({"row": row, "passed": share >= c.min_share, "share": share, "paper_sign": want})
        elif c.kind == "ratio":
            lo, _, hi = iv[row][metric]["ratio"]
            r = paper["pid"] / paper["of2"]
            rows.append({"row": row, "passed": lo <= r <= hi, "paper": r, "interval": [lo, hi]})
        else:
            lo, _, hi = iv[row][metric]["of2"]
            rows.append({"row": row, "passed": lo <= paper["of2"] <= hi, "paper": paper["of2"], "interval": [lo, hi]})
    return {"id": c.id, "kind": c.kind, "metric": c.metric, "text": c.text,
            "passed": all(r["passed"] for r in rows), "rows": rows}


def load(out: Path) -> dict | None:
    p = Path(out) / "calibration.json"
    return json.loads(p.read_text()) if p.exists() else None


def plot(cal: dict, path: Path) -> Path:
    """Predicted intervals (error bars) beside the paper's points, per Table I row and metric."""
    # here, not at the top: matplotlib loads only when a figure is drawn
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # after the backend is chosen, just above

    pick = cal["intervals"].get(PICK_PLACE_ROW)
    fig, axes = plt.subplots(1, 2, figsize=(9.8 if pick else 9, 3.4))
    table_rows = [f"{w:g},{m:g}" for (w, m) in TABLE_I_CONDITIONS]
    for ax, metric, label in zip(axes, ("error_norm", "torque"), ("Eq. 33 error (rad)", "Eq. 34 torque (N·m)")):
        rows = table_rows + ([PICK_PLACE_ROW] if pick and metric == "torque" else [])
        for k, (c, colour, dx) in enumerate((("of2", "tab:blue", -0.12), ("pid", "tab:orange", 0.12))):
            for i, row in enumerate(rows):
                q = cal["intervals"][row][metric][c]
                if q:
                    ax.errorbar(i + dx, q[1], yerr=[[q[1] - q[0]], [q[2] - q[1]]], fmt="o", color=colour, capsize=3,
                                label=f"{c.upper()} twin (interval)" if i == 0 else None)
                if row == PICK_PLACE_ROW:
                    paper = PAPER_PICK_PLACE_TORQUE[c]
                else:
                    w, m = (float(v) for v in row.split(","))
                    paper = PAPER_TABLE_I[(w, m)][metric][c]
                ax.plot(i + dx, paper, "x", color=colour, ms=9, mew=2, label=f"{c.upper()} paper" if i == 0 else None)
        ax.set_xticks(range(len(rows)), [f"ω={r.split(',')[0]}\nm={r.split(',')[1]} kg" if r != PICK_PLACE_ROW
                                         else "pick &\nplace" for r in rows], fontsize=8)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"Calibrated twin: predicted intervals beside the paper (plan {cal['plan']})", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# The small plan `of2 paper --calibrate` runs when no calibration folder is given: the same
# choices as examples/calibrate-pid.toml, with 2 s trials, 6 fits and 6 prediction samples
# (72 trials). Declared here, before any run, like every plan.
SMALL_PLAN = """
[plan]
name = "paper-small"
duration = 2.0
[units]
sample_rate_hz = 1000
trial_length = "fit"
trial_length_bounds = [2.0, 120.0]
torque = "torque_controller"
[fit]
trials = 6
seed = 0
keep = 2
[[fit.param]]
name = "speed_ratio"
low = 0.05
high = 1.0
[[fit.param]]
name = "sea.spring_stiffness[big]"
low = 420.0
high = 1260.0
log = true
[predict]
samples = 6
interval = [0.05, 0.95]
[[predict.param]]
name = "sea.spring_stiffness[wrist]"
low = 83.0
high = 750.0
log = true
[[predict.param]]
name = "sea.torque_kp[wrist]"
low = 3.0
high = 16.0
[[criteria]]
id = "error-sign"
kind = "sign"
metric = "error_norm"
min_share = 0.9
text = "In each row, PID − OF² error has the paper's sign in ≥ 90 % of the predictions."
[[criteria]]
id = "torque-sign"
kind = "sign"
metric = "torque"
min_share = 0.9
text = "In each row, PID − OF² torque has the paper's sign in ≥ 90 % of the predictions."
[[criteria]]
id = "torque-ratio"
kind = "ratio"
metric = "torque"
text = "In each row, the paper's PID/OF² torque ratio lies within the predicted interval of the ratio."
"""


def small_plan() -> Plan:
    """:data:`SMALL_PLAN` parsed."""
    return Plan.from_dict(tomllib.loads(SMALL_PLAN), SMALL_PLAN)

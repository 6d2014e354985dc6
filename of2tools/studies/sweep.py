"""``of2 sweep SPEC.toml``: many in-process trials, on all cores or a Ray cluster, to Parquet.

The spec file (TOML; examples in ``examples/``)::

    [sweep]
    name = "wrist-spring"        # the output folder's name under --out
    design = "sobol"             # grid | random | sobol | morris | saltelli
    samples = 16                 # random/sobol: points; morris: trajectories; saltelli: base N
    seed = 0                     # of the design (and default trial seed)
    record = "none"              # MCAPs: none | failed | all (the CLI's --record wins)

    [base]                       # TrialSpec fields every trial starts from
    duration = 5.0

    [cross]                      # every design point runs once per combination of these
    controller = ["pid", "of2"]  # TrialSpec fields → lists
    omega = [1.0, 2.0]

    [[param]]                    # the design's dimensions (see of2tools/studies/params.py for names)
    name = "sea.spring_stiffness[wrist]"
    low = 80.0                   # random/sobol/morris/saltelli: a range ...
    high = 750.0
    log = true                   # ... sampled on a log scale (optional)
    # prior = true               # ... or the range of the sim's priors table
    # values = [100, 250, 500]   # grid: the values

One trial = one design point × one ``cross`` combination. Each trial becomes one row of
the Parquet dataset ``OUT/rows/*.parquet`` (read it with :func:`load_rows`), its columns
named as ``of2.load(...).table()`` and ``of2 export`` name theirs (docs/python-api.md,
"Column names"): the key (a hash of the trial's spec and overrides: resuming skips keys
already done), ``sample`` (the design point's index), the spec flattened as
:func:`of2.api.flat_params` does (``controller``, ``omega``, ``q0_e1``, ``gains_k2`` …;
the whole spec as JSON in ``spec``), a column per design parameter that is not a spec field
(:func:`of2.api.column_name`: ``sea.spring_stiffness[w2]`` → ``sea_spring_stiffness_w2``),
the design point as JSON under the sweep file's names (``design``), the engine, seed, status
and error, wall and CPU seconds, the worker, the software versions, and the metrics: Eq.
33/34 in total and per joint (``error_norm_s0``, ``torque_controller_w1`` …) and the
per-joint diagnostics as :func:`of2.analysis.diagnostic_metrics` names them (``error_rms_e1``,
``saturation_w1``, ``cycle_hz_w1`` …). A failed trial is a row with ``status = "failed"``
and the error; the others go on. ``OUT/sweep.toml`` is the spec as run, ``OUT/summary.json``
the last run's wall time, counts and Ray overhead figures. Folders written before these
names (``p.<name>``, ``spec.<field>``, ``error_norm.s0``) load with their columns renamed
(:func:`current_names`).

Trials run on Ray: a local Ray (all cores) by default, ``address`` joins a running cluster;
``workers = 0`` runs them one by one in this process (no Ray).
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import os
import socket
import time
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from of2 import analysis, robot
from of2.api import column_name, flat_params
from of2.errors import OF2Error

from of2tools.studies import params as P
from of2tools.run.inprocess import ENGINE, run_inprocess
from of2tools.run.trial import TrialSpec, software_versions

DESIGNS = ("grid", "random", "sobol", "morris", "saltelli")
RECORD = ("none", "failed", "all")
ROWS_DIR = "rows"
METRICS = ("error_norm", "torque_controller", "torque_total", "max_abs_error")
RAY_START_ATTEMPTS = 3
# A local Ray's GCS declares its raylet dead after health_check_failure_threshold missed
# checks (Ray's default: 5 × 3 s). A sweep runs under `nice -n 15` on a shared machine, and
# so does the raylet it starts: at load ≈ 25 on 2 cores it missed them and the node was
# declared dead mid-calibration (docs/sweeps.md). A local Ray is given ~5 minutes instead.
LOCAL_RAY_SYSTEM_CONFIG = {"health_check_period_ms": 5000, "health_check_timeout_ms": 30000,
                           "health_check_failure_threshold": 60}
# Failures of Ray itself, not of the trial: the job is run again once on a fresh Ray.
RAY_INFRA_ERRORS = ("LocalRayletDiedError", "NodeDiedError", "RaySystemError", "WorkerCrashedError",
                    "ObjectLostError", "OwnerDiedError")
# A trial lost with a cluster node (the node died, its worker crashed) is submitted again to
# the same cluster, at most this many times; the cluster itself is not restarted.
CLUSTER_RESUBMITS = 3


class SweepError(OF2Error):
    """A sweep spec or output folder that cannot be used."""


@dataclass(frozen=True)
class Param:
    """One dimension of a design: ``values`` (grid) or ``low``/``high`` (``log``: sample
    log-uniformly)."""

    name: str
    values: tuple | None = None
    low: float | None = None
    high: float | None = None
    log: bool = False

    @classmethod
    def from_dict(cls, d: dict) -> "Param":
        unknown = set(d) - {"name", "values", "low", "high", "log", "prior"}
        if unknown:
            raise SweepError(f"[[param]] {d.get('name')!r}: unknown key(s) {sorted(unknown)}")
        name = d.get("name")
        try:
            P.resolve(name)
        except ValueError as exc:
            raise SweepError(str(exc)) from None
        low, high = d.get("low"), d.get("high")
        if d.get("prior"):
            found = P.prior_range(name)
            if found is None:
                raise SweepError(f"[[param]] {name}: prior = true, but the priors table "
                                 "(services/sim/priors.py) has no entry for it; give low and high")
            low, high = found[1], found[2]
        values = d.get("values")
        if values is not None:
            if not isinstance(values, list) or not values:
                raise SweepError(f"[[param]] {name}: values must be a non-empty list")
            values = tuple(values)
        else:
            try:
                low, high = P.finite_number(f"{name}.low", low), P.finite_number(f"{name}.high", high)
            except ValueError as exc:
                raise SweepError(f"[[param]] {name}: give values = [...] or low and high ({exc})") from None
            if not low < high:
                raise SweepError(f"[[param]] {name}: low {low} must be below high {high}")
        log = bool(d.get("log", False))
        if log and values is None and low <= 0:
            raise SweepError(f"[[param]] {name}: log scale needs low > 0")
        return cls(name, values, low, high, log)


@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep file (see the module docstring)."""

    name: str
    design: str
    params: tuple[Param, ...]
    base: dict = field(default_factory=dict)
    cross: dict = field(default_factory=dict)
    samples: int = 8
    seed: int = 0
    record: str = "none"
    text: str = ""

    def __post_init__(self) -> None:
        if self.design not in DESIGNS:
            raise SweepError(f"design must be one of {', '.join(DESIGNS)}, not {self.design!r}")
        if self.record not in RECORD:
            raise SweepError(f"record must be one of {', '.join(RECORD)}, not {self.record!r}")
        if not self.params and self.design != "grid":
            raise SweepError(f"a {self.design} design needs at least one [[param]]")
        if self.design == "grid":
            missing = [p.name for p in self.params if p.values is None]
            if missing:
                raise SweepError(f"a grid needs values = [...] for {', '.join(missing)}")
        elif any(p.values is not None for p in self.params):
            raise SweepError(f"a {self.design} design samples ranges: give low/high, not values")
        if not (isinstance(self.samples, int) and 1 <= self.samples <= 100_000):
            raise SweepError(f"samples must be an integer in 1..100000, not {self.samples!r}")
        for k, v in self.cross.items():
            if k not in P.SPEC_FIELDS or not isinstance(v, list) or not v:
                raise SweepError(f"[cross] {k}: must be a TrialSpec field with a non-empty list of values")
        names = [p.name for p in self.params]
        if len(set(names)) != len(names) or set(names) & set(self.cross):
            raise SweepError("a parameter is named twice (in [[param]] or [cross])")
        try:  # every trial must be buildable: check the base (and the first point) now
            P.apply(self.base, {})
        except ValueError as exc:
            raise SweepError(f"[base]: {exc}") from None

    @classmethod
    def load(cls, path: Path) -> "SweepSpec":
        """Parse a sweep file. Raises SweepError with the file's name on any problem."""
        path = Path(path)
        text, d = P.read_toml(path, SweepError)
        return cls.from_dict(d, text=text, where=str(path))

    @classmethod
    def from_dict(cls, d: dict, *, text: str = "", where: str = "sweep") -> "SweepSpec":
        unknown = set(d) - {"sweep", "base", "cross", "param"}
        if unknown:
            raise SweepError(f"{where}: unknown table(s) {sorted(unknown)}; known: sweep, base, cross, param")
        s = d.get("sweep", {})
        bad = set(s) - {"name", "design", "samples", "seed", "record"}
        if bad:
            raise SweepError(f"{where}: unknown [sweep] key(s) {sorted(bad)}")
        try:
            return cls(name=str(s.get("name", "sweep")), design=s.get("design", "grid"),
                       params=tuple(Param.from_dict(p) for p in d.get("param", [])), base=dict(d.get("base", {})),
                       cross=dict(d.get("cross", {})), samples=s.get("samples", 8), seed=int(s.get("seed", 0)),
                       record=s.get("record", "none"), text=text)
        except SweepError as exc:
            raise SweepError(f"{where}: {exc}") from None

    # --- the design -------------------------------------------------------------------
    def problem(self) -> dict:
        """The SALib problem of the ranged parameters (names, bounds in sampling space)."""
        return {"num_vars": len(self.params), "names": [p.name for p in self.params],
                "bounds": [[math.log(p.low), math.log(p.high)] if p.log else [p.low, p.high] for p in self.params]}

    def unit_points(self) -> np.ndarray:
        """The design's points in sampling space (rows × params)."""
        d = len(self.params)
        if self.design == "random":
            u = np.random.default_rng(self.seed).random((self.samples, d))
        elif self.design == "sobol":
            # here, not at the top: scipy.stats loads only for a Sobol design
            from scipy.stats import qmc

            u = qmc.Sobol(d, scramble=True, seed=self.seed).random(self.samples)
        else:
            u = None
        if u is not None:
            b = np.array(self.problem()["bounds"])
            return b[:, 0] + u * (b[:, 1] - b[:, 0])
        if self.design == "morris":
            # here, not at the top: SALib loads only for its design
            from SALib.sample import morris

            return morris.sample(self.problem(), self.samples, num_levels=4, seed=self.seed)
        # here, not at the top: SALib loads only for its design
        from SALib.sample import sobol

        return sobol.sample(self.problem(), self.samples, calc_second_order=False, seed=self.seed)

    def points(self) -> list[dict[str, Any]]:
        """The design points: {param name: value} in parameter space."""
        if self.design == "grid":
            names = [p.name for p in self.params]
            return [dict(zip(names, combo)) for combo in itertools.product(*(p.values for p in self.params))]
        x = self.unit_points()
        return [{p.name: float(math.exp(v) if p.log else v) for p, v in zip(self.params, row)} for row in x]

    def trials(self) -> list["TrialJob"]:
        """Every trial: design points × cross combinations, in a fixed order."""
        keys = list(self.cross)
        combos = [dict(zip(keys, c)) for c in itertools.product(*(self.cross[k] for k in keys))] or [{}]
        jobs = []
        for i, pt in enumerate(self.points()):
            for c in combos:
                values = {**c, **pt}
                try:
                    spec, sim = P.apply(self.base, values)
                except ValueError as exc:
                    raise SweepError(f"design point {i} {values}: {exc}") from None
                jobs.append(TrialJob(sample=i, values=values, spec=spec, sim_overrides=sim))
        return jobs


@dataclass(frozen=True)
class TrialJob:
    """One trial of a sweep: its design point, parameter values, spec and sim overrides."""

    sample: int
    values: dict
    spec: TrialSpec
    sim_overrides: dict

    @property
    def key(self) -> str:
        # The design point's index belongs to the key: a Morris trajectory may visit the same
        # values twice, and each visit is its own row of the analysis.
        blob = json.dumps({"spec": self.spec.to_dict(), "sim": self.sim_overrides, "sample": self.sample},
                          sort_keys=True, default=list)
        return hashlib.sha256(blob.encode()).hexdigest()[:20]


def metric_columns(m: dict[str, Any]) -> dict[str, float]:
    """The row's metric columns from :func:`of2.analysis.tracking_metrics` output, named as
    ``of2.load(...).table()`` names them (:func:`of2.analysis.diagnostic_metrics`), plus Eq. 34
    per joint (``torque_controller_<j>``, ``torque_total_<j>``), ``holding_steps`` and the
    diagnostics' other numeric totals (``torque_abs_avg``, ``wrist_error_energy_share`` …)."""
    out: dict[str, Any] = {k: float(m[k]) for k in METRICS}
    out["duration_s"] = float(m["duration_s"])
    diag = m["diagnostics"]
    out.update(analysis.diagnostic_metrics(diag))
    out["samples"] = int(m["samples"])
    out["holding_steps"] = int(m["holding_steps"])
    for name in ("torque_controller", "torque_total"):
        for j, v in zip(robot.JOINTS, m[f"{name}_per_joint"]):
            out[f"{name}_{j}"] = float(v)
    for k, v in diag.get("totals", {}).items():
        if isinstance(v, (int, float)) and not isinstance(v, bool) and k not in out:
            out[k] = float(v)
    return out


def run_job(job: TrialJob, record_path: str | None = None) -> dict[str, Any]:
    """Run one trial in this process; its row (never raises for a failing trial)."""
    wall0 = time.perf_counter()
    row: dict[str, Any] = {"key": job.key, "sample": job.sample, "engine": ENGINE, "seed": int(job.spec.seed),
                           "worker": f"{socket.gethostname()}:{os.getpid()}", "status": "ok", "error": "",
                           "recording": ""}
    try:
        res = run_inprocess(job.spec, sim_overrides=job.sim_overrides,
                            record=Path(record_path) if record_path else None)
        row.update(metric_columns(res.metrics))
        row["trial_wall_s"], row["cpu_s"] = res.wall_s, res.cpu_s
        if record_path:
            row["recording"] = record_path
    except Exception as exc:  # one trial's failure is recorded in its row; the sweep goes on
        row["status"], row["error"] = "failed", f"{type(exc).__name__}: {exc}"[:2000]
    row["wall_s"] = time.perf_counter() - wall0
    return row


def _row_static(job: TrialJob, versions: dict) -> dict[str, Any]:
    """The columns known before the trial runs: the spec flattened, the design parameters
    that are not spec fields, the design point, versions (the module docstring's names)."""
    d = job.spec.to_dict()
    row: dict[str, Any] = flat_params(d)
    for k, v in job.values.items():
        if k not in P.SPEC_FIELDS:
            row[column_name(k)] = v
    row["design"] = json.dumps(job.values, default=list)
    row["spec"] = json.dumps(d, default=list)
    row["sim_overrides"] = json.dumps(job.sim_overrides, default=list)
    row["versions"] = json.dumps(versions)
    return row


# --------------------------------------------------------------------------- rows on disk


# Per-joint metric columns of folders written before the one naming scheme: old prefix → new.
_OLD_JOINT_METRICS = {"error_norm": "error_norm", "torque_controller": "torque_controller",
                      "torque_total": "torque_total", "rms_error": "error_rms", "saturation": "saturation",
                      "limit_cycle_hz": "cycle_hz", "limit_cycle_share": "cycle_share_varying"}


def current_names(row: dict[str, Any]) -> dict[str, Any]:
    """A row of a sweep folder in this version's column names (the module docstring).

    A folder written before them said ``p.<param>``, ``spec.<field>``, ``<metric>.<joint>``
    (``rms_error.e1``, ``limit_cycle_hz.w1`` …) and ``diag.<total>``: those become
    ``column_name(param)`` (nothing for a spec field: its spec column holds the value),
    ``<field>``, ``<metric>_<joint>`` (``error_rms_e1``, ``cycle_hz_w1``) and ``<total>``; the
    design point becomes ``design``. Columns such a folder never had (the nested spec fields:
    ``q0_<j>``, ``gains_<k>``) stay absent. A row in the current names comes back as it is.
    """
    if "design" in row or not any(k.startswith(("p.", "spec.")) for k in row):
        return row
    out: dict[str, Any] = {}
    design: dict[str, Any] = {}
    for k, v in row.items():
        head, dot, tail = k.partition(".")
        if not dot:
            out[k] = v
        elif head == "p":
            design[tail] = v
            if tail not in P.SPEC_FIELDS:
                out[column_name(tail)] = v
        elif head == "spec":
            out[tail] = v
        elif head == "diag":
            out.setdefault(tail, v)
        elif head in _OLD_JOINT_METRICS and tail in robot.JOINTS:
            out[f"{_OLD_JOINT_METRICS[head]}_{tail}"] = v
        else:
            out[column_name(k)] = v
    out["design"] = json.dumps(design, default=list)
    return out


def load_rows(out: Path) -> list[dict[str, Any]]:
    """Every row of a sweep folder, the latest per key (a resumed failure replaces its old row),
    in this version's column names (:func:`current_names`)."""
    # here, not at the top: pyarrow loads only where rows are written or read
    import pyarrow.parquet as pq

    rows_dir = Path(out) / ROWS_DIR
    if not rows_dir.is_dir():
        return []
    latest: dict[str, dict] = {}
    for part in sorted(rows_dir.glob("*.parquet")):
        for r in pq.read_table(part).to_pylist():
            latest[r["key"]] = current_names(r)
    return sorted(latest.values(), key=lambda r: (r["sample"], r["spec"]))


class RowSink:
    """Buffers rows and writes them as numbered Parquet part files (every ``every`` rows or
    ``seconds``), so an interrupted sweep keeps what it finished."""

    def __init__(self, out: Path, every: int = 16, seconds: float = 10.0):
        self.dir = Path(out) / ROWS_DIR
        self.dir.mkdir(parents=True, exist_ok=True)
        self.every, self.seconds = every, seconds
        self.buf: list[dict] = []
        self._last = time.monotonic()
        self._n = len(list(self.dir.glob("*.parquet")))

    def add(self, row: dict) -> None:
        self.buf.append(row)
        if len(self.buf) >= self.every or time.monotonic() - self._last > self.seconds:
            self.flush()

    def flush(self) -> None:
        if not self.buf:
            return
        # here, not at the top: pyarrow loads only where rows are written or read
        import pyarrow as pa
        import pyarrow.parquet as pq

        cols = sorted({k for r in self.buf for k in r})
        table = pa.Table.from_pylist([{k: r.get(k) for k in cols} for r in self.buf])
        tmp = self.dir / f".part-{self._n:05d}.tmp"
        pq.write_table(table, tmp)
        tmp.rename(self.dir / f"part-{self._n:05d}-{os.getpid()}.parquet")  # whole files only
        self._n += 1
        self.buf = []
        self._last = time.monotonic()


# --------------------------------------------------------------------------- running


@dataclass
class SweepSummary:
    """What one run of a sweep did (also OUT/summary.json)."""

    out: str
    total: int
    skipped: int
    ran: int
    failed: int
    wall_s: float
    backend: str
    workers: int
    trial_wall_s_sum: float
    ideal_s: float
    overhead_ratio: float | None
    overhead_per_trial_s: float | None
    load_avg: tuple

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


Progress = Callable[[int, int, int], None]  # (done, total to run, failed so far)


def run_sweep(spec: SweepSpec, out: Path, *, address: str | None = None, workers: int | None = None,
              record: str | None = None, progress: Progress | None = None, resume: bool = True) -> SweepSummary:
    """Run every trial of ``spec`` not already in ``out``; rows to ``out/rows``.

    Args:
        address: a Ray cluster to join (``ray start --head`` prints it); None: a local Ray.
        workers: local Ray's CPUs (default: all cores); 0: no Ray, trials one by one here.
        record: none | failed | all (default: the spec's); failed trials are re-run once
            with the recorder on (the engine is deterministic: the same trial).
        resume: skip trials whose key has an ``ok`` row already.

    Raises:
        SweepError: bad options, or ``out`` holds a different sweep.
    """
    record = record or spec.record
    if record not in RECORD:
        raise SweepError(f"--record must be one of {', '.join(RECORD)}, not {record!r}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    spec_file = out / "sweep.toml"
    if spec_file.exists() and resume and spec.text and spec_file.read_text() != spec.text:
        raise SweepError(f"{out} holds the rows of a different sweep spec ({spec_file}); "
                         "use another --out or --fresh")
    if spec.text:
        spec_file.write_text(spec.text)
    jobs = spec.trials()
    done = {r["key"] for r in load_rows(out) if r["status"] == "ok"} if resume else set()
    todo = [j for j in jobs if j.key not in done]
    versions = {**software_versions(), **_extra_versions()}
    rec_dir = out / "recordings"
    sink = RowSink(out)
    failed = 0
    trial_sum = 0.0
    t0 = time.perf_counter()
    backend = "serial"
    n_workers = 1

    def finish(job: TrialJob, row: dict) -> None:
        nonlocal failed, trial_sum
        if row["status"] != "ok" and record == "failed":
            rerun = run_job(job, str(rec_dir / f"{job.key}.mcap"))
            row["recording"] = rerun.get("recording") or ""
        if row["status"] != "ok":
            failed += 1
        trial_sum += float(row["wall_s"])  # the whole job in its worker (model build + loop)
        row.update(_row_static(job, versions))
        row["finished_at"] = time.time()
        sink.add(row)
        if progress is not None:
            progress(len(finished), len(todo), failed)

    finished: list[str] = []
    paths = {j.key: str(rec_dir / f"{j.key}.mcap") for j in todo} if record == "all" else {}
    try:
        with Runner(address, workers) as runner:
            backend, n_workers = runner.backend, runner.workers
            t0 = time.perf_counter()
            for job, row in runner.run(todo, paths):
                finished.append(job.key)
                finish(job, row)
    finally:
        sink.flush()
    wall = time.perf_counter() - t0
    ran = len(finished)
    ideal = trial_sum / max(1, n_workers)
    summary = SweepSummary(
        out=str(out), total=len(jobs), skipped=len(jobs) - len(todo), ran=ran, failed=failed, wall_s=wall,
        backend=backend, workers=n_workers, trial_wall_s_sum=trial_sum, ideal_s=ideal,
        overhead_ratio=(wall / ideal) if ran and ideal > 0 else None,
        overhead_per_trial_s=((wall * n_workers - trial_sum) / ran) if ran else None,
        load_avg=tuple(round(x, 2) for x in os.getloadavg()))
    (out / "summary.json").write_text(json.dumps(summary.as_dict(), indent=2))
    return summary


def _extra_versions() -> dict[str, str]:
    out = {}
    for dist in ("ray", "pyarrow", "SALib", "optuna", "scipy"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            out[dist] = "-"
    return out


def _ray_job(job: TrialJob, record_path: str | None) -> dict:
    import ray  # only ever called inside a Ray worker

    row = run_job(job, record_path)
    row["ray_node"] = ray.get_runtime_context().get_node_id()
    return row


class _RayDown(Exception):
    """Ray itself is gone for this batch."""


def _failed_row(job: TrialJob, why: str) -> dict:
    return {"key": job.key, "sample": job.sample, "engine": ENGINE, "seed": int(job.spec.seed), "worker": "?",
            "status": "failed", "error": why[:2000], "recording": "", "wall_s": 0.0}


class Runner:
    """Where trials run: a local Ray (default, all cores), a Ray cluster (``address``), or
    this process one by one (``workers = 0``). A context manager: Ray is started (joined)
    on entry and shut down on exit, if this runner started it.

    Attributes (after entry):
        backend: ``serial``, ``ray-local`` or ``ray-cluster``.
        workers: CPUs the trials share (1 for serial).
    """

    def __init__(self, address: str | None = None, workers: int | None = None):
        if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 0):
            raise SweepError(f"workers must be an integer ≥ 0, not {workers!r}")
        if workers == 0 and address:
            raise SweepError("--workers 0 runs without Ray; it cannot be combined with --address")
        self.address, self.n = address, workers
        self.backend, self.workers = "serial", 1
        self._started = False
        self._remote = None
        self.restarts = 0  # times a local Ray was restarted after it failed mid-run

    def __enter__(self) -> "Runner":
        if self.n == 0:
            return self
        self._start_ray()
        return self

    def _start_ray(self) -> None:
        # here, not at the top: Ray (seconds to import) loads only for a Ray backend
        import ray

        if not ray.is_initialized():
            kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
            for attempt in range(RAY_START_ATTEMPTS):
                try:
                    if self.address:
                        ray.init(address=self.address, **kw)
                    else:
                        ray.init(address="local", num_cpus=self.n or os.cpu_count(), _system_config=LOCAL_RAY_SYSTEM_CONFIG, **kw)
                    break
                except Exception as exc:  # Ray raises bare Exception for a node that did not start
                    ray.shutdown()
                    # Ray waits a fixed 30 s for its raylet; on a loaded machine that can pass: try again.
                    if "timed out during startup" in str(exc) and attempt + 1 < RAY_START_ATTEMPTS:
                        continue
                    where = "join the Ray cluster at " + self.address if self.address else "start a local Ray"
                    raise SweepError(f"cannot {where}: {exc}. Check the address `ray start --head` printed "
                                     "(and RAY_AUTH_TOKEN_PATH for a cluster with token authentication), "
                                     "or use --workers 0") from None
            self._started = True
        self.backend = "ray-cluster" if self.address else "ray-local"
        self.workers = int(ray.cluster_resources().get("CPU", 1))
        # On a cluster the trials are spread over the nodes (Ray's default fills the driver's
        # node first, and a node whose workers are still starting may get none).
        strategy = "SPREAD" if self.address else "DEFAULT"
        self._remote = ray.remote(num_cpus=1, max_retries=0, scheduling_strategy=strategy)(_ray_job)

    def __exit__(self, *exc: object) -> None:
        if self._started:
            # here, not at the top: Ray (seconds to import) loads only for a Ray backend
            import ray

            ray.shutdown()
            self._started = False

    def run(self, jobs: list[TrialJob], record_paths: dict[str, str] | None = None):
        """Yield (job, row) as each trial finishes (serial: in order)."""
        record_paths = record_paths or {}
        if self._remote is None:
            for job in jobs:
                yield job, run_job(job, record_paths.get(job.key))
            return
        # here, not at the top: Ray (seconds to import) loads only for a Ray backend
        import ray

        retry: list[TrialJob] = []
        for job, row, infra in self._submit(jobs, record_paths):
            if infra and self._started and not self.address:
                retry.append(job)  # Ray failed, not the trial: once more, on a fresh Ray
            else:
                yield job, row
        if retry:
            self.restarts += 1
            ray.shutdown()
            self._started = False
            self._start_ray()
            for job, row, _infra in self._submit(retry, record_paths):
                row["ray_retried"] = True
                yield job, row

    def _raylet_exited(self) -> bool:
        """True when the local Ray this runner started has lost its raylet process."""
        if not self._started or self.address:
            return False
        try:
            # here, not at the top: Ray (seconds to import) loads only for a Ray backend
            import ray

            procs = ray._private.worker.global_worker.node.all_processes.get("raylet") or []
            return bool(procs) and procs[0].process.poll() is not None
        except Exception:  # Ray's private layout changed: fall back on its own detection
            return False

    def _submit(self, jobs: list[TrialJob], record_paths: dict[str, str]):
        """(job, row, Ray itself failed) as each finishes. On a local Ray, after an
        infrastructure failure the rest are not waited for (they are returned as such at
        once). On a cluster, a trial lost with a node is submitted again to the cluster
        (``CLUSTER_RESUBMITS`` times at most; its row says ``ray_retried``)."""
        # here, not at the top: Ray (seconds to import) loads only for a Ray backend
        import ray

        pending = {self._remote.remote(job, record_paths.get(job.key)): job for job in jobs}
        resubmitted: dict[str, int] = {}
        dead = False
        while pending:
            ready = list(pending) if dead else ray.wait(list(pending), num_returns=1, timeout=1.0)[0]
            if not ready and self._raylet_exited():
                # Our own raylet is gone: Ray would only say so after its health checks give
                # up (minutes, see LOCAL_RAY_SYSTEM_CONFIG); the lost trials go again now.
                dead = True
                ready = list(pending)
            for ref in ready:
                job = pending.pop(ref)
                try:
                    if dead:
                        raise _RayDown("the local raylet died in this batch")
                    row = ray.get(ref, timeout=None)
                    infra = False
                except Exception as exc:  # a worker or node that died: the trial failed, the sweep goes on
                    infra = isinstance(exc, _RayDown) or type(exc).__name__ in RAY_INFRA_ERRORS
                    if infra and self.address and resubmitted.get(job.key, 0) < CLUSTER_RESUBMITS:
                        resubmitted[job.key] = resubmitted.get(job.key, 0) + 1
                        pending[self._remote.remote(job, record_paths.get(job.key))] = job
                        continue
                    dead = dead or (infra and not self.address and not isinstance(exc, _RayDown) and
                                    type(exc).__name__ in ("LocalRayletDiedError", "NodeDiedError"))
                    row = _failed_row(job, f"ray: {type(exc).__name__}: {exc}")
                if job.key in resubmitted:
                    row["ray_retried"] = True
                yield job, row, infra

    def map(self, jobs: list[TrialJob]) -> list[dict]:
        """Every job's row, in the order of ``jobs``."""
        by_key = {job.key: row for job, row in self.run(jobs)}
        return [by_key[j.key] for j in jobs]


def result_table(rows: Iterable[dict], by: Iterable[str]) -> list[dict[str, Any]]:
    """A sweep's result in a few lines: one per combination of the ``by`` columns (in the
    order they first appear), with the trials ``ok`` and ``failed`` and, over the ok ones, the
    median, min and max of Eq. 33 (``error_norm``, rad) and the median of Eq. 34
    (``torque_controller``, N·m); None where no trial of the line succeeded."""
    by = list(by)
    lines: dict[tuple, list[dict]] = {}
    for r in rows:
        lines.setdefault(tuple(r.get(k) for k in by), []).append(r)
    out = []
    for key, rs in lines.items():
        ok = [r for r in rs if r["status"] == "ok"]
        e = np.array([r["error_norm"] for r in ok], dtype=float)
        tau = np.array([r["torque_controller"] for r in ok], dtype=float)
        out.append({**dict(zip(by, key)), "ok": len(ok), "failed": len(rs) - len(ok),
                    "error_norm_median": float(np.median(e)) if ok else None,
                    "error_norm_min": float(e.min()) if ok else None, "error_norm_max": float(e.max()) if ok else None,
                    "torque_controller_median": float(np.median(tau)) if ok else None})
    return out


def table(rows: Iterable[dict], columns: Iterable[str]) -> list[list[Any]]:
    """Selected columns of rows as a list of lists (for printing)."""
    cols = list(columns)
    return [[r.get(c) for c in cols] for r in rows]

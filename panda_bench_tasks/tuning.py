"""``panda-bench tune``: Optuna over a controller's declared parameters, every run through the study executor.

Three inputs, each checked completely before the first trial (one-line
:class:`ConfigError` naming file and key):

* **Search space** (:func:`load_search_space`): ``config/tuning/<controller>.yaml``,
  a file given with ``--space``, or the controller class's own ``TUNING``
  mapping (how a plugin declares it). Format in the header of
  ``config/tuning/joint_position_controller.yaml``. Every entry names a
  declared parameter (:attr:`Controller.PARAMETERS`) and its range must lie
  inside the declared range.
* **Objective** (:func:`load_objective`): tasks, scenarios, plant, training and
  held-out seeds, a stated weighted sum of per-run metrics
  (:data:`panda_bench_analysis.analysis.SUMMARY_METRICS`, computed by the
  analysis package in the worker that ran the run, from the run it holds: no
  bag is written or read unless ``--keep-bags``) and stated penalties. Format in the
  header of ``config/tuning/fair.yaml``.
* **Start gains** (``--start``, default the shipped gain file): the values of
  every parameter the space does not tune, and the first trial (enqueued when
  the space can represent it exactly), so the best trial is never worse than
  the start on the training runs.

The loop is Optuna's ask-and-tell. Runs go to the study executor
(:mod:`.executors`, in-process engine, ``--jobs`` workers or Ray); the executor
draws runs lazily, so a new trial is asked for only when a worker is free and
the remaining runs of a trial pruned after its first results are never
started. A trial's cost is the mean of its runs' costs; Optuna's median pruner
sees the running mean after every run. ``--trials N`` is the study's total
budget: a rerun (or a second machine on the same storage) runs only what is
missing, a trial whose process died is failed by the storage's heartbeat and
run again with the same parameters.

Outputs in ``--out DIR``: ``<controller>.tuned.yaml`` (a ROS 2 parameter file
for ``--gains-file`` / ``gains_file``, with a header), ``<controller>.tuning.json``
(every number of the header and the validation), and ``tuning_report.md`` with
the history and parameter-importance figures (:mod:`panda_bench_analysis.tuning_report`).
"""
from __future__ import annotations

import fcntl
import json
import math
import shutil
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from panda_bench_analysis.analysis import PUSH_METRICS, SUMMARY_METRICS
from panda_bench_analysis.tuning_report import write_tuning_report
from panda_bench_controllers.gains import default_gains_file, load_gains
from panda_bench_controllers.registry import controller_class
from panda_bench_sim.contract.config import (
    ConfigError,
    as_float,
    as_str,
    check_keys,
    data_dir,
    load_yaml,
    resolve_named,
)
from panda_bench_sim.contract.panda import N_JOINTS, Q_MAX, Q_MIN
from panda_bench_sim.contract.physics import check_physics
from panda_bench_tasks.run_model import RunSpec

from .executors import EXECUTORS, make_executor
from .study import DEFAULT_SCENARIO, check_plant, check_scenarios, check_seeds, check_tasks

SAMPLERS = ("tpe", "cmaes", "random")
SPACE_KEYS = {"description", "controller", "parameters"}
DIM_KEYS = {"low", "high", "log", "joints", "scale", "choices"}
OBJECTIVE_KEYS = {"description", "tasks", "scenarios", "plant", "training_seeds", "held_out_seeds", "cost",
                  "penalty", "limit_tolerance_rad", "duration"}
PENALTY_KEYS = {"failed", "limit_violation", "undefined_metric"}
HEARTBEAT_S = 20  # a RUNNING trial without a heartbeat for GRACE_S is failed and retried
GRACE_S = 90
PRUNER_STARTUP = 5  # trials the median pruner sees complete before it prunes
ANALYSIS_MODULE = "panda_bench_analysis.analysis"  # what a tuning worker needs besides the engine: loaded first
MAX_MACHINERY_FAILURES = 3  # trials whose runs failed outside the engine before the tuner stops


class TuningError(RuntimeError):
    """The tuner cannot go on (runs keep failing outside the controller)."""


# ---------------------------------------------------------------------------------- search space
@dataclass(frozen=True)
class Dimension:
    """One Optuna parameter: a scalar, a group of joints of a vector parameter (absolute or a factor on
    the start values), or a choice."""

    name: str                    # Optuna's name: "k_a", "p[1-4]", "d[5]"
    param: str                   # the controller parameter
    joints: tuple[int, ...] | None  # 0-based joints of a vector parameter, None for a scalar or a choice
    low: float = math.nan
    high: float = math.nan
    log: bool = False
    scale: bool = False          # the sampled number multiplies the start values of these joints
    choices: tuple | None = None

    def distribution(self):
        import optuna  # lazy: Optuna loads only for tuning

        if self.choices is not None:
            return optuna.distributions.CategoricalDistribution(list(self.choices))
        return optuna.distributions.FloatDistribution(self.low, self.high, log=self.log)

    def suggest(self, trial):
        if self.choices is not None:
            return trial.suggest_categorical(self.name, list(self.choices))
        return trial.suggest_float(self.name, self.low, self.high, log=self.log)


@dataclass
class SearchSpace:
    controller: str
    source: str
    dimensions: list[Dimension]

    def apply(self, start: dict, values: dict, given: dict | None = None) -> dict:
        """The parameters of the start gain file (``given``; all of ``start`` when None) with the sampled
        ``values`` put in, as plain YAML values. ``start`` holds the typed, validated start values."""
        plain = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in start.items()}
        out = dict(plain) if given is None else dict(given)
        for dim in self.dimensions:
            if dim.param not in out or (dim.joints is not None and not isinstance(out[dim.param], list)):
                out[dim.param] = plain[dim.param]  # a default or a broadcast scalar: the full vector
            v = values[dim.name]
            if dim.joints is None:
                out[dim.param] = v if dim.choices is not None else float(v)
                continue
            vec = list(out[dim.param])
            for j in dim.joints:
                vec[j] = float(v) * float(start[dim.param][j]) if dim.scale else float(v)
            out[dim.param] = vec
        return out

    def start_values(self, start: dict) -> dict | None:
        """The Optuna values that reproduce ``start`` exactly, or None when the space cannot represent it."""
        values = {}
        for dim in self.dimensions:
            cur = start[dim.param]
            if dim.choices is not None:
                v = cur
                if v not in dim.choices:
                    return None
            elif dim.joints is None:
                v = float(cur)
            elif dim.scale:
                v = 1.0
            else:
                group = {float(cur[j]) for j in dim.joints}
                if len(group) != 1:
                    return None
                v = group.pop()
            if dim.choices is None and not dim.low <= v <= dim.high:
                return None
            values[dim.name] = v
        return values


def _joint_groups(value, source, key: str) -> list[tuple[int, ...]]:
    """``joints``: ``each`` (default: one dimension per joint), ``all`` (one for all) or a list of groups of
    joint numbers 1..7, e.g. [[1, 2, 3, 4], [5, 6, 7]]; a joint may appear once."""
    if value is None or value == "each":
        return [(j,) for j in range(N_JOINTS)]
    if value == "all":
        return [tuple(range(N_JOINTS))]
    if not isinstance(value, list) or not value:
        raise ConfigError(source, key, f"expected 'each', 'all' or a list of joint-number groups, got {value!r}")
    groups, seen = [], set()
    for gi, g in enumerate(value):
        g = g if isinstance(g, list) else [g]
        for j in g:
            if isinstance(j, bool) or not isinstance(j, int) or not 1 <= j <= N_JOINTS:
                raise ConfigError(source, f"{key}[{gi}]", f"joint numbers are 1..{N_JOINTS}, got {j!r}")
            if j in seen:
                raise ConfigError(source, f"{key}[{gi}]", f"joint {j} appears twice")
            seen.add(j)
        groups.append(tuple(j - 1 for j in g))
    return groups


def _group_name(param: str, joints: tuple[int, ...]) -> str:
    if len(joints) == N_JOINTS:
        return f"{param}[all]"
    if len(joints) > 1 and list(joints) == list(range(joints[0], joints[-1] + 1)):
        return f"{param}[{joints[0] + 1}-{joints[-1] + 1}]"
    return f"{param}[{','.join(str(j + 1) for j in joints)}]"


def _bound(value, source, key: str, n: int) -> list[float]:
    """A bound: one number, or one per joint group."""
    if isinstance(value, list):
        if len(value) != n:
            raise ConfigError(source, key, f"expected one number or {n} (one per joint group), got {len(value)}")
        return [as_float(v, source, f"{key}[{i}]") for i, v in enumerate(value)]
    return [as_float(value, source, key)] * n


def parse_search_space(controller: str, entries: Any, source: str) -> SearchSpace:
    """Check a ``parameters`` mapping against the controller's declared parameters (names, kinds, ranges)."""
    cls = controller_class(controller)
    if not isinstance(entries, dict) or not entries:
        raise ConfigError(source, "parameters", "expected a non-empty mapping of parameter name → range")
    dims: list[Dimension] = []
    for name, entry in entries.items():
        key = f"parameters.{name}"
        spec = cls.PARAMETERS.get(name)
        if spec is None:
            raise ConfigError(source, key, f"'{controller}' declares no parameter '{name}'; declared: "
                                           f"{', '.join(cls.PARAMETERS)}")
        if not isinstance(entry, dict):
            raise ConfigError(source, key, f"expected a mapping (low, high, log, joints, scale, choices), "
                                           f"got {entry!r}")
        check_keys(entry, DIM_KEYS, source, key + ".")
        if spec.kind == "choice":
            choices = entry.get("choices")
            if set(entry) - {"choices"}:
                raise ConfigError(source, key, f"'{name}' is a choice: give only 'choices'")
            if not isinstance(choices, list) or not choices:
                raise ConfigError(source, key + ".choices", "expected a non-empty list")
            for c in choices:
                if c not in spec.range:
                    raise ConfigError(source, key + ".choices", f"'{c}' is not an allowed value; declared: "
                                                                f"{', '.join(spec.range)}")
            dims.append(Dimension(name, name, None, choices=tuple(choices)))
            continue
        if "choices" in entry:
            raise ConfigError(source, key + ".choices", f"'{name}' is numeric: give low and high")
        for k in ("low", "high"):
            if k not in entry:
                raise ConfigError(source, f"{key}.{k}", "missing")
        log = entry.get("log", False)
        scale = entry.get("scale", False)
        for k, v in (("log", log), ("scale", scale)):
            if not isinstance(v, bool):
                raise ConfigError(source, f"{key}.{k}", f"expected true or false, got {v!r}")
        if spec.kind == "scalar":
            if "joints" in entry or scale:
                raise ConfigError(source, key, f"'{name}' is a scalar: 'joints' and 'scale' apply to per-joint vectors")
            groups = [None]
        else:
            groups = _joint_groups(entry.get("joints"), source, key + ".joints")
        lows = _bound(entry["low"], source, key + ".low", len(groups))
        highs = _bound(entry["high"], source, key + ".high", len(groups))
        rng = spec.range
        for gi, (group, lo, hi) in enumerate(zip(groups, lows, highs)):
            where = key if len(groups) == 1 else f"{key}[{gi}]"
            if not lo < hi:
                raise ConfigError(source, where, f"need low < high, got low {lo}, high {hi}")
            if log and lo <= 0:
                raise ConfigError(source, where, f"log scale needs low > 0, got {lo}")
            if scale:
                if lo < 0:
                    raise ConfigError(source, where, f"a scale factor must be >= 0, got low {lo}")
                continue  # checked against the declared range once the start values are known
            _check_in_declared(rng, lo, hi, source, where, name)
            dname = name if group is None else _group_name(name, group)
            dims.append(Dimension(dname, name, group, lo, hi, log, False))
        if scale:
            dims.extend(Dimension(_group_name(name, g) + ".scale", name, g, lo, hi, log, True)
                        for g, lo, hi in zip(groups, lows, highs))
    return SearchSpace(controller, source, dims)


def _check_in_declared(rng, lo: float, hi: float, source, where: str, name: str) -> None:
    below = lo <= rng.lo if rng.lo_exclusive else lo < rng.lo
    if below or hi > rng.hi:
        raise ConfigError(source, where, f"range [{lo}, {hi}] is outside '{name}''s declared range {rng.describe()}")


def check_space_with_start(space: SearchSpace, start: dict) -> None:
    """Scaled dimensions: factor × start value must stay inside the declared range; the start must be usable."""
    cls = controller_class(space.controller)
    for dim in space.dimensions:
        if not dim.scale:
            continue
        rng = cls.PARAMETERS[dim.param].range
        base = [float(start[dim.param][j]) for j in dim.joints]
        lo = min(b * dim.low for b in base)
        hi = max(b * dim.high for b in base)
        if all(b == 0 for b in base):
            raise ConfigError(space.source, f"parameters.{dim.param}.scale",
                              f"the start values of {_group_name(dim.param, dim.joints)} are all 0: "
                              "a factor cannot move them; "
                              "use absolute low/high")
        _check_in_declared(rng, lo, hi, space.source, f"parameters.{dim.param}",
                           dim.param + " (factor × start values)")


def load_search_space(controller: str, path: str | None = None) -> SearchSpace:
    """``path``, else ``config/tuning/<controller>.yaml``, else the controller class's ``TUNING`` mapping."""
    controller_class(controller)  # unknown names fail here, with the registry's one line
    if path is None:
        shipped = data_dir("config") / "tuning" / f"{controller}.yaml"
        if shipped.is_file():
            path = str(shipped)
        else:
            declared = getattr(controller_class(controller), "TUNING", None)
            if not declared:
                raise ConfigError("--controller", controller, "no search space: neither config/tuning/"
                                  f"{controller}.yaml nor a TUNING mapping on the class; give one with --space")
            return parse_search_space(controller, declared, f"{controller}.TUNING")
    data = load_yaml(path)
    check_keys(data, SPACE_KEYS, path)
    named = data.get("controller", controller)
    if named != controller:
        raise ConfigError(path, "controller", f"search space is for '{named}', not '{controller}'")
    return parse_search_space(controller, data.get("parameters"), str(path))


# ---------------------------------------------------------------------------------- objective
@dataclass
class Objective:
    source: str
    description: str
    tasks: list[str]
    scenarios: list[str]
    plant: str
    training_seeds: list[int]
    held_out_seeds: list[int]
    weights: dict[str, float]
    penalty_failed: float
    penalty_limit: float
    penalty_undefined: float
    limit_tolerance_rad: float
    duration: float | None = None

    def as_dict(self) -> dict:
        return {"source": self.source, "description": self.description, "tasks": [Path(t).stem for t in self.tasks],
                "scenarios": self.scenarios, "plant": Path(self.plant).stem, "training_seeds": self.training_seeds,
                "held_out_seeds": self.held_out_seeds, "cost": self.weights,
                "penalty": {"failed": self.penalty_failed, "limit_violation": self.penalty_limit,
                            "undefined_metric": self.penalty_undefined},
                "limit_tolerance_rad": self.limit_tolerance_rad, "duration": self.duration}

    def describe_cost(self) -> str:
        terms = " + ".join(f"{w:g}·{m}" for m, w in self.weights.items())
        return (f"mean over runs of [{terms}] + {self.penalty_undefined:g} per undefined metric; "
                f"a failed or diverged run costs {self.penalty_failed:g}; a joint beyond its limits by more than "
                f"{self.limit_tolerance_rad:g} rad adds {self.penalty_limit:g}"
                + ("; a push metric counts only on runs with pushes" if set(self.weights) & set(PUSH_METRICS) else ""))


def load_objective(path: str) -> Objective:
    """An objective file by path or name (``config/tuning/<name>.yaml``), every name checked."""

    if Path(path).suffix in (".yaml", ".yml") and not Path(path).is_file():
        raise ConfigError(path, "", "file not found")
    source = resolve_named("tuning", str(path))
    data = load_yaml(source)
    check_keys(data, OBJECTIVE_KEYS, source)
    for k in ("tasks", "cost", "training_seeds", "held_out_seeds"):
        if k not in data:
            raise ConfigError(source, k, "missing")
    tasks = check_tasks(data["tasks"], source)
    scenarios = check_scenarios(data.get("scenarios", [DEFAULT_SCENARIO]), source)
    training = check_seeds(data["training_seeds"], source)
    held_out = check_seeds(data["held_out_seeds"], source)
    if isinstance(data["held_out_seeds"], int):  # a count: the seeds after the training ones
        held_out = [max(training) + 1 + s for s in held_out]
    overlap = sorted(set(training) & set(held_out))
    if overlap:
        raise ConfigError(source, "held_out_seeds", f"seed {overlap[0]} is also a training seed; held-out seeds "
                                                    "must be seeds the tuner never saw")
    cost = data["cost"]
    if not isinstance(cost, dict) or not cost:
        raise ConfigError(source, "cost", "expected a mapping of metric name → weight")
    weights = {}
    for name, w in cost.items():
        if name not in SUMMARY_METRICS:
            raise ConfigError(source, f"cost.{name}", f"unknown metric; known: {', '.join(SUMMARY_METRICS)}")
        weights[name] = as_float(w, source, f"cost.{name}")
    penalty = data.get("penalty", {})
    if not isinstance(penalty, dict):
        raise ConfigError(source, "penalty", "expected a mapping")
    check_keys(penalty, PENALTY_KEYS, source, "penalty.")
    pen = {k: as_float(penalty.get(k, 1000.0 if k != "undefined_metric" else 100.0), source, f"penalty.{k}",
                       min_value=0.0) for k in PENALTY_KEYS}
    plant = check_plant(data.get("plant", "gaz2019"), source)
    duration = data.get("duration")
    if duration is not None:
        duration = as_float(duration, source, "duration", min_value=0.0, exclusive_min=True)
    return Objective(str(source), as_str(data.get("description", ""), source, "description"), tasks,
                     list(scenarios), plant, training, held_out, weights, pen["failed"], pen["limit_violation"],
                     pen["undefined_metric"],
                     as_float(data.get("limit_tolerance_rad", 0.001), source, "limit_tolerance_rad", min_value=0.0),
                     duration)


# ---------------------------------------------------------------------------------- cost of one run
def run_cost(objective: Objective, result) -> tuple[float, dict]:
    """The cost of one finished run and how it was made up, from the metrics its worker computed
    (``RunSpec.analyze``: no bag is read)."""

    # loop_s: the run's engine loop (wall s), so a tuning's cost beside its simulation can be stated (make perf)
    info: dict = {"run": result.run, "status": result.status, "loop_s": round(result.run_wall_s, 4)}
    if result.status != "completed":
        info.update(reason=result.reason, terms={"failed": objective.penalty_failed})
        return objective.penalty_failed, info
    metrics = result.metrics or {"error": "the run came back without its metrics"}
    if "error" in metrics:
        info.update(status="failed", reason=metrics["error"], terms={"failed": objective.penalty_failed})
        return objective.penalty_failed, info
    summary = metrics["summary"]
    pushed = bool(summary.get("pushes", 0))
    # terms: what each weighted metric (or the penalty that replaced it) added, so shares can be shown
    values, undefined, terms = {}, [], {}
    for name, w in objective.weights.items():
        v = float(summary[name])
        values[name] = v
        if name in PUSH_METRICS and not pushed:
            terms[name] = 0.0  # a run without pushes has no push to reject: not a term of its cost
        elif math.isfinite(v):
            terms[name] = w * v
        else:
            undefined.append(name)
            terms[name] = objective.penalty_undefined
    tol = objective.limit_tolerance_rad
    # the lowest and highest sample of each joint: beyond a limit exactly when some sample is
    beyond = (np.asarray(metrics["q_lowest"]) < Q_MIN - tol) | (np.asarray(metrics["q_highest"]) > Q_MAX + tol)
    info.update(metrics=values, undefined=undefined, limit_violation=bool(beyond.any()))
    if beyond.any():
        terms["limit_violation"] = objective.penalty_limit
    cost = float(sum(terms.values()))
    info.update(cost=cost, terms=terms)
    return cost, info


# ---------------------------------------------------------------------------------- gain files
def write_gain_file(path: Path, controller: str, params: dict, header: list[str]) -> None:
    """A ROS 2 parameter file (``controller_node: ros__parameters:``) with ``header`` as comment lines."""
    body = {"controller_node": {"ros__parameters": {"controller": controller, **params}}}
    text = "".join(f"# {line}\n" for line in header)
    text += yaml.safe_dump(body, sort_keys=False, default_flow_style=None, width=200)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


# ---------------------------------------------------------------------------------- the tuner
@dataclass
class TuneSettings:
    controller: str
    objective: Objective
    space: SearchSpace
    start_file: Path
    start: dict                   # the start parameters (typed)
    start_given: dict             # the parameters as the start file gives them (written back, defaults not added)
    trials: int
    out: Path
    storage: str
    study_name: str
    sampler: str = "tpe"
    seed: int = 0
    jobs: int | None = None
    executor: str = "local"
    address: str | None = None
    pruning: bool = True
    keep_bags: bool = False
    quiet: bool = False
    physics: str | None = None  # --physics: every trial's and the validation's runs on this engine


@dataclass
class _Trial:
    trial: Any
    gains_file: Path
    pending: list
    in_flight: int = 0
    costs: list = field(default_factory=list)
    runs: list = field(default_factory=list)
    pruned: bool = False
    broken: str = ""   # a run the engine never finished: the machinery, not the gains (worker died, files missing)


def prepare_tuning(controller: str, objective: str, trials: int, out: Path, *, storage: str | None = None,
                   study_name: str | None = None, sampler: str = "tpe", seed: int = 0, jobs: int | None = None,
                   executor: str = "local", address: str | None = None, space: str | None = None,
                   start: str | None = None, pruning: bool = True, keep_bags: bool = False,
                   quiet: bool = False, physics: str | None = None) -> TuneSettings:
    """Every input checked (ConfigError) before any trial or run."""

    controller_class(controller)  # unknown names fail here, with the registry's one line
    if sampler not in SAMPLERS:
        raise ConfigError("--sampler", sampler, f"unknown sampler; known: {', '.join(SAMPLERS)}")
    if executor not in EXECUTORS:
        raise ConfigError("--executor", executor, f"unknown executor; known: {', '.join(EXECUTORS)}")
    if trials < 1:
        raise ConfigError("--trials", str(trials), "need at least 1")
    if jobs is not None and jobs < 1:
        raise ConfigError("--jobs", str(jobs), "need at least 1")
    obj = load_objective(objective)
    sp = load_search_space(controller, space)
    start_file = Path(start) if start else default_gains_file(controller, obj.plant)
    if start and start_file.suffix not in (".yaml", ".yml"):
        start_file = resolve_named("controllers", start)
    raw_start = load_gains(start_file, controller)
    typed = controller_class(controller).validate(raw_start, str(start_file))
    check_space_with_start(sp, typed)
    out = Path(out)
    url = storage or f"sqlite:///{(out / 'tune.db').resolve()}"
    _check_storage_url(url)
    name = study_name or f"{controller}-{Path(obj.source).stem}"
    return TuneSettings(controller, obj, sp, start_file, typed, raw_start, trials, out, url, name, sampler, seed, jobs,
                        executor, address, pruning, keep_bags, quiet,
                        check_physics(physics, "--physics") if physics else None)


def _check_storage_url(url: str) -> None:
    try:
        from sqlalchemy.engine import make_url  # lazy: SQLAlchemy (Optuna's storage) loads only for tuning

        u = make_url(url)
    except Exception:
        raise ConfigError("--storage", url, "not a SQLAlchemy database URL (e.g. sqlite:///tune.db, "
                                            "postgresql://user:password@host/db)") from None
    if u.get_backend_name() == "sqlite" and u.database and u.database != ":memory:":
        parent = Path(u.database).parent
        if parent.exists() and not parent.is_dir():
            raise ConfigError("--storage", url, f"{parent} is not a folder")


def _quiet_optuna() -> None:
    """The ask-and-tell loop records heartbeats itself (see run_trials' tick), which Optuna cannot know; its
    experimental-feature notices say nothing about this run either."""

    import optuna  # lazy: Optuna loads only for tuning

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    warnings.filterwarnings("ignore", message="Heartbeat of storage is supposed to be used with Study.optimize")


def _storage(url: str):
    import optuna  # lazy: Optuna loads only for tuning

    kwargs = {"connect_args": {"timeout": 120}} if url.startswith("sqlite") else {"pool_pre_ping": True}
    return optuna.storages.RDBStorage(
        url, engine_kwargs=kwargs, heartbeat_interval=HEARTBEAT_S, grace_period=GRACE_S,
        heartbeat_stale_trial_callback=optuna.storages.RetryHeartbeatStaleTrialCallback(max_retry=2))


class _storage_lock:
    """An exclusive lock over a storage's setup: on SQLite a file lock on ``<database>.lock`` beside the
    database, on PostgreSQL a session advisory lock in the database (so machines sharing it are ordered too),
    nothing for other URLs (their racers retry)."""

    ADVISORY_KEY = 0x70616E6461  # "panda": one key for the whole database, since Optuna's tables are shared

    def __init__(self, url: str):
        from sqlalchemy.engine import make_url  # lazy: SQLAlchemy (Optuna's storage) loads only for tuning

        u = make_url(url)
        backend = u.get_backend_name()
        self.url = url
        self.path = (Path(u.database + ".lock") if backend == "sqlite" and u.database
                     and u.database != ":memory:" else None)
        self.postgresql = backend == "postgresql"
        self.f = self.engine = self.connection = None

    def __enter__(self):
        if self.path is not None:
            self.f = open(self.path, "a")
            fcntl.flock(self.f, fcntl.LOCK_EX)
        elif self.postgresql:
            import sqlalchemy  # lazy: SQLAlchemy (Optuna's storage) loads only for tuning

            self.engine = sqlalchemy.create_engine(self.url, poolclass=sqlalchemy.pool.NullPool)
            try:
                self.connection = self.engine.connect()
                self.connection.execute(sqlalchemy.text("SELECT pg_advisory_lock(:key)"), {"key": self.ADVISORY_KEY})
            except BaseException:
                self.__exit__()
                raise
        return self

    def __exit__(self, *exc) -> None:
        if self.f is not None:
            self.f.close()  # closing releases the lock
        if self.connection is not None:
            self.connection.close()  # the session ends: PostgreSQL releases its advisory locks
        if self.engine is not None:
            self.engine.dispose()
        self.f = self.engine = self.connection = None


def _sampler(name: str, seed: int):
    import optuna  # lazy: Optuna loads only for tuning

    if name == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    if name == "cmaes":
        return optuna.samplers.CmaEsSampler(seed=seed, warn_independent_sampling=False)
    return optuna.samplers.TPESampler(seed=seed, constant_liar=True)


def _record_identity(study, s: TuneSettings) -> None:
    """A new study records what it is for and gets the start as first trial; a loaded one must be for the same
    controller, objective and space."""
    attrs = study.user_attrs
    # What the study is for, without paths: machines sharing a database install the files in other places.
    objective = {k: v for k, v in s.objective.as_dict().items() if k != "source"}
    objective["scenarios"] = [Path(x).stem for x in objective["scenarios"]]
    identity = {"controller": s.controller, "objective": objective,
                "space": [[d.name, None if d.choices else d.low, None if d.choices else d.high, d.log,
                           list(d.choices or [])] for d in s.space.dimensions]}
    if "identity" in attrs:
        if attrs["identity"] != json.loads(json.dumps(identity)):
            raise ConfigError("--study-name", s.study_name, "this study in the storage was made for another "
                                                            "controller, objective or search space; give a new "
                                                            "--study-name")
    else:
        study.set_user_attr("identity", identity)
        study.set_user_attr("start_file", str(s.start_file))
        values = s.space.start_values(s.start)
        if values is not None:
            study.enqueue_trial(values, user_attrs={"start": True})


def open_study(s: TuneSettings):
    """(study, its storage): the Optuna study created or loaded; a new study records what it is for and gets
    the start as first trial."""
    import optuna  # lazy: Optuna loads only for tuning

    _quiet_optuna()
    pruner = optuna.pruners.MedianPruner(n_startup_trials=PRUNER_STARTUP, n_warmup_steps=0) if s.pruning \
        else optuna.pruners.NopPruner()
    study = storage = None
    for attempt in range(5):
        try:
            # Several processes opening a fresh database race to create Optuna's tables and the study, and to
            # record its identity and first trial: SQLite and PostgreSQL order them with a lock; elsewhere the
            # loser retries once the winner is done.
            with _storage_lock(s.storage):
                storage = _storage(s.storage)  # creates Optuna's tables
                study = optuna.create_study(storage=storage, study_name=s.study_name,
                                            direction="minimize", sampler=_sampler(s.sampler, s.seed),
                                            pruner=pruner, load_if_exists=True)
                _record_identity(study, s)
            break
        except ConfigError:
            raise
        except Exception as exc:  # the database is unreachable or not an Optuna storage
            raced = "IntegrityError" in type(exc).__name__ + str(exc) or "already exists" in str(exc)
            if attempt == 4 or not raced:
                raise ConfigError("--storage", _redacted(s.storage), f"cannot open the study: {type(exc).__name__}: "
                                  f"{str(exc).splitlines()[0] if str(exc) else ''}") from None
            time.sleep(1.0 + attempt)
    optuna.storages.fail_stale_trials(study)
    return study, storage


def _finished(study) -> int:
    from optuna.trial import TrialState  # lazy: Optuna loads only for tuning

    return len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED)))


def _counted(study) -> int:
    from optuna.trial import TrialState  # lazy: Optuna loads only for tuning

    return len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED, TrialState.RUNNING)))


def _run_specs(s: TuneSettings, gains_file: Path, seeds: list[int], out: Path, prefix: str) -> list:
    specs = []
    for task in s.objective.tasks:
        for scenario in s.objective.scenarios:
            for seed in seeds:
                # analysed in the worker from the run it holds; a bag only with --keep-bags
                specs.append(RunSpec(s.controller, task, plant=s.objective.plant, out=out,
                                     name=f"{prefix}-{Path(task).stem}-{Path(scenario).stem}-s{seed}",
                                     duration=s.objective.duration, gains_file=str(gains_file), seed=seed,
                                     scenario=scenario, engine="inprocess", quiet=True, physics=s.physics,
                                     analyze=True, record=s.keep_bags))
    return specs


class _Progress:
    def __init__(self, s: TuneSettings):
        self.s, self.t0, self.last = s, time.monotonic(), 0.0
        self.stream = sys.stderr

    def line(self, study, running: int) -> None:
        if self.s.quiet:
            return
        now = time.monotonic()
        if now - self.last < (1.0 if self.stream.isatty() else 10.0):
            return
        self.last = now
        from optuna.trial import TrialState  # lazy: Optuna loads only for tuning

        trials = study.get_trials(deepcopy=False)
        done = sum(t.state == TrialState.COMPLETE for t in trials)
        pruned = sum(t.state == TrialState.PRUNED for t in trials)
        best = min((t.value for t in trials if t.state == TrialState.COMPLETE and t.value is not None), default=None)
        msg = (f"tune {self.s.study_name}: {done + pruned}/{self.s.trials} trials ({pruned} pruned), {running} "
               f"running here, best cost {'—' if best is None else f'{best:.4g}'}, elapsed "
               f"{time.monotonic() - self.t0:.0f} s")
        self.stream.write(("\r\033[K" + msg) if self.stream.isatty() else msg + "\n")
        self.stream.flush()


def run_trials(s: TuneSettings, study, storage, ex) -> dict:
    """Ask, run and tell trials on the executor ``ex`` until the study holds ``s.trials`` finished or running
    trials (``storage``: the study's RDBStorage, which records the heartbeats of the trials running here)."""
    from optuna.trial import TrialState  # lazy: Optuna loads only for tuning

    trials_dir = s.out / "trials"
    trials_dir.mkdir(parents=True, exist_ok=True)
    live: dict[int, _Trial] = {}      # Optuna trial number → state here
    by_run: dict[str, _Trial] = {}
    progress = _Progress(s)
    heartbeat = {"t": 0.0}
    stats = {"asked": 0, "told": 0, "runs": 0}

    def ask() -> _Trial:
        trial = study.ask({d.name: d.distribution() for d in s.space.dimensions})
        values = {d.name: trial.params[d.name] for d in s.space.dimensions}
        gains = s.space.apply(s.start, values, s.start_given)
        tdir = trials_dir / f"t{trial.number:05d}"
        if tdir.exists():  # a retried or interrupted trial of this number: start clean
            shutil.rmtree(tdir)
        gains_file = tdir / "gains.yaml"
        write_gain_file(gains_file, s.controller, gains, [f"trial {trial.number} of study {s.study_name}"])
        tr = _Trial(trial, gains_file, [])
        stats["asked"] += 1
        try:
            controller_class(s.controller).validate(gains, str(gains_file))
        except ConfigError as exc:  # a combination the controller rejects (e.g. crossed clamps) costs a failure
            trial.set_user_attr("invalid", str(exc))
            study.tell(trial, s.objective.penalty_failed)
            stats["told"] += 1
            return tr
        tr.pending = _run_specs(s, gains_file, s.objective.training_seeds, tdir, f"t{trial.number:05d}")
        trial.set_user_attr("gains", gains)
        live[trial.number] = tr
        for spec in tr.pending:
            by_run[spec.run_name] = tr
        return tr

    def next_trial_with_runs(checked_only: bool):
        for tr in live.values():
            if tr.pending and not tr.pruned and not tr.broken and (tr.costs or not checked_only):
                return tr
        return None

    def runs():
        # A free worker takes, in order: the next run of a trial that passed the pruner on a finished run;
        # while the pruner still learns (its startup trials), any trial's next run; else the first run of a
        # new trial, so a trial's later runs wait for its first result and the pruner can drop them; once
        # the budget is asked for, whatever runs remain.
        while True:
            tr = next_trial_with_runs(checked_only=True)
            if tr is None and (not s.pruning or _finished(study) < PRUNER_STARTUP):
                tr = next_trial_with_runs(checked_only=False)
            if tr is None:
                if _counted(study) < s.trials:
                    tr = ask()
                    if not tr.pending:  # rejected by the controller's validation: already told
                        continue
                else:
                    tr = next_trial_with_runs(checked_only=False)
                if tr is None:
                    return
            tr.in_flight += 1
            yield tr.pending.pop(0)

    def finish(tr: _Trial) -> None:
        live.pop(tr.trial.number, None)
        tr.trial.set_user_attr("runs", tr.runs)
        if tr.broken:
            # Not the controller's fault: the trial fails (it does not count towards the budget) and its
            # parameters are run again; a run machinery that keeps failing stops the tuner.
            stats["broken"] = stats.get("broken", 0) + 1
            tr.trial.set_user_attr("run_machinery_failure", tr.broken)
            study.tell(tr.trial, state=TrialState.FAIL)
            if stats["broken"] > MAX_MACHINERY_FAILURES:
                raise TuningError(f"{stats['broken']} trials failed outside the controller; last: {tr.broken}")
            study.enqueue_trial(tr.trial.params, user_attrs={"retry_of": tr.trial.number,
                                                             **({"start": True} if tr.trial.user_attrs.get("start")
                                                                else {})})
        elif tr.pruned:
            study.tell(tr.trial, state=TrialState.PRUNED)
        else:
            study.tell(tr.trial, float(np.mean(tr.costs)))
        stats["told"] += 1

    def on_start(spec) -> None:
        pass

    def on_done(spec, result) -> None:
        tr = by_run.pop(spec.run_name)
        tr.in_flight -= 1
        stats["runs"] += 1
        if result.status != "completed" and not result.wall_time_s:  # the engine never reported: not the gains
            tr.broken = tr.broken or f"{result.run}: {result.reason}"
        cost, info = run_cost(s.objective, result)
        tr.costs.append(cost)
        tr.runs.append(info)
        if not tr.pruned and not tr.broken and tr.pending:
            tr.trial.report(float(np.mean(tr.costs)), len(tr.costs) - 1)
            if tr.trial.should_prune():
                tr.pruned = True
        if tr.in_flight == 0 and (tr.pruned or tr.broken or not tr.pending):
            finish(tr)
        progress.line(study, len(live))

    def tick() -> None:
        now = time.monotonic()
        if now - heartbeat["t"] >= HEARTBEAT_S / 2:
            heartbeat["t"] = now
            study_id = storage.get_study_id_from_name(study.study_name)
            for number in live:
                storage.record_heartbeat(storage.get_trial_id_from_study_id_trial_number(study_id, number))
        progress.line(study, len(live))

    try:
        ex.run(runs(), on_start, on_done, tick)
    except BaseException:
        for tr in list(live.values()):  # interrupted: these trials did not finish; a rerun runs them again
            try:
                study.tell(tr.trial, state=TrialState.FAIL)
            except Exception:
                pass
        raise
    if not s.quiet:
        progress.last = 0.0
        progress.line(study, 0)
        if sys.stderr.isatty():
            sys.stderr.write("\n")
    return stats


def validate(s: TuneSettings, study, best_gains_file: Path, ex) -> dict:
    """Start and best gains on the training and the held-out seeds, every run again, side by side."""

    vdir = s.out / "validation" / s.study_name
    if vdir.exists():
        shutil.rmtree(vdir)
    specs, which = [], {}
    for label, gains in (("start", s.start_file), ("tuned", best_gains_file)):
        for split, seeds in (("training", s.objective.training_seeds), ("held_out", s.objective.held_out_seeds)):
            for spec in _run_specs(s, gains, seeds, vdir, f"{label}-{split}"):
                specs.append(spec)
                which[spec.run_name] = (label, split)
    costs: dict = {(lab, sp): [] for lab in ("start", "tuned") for sp in ("training", "held_out")}
    runs: list = []
    t0 = time.monotonic()

    def on_done(spec, result) -> None:
        cost, info = run_cost(s.objective, result)
        label, split = which[spec.run_name]
        costs[(label, split)].append(cost)
        info.update(gains=label, split=split, seed=spec.seed, task=Path(spec.task).stem, scenario=spec.scenario)
        runs.append(info)

    ex.run(specs, lambda spec: None, on_done, lambda: None)
    table = {f"{lab}_{sp}": float(np.mean(v)) for (lab, sp), v in costs.items()}
    return {"costs": table, "runs": sorted(runs, key=lambda r: r["run"]), "wall_time_s": time.monotonic() - t0}


def tune(s: TuneSettings) -> dict:
    """The whole command: trials up to the budget, the best gains written and validated, the report."""
    s.out.mkdir(parents=True, exist_ok=True)
    from sqlalchemy.engine import make_url  # lazy: SQLAlchemy (Optuna's storage) loads only for tuning

    db = make_url(s.storage)
    if db.get_backend_name() == "sqlite" and db.database and db.database != ":memory:":
        Path(db.database).parent.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    # One pool for the trials and the validation, its workers loading the analysis while the study opens.
    with make_executor(s.executor, jobs=s.jobs, address=s.address, preload=(ANALYSIS_MODULE,)) as ex:
        return tune_on(s, ex, t0=t0)


def tune_on(s: TuneSettings, ex, *, validation: bool = True, t0: float | None = None) -> dict:
    """:func:`tune` on an executor the caller holds (the leaderboard's one pool for every stage).
    ``validation=False``: the start and best gains are not run again on the training and held-out seeds (the
    caller evaluates them itself); the result's validation holds the training costs the trials measured."""
    from optuna.trial import TrialState  # lazy: Optuna loads only for tuning

    t0 = time.monotonic() if t0 is None else t0
    s.out.mkdir(parents=True, exist_ok=True)
    study, storage = open_study(s)
    stats = run_trials(s, study, storage, ex)
    wall_here = time.monotonic() - t0
    trials = study.get_trials(deepcopy=False)
    complete = [t for t in trials if t.state == TrialState.COMPLETE and t.value is not None]
    if not complete:
        raise ConfigError("--trials", str(s.trials), "no trial completed; nothing to write")
    best = min(complete, key=lambda t: (t.value, t.number))
    gains = best.user_attrs.get("gains") or s.space.apply(s.start, best.params, s.start_given)
    start_trial = next((t for t in complete if t.user_attrs.get("start")), None)
    out_file = s.out / f"{s.controller}.tuned.yaml"
    trial_wall = sum((t.datetime_complete - t.datetime_start).total_seconds() for t in trials
                     if t.datetime_complete and t.datetime_start and t.state in (TrialState.COMPLETE,
                                                                                  TrialState.PRUNED))
    counts = {st.name.lower(): sum(t.state == st for t in trials) for st in
              (TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL, TrialState.RUNNING)}
    header = [f"panda-bench tune: best gains for {s.controller} (ROS 2 parameter file for --gains-file / gains_file)",
              f"objective: {s.objective.source}; cost = {s.objective.describe_cost()}",
              f"  tasks {', '.join(Path(t).stem for t in s.objective.tasks)}; scenarios "
              f"{', '.join(s.objective.scenarios)}; plant {Path(s.objective.plant).stem}; training seeds "
              f"{s.objective.training_seeds}; held-out seeds {s.objective.held_out_seeds}",
              f"budget: {s.trials} trials ({counts['complete']} complete, {counts['pruned']} pruned, "
              f"{counts['fail']} failed and retried); sampler {s.sampler}, seed {s.seed}; "
              f"study '{s.study_name}' in {_redacted(s.storage)}",
              f"search space: {s.space.source} ({', '.join(d.name for d in s.space.dimensions)}); "
              f"start: {s.start_file}",
              f"best trial {best.number}: training cost {best.value:.6g}"
              + (f" (start: {start_trial.value:.6g})" if start_trial else "")]
    write_gain_file(out_file, s.controller, gains, header + ["held-out validation: see the .tuning.json beside "
                                                             "this file"])
    if validation:
        validation = validate(s, study, out_file, ex)
        c = validation["costs"]
        header[-1] += (f"; held-out cost {c['tuned_held_out']:.6g} (start {c['start_held_out']:.6g}); "
                       f"training cost re-run {c['tuned_training']:.6g} (start {c['start_training']:.6g})")
    else:
        nan = float("nan")
        validation = {"costs": {"start_training": start_trial.value if start_trial else nan,
                                "tuned_training": best.value, "start_held_out": nan, "tuned_held_out": nan},
                      "runs": [], "wall_time_s": 0.0, "note": "not run again here: the caller evaluates the gains"}
        header[-1] += "; held-out runs: evaluated by the caller (the leaderboard)"
    write_gain_file(out_file, s.controller, gains, header)
    importances = _importances(study)
    result = {
        "controller": s.controller, "gains_file": str(out_file), "start_file": str(s.start_file),
        "objective": s.objective.as_dict(), "cost_definition": s.objective.describe_cost(),
        "space": [{"name": d.name, "param": d.param, "joints": None if d.joints is None else [j + 1 for j in d.joints],
                   "low": d.low, "high": d.high, "log": d.log, "scale": d.scale,
                   "choices": list(d.choices) if d.choices else None} for d in s.space.dimensions],
        "budget": s.trials, "trials": counts, "sampler": s.sampler, "seed": s.seed, "study_name": s.study_name,
        "storage": _redacted(s.storage), "best_trial": best.number, "best_cost": best.value,
        "best_params": best.params, "start_cost": start_trial.value if start_trial else None,
        "validation": validation, "importances": importances,
        "wall_time_s_this_invocation": wall_here, "trial_wall_time_s_total": trial_wall,
        "this_invocation": stats, "history": [
            {"number": t.number, "state": t.state.name, "value": t.value, "params": t.params,
             "start": bool(t.user_attrs.get("start"))} for t in trials],
    }
    (s.out / f"{s.controller}.tuning.json").write_text(json.dumps(result, indent=1, default=str))

    result["report"] = str(write_tuning_report(s.out))
    return result


def _importances(study) -> dict:
    """PED-ANOVA importances (Optuna's, numpy only; fANOVA would need scikit-learn) once enough trials
    completed; {} before."""
    import optuna  # lazy: Optuna loads only for tuning
    from optuna.trial import TrialState  # lazy: Optuna loads only for tuning

    complete = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    if len(complete) < 4 or len({tuple(sorted(t.params.items(), key=str)) for t in complete}) < 2:
        return {}

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # "quantiles select the same set": equal importances, said by the figure
            return dict(optuna.importance.get_param_importances(
            study, evaluator=optuna.importance.PedAnovaImportanceEvaluator()))
    except (RuntimeError, ValueError, ZeroDivisionError):
        return {}


def _redacted(url: str) -> str:
    """The storage URL without a password."""
    try:
        from sqlalchemy.engine import make_url  # lazy: SQLAlchemy (Optuna's storage) loads only for tuning

        return make_url(url).render_as_string(hide_password=True)
    except Exception:
        return url

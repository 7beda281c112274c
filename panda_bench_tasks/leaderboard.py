"""``panda-bench leaderboard``: tune every controller with the same budget, evaluate shipped and tuned gains on
held-out runs, rank them with their uncertainty — one resumable pipeline, one pool of workers, one progress line.

A leaderboard file (``config/leaderboards/<name>.yaml``; format in the header of
``config/leaderboards/fair.yaml``) is checked completely before the first run (:func:`load_leaderboard`:
one-line :class:`ConfigError` naming file and key). Then, in ``--out DIR``:

0. **calibrate** — every listed controller's shipped gains on the training runs; each cost term's scale is
   the median over the controllers of that term's mean, so at the shipped gains every term weighs what its
   stated relative weight says and no single term dominates by its units (``calibration.json``,
   ``objective.yaml``: the objective every controller is tuned against);
1. **tune** — every controller, the same number of trials, every trial the same training runs (no pruning:
   equal model evaluations), the trials per search dimension checked against the file's rule
   (:mod:`.tuning`, Optuna storage ``tuning/tune.db`` or ``--storage``; ``tuning/<label>/``);
2. **evaluate** — a study of shipped and tuned gains (and the negative controls) on held-out seeds, tasks and
   scenarios, with the undisturbed twin of every pushed run (``evaluation.yaml``, ``evaluation/``: bags);
   a pushed run's push metrics are measured against its twin;
3. **rank** — :mod:`panda_bench_analysis.leaderboard_report` (``leaderboard.md``, ``leaderboard.json``,
   ``leaderboard_figures/``).

Rerun the same command and it continues where it stopped: calibration and finished tunings are read back,
an unfinished tuning runs only its missing trials, the evaluation only the runs without a complete bag. A
changed file is refused with one line (``leaderboard.json`` records what the folder was made from).
"""
from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import yaml

from panda_bench_analysis.analysis import PUSH_METRICS, SUMMARY_METRICS
from panda_bench_controllers.registry import resolve_controller
from panda_bench_sim.contract.config import (
    ConfigError,
    as_float,
    as_str,
    check_keys,
    load_yaml,
    resolve_named,
)
from panda_bench_sim.contract.physics import check_physics
from panda_bench_tasks.run_model import RunResult, RunSpec, cpu_model

from .executors import default_jobs, make_executor
from .study import (
    ProgressLine,
    check_plant,
    check_scenarios,
    check_seeds,
    check_tasks,
    clock,
    load_study,
    run_study_on,
    study_specs,
)
from .tuning import (
    ANALYSIS_MODULE,
    PENALTY_KEYS,
    SAMPLERS,
    load_objective,
    load_search_space,
    prepare_tuning,
    run_cost,
    tune_on,
)
from .twins import TWIN_SUFFIX, with_twins

LEADERBOARD_KEYS = {"description", "controllers", "negative_controls", "plant", "physics", "budget", "training",
                    "objective", "evaluation"}
BUDGET_KEYS = {"trials", "min_trials_per_dimension", "sampler", "seed"}
SPLIT_KEYS = {"tasks", "scenarios", "seeds"}
OBJECTIVE_KEYS = {"cost", "penalty", "limit_tolerance_rad"}
TUNED_SUFFIX = "-tuned"
# In calibrated units (a term is about 1 at the median controller's shipped gains): a failed run must cost more
# than any completed one, which can cost hundreds on a poorly matched plant.
DEFAULT_PENALTY = {"failed": 10000.0, "limit_violation": 1000.0, "undefined_metric": 100.0}
STATE_FILE = "leaderboard.json"


@dataclass(frozen=True)
class Split:
    tasks: list[str]
    scenarios: list[str]
    seeds: list[int]

    def identity(self) -> dict:
        return {"tasks": [Path(t).stem for t in self.tasks], "scenarios": [Path(s).stem for s in self.scenarios],
                "seeds": self.seeds}


@dataclass(frozen=True)
class Entrant:
    name: str          # as the file names it: a built-in, NAME.VARIANT, an entry point or package.module:ClassName
    label: str         # what its runs and the tables call it
    dimensions: int    # of its search space (0 for a negative control: never tuned)


@dataclass
class Leaderboard:
    source: Path
    description: str
    controllers: list[Entrant]
    negative_controls: list[Entrant]
    plant: str
    physics: str | None
    trials: int
    min_trials_per_dimension: float
    sampler: str
    seed: int
    training: Split
    weights: dict[str, float]    # relative weight of each term (before calibration)
    penalty: dict[str, float]
    limit_tolerance_rad: float
    evaluation: Split

    @property
    def name(self) -> str:
        return self.source.stem

    def identity(self) -> dict:
        """What the results in a folder depend on (the description does not; paths are by name)."""
        return {"controllers": [c.name for c in self.controllers],
                "negative_controls": [c.name for c in self.negative_controls], "plant": Path(self.plant).stem,
                "physics": self.physics, "budget": {"trials": self.trials, "min_trials_per_dimension":
                                                    self.min_trials_per_dimension, "sampler": self.sampler,
                                                    "seed": self.seed},
                "training": self.training.identity(), "cost": self.weights, "penalty": self.penalty,
                "limit_tolerance_rad": self.limit_tolerance_rad, "evaluation": self.evaluation.identity()}

    @property
    def held_out_tasks(self) -> list[str]:
        trained = {Path(t).stem for t in self.training.tasks}
        return [Path(t).stem for t in self.evaluation.tasks if Path(t).stem not in trained]


def _entrant(name, source, key: str, tuned: bool) -> Entrant:
    name = as_str(name, source, key)
    try:
        ref = resolve_controller(name)
    except ConfigError as exc:
        problem = (exc.problem.replace("unknown controller", f"unknown controller '{name}'", 1)
                   if exc.problem.startswith("unknown controller") else f"'{name}': {exc.problem}")
        raise ConfigError(source, key, problem) from None
    if not tuned:
        return Entrant(name, ref.label, 0)
    try:
        space = load_search_space(name)
    except ConfigError as exc:
        raise ConfigError(source, key, f"'{name}' cannot be tuned: {exc.source}: {exc.key}: {exc.problem}") from None
    return Entrant(name, ref.label, len(space.dimensions))


def _split(data, source, key: str) -> Split:
    if not isinstance(data, dict):
        raise ConfigError(source, key, "expected a mapping with tasks, scenarios and seeds")
    check_keys(data, SPLIT_KEYS, source, key + ".")
    for k in SPLIT_KEYS:
        if k not in data:
            raise ConfigError(source, f"{key}.{k}", "missing")

    def scoped(fn, value):
        try:
            return fn(value, source)
        except ConfigError as exc:  # the study checks name the bare key: say which split it was
            raise ConfigError(source, f"{key}.{exc.key}", exc.problem) from None

    return Split(scoped(check_tasks, data["tasks"]), scoped(check_scenarios, data["scenarios"]),
                 scoped(check_seeds, data["seeds"]))


def load_leaderboard(path: str | Path) -> Leaderboard:
    """Read and check a leaderboard file given by path or by name (``config/leaderboards/<name>.yaml``)."""
    if Path(path).suffix in (".yaml", ".yml") and not Path(path).is_file():
        raise ConfigError(path, "", "file not found")
    source = Path(resolve_named("leaderboards", str(path)))
    data = load_yaml(source)
    check_keys(data, LEADERBOARD_KEYS, source)
    for k in ("controllers", "budget", "training", "objective", "evaluation"):
        if k not in data:
            raise ConfigError(source, k, "missing")
    if not isinstance(data["controllers"], list) or not data["controllers"]:
        raise ConfigError(source, "controllers", "expected a non-empty list of controller names")
    controllers = [_entrant(c, source, f"controllers[{i}]", True) for i, c in enumerate(data["controllers"])]
    negatives = data.get("negative_controls", [])
    if not isinstance(negatives, list):
        raise ConfigError(source, "negative_controls", "expected a list of controller names")
    negatives = [_entrant(c, source, f"negative_controls[{i}]", False) for i, c in enumerate(negatives)]
    labels = [e.label for e in controllers + negatives]
    for i, lab in enumerate(labels):
        if lab in labels[:i]:
            where = f"controllers[{i}]" if i < len(controllers) else f"negative_controls[{i - len(controllers)}]"
            raise ConfigError(source, where, f"'{lab}' appears twice")

    budget = data["budget"]
    if not isinstance(budget, dict):
        raise ConfigError(source, "budget", "expected a mapping (trials, min_trials_per_dimension, sampler, seed)")
    check_keys(budget, BUDGET_KEYS, source, "budget.")
    trials = budget.get("trials")
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise ConfigError(source, "budget.trials", f"expected a whole number of trials ≥ 1, got {trials!r}")
    per_dim = as_float(budget.get("min_trials_per_dimension", 0.0), source, "budget.min_trials_per_dimension",
                       min_value=0.0)
    widest = max(controllers, key=lambda e: e.dimensions)
    if trials < per_dim * widest.dimensions:
        raise ConfigError(source, "budget.trials", f"{trials} trials give {widest.name}'s {widest.dimensions} "
                                                   f"search dimensions {trials / widest.dimensions:.3g} trials each; "
                                                   f"the rule asks for {per_dim:g} per dimension: need at least "
                                                   f"{math.ceil(per_dim * widest.dimensions)}")
    sampler = budget.get("sampler", "tpe")
    if sampler not in SAMPLERS:
        raise ConfigError(source, "budget.sampler", f"unknown sampler '{sampler}'; known: {', '.join(SAMPLERS)}")
    seed = budget.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ConfigError(source, "budget.seed", f"expected a whole number, got {seed!r}")

    training = _split(data["training"], source, "training")
    evaluation = _split(data["evaluation"], source, "evaluation")
    shared = sorted(set(training.seeds) & set(evaluation.seeds))
    if shared:
        raise ConfigError(source, "evaluation.seeds", f"seed {shared[0]} is also a training seed; the evaluation "
                                                      "runs on seeds no trial ran")
    lb = Leaderboard(source, as_str(data.get("description", ""), source, "description"), controllers, negatives,
                     check_plant(data.get("plant", "gaz2019"), source),
                     check_physics(data["physics"], f"{source}: physics") if data.get("physics") else None,
                     trials, per_dim, sampler, seed, training, {}, {}, 0.001, evaluation)
    if not lb.held_out_tasks:
        raise ConfigError(source, "evaluation.tasks", "every evaluation task is also a training task; a fair "
                                                      "comparison holds at least one task out of the tuning")
    objective = data["objective"]
    if not isinstance(objective, dict):
        raise ConfigError(source, "objective", "expected a mapping (cost, penalty, limit_tolerance_rad)")
    check_keys(objective, OBJECTIVE_KEYS, source, "objective.")
    cost = objective.get("cost")
    if not isinstance(cost, dict) or not cost:
        raise ConfigError(source, "objective.cost", "expected a mapping of metric name → relative weight")
    for name, w in cost.items():
        if name not in SUMMARY_METRICS:
            raise ConfigError(source, f"objective.cost.{name}", f"unknown metric; known: {', '.join(SUMMARY_METRICS)}")
        lb.weights[name] = as_float(w, source, f"objective.cost.{name}", min_value=0.0, exclusive_min=True)
    penalty = objective.get("penalty", {})
    if not isinstance(penalty, dict):
        raise ConfigError(source, "objective.penalty", "expected a mapping")
    check_keys(penalty, PENALTY_KEYS, source, "objective.penalty.")
    lb.penalty = {k: as_float(penalty.get(k, DEFAULT_PENALTY[k]), source, f"objective.penalty.{k}", min_value=0.0)
                  for k in sorted(PENALTY_KEYS)}
    lb.limit_tolerance_rad = as_float(objective.get("limit_tolerance_rad", 0.001), source,
                                      "objective.limit_tolerance_rad", min_value=0.0)
    return lb


# ---------------------------------------------------------------------------------- the folder's state
def _check_folder(lb: Leaderboard, out: Path) -> None:
    """Record what the folder is made from, or refuse a file that changed since."""
    state = out / STATE_FILE
    identity = json.loads(json.dumps(lb.identity()))
    if state.exists():
        try:
            recorded = json.loads(state.read_text()).get("identity")
        except (OSError, ValueError, AttributeError):
            recorded = None
        if recorded is not None and recorded != identity:
            changed = sorted(k for k in set(recorded) | set(identity) if recorded.get(k) != identity.get(k))
            raise ConfigError(lb.source, ", ".join(changed), f"differs from the leaderboard {out} was made from; "
                                                             "use a new --out (or the file as it was)")
    out.mkdir(parents=True, exist_ok=True)
    try:
        kept = json.loads(state.read_text()) if state.exists() else {}
    except ValueError:
        kept = {}
    kept.update(source=str(lb.source), identity=identity)
    state.write_text(json.dumps(kept, indent=1))


# ---------------------------------------------------------------------------------- progress
class Progress(ProgressLine):
    """One line for the whole pipeline: the stage, its runs done of total, every run this invocation, elapsed."""

    def __init__(self, name: str, quiet: bool, stream=None):
        super().__init__(quiet, stream)
        self.name = name
        self.stage, self.done, self.total, self.unit = "", 0, 0, "runs"
        self.runs = 0  # every run this invocation, all stages

    def begin(self, stage: str, total: int, unit: str = "runs") -> None:
        self.stage, self.done, self.total, self.unit = stage, 0, total, unit
        self.update(force=True)

    def line(self) -> str:
        counts = f"{self.done}/{self.total} {self.unit}, " if self.total else ""
        return (f"leaderboard {self.name}: {self.stage}: {counts}{self.runs} runs here, "
                f"elapsed {clock(time.monotonic() - self.t0)}")


class _Counted:
    """The pipeline's executor as every stage sees it: the same pool, each finished run counted in the line."""

    def __init__(self, ex, progress: Progress):
        self.ex, self.progress = ex, progress

    def run(self, specs, on_start, on_done, tick) -> None:
        def done(spec, result) -> None:
            self.progress.done += 1
            self.progress.runs += 1
            on_done(spec, result)
            self.progress.update()

        def ticked() -> None:
            tick()
            self.progress.update()

        self.ex.run(specs, on_start, done, ticked)


# ---------------------------------------------------------------------------------- stage 0: calibrate
def _training_specs(lb: Leaderboard, e: Entrant, out: Path) -> list[RunSpec]:
    return [RunSpec(e.name, task, plant=lb.plant, out=out, scenario=scenario, seed=seed, label=e.label,
                    name=f"{e.label}-{Path(task).stem}-{Path(scenario).stem}-s{seed}", engine="inprocess",
                    quiet=True, physics=lb.physics, analyze=True, record=False)
            for task in lb.training.tasks for scenario in lb.training.scenarios for seed in lb.training.seeds]


def _term_value(name: str, summary: dict) -> float:
    """A metric's value as a term of the cost: NaN where it does not apply (a push metric without pushes)."""
    if name in PUSH_METRICS and not summary.get("pushes", 0):
        return math.nan
    return float(summary[name])


def calibrate(lb: Leaderboard, out: Path, ex, progress: Progress) -> dict:
    """Each term's scale: the median over the controllers of the term's mean over the training runs at the
    shipped gains (runs that failed, and values that are undefined, left out). Read back when done before."""
    path = out / "calibration.json"
    if path.exists():
        return json.loads(path.read_text())
    specs = [s for e in lb.controllers for s in _training_specs(lb, e, out / "calibration")]
    values: dict[str, dict[str, list[float]]] = {e.label: {m: [] for m in lb.weights} for e in lb.controllers}
    failed: list[str] = []

    def on_done(spec, result) -> None:
        metrics = result.metrics or {}
        if result.status != "completed" or "summary" not in metrics:
            failed.append(f"{spec.run_name}: {result.reason or metrics.get('error', 'no metrics')}")
            return
        for m in lb.weights:
            values[spec.controller_label][m].append(_term_value(m, metrics["summary"]))

    progress.begin("calibrate (shipped gains on the training runs)", len(specs))
    ex.run(specs, lambda spec: None, on_done, lambda: None)
    scale, means = {}, {}
    for m in lb.weights:
        per = {lab: float(np.nanmean(v)) if np.isfinite(v).any() else math.nan for lab, v in
               ((lab, np.asarray(vals[m], dtype=float)) for lab, vals in values.items())}
        means[m] = per
        finite = [v for v in per.values() if math.isfinite(v)]
        if not finite or not np.median(finite) > 0:
            raise ConfigError(lb.source, f"objective.cost.{m}", "cannot be calibrated: it is undefined or 0 for "
                                                                "every controller's shipped gains on the training runs")
        scale[m] = float(np.median(finite))
    result = {"scale": scale, "shipped_means": means, "failed_runs": failed,
              "rule": "scale = median over the controllers of the term's mean over the training runs at the "
                      "shipped gains; weight = relative weight / scale"}
    path.write_text(json.dumps(result, indent=1))
    return result


def objective_file(lb: Leaderboard, out: Path, calibration: dict) -> Path:
    """The tuning objective of every controller: the training split, the calibrated weights, the penalties."""
    weights = {m: lb.weights[m] / calibration["scale"][m] for m in lb.weights}
    data = {"description": f"leaderboard {lb.name}: the objective every controller is tuned against",
            "tasks": [str(t) for t in lb.training.tasks], "scenarios": [str(s) for s in lb.training.scenarios],
            "plant": str(lb.plant), "training_seeds": lb.training.seeds, "held_out_seeds": lb.evaluation.seeds,
            "cost": weights, "penalty": lb.penalty, "limit_tolerance_rad": lb.limit_tolerance_rad}
    lines = [f"# Written by panda-bench leaderboard from {lb.source}: the relative weights divided by the",
             "# calibration's scales (calibration.json), so each term is about its relative weight at the",
             "# median controller's shipped gains. held_out_seeds: the leaderboard's evaluation seeds."]
    path = out / "objective.yaml"
    text = "\n".join(lines) + "\n" + yaml.safe_dump(data, sort_keys=False, width=200)
    if not path.exists() or path.read_text() != text:
        path.write_text(text)
    return path


# ---------------------------------------------------------------------------------- stage 1: tune
def tuned_gains_file(out: Path, e: Entrant) -> Path:
    return out / "tuning" / e.label / f"{e.name}.tuned.yaml"


def _tuning_done(folder: Path, e: Entrant, trials: int) -> bool:
    try:
        r = json.loads((folder / f"{e.name}.tuning.json").read_text())
    except (OSError, ValueError):
        return False
    t = r.get("trials", {})
    return r.get("budget") == trials and t.get("complete", 0) + t.get("pruned", 0) >= trials \
        and (folder / f"{e.name}.tuned.yaml").is_file()


def tune_all(lb: Leaderboard, out: Path, objective: Path, ex, progress: Progress, storage: str | None) -> dict:
    """Every controller tuned with the same trials, each trial every training run (no pruning)."""
    url = storage or f"sqlite:///{(out / 'tuning' / 'tune.db').resolve()}"
    runs_per_trial = len(lb.training.tasks) * len(lb.training.scenarios) * len(lb.training.seeds)
    summary = {}
    for i, e in enumerate(lb.controllers):
        folder = out / "tuning" / e.label
        if not _tuning_done(folder, e, lb.trials):
            s = prepare_tuning(e.name, str(objective), lb.trials, folder, storage=url,
                               study_name=f"{lb.name}-{e.label}", sampler=lb.sampler, seed=lb.seed, pruning=False,
                               quiet=True, physics=lb.physics)
            progress.begin(f"tune {e.label} ({i + 1}/{len(lb.controllers)}, {lb.trials} trials × {runs_per_trial} "
                           "runs)", lb.trials * runs_per_trial)
            tune_on(s, ex, validation=False)
        r = json.loads((folder / f"{e.name}.tuning.json").read_text())
        summary[e.label] = {"dimensions": e.dimensions, "trials": r["trials"], "best_cost": r["best_cost"],
                            "start_cost": r["start_cost"], "best_trial": r["best_trial"],
                            "trial_wall_time_s": r["trial_wall_time_s_total"],
                            "gains_file": str(tuned_gains_file(out, e).relative_to(out))}
    return summary


# ---------------------------------------------------------------------------------- stage 2: evaluate
def evaluation_study_file(lb: Leaderboard, out: Path) -> Path:
    """The evaluation as an ordinary study file (``panda-bench study`` runs it too)."""
    controllers = []
    for e in lb.controllers:
        controllers.append({"controller": e.name, "label": e.label})
        controllers.append({"controller": e.name, "gains": str(tuned_gains_file(out, e).relative_to(out)),
                            "label": e.label + TUNED_SUFFIX})
    controllers += [{"controller": e.name, "label": e.label} for e in lb.negative_controls]
    data = {"description": f"leaderboard {lb.name}: shipped and tuned gains on held-out runs",
            "controllers": controllers, "tasks": [str(t) for t in lb.evaluation.tasks],
            "scenarios": [str(s) for s in lb.evaluation.scenarios], "seeds": lb.evaluation.seeds,
            "plant": str(lb.plant)}
    if lb.physics:
        data["physics"] = [lb.physics]
    path = out / "evaluation.yaml"
    text = (f"# Written by panda-bench leaderboard from {lb.source}; gain paths are relative to this file.\n"
            + yaml.safe_dump(data, sort_keys=False, width=200))
    if not path.exists() or path.read_text() != text:
        path.write_text(text)
    return path


def _twin_summaries(pairs: list[tuple[Path, Path]], jobs: int, progress: Progress) -> dict[str, dict | str]:
    """Each pushed run's summary measured against its undisturbed twin (run name → summary, or why not)."""
    from panda_bench_analysis.analysis import load_parameters, report_pool, report_workers  # lazy: driver only

    params = load_parameters()
    jobs_list = [(run, twin, params) for run, twin in pairs]
    workers = report_workers(min(jobs, len(jobs_list)) if jobs_list else 1)
    pool = report_pool(workers)
    try:
        done = []
        for d in (pool.map(_twin_job, jobs_list) if pool is not None else map(_twin_job, jobs_list)):
            done.append(d)
            progress.done += 1
            progress.update()
    finally:
        if pool is not None:
            pool.shutdown()
    return {run.name: d for (run, _twin), d in zip(pairs, done)}


def _twin_job(job):
    from panda_bench_analysis.analysis import reanalyze  # lazy: runs in a report worker

    run, twin, params = job
    try:
        return reanalyze(run, twin, params).metrics["summary"]
    except Exception as exc:  # one bad pair must not stop the ranking: the run keeps its own push metrics
        return f"{type(exc).__name__}: {exc}"


def evaluate(lb: Leaderboard, out: Path, ex, progress: Progress, jobs: int) -> list[dict]:
    """The evaluation study's runs (resumed), each scored with the tuning objective: one record per run."""
    study = load_study(evaluation_study_file(lb, out))
    folder = out / "evaluation"
    total = len(with_twins(study_specs(study, folder, quiet=True)))
    progress.begin(f"evaluate ({study.size} runs and their twins)", total)
    # a run that diverged (or a reflex stopped) is its outcome: a resume keeps it rather than repeating it
    outcome = run_study_on(ex, study, folder, quiet=True, twins=True, keep_failed=True, engine="inprocess",
                           analyze=True, physics=lb.physics)
    objective = load_objective(str(out / "objective.yaml"))
    by_name = {r.run: r for r in outcome.results}
    cache_path = out / "evaluation_twins.json"
    try:
        cache = json.loads(cache_path.read_text()) if cache_path.exists() else {}
    except ValueError:
        cache = {}
    fresh = {r.run for r in outcome.results if r.run not in outcome.skipped}
    pairs = []
    for r in outcome.results:
        twin = by_name.get(r.run + TWIN_SUFFIX)
        if r.twin_of or twin is None or r.status != "completed" or twin.status != "completed":
            continue
        if r.run in cache and r.run not in fresh and twin.run not in fresh:
            continue
        pairs.append((Path(r.bag), Path(twin.bag)))
    if pairs:
        progress.begin(f"push effects against the twins ({len(pairs)} pairs)", len(pairs), "pairs")
        cache.update(_twin_summaries(pairs, jobs, progress))
        cache_path.write_text(json.dumps(cache))
    labels = {e.label: ("shipped", e) for e in lb.controllers}
    labels.update({e.label + TUNED_SUFFIX: ("tuned", e) for e in lb.controllers})
    labels.update({e.label: ("negative control", e) for e in lb.negative_controls})
    records = []
    for r in outcome.results:
        if r.twin_of:
            continue
        result = _with_metrics(r)
        twin_summary = cache.get(r.run)
        if isinstance(twin_summary, dict) and result.metrics and "summary" in result.metrics:
            result = replace(result, metrics={**result.metrics, "summary": twin_summary})
        cost, info = run_cost(objective, result)
        gains, e = labels[r.controller]
        summary = (result.metrics or {}).get("summary", {})
        records.append({"run": r.run, "entrant": e.label, "gains": gains, "task": r.task,
                        "scenario": Path(r.scenario).stem, "seed": r.seed, "status": info["status"],
                        "reason": info.get("reason", ""), "cost": cost, "terms": info["terms"],
                        "against_twin": isinstance(twin_summary, dict),
                        "admissible": (result.metrics or {}).get("admissible"),
                        "first_violation": (result.metrics or {}).get("first_violation", ""),
                        "metrics": {k: _plain(summary.get(k)) for k in RECORD_METRICS}})
    return records


RECORD_METRICS = ("rmse_rad", "hp_rms_Nm", "peak_deviation_max_rad", "time_to_reach_charged_mean_s",
                  "steady_state_error_max_rad", "moves_reached", "moves", "pushes", "pushes_recovered",
                  "recovery_time_mean_s", "push_tv_excess_mean_Nm_s")


def _plain(v):
    if isinstance(v, (bool, int, str)) or v is None:
        return v
    v = float(v)
    return v if math.isfinite(v) else None


def _with_metrics(r: RunResult) -> RunResult:
    """A completed run's metrics: as its worker returned them, else (a summary lost with an interruption)
    analysed from its bag, the same function on the same values."""
    if r.status != "completed" or (r.metrics and "summary" in r.metrics):
        return r
    from panda_bench_analysis.analysis import result_metrics  # lazy: only for runs resumed without metrics
    from panda_bench_analysis.bag import load_bag  # lazy: as above

    try:
        return replace(r, metrics=result_metrics(load_bag(r.bag)))
    except Exception as exc:  # a damaged bag: the run is scored as failed, with the reason
        return replace(r, metrics={"error": f"{type(exc).__name__}: {exc}"})


# ---------------------------------------------------------------------------------- the command
def run_leaderboard(path: str | Path, out: Path, *, jobs: int | None = None, executor: str = "local",
                    address: str | None = None, storage: str | None = None, quiet: bool = False,
                    until: str | None = None) -> dict:
    """The whole pipeline (or up to the stage ``until``: calibrate, tune, evaluate); returns what it made."""
    from panda_bench_analysis.leaderboard_report import rank, write_leaderboard  # lazy: the rank stage only

    lb = load_leaderboard(path)
    out = Path(out)
    _check_folder(lb, out)
    progress = Progress(lb.name, quiet)
    jobs = jobs or default_jobs()
    origin = provenance(lb, out, jobs, executor)
    log = _Invocation(out, origin)
    made: dict = {"out": str(out)}
    with make_executor(executor, jobs=jobs, address=address, preload=(ANALYSIS_MODULE,)) as pool:
        ex = _Counted(pool, progress)
        calibration = calibrate(lb, out, ex, progress)
        objective = objective_file(lb, out, calibration)
        log.reached("calibrate", progress.runs)
        if until == "calibrate":
            progress.finish()
            return made
        tuning = tune_all(lb, out, objective, ex, progress, storage)
        log.reached("tune", progress.runs)
        if until == "tune":
            progress.finish()
            return made
        records = evaluate(lb, out, ex, progress, jobs)
    (out / RUNS_FILE).write_text(json.dumps(records, indent=0))
    log.reached("evaluate", progress.runs)
    if until == "evaluate":
        progress.finish()
        return made
    progress.begin("rank", 0, "")
    result = rank(lb_summary(lb), calibration, tuning, records)
    log.reached("rank", progress.runs)
    _update_state(out, result=result)
    made["report"] = str(write_leaderboard(result, out, invocations=log.all(), provenance=origin))
    progress.finish()
    return made


RUNS_FILE = "evaluation_runs.json"  # every held-out run as scored: what the ranking is computed from


def _update_state(out: Path, **entries) -> dict:
    state = json.loads((out / STATE_FILE).read_text())
    state.update(entries)
    (out / STATE_FILE).write_text(json.dumps(state, indent=1, default=str))
    return state


class _Invocation:
    """This invocation's line in ``leaderboard.json``'s ``invocations``: commit, machine, the last stage it
    finished, its wall time and runs, rewritten after every stage (an interrupted one keeps what it did)."""

    def __init__(self, out: Path, origin: dict):
        self.out, self.t0 = out, time.monotonic()
        self.entry = {**origin, "started": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "stage": "", "wall_time_s": 0.0,
                      "runs": 0}
        state = _update_state(out)
        self.index = len(state.setdefault("invocations", []))
        self._write(state)

    def _write(self, state: dict) -> None:
        runs = state.setdefault("invocations", [])
        runs[self.index:self.index + 1] = [dict(self.entry)]
        _update_state(self.out, invocations=runs)

    def reached(self, stage: str, runs: int) -> None:
        self.entry.update(stage=stage, wall_time_s=round(time.monotonic() - self.t0, 1), runs=runs)
        self._write(json.loads((self.out / STATE_FILE).read_text()))

    def all(self) -> list[dict]:
        return json.loads((self.out / STATE_FILE).read_text())["invocations"]


def lb_summary(lb: Leaderboard) -> dict:
    """The leaderboard file as the ranking and its report state it."""
    return {"name": lb.name, "source": str(lb.source), "description": lb.description,
            "controllers": [{"name": e.name, "label": e.label, "dimensions": e.dimensions} for e in lb.controllers],
            "negative_controls": [{"name": e.name, "label": e.label} for e in lb.negative_controls],
            "plant": Path(lb.plant).stem, "physics": lb.physics or "pybullet",
            "budget": {"trials": lb.trials, "min_trials_per_dimension": lb.min_trials_per_dimension,
                       "sampler": lb.sampler, "seed": lb.seed,
                       "runs_per_trial": len(lb.training.tasks) * len(lb.training.scenarios) * len(lb.training.seeds)},
            "training": lb.training.identity(), "evaluation": lb.evaluation.identity(),
            "held_out_tasks": lb.held_out_tasks, "weights": lb.weights, "penalty": lb.penalty}


def provenance(lb: Leaderboard, out: Path, jobs: int, executor: str) -> dict:
    """Where the result came from: the command, the commit of the code, the machine."""
    commit = "unknown (neither the code nor the current folder is a git checkout)"
    here = Path(__file__).resolve().parent
    for folder, what in ((here, ""), (Path.cwd(), " of the current folder")):  # an installed copy: the clone it ran in
        try:
            done = subprocess.run(["git", "-C", str(folder), "rev-parse", "--short", "HEAD"], capture_output=True,
                                  text=True, timeout=10)
            if done.returncode != 0:
                continue
            dirty = subprocess.run(["git", "-C", str(folder), "status", "--porcelain", "--untracked-files=no"],
                                   capture_output=True, text=True, timeout=10).stdout.strip()
            commit = done.stdout.strip() + what + (" (with local changes)" if dirty else "")
            break
        except (OSError, subprocess.SubprocessError):
            continue
    name = lb.name if lb.source.parent.name == "leaderboards" else str(lb.source)
    return {"command": f"panda-bench leaderboard {name} --out {out} --jobs {jobs}"
                       + (f" --executor {executor}" if executor != "local" else ""),
            "commit": commit, "cpu": cpu_model(), "cores": len(os.sched_getaffinity(0)),
            "python": f"Python {platform.python_version()}"}

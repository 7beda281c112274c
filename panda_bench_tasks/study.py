"""Studies: controllers × tasks × scenarios × seeds (× physics engines), one run each, resumable, spread over executors.

A study file (``config/studies/<name>.yaml``; format in the header of
``config/studies/paper.yaml``) declares the combinations; :func:`load_study`
checks it (unknown keys, names and counts are :class:`ConfigError` naming file
and key), :func:`study_specs` turns it into one :class:`RunSpec` per run with
an explicit, unique run name, and :func:`run_study` validates every run before
the first starts, skips the runs whose bags are complete (resume), sends the
rest to an executor (:mod:`.executors`), keeps ``summary.json``/``summary.md``
current after every run and shows one progress line for the whole study.
"""
from __future__ import annotations

import json
import shutil
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

from panda_bench_controllers.registry import CONTROLLERS, resolve_controller
from panda_bench_sim.contract.bag_format import failed_by_outcome, read_bag_metadata
from panda_bench_sim.contract.config import ConfigError, as_str, check_keys, data_dir, load_yaml, resolve_named
from panda_bench_sim.contract.physics import MUJOCO, check_physics
from panda_bench_sim.core import load_preset
from panda_bench_tasks.run_model import RunResult, RunSpec, prepare, write_summary
from panda_bench_tasks.task import load_task

from .executors import make_executor
from .twins import with_twins

STUDY_KEYS = {"description", "controllers", "tasks", "scenarios", "seeds", "plant", "physics"}
CONTROLLER_KEYS = {"controller", "gains", "label"}
DEFAULT_SCENARIO = "ideal"
SUITE_STUDY = "paper"  # `panda-bench suite` (and `make bench`) runs config/studies/paper.yaml
# Configuration keys a rerun may change without changing the bag's payloads (the engines write the
# same bags) or that name a path on the machine that ran it.
_RESUME_IGNORED = ("engine",)


@dataclass(frozen=True)
class StudyController:
    """One controller entry: the controller, its gain file (None: the shipped one) and the label its runs carry."""

    controller: str
    gains_file: str | None
    label: str


@dataclass
class Study:
    source: Path
    description: str
    controllers: list[StudyController]
    tasks: list[str]
    scenarios: list[str]
    seeds: list[int]
    plant: str = "gaz2019"
    # the engines every combination runs on; empty: the plant preset's (or --physics), as a single run's
    physics: list[str] = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.source.stem

    @property
    def size(self) -> int:
        return (len(self.controllers) * len(self.tasks) * len(self.scenarios) * len(self.seeds)
                * max(1, len(self.physics)))


def known_scenarios() -> list[str]:
    """Scenario names shipped in ``config/scenarios`` (``ideal`` alone until that folder exists)."""
    directory = data_dir("config") / "scenarios"
    names = sorted(p.stem for p in directory.glob("*.yaml")) if directory.is_dir() else []
    return names or [DEFAULT_SCENARIO]


def _names(value, source, key: str, what: str, *, required: bool = True) -> list:
    if value is None and not required:
        return []
    if not isinstance(value, list) or not value:
        raise ConfigError(source, key, f"expected a non-empty list of {what}, got {value!r}")
    return value


def _relative_file(value: str, source: Path) -> Path | None:
    """A path written in the study file: relative to the study file's folder (then as given)."""
    p = Path(value)
    if p.suffix not in (".yaml", ".yml"):
        return None
    for candidate in ((source.parent / p) if not p.is_absolute() else p, p):
        if candidate.is_file():
            return candidate.resolve()
    raise ConfigError(source, value, "file not found (relative paths are relative to the study file, then to the "
                                     "current folder)")


def load_study(path: str | Path) -> Study:
    """Read and check a study file given by path or by name (``config/studies/<name>.yaml``)."""
    if Path(path).suffix in (".yaml", ".yml") and not Path(path).is_file():
        raise ConfigError(path, "", "file not found")
    source = resolve_named("studies", str(path))
    data = load_yaml(source)
    check_keys(data, STUDY_KEYS, source)
    description = as_str(data.get("description", ""), source, "description")

    controllers: list[StudyController] = []
    raw = data.get("controllers")
    if raw == "all":  # every built-in controller, in the registry's order
        raw = list(CONTROLLERS)
    for i, entry in enumerate(_names(raw, source, "controllers", "controller names (or 'all')")):
        key = f"controllers[{i}]"
        if isinstance(entry, str):
            entry = {"controller": entry}
        if not isinstance(entry, dict):
            raise ConfigError(source, key, f"expected a controller name or a mapping, got {entry!r}")
        check_keys(entry, CONTROLLER_KEYS, source, key + ".")
        if "controller" not in entry:
            raise ConfigError(source, key + ".controller", "missing")
        name = as_str(entry["controller"], source, key + ".controller")
        try:  # a built-in, NAME.VARIANT, an entry point of panda_bench.controllers or package.module:ClassName
            ref = resolve_controller(name)
        except ConfigError as exc:
            problem = (exc.problem.replace("unknown controller", f"unknown controller '{name}'", 1)
                       if exc.problem.startswith("unknown controller") else f"'{name}': {exc.problem}")
            raise ConfigError(source, key + ".controller", problem) from None
        gains = None
        if entry.get("gains") is not None:
            g = as_str(entry["gains"], source, key + ".gains")
            gains = str(_relative_file(g, source) or resolve_named("controllers", g))
        label = entry.get("label")
        if label is None:
            label = ref.label if gains is None or Path(gains).stem == ref.name else Path(gains).stem
        label = as_str(label, source, key + ".label")
        if not label or any(c in label for c in "/\\ ") or label.startswith("."):
            raise ConfigError(source, key + ".label", f"not usable in a run (folder) name: {label!r}")
        controllers.append(StudyController(name, gains, label))
    labels = [c.label for c in controllers]
    dup = next((lab for lab in labels if labels.count(lab) > 1), None)
    if dup:
        raise ConfigError(source, "controllers", f"'{dup}' appears twice; give the entries distinct 'label's")

    tasks = check_tasks(data.get("tasks"), source)
    scenarios = check_scenarios(data.get("scenarios", [DEFAULT_SCENARIO]), source)
    seeds = check_seeds(data.get("seeds", 1), source)
    plant = check_plant(data.get("plant", "gaz2019"), source)
    physics = check_physics_dimension(data["physics"], source) if "physics" in data else []
    return Study(source, description, controllers, tasks, scenarios, seeds, plant, physics)


def check_physics_dimension(value, source) -> list[str]:
    """``physics``: an engine name or a list of distinct ones (``[pybullet, mujoco]``), each installed."""
    if isinstance(value, str):
        return [check_physics(value, source, "physics")]
    engines = []
    for i, e in enumerate(_names(value, source, "physics", "physics engines (pybullet, mujoco)")):
        engines.append(check_physics(e, source, f"physics[{i}]"))
    if len(set(engines)) != len(engines):
        raise ConfigError(source, "physics", "an engine appears twice")
    return engines


def check_tasks(value, source) -> list[str]:
    """``tasks`` of a study (or tuning objective) file: names or paths relative to the file, each loaded."""
    tasks = []
    for i, t in enumerate(_names(value, source, "tasks", "task names or files")):
        t = as_str(t, source, f"tasks[{i}]")
        resolved = _relative_file(t, source)
        tasks.append(str(resolved) if resolved else t)
        try:
            load_task(tasks[-1])
        except ConfigError as exc:
            if exc.source.startswith("config/"):  # an unknown name: say where it was written
                raise ConfigError(source, f"tasks[{i}]", exc.problem) from None
            raise
    if len(set(tasks)) != len(tasks):
        raise ConfigError(source, "tasks", "a task appears twice")
    return tasks


def check_scenarios(value, source) -> list[str]:
    """``scenarios``: shipped names or scenario files relative to the file."""
    known = known_scenarios()
    scenarios = []
    for i, s in enumerate(_names(value, source, "scenarios", "scenario names")):
        s = as_str(s, source, f"scenarios[{i}]")
        resolved = _relative_file(s, source)  # a scenario file of the user's, checked by prepare() per run
        if resolved is None and s not in known:
            raise ConfigError(source, f"scenarios[{i}]", f"unknown scenario '{s}'; known: {', '.join(known)}")
        scenarios.append(str(resolved) if resolved else s)
    if len(set(scenarios)) != len(scenarios):
        raise ConfigError(source, "scenarios", "a scenario appears twice")
    return scenarios


def check_plant(value, source) -> str:
    """``plant``: a preset name or a file relative to the file, loaded."""
    plant = as_str(value, source, "plant")
    plant_file = _relative_file(plant, source)
    plant = str(plant_file) if plant_file else plant
    try:
        load_preset(plant)
    except ConfigError as exc:
        if exc.source.startswith("config/"):
            raise ConfigError(source, "plant", exc.problem) from None
        raise
    return plant


def override(study: Study, *, controllers=None, tasks=None, plant=None, scenario=None, seed=None,
             physics=None) -> Study:
    """The study narrowed or changed from the command line (``suite --controllers/--tasks``, ``--plant``,
    ``--scenario``, ``--seed`` and ``--physics``: every run on that one scenario / with that one seed / on
    that one engine)."""
    if controllers:
        entries = []
        for c in controllers:
            try:
                entries.append(StudyController(c, None, resolve_controller(c).label))
            except ConfigError as exc:
                raise ConfigError("--controllers", c, exc.problem) from None
        study = replace(study, controllers=entries)
    if tasks:
        study = replace(study, tasks=list(tasks))
    if plant:
        study = replace(study, plant=plant)
    if scenario is not None:
        study = replace(study, scenarios=[scenario])
    if seed is not None:
        study = replace(study, seeds=[seed])
    if physics:
        study = replace(study, physics=[check_physics(physics, "--physics")])
    return study


def check_seeds(value, source) -> list[int]:
    """``seeds``: a count N (seeds 0..N-1) or a list of distinct non-negative integers."""
    if isinstance(value, bool):
        raise ConfigError(source, "seeds", f"expected a count or a list of integers, got {value!r}")
    if isinstance(value, int):
        if value < 1:
            raise ConfigError(source, "seeds", f"need at least one seed, got {value}")
        return list(range(value))
    if not isinstance(value, list) or not value:
        raise ConfigError(source, "seeds", f"expected a count or a non-empty list of integers, got {value!r}")
    for i, s in enumerate(value):
        if isinstance(s, bool) or not isinstance(s, int) or s < 0:
            raise ConfigError(source, f"seeds[{i}]", f"expected a non-negative integer, got {s!r}")
    if len(set(value)) != len(value):
        raise ConfigError(source, "seeds", "a seed appears twice")
    return list(value)


def run_name(study: Study, c: StudyController, task: str, scenario: str, seed: int) -> str:
    """``<label>-<task>[-<plant>][-<scenario>][-s<seed>]``: the scenario unless ideal, the seed unless the
    study has the single seed 0, so the paper suite keeps its names (``aic-robustness``)."""
    parts = [c.label, Path(task).stem]
    if Path(study.plant).stem != "gaz2019":
        parts.append(Path(study.plant).stem)
    if scenario != DEFAULT_SCENARIO:
        parts.append(Path(scenario).stem)  # a scenario given as a path names the run by its file
    if study.seeds != [0]:
        parts.append(f"s{seed}")
    return "-".join(parts)


def study_specs(study: Study, out: Path, **options):
    """One RunSpec per combination, in a fixed order (engine, task, scenario, seed, controller), so a study's
    summary lists its runs the same way whatever executor ran them. The engines are the study's ``physics``
    (``--physics``, an option here, overrides it: :func:`override`), else the preset's."""
    engines = [options.pop("physics")] if options.get("physics") else list(study.physics) or [None]
    options.pop("physics", None)
    specs = []
    for physics in engines:
        for task in study.tasks:
            for scenario in study.scenarios:
                for seed in study.seeds:
                    for c in study.controllers:
                        name = run_name(study, c, task, scenario, seed)
                        if physics == MUJOCO:  # MuJoCo's runs share a folder with PyBullet's (RunSpec.run_name)
                            name += f"-{MUJOCO}"
                        specs.append(RunSpec(c.controller, task, plant=study.plant, out=out, scenario=scenario,
                                             seed=seed, name=name, gains_file=c.gains_file, label=c.label,
                                             physics=physics, **options))
    return specs


# ---------------------------------------------------------------------------------- resume
def _comparable(config: dict) -> dict:
    c = {k: v for k, v in config.items() if k not in _RESUME_IGNORED}
    if isinstance(c.get("controller"), dict):
        c["controller"] = {k: v for k, v in c["controller"].items() if k != "gains_file"}
    return json.loads(json.dumps(c, sort_keys=True, default=str))


def bag_state(spec, config: dict, keep_failed: bool = False) -> str:
    """``new`` (no bag), ``complete`` (closed bag of this configuration whose run completed; with
    ``keep_failed`` also one whose run failed on its own: :func:`failed_by_outcome`) or ``incomplete``.

    A bag made with another configuration is a ConfigError: a study never mixes runs of two configurations.
    """
    if not spec.bag_path.exists():
        return "new"
    recorded, status = read_bag_metadata(spec.bag_path)
    if recorded is not None and _comparable(recorded) != _comparable(config):
        changed = sorted(k for k in set(_comparable(recorded)) | set(_comparable(config))
                         if _comparable(recorded).get(k) != _comparable(config).get(k))
        raise ConfigError(spec.bag_path, ", ".join(changed) or "config",
                          "existing bag was made with another configuration; use a new --out for this study")
    if status is not None and (status.get("status") == "completed" or (keep_failed and failed_by_outcome(status))):
        return "complete"
    return "incomplete"


# ---------------------------------------------------------------------------------- progress
class ProgressLine:
    """One progress line on stderr: rewritten in place on a terminal, else a line every 10 s (logs)."""

    def __init__(self, quiet: bool, stream=None):
        self.quiet = quiet
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self.t0 = time.monotonic()
        self.last = 0.0

    def line(self) -> str:
        raise NotImplementedError

    def update(self, force: bool = False) -> None:
        if self.quiet:
            return
        now = time.monotonic()
        if not force and now - self.last < (0.5 if self.tty else 10.0):
            return
        self.last = now
        self.stream.write(("\r\033[K" + self.line()) if self.tty else self.line() + "\n")
        self.stream.flush()

    def finish(self) -> None:
        self.update(force=True)
        if self.tty and not self.quiet:
            self.stream.write("\n")


class StudyProgress(ProgressLine):
    """One line for the whole study: runs done of total, failures, running, elapsed and estimated time left."""

    def __init__(self, name: str, total: int, skipped: int, quiet: bool, stream=None):
        super().__init__(quiet, stream)
        self.name, self.total, self.skipped = name, total, skipped
        self.done = self.failed = self.running = 0

    def line(self) -> str:
        elapsed = time.monotonic() - self.t0
        todo = self.total - self.skipped
        left = todo - self.done
        eta = "—" if self.done == 0 else clock(elapsed / self.done * left)
        skipped = f" ({self.skipped} complete before)" if self.skipped else ""
        return (f"study {self.name}: {self.done + self.skipped}/{self.total} runs done{skipped}, "
                f"{self.failed} failed, {self.running} running, elapsed {clock(elapsed)}, ETA {eta}")


def clock(seconds: float) -> str:
    """h:mm:ss"""
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


# ---------------------------------------------------------------------------------- running
@dataclass
class StudyOutcome:
    results: list = field(default_factory=list)   # RunResult per run, in study order
    skipped: list[str] = field(default_factory=list)   # runs whose bags were complete before
    wall_time_s: float = 0.0

    @property
    def ok(self) -> bool:
        return all(r.status == "completed" for r in self.results)


def run_study(study: Study, out: Path, *, jobs: int = 1, executor: str = "local", address: str | None = None,
              quiet: bool = False, twins: bool = True, **options) -> StudyOutcome:
    """Run every run of ``study`` not already complete in ``out``; returns the results in study order.

    Every run is validated before the first one starts (ConfigError), incomplete bags of an earlier attempt
    are removed and rerun, summary.json/summary.md are rewritten after every finished run. ``twins``: every
    run with pushes gets its undisturbed twin (:mod:`.twins`), scheduled after the study's own runs and
    counted in the progress.
    """

    with make_executor(executor, jobs=jobs, address=address) as ex:  # its workers start while the runs are checked
        return run_study_on(ex, study, out, quiet=quiet, twins=twins, **options)


def run_study_on(ex, study: Study, out: Path, *, quiet: bool = False, twins: bool = True, keep_failed: bool = False,
                 **options) -> StudyOutcome:
    """:func:`run_study` on an executor the caller holds (the leaderboard's one pool for every stage).
    ``keep_failed``: a run whose bag says it failed on its own (diverged, a reflex, a non-finite command) is
    its outcome and is not run again (:func:`bag_state`)."""
    out = Path(out)
    t0 = time.monotonic()
    specs = study_specs(study, out, quiet=True, **options)
    states = {}
    for spec in specs:  # every configuration is checked before the first run starts
        config = prepare(replace(spec, record=False))
        states[spec.run_name] = bag_state(spec, config, keep_failed)
    if twins:  # derived from valid runs: their files are written only now
        own = len(specs)
        specs = with_twins(specs)
        for spec in specs[own:]:
            states[spec.run_name] = bag_state(spec, prepare(replace(spec, record=False)), keep_failed)
    previous = _previous_results(out)
    out.mkdir(parents=True, exist_ok=True)
    by_name: dict[str, RunResult] = {}
    skipped = [s.run_name for s in specs if states[s.run_name] == "complete"]
    for spec in (s for s in specs if states[s.run_name] == "complete"):
        kept = previous.get(spec.run_name)
        if kept is None or kept.status != (read_bag_metadata(spec.bag_path)[1] or {}).get("status"):
            kept = _result_from_bag(spec)  # not in summary.json, or its line is older than the bag
        by_name[spec.run_name] = kept
    todo = [s for s in specs if states[s.run_name] != "complete"]
    for spec in todo:
        if states[spec.run_name] == "incomplete":  # an earlier attempt died or failed: its bag is replaced
            shutil.rmtree(spec.bag_path) if spec.bag_path.is_dir() else spec.bag_path.unlink()
            shutil.rmtree(out / "logs" / spec.run_name, ignore_errors=True)

    progress = StudyProgress(study.name, len(specs), len(skipped), quiet)

    def ordered():
        return [by_name[s.run_name] for s in specs if s.run_name in by_name]

    def on_start(spec) -> None:
        progress.running += 1
        progress.update(force=progress.tty)

    def on_done(spec, result) -> None:
        by_name[spec.run_name] = result
        progress.running -= 1
        progress.done += 1
        progress.failed += result.status != "completed"
        write_summary(out, ordered(), time.monotonic() - t0)
        progress.update(force=True)

    write_summary(out, ordered(), 0.0)
    progress.update(force=True)
    if todo:
        ex.run(todo, on_start, on_done, tick=progress.update)
    progress.finish()
    wall = time.monotonic() - t0
    results = ordered()
    write_summary(out, results, wall)
    return StudyOutcome(results, skipped, wall)


def _previous_results(out: Path) -> dict:
    try:
        data = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        return {}
    known = set(RunResult.__dataclass_fields__)
    found = {}
    for d in data.get("runs", []) if isinstance(data, dict) else []:
        if isinstance(d, dict) and d.get("status") in ("completed", "failed"):  # the caller knows which it keeps
            try:
                r = RunResult(**{k: v for k, v in d.items() if k in known})
            except TypeError:
                continue
            r.bag = str(out / r.bag) if r.bag and not Path(r.bag).is_absolute() else r.bag
            found[r.run] = r
    return found


def _result_from_bag(spec):
    """A RunResult for a complete bag that summary.json does not list (a summary lost with the interruption)."""

    config, status = read_bag_metadata(spec.bag_path)
    ticks = (status or {}).get("ticks", 0)
    sim = ticks * (config or {}).get("control_period_ns", 1_000_000) * 1e-9
    return RunResult(spec.run_name, spec.controller_label, Path(spec.task).stem, Path(spec.plant).stem,
                     (status or {}).get("status", "completed"), (status or {}).get("reason", ""),
                     str(spec.bag_path), sim, 0.0, (config or {}).get("engine", spec.engine), 0.0,
                     scenario=spec.scenario, seed=spec.seed, twin_of=spec.twin_of or "")

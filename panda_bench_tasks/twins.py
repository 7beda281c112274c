"""Undisturbed twins: a run with pushes measured against the same run without them.

A push's effect is the difference to the run that differs only in the push. The twin of a run is the same
controller, gains, plant, scenario and seed with the pushes off: the task without its ``disturbances`` and
the scenario without its ``pushes`` (every other draw comes from its own seed stream, so the twin has the
same mismatch, noise and start offset, bit for bit, until the first push). It is an ordinary run and an
ordinary bag, named ``<run>-twin``, whose configuration says ``twin_of: <run>``; the analysis measures the
run's push metrics against it (:func:`panda_bench_analysis.analysis.find_baseline`).

The twin's task and scenario are files written next to the bags (``<out>/twins/tasks/<task>.yaml``,
``<out>/twins/scenarios/<scenario>.yaml``, the same stems, so the twin's task and scenario keep their
names), each the original's content without the pushes, so every engine runs them as it runs any file.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import yaml

from panda_bench_sim import scenario as sc

from .run_model import RunSpec
from .task import load_task

__all__ = ["TWIN_SUFFIX", "TWINS_FOLDER", "has_pushes", "twin_spec", "with_twins"]

TWIN_SUFFIX = "-twin"
TWINS_FOLDER = "twins"


def _pushed(spec: RunSpec, task, scenario) -> tuple[bool, bool]:
    """(the task pushes, the scenario pushes) within the run's length (``--duration`` may end it before)."""
    stop_ns = task.duration_ns if spec.duration is None else round(spec.duration * 1e9)
    by_task = any(p.start_ns < stop_ns for p in task.pushes)
    by_scenario = scenario.pushes is not None and any(
        p.start_ns < stop_ns for p in sc.draw(scenario, sc.check_seed(spec.seed)).pushes)
    return by_task, by_scenario


def has_pushes(spec: RunSpec) -> bool:
    """Does the run push the arm before it ends (its task's disturbances or its scenario's randomized pushes)?"""
    return any(_pushed(spec, load_task(spec.task), sc.load_scenario(spec.scenario)))


def _without(source: str | Path, key: str, folder: Path, origin: str) -> Path:
    """``source``'s YAML without ``key``, written to ``folder/<stem>.yaml`` (rewritten only when it changed)."""
    source = Path(source)
    data = yaml.safe_load(source.read_text())
    data.pop(key, None)
    text = (f"# The undisturbed twin's {origin}, written by panda-bench (the next twin run rewrites it):\n"
            f"# {source} without its '{key}'.\n" + yaml.safe_dump(data, sort_keys=False))
    path = folder / f"{source.stem}.yaml"
    if not path.exists() or path.read_text() != text:
        folder.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return path


def twin_spec(spec: RunSpec, folder: Path | None = None) -> RunSpec | None:
    """The undisturbed twin of ``spec`` (None when no push starts before the run ends); writes its task and
    scenario files into ``folder`` (default ``<out>/twins``)."""
    task, scenario = load_task(spec.task), sc.load_scenario(spec.scenario)
    if not any(_pushed(spec, task, scenario)):
        return None
    folder = Path(folder) if folder is not None else spec.out / TWINS_FOLDER
    task_file = _without(task.source, "disturbances", folder / "tasks", "task") if task.pushes else spec.task
    scenario_file = (_without(scenario.source, "pushes", folder / "scenarios", "scenario")
                     if scenario.pushes is not None else spec.scenario)
    return replace(spec, task=str(task_file), scenario=str(scenario_file), name=spec.run_name + TWIN_SUFFIX,
                   label=spec.controller_label, twin_of=spec.run_name, live_port=None)


def with_twins(specs: list[RunSpec]) -> list[RunSpec]:
    """``specs`` followed by the twin of every pushed one (once per run name, in the same order)."""
    twins, seen = [], {s.run_name for s in specs}
    for s in specs:
        t = twin_spec(s)
        if t is not None and t.run_name not in seen:
            seen.add(t.run_name)
            twins.append(t)
    return list(specs) + twins

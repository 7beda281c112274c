"""Undisturbed twins (panda_bench_tasks.twins): the same run with its pushes off, the baseline of every push
metric. The twin differs from its run only in the pushes: the same bag until the first push, bit for bit."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import yaml
from frames import SHORT_TASK

from panda_bench_analysis.analysis import analyze_results, analyze_run, load_parameters
from panda_bench_analysis.bag import load_bag, load_results
from panda_bench_sim import scenario as sc
from panda_bench_tasks.run_model import RunSpec, prepare
from panda_bench_tasks.runner import run_one
from panda_bench_tasks.task import load_task
from panda_bench_tasks.twins import twin_spec, with_twins

REPO = Path(__file__).resolve().parent.parent
# SHORT_TASK's push made tiny: it moves the arm by far less than the controller's own lag behind the move.
TINY_PUSH = SHORT_TASK.replace("force: [0.0, 30.0, 0.0]", "force: [0.0, 0.01, 0.0]")


def test_the_twin_is_the_run_without_its_pushes(tmp_path):
    """Task disturbances and scenario pushes go; the task's reference, the scenario's other draws, the seed, the
    controller and its label stay; names and twin_of say what it is; a run without pushes has no twin."""
    spec = RunSpec("aic", "robustness", scenario="realistic_pushes", seed=3, out=tmp_path, label="aic-x")
    twin = twin_spec(spec)
    assert twin.run_name == "aic-x-robustness-realistic_pushes-s3-twin" and twin.twin_of == spec.run_name
    assert (twin.controller, twin.seed, twin.controller_label, twin.plant) == ("aic", 3, "aic-x", spec.plant)
    task, twin_task = load_task(spec.task), load_task(twin.task)
    assert task.pushes and not twin_task.pushes and twin_task.name == task.name
    np.testing.assert_array_equal(twin_task.trajectory.positions, task.trajectory.positions)
    scenario, twin_scenario = sc.load_scenario(spec.scenario), sc.load_scenario(twin.scenario)
    assert scenario.pushes is not None and twin_scenario.pushes is None and twin_scenario.name == scenario.name
    draws, twin_draws = sc.draw(scenario, 3).as_dict(), sc.draw(twin_scenario, 3).as_dict()
    assert draws.pop("pushes") and twin_draws.pop("pushes") == [] and draws == twin_draws
    assert yaml.safe_load(Path(twin.scenario).read_text())["sensors"] == yaml.safe_load(scenario.text)["sensors"]
    config = prepare(twin)
    assert config["twin_of"] == spec.run_name and "twin_of" not in prepare(spec)
    plain = RunSpec("aic", "pick_and_place", scenario="realistic", out=tmp_path)
    assert twin_spec(plain) is None
    # ended before its first push (robustness: 4 s; realistic_pushes seed 3: its first draw)
    first = min(p.start_ns for p in sc.draw(scenario, 3).pushes) * 1e-9
    assert twin_spec(RunSpec("aic", "robustness", duration=3.9, out=tmp_path)) is None
    assert twin_spec(RunSpec("aic", "pick_and_place", scenario="realistic_pushes", seed=3, duration=first,
                             out=tmp_path)) is None
    assert twin_spec(RunSpec("aic", "pick_and_place", scenario="realistic_pushes", seed=3, duration=first + 0.01,
                             out=tmp_path)) is not None
    assert [s.run_name for s in with_twins([plain, spec, spec])] == [plain.run_name, spec.run_name, spec.run_name,
                                                                      twin.run_name]


def test_push_effects_are_measured_against_the_twin(tmp_path):
    """A lagging controller (AIC, 0.1 rad behind the move) on the noisy plant with a 0.01 N push: against the
    reference the push 'causes' the lag and the noise's torque variation; against its twin, the same seed's
    run without the push, the deviation is ~0 and so is the torque excess. Until the push the two bags are the
    same bit for bit."""
    task = tmp_path / "short.yaml"
    task.write_text(TINY_PUSH)
    spec = RunSpec("aic", str(task), scenario="realistic", seed=5, out=tmp_path, engine="inprocess", quiet=True)
    twin = twin_spec(spec)
    for s in (spec, twin):
        assert run_one(s).status == "completed"
    run, base = load_bag(spec.bag_path), load_bag(twin.bag_path)
    assert base.twin_of == run.name and not base.disturbances and run.disturbances
    before = run.t < run.disturbances[0].t_on
    assert before.sum() == 800
    for field in ("q", "qd", "tau", "command"):
        np.testing.assert_array_equal(getattr(run, field)[before], getattr(base, field)[before], err_msg=field)
    assert not np.array_equal(run.q, base.q)  # the push did something, if little

    suite = analyze_results(load_results(tmp_path), load_parameters())
    assert suite.twins == [base.name] and [ra.name for ra in suite.runs] == [run.name]
    m = suite.runs[0].metrics
    assert m["push_baseline"] == base.name
    (push,) = m["disturbances"]
    against_reference = analyze_run(run, load_parameters()).metrics["disturbances"][0]
    assert against_reference["all"]["peak_deviation_rad"] > 0.01  # the controller's own lag
    assert push["all"]["peak_deviation_rad"] < 1e-4 and push["all"]["recovered"]
    assert push["all"]["tv_rate_Nm_s"] > 1.0  # the noise floor of the torque in the window
    assert abs(push["all"]["tv_rate_excess_Nm_s"]) < 0.01 * push["all"]["tv_rate_Nm_s"]
    assert np.isnan(against_reference["all"]["tv_rate_excess_Nm_s"])  # no twin, no excess


def test_run_of_a_pushed_task_runs_its_twin_unless_told_not_to(tmp_path):
    task = tmp_path / "short.yaml"
    task.write_text(TINY_PUSH)
    cmd = [sys.executable, "-m", "panda_bench_tasks.cli", "run", "--controller", "joint_position_controller",
           "--task", str(task), "--engine", "inprocess", "--quiet", "--duration", "1.0"]
    done = subprocess.run(cmd + ["--out", str(tmp_path / "with")], capture_output=True, text=True, cwd=REPO,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in (tmp_path / "with").iterdir() if p.is_dir() and p.name != "twins") == [
        "joint_position_controller-short", "joint_position_controller-short-twin"]
    assert "joint_position_controller-short-twin: completed" in done.stdout
    done = subprocess.run(cmd + ["--out", str(tmp_path / "without"), "--no-twin"], capture_output=True, text=True,
                          cwd=REPO, timeout=300)
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in (tmp_path / "without").iterdir()) == ["joint_position_controller-short"]


def test_a_twin_gives_the_same_bag_in_every_engine(tmp_path):
    """The twin of a graph run is the twin of the in-process run: the same bytes on every topic both record."""
    from test_launcher import payloads

    task = tmp_path / "short.yaml"
    task.write_text(TINY_PUSH)
    bags = {}
    for e in ("inprocess", "graph"):
        spec = RunSpec("joint_position_controller", str(task), scenario="realistic", seed=2, out=tmp_path / e,
                       engine=e, quiet=True, duration=1.0)
        twin = twin_spec(spec)
        assert run_one(twin).status == "completed"
        bags[e] = twin.bag_path
    for topic in ("/joint_states", "/ground_truth/joint_states", "/effort_command"):
        assert payloads(bags["inprocess"], topic) == payloads(bags["graph"], topic), topic


def test_a_study_schedules_one_twin_per_pushed_run_and_counts_it(tmp_path, capsys):
    """2 seeds × 1 controller of a pushed task: 2 runs and their 2 twins, all in the progress count and the
    summary; the report's push metrics are against the twins, which are no runs of their own."""
    import json

    from panda_bench_tasks.study import load_study, run_study

    task = tmp_path / "short.yaml"
    task.write_text(TINY_PUSH)
    path = tmp_path / "study.yaml"
    path.write_text(f"controllers: [joint_position_controller]\ntasks: [{task}]\nscenarios: [realistic]\nseeds: 2\n")
    outcome = run_study(load_study(path), tmp_path / "out", jobs=1, engine="inprocess")
    assert outcome.ok and [r.run for r in outcome.results] == [
        "joint_position_controller-short-realistic-s0", "joint_position_controller-short-realistic-s1",
        "joint_position_controller-short-realistic-s0-twin", "joint_position_controller-short-realistic-s1-twin"]
    assert [r.twin_of for r in outcome.results[2:]] == [r.run for r in outcome.results[:2]]
    assert "4/4 runs done" in capsys.readouterr().err
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert [r["twin_of"] for r in summary["runs"]] == ["", ""] + [r.run for r in outcome.results[:2]]
    suite = analyze_results(load_results(tmp_path / "out"), load_parameters())
    assert [ra.metrics["push_baseline"] for ra in suite.runs] == [r.run + "-twin" for r in outcome.results[:2]]
    from panda_bench_analysis.report import analyze

    report = (analyze(tmp_path / "out").parent / "report.md").read_text()
    assert "2 twins here" in report and "joint_position_controller-short-realistic-s1-twin |" in report
    assert "TV added over the twin" in report
    again = run_study(load_study(path), tmp_path / "out", jobs=1, engine="inprocess", quiet=True)
    assert sorted(again.skipped) == sorted(r.run for r in outcome.results)  # a rerun finds every bag complete

"""The leaderboard (issue 24): its statistics as functions of arrays, its file checks, and a reduced leaderboard
end to end — two built-ins and a plugin, a negative control, two scenarios, four seeds — killed during its
evaluation and resumed without repeating a trial or a finished run."""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from panda_bench_analysis import leaderboard_stats as ls
from panda_bench_analysis import stats
from panda_bench_analysis.leaderboard_report import rank
from panda_bench_sim.contract.bag_format import failed_by_outcome, read_bag_metadata
from panda_bench_tasks.cli import main

REPO = Path(__file__).resolve().parent.parent


# ---------------------------------------------------------------------------------- statistics
def test_scores_are_the_mean_and_its_t_interval():
    costs = np.array([[1.0, 2.0, 3.0, np.nan], [5.0, 5.0, 5.0, 5.0]])
    a, b = ls.scores(costs)
    assert (a.n, a.mean) == (3, 2.0) and (a.ci_low, a.ci_high) == stats.t_interval([1.0, 2.0, 3.0])
    assert (b.n, b.mean, b.ci_low, b.ci_high) == (4, 5.0, 5.0, 5.0)


def test_rank_intervals_resample_whole_seeds():
    rng = np.random.default_rng(0)
    seeds = np.repeat(np.arange(6), 3)  # 6 seeds × 3 tasks
    apart = np.vstack([rng.normal(m, 0.1, 18) for m in (1.0, 5.0, 9.0)])
    ranks = ls.rank_intervals(apart, seeds)
    assert [(r.rank, r.low, r.high) for r in ranks] == [(1, 1.0, 1.0), (2, 2.0, 2.0), (3, 3.0, 3.0)]
    close = np.vstack([rng.normal(1.0, 1.0, 18), rng.normal(1.05, 1.0, 18)])
    r0, r1 = ls.rank_intervals(close, seeds)
    assert (r0.low, r0.high, r1.low, r1.high) == (1.0, 2.0, 1.0, 2.0)  # either can come first
    # the same runs give the same intervals
    assert ls.rank_intervals(close, seeds) == ls.rank_intervals(close, seeds)
    single = ls.rank_intervals(apart[:, :3], seeds[:3])  # one seed: no interval
    assert all(math.isnan(r.low) for r in single)


def test_pairwise_says_too_few_seeds_until_the_family_can_reach_alpha_then_decides():
    names = ["a", "b", "c"]
    base = np.arange(1.0, 13.0)
    costs = np.vstack([base, base + 1.0, base + 2.0])  # a < b < c on every block
    few = ls.pairwise(costs[:, :4], names)  # Holm over 3 pairs of 4: 3 × 2/16 = 0.375
    assert [p.verdict for p in few] == ["too few seeds"] * 3
    many = ls.pairwise(costs, names)  # 12 blocks: 3 × 2/4096
    assert [(p.a, p.b, p.verdict) for p in many] == [("a", "b", "a better"), ("a", "c", "a better"),
                                                     ("b", "c", "a better")]
    assert np.allclose([p.p_holm for p in many], stats.holm([p.p_value for p in many]))
    mixed = np.vstack([base, base[::-1]])
    assert ls.pairwise(mixed, ["x", "y"])[0].verdict == "undecided"


def test_pareto_front_keeps_the_undominated_and_no_row_with_a_nan():
    points = [[1.0, 1.0, 1.0], [2.0, 2.0, 2.0], [1.0, 2.0, 0.5], [np.nan, 0.0, 0.0], [1.0, 1.0, 1.0]]
    assert ls.pareto_front(points).tolist() == [True, False, True, False, True]  # equal rows dominate neither


def test_term_shares_and_a_dominant_term():
    shares = ls.term_shares({"x": np.array([1.0, 3.0]), "y": np.array([2.0, 2.0])})
    assert shares == {"x": 0.5, "y": 0.5}
    assert ls.term_shares({"x": np.zeros(2)}) == {}
    assert ls.dominant_term({"a": {"x": 0.6, "y": 0.4}, "b": {"x": 0.9, "y": 0.1}}) == "x"
    assert ls.dominant_term({"a": {"x": 0.6, "y": 0.4}, "b": {"x": 0.4, "y": 0.6}}) is None


def _record(entrant, gains, task, scenario, seed, cost):
    return {"run": f"{entrant}-{gains}-{task}-{scenario}-{seed}", "entrant": entrant, "gains": gains, "task": task,
            "scenario": scenario, "seed": seed, "status": "completed", "reason": "", "cost": cost,
            "terms": {"t1": cost / 2, "t2": cost / 2}, "admissible": True, "first_violation": "",
            "metrics": {"rmse_rad": cost, "hp_rms_Nm": 1.0, "peak_deviation_max_rad": None, "pushes": 0}}


def test_rank_keeps_the_shipped_gains_where_the_tuned_do_worse_and_never_ranks_the_negative_control():
    board = {"controllers": [{"label": "good"}, {"label": "worse_tuned"}],
             "negative_controls": [{"label": "negative"}],
             "evaluation": {"tasks": ["t"], "scenarios": ["s1", "s2"]}}
    records = []
    for scen in ("s1", "s2"):
        for seed in range(6):
            records += [_record("good", "shipped", "t", scen, seed, 2.0 + seed),
                        _record("good", "tuned", "t", scen, seed, 1.0 + seed),
                        _record("worse_tuned", "shipped", "t", scen, seed, 3.0 + seed),
                        _record("worse_tuned", "tuned", "t", scen, seed, 4.0 + seed),
                        _record("negative", "negative control", "t", scen, seed, 100.0)]
    result = rank(board, {}, {}, records)
    assert [(g["entrant"], g["ranked_with"]) for g in result["gains"]] == [("good", "tuned"),
                                                                          ("worse_tuned", "shipped")]
    overall = result["sections"]["overall"]
    assert [(r["entrant"], r["gains"], r["rank"]) for r in overall["rows"]] == [("good", "tuned", 1),
                                                                                ("worse_tuned", "shipped", 2)]
    assert overall["rows"][0]["mean"] == pytest.approx(np.mean([1.0 + s for s in range(6)]))
    assert [n["entrant"] for n in overall["negative_controls"]] == ["negative"]
    assert set(result["sections"]) == {"overall", "completed by all", "s1", "s2"}
    assert result["sections"]["completed by all"]["blocks"] == 12  # every run completed
    assert overall["pairs"][0]["verdict"] == "a better"  # 12 blocks, every one lower
    assert result["sections"]["s1"]["pairs"][0]["p_holm"] == pytest.approx(2 / 64)  # 6 blocks, one pair: exact
    assert [p["entrant"] for p in result["pareto"] if p["on_front"]] == []  # push axis undefined: nobody
    assert result["dominant_term"] is None


# ---------------------------------------------------------------------------------- the file
LEADERBOARD = """\
description: reduced leaderboard of the tests
controllers: [computed_torque_controller, joint_impedance_controller, "user_pid_plugin:Plugin"]
negative_controls: [joint_effort_controller.open_loop]
budget: {trials: 3, min_trials_per_dimension: 0.5, sampler: tpe, seed: 0}
training: {tasks: [reach_and_push], scenarios: [ideal], seeds: [0]}
objective:
  cost: {rmse_rad: 1.0, hp_rms_Nm: 1.0, peak_deviation_max_rad: 1.0}
  penalty: {failed: 100.0, limit_violation: 100.0, undefined_metric: 10.0}
evaluation: {tasks: [short_step.yaml], scenarios: [ideal, realistic_pushes], seeds: [10, 11, 12, 13]}
"""

SHORT_STEP = """\
description: a short step task held out of the tuning (test)
profile: step
poses:
  initial: [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966, 0.7853981633974483]
  place: [0.0, 0.2, 0.0, -1.0, 0.0, 1.2, 0.0]
sequence: [initial, place, initial]
move_time: 2.0
dwell: 1.0
"""

PLUGIN = """\
from panda_bench_controllers.pid_controllers import JointPositionController


class Plugin(JointPositionController):
    name = "plugin_pid"
    TUNING = {"p": {"low": 0.5, "high": 2.0, "log": True, "scale": True, "joints": "all"}}
"""


@pytest.fixture()
def board(tmp_path, monkeypatch):
    (tmp_path / "leaderboard.yaml").write_text(LEADERBOARD)
    (tmp_path / "short_step.yaml").write_text(SHORT_STEP)
    (tmp_path / "user_pid_plugin.py").write_text(PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path))
    return tmp_path


@pytest.mark.parametrize("change,expected", [
    (("trials: 3,", "trials: 3, extra: 1,"),
     "budget.extra: unknown key; allowed: min_trials_per_dimension, sampler, seed, trials"),
    (("min_trials_per_dimension: 0.5", "min_trials_per_dimension: 1"),
     "budget.trials: 3 trials give joint_impedance_controller's 4 search dimensions 0.75 trials each; the rule asks "
     "for 1 per dimension: need at least 4"),
    (("seeds: [10, 11", "seeds: [0, 11"), "evaluation.seeds: seed 0 is also a training seed"),
    (("tasks: [short_step.yaml]", "tasks: [reach_and_push]"), "evaluation.tasks: every evaluation task is also a "
                                                              "training task"),
    (("computed_torque_controller,", "computed_torque,"), "controllers[0]: unknown controller 'computed_torque'"),
    (("rmse_rad: 1.0,", "rmse: 1.0,"), "objective.cost.rmse: unknown metric"),
    (("scenarios: [ideal, realistic_pushes]", "scenarios: [ideal, windy]"), "evaluation.scenarios[1]: unknown "
                                                                            "scenario 'windy'"),
])
def test_a_bad_leaderboard_file_is_refused_with_one_line(board, tmp_path, capsys, change, expected):
    path = board / "leaderboard.yaml"
    text = path.read_text()
    assert change[0] in text
    path.write_text(text.replace(change[0], change[1], 1))
    assert main(["leaderboard", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert err.startswith(f"panda-bench: {path}: ") and expected in err, err
    assert not (tmp_path / "out").exists()  # refused before anything was made


def test_the_shipped_leaderboard_loads_and_states_a_decidable_design():
    from panda_bench_tasks.leaderboard import load_leaderboard

    lb = load_leaderboard("fair")
    assert [e.label for e in lb.controllers] == ["joint_position_controller", "joint_velocity_controller",
                                                 "joint_effort_controller", "computed_torque_controller",
                                                 "joint_impedance_controller", "aic", "mrac"]
    assert [e.label for e in lb.negative_controls] == ["joint_effort_controller.open_loop"]
    assert lb.trials >= lb.min_trials_per_dimension * max(e.dimensions for e in lb.controllers)
    assert "pick_and_place" in [Path(t).stem for t in lb.training.tasks]  # the long task is trained on
    assert set(lb.held_out_tasks) == {"pick_and_place_step", "robustness"}
    pairs = len(lb.controllers) * (len(lb.controllers) - 1) // 2
    per_scenario = len(lb.evaluation.tasks) * len(lb.evaluation.seeds)  # a scenario's blocks: task × seed
    assert per_scenario >= stats.pairs_needed(pairs)


# ---------------------------------------------------------------------------------- end to end
def _evaluation_bags(out: Path) -> dict[str, int]:
    """Finished evaluation bags on disk (closed, the run completed or failed on its own: diverged) → their
    MCAP file's mtime (ns)."""
    found = {}
    for bag in sorted((out / "evaluation").glob("*/metadata.yaml")):
        _, status = read_bag_metadata(bag.parent)
        if status and (status.get("status") == "completed" or failed_by_outcome(status)):
            found[bag.parent.name] = next(bag.parent.glob("*.mcap")).stat().st_mtime_ns
    return found


def _trials(out: Path) -> dict[str, list]:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    url = f"sqlite:///{out / 'tuning' / 'tune.db'}"
    return {s.study_name: [(t.number, t.state.name, t.value) for t in
                           optuna.load_study(study_name=s.study_name, storage=url).get_trials()]
            for s in optuna.get_all_study_summaries(url)}


def test_reduced_leaderboard_killed_in_its_evaluation_resumes_without_repeating_a_run(board, tmp_path):
    out = tmp_path / "out"
    args = [sys.executable, "-m", "panda_bench_tasks.cli", "leaderboard", str(board / "leaderboard.yaml"),
            "--out", str(out), "--jobs", "2"]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), str(board)]))
    driver = subprocess.Popen(args, cwd=board, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 600
    lines = []
    for line in driver.stderr:  # one progress line for the whole pipeline, stage by stage
        lines.append(line)
        if ": evaluate (" in line:
            break
        assert time.monotonic() < deadline
    else:
        pytest.fail("the leaderboard ended before its evaluation: " + "".join(lines[-5:]))
    assert all(line.startswith("leaderboard leaderboard: ") for line in lines), lines
    assert any(": calibrate (" in line for line in lines) and any(": tune " in line for line in lines)
    while len(_evaluation_bags(out)) < 6:
        assert driver.poll() is None and time.monotonic() < deadline, "the evaluation ended before the kill"
        time.sleep(0.05)
    driver.send_signal(signal.SIGKILL)
    driver.wait(timeout=60)
    driver.stderr.close()
    time.sleep(3.0)  # the workers see their driver gone and close the runs they were on
    trials_before, bags_before = _trials(out), _evaluation_bags(out)
    assert set(trials_before) == {"leaderboard-computed_torque_controller", "leaderboard-joint_impedance_controller",
                                  "leaderboard-plugin_pid"}
    assert all([s for _, s, _ in t] == ["COMPLETE"] * 3 for t in trials_before.values()), trials_before

    again = subprocess.run(args, cwd=board, env=env, capture_output=True, text=True, timeout=900)
    assert again.returncode == 0, again.stderr[-3000:]
    assert again.stdout.strip() == f"leaderboard: {out / 'leaderboard.md'}"
    assert _trials(out) == trials_before  # no trial again
    bags_after = _evaluation_bags(out)
    assert {k: bags_after[k] for k in bags_before} == bags_before  # no finished run again
    state = json.loads((out / "leaderboard.json").read_text())
    total = json.loads((out / "evaluation" / "summary.json").read_text())["runs"]
    assert len(bags_after) == len(total)  # every run (and twin) finished
    assert state["invocations"][-1]["runs"] == len(total) - len(bags_before)  # only what was missing ran
    assert state["invocations"][-1]["stage"] == "rank"

    records = json.loads((out / "evaluation_runs.json").read_text())
    result = state["result"]
    labels = {"computed_torque_controller", "joint_impedance_controller", "plugin_pid"}
    assert len(records) == (2 * 3 + 1) * 1 * 2 * 4  # (shipped + tuned) × 3 + the negative control, × task, 2, 4
    overall = result["sections"]["overall"]
    assert {r["entrant"] for r in overall["rows"]} == labels and overall["blocks"] == 8
    assert sorted(r["rank"] for r in overall["rows"]) == [1, 2, 3]
    assert [n["entrant"] for n in overall["negative_controls"]] == ["joint_effort_controller.open_loop"]
    assert set(result["sections"]) == {"overall", "completed by all", "ideal", "realistic_pushes"}
    completed_by_all = {(r["task"], r["scenario"], r["seed"]) for r in records if r["gains"] != "negative control"}
    for g in result["gains"]:
        completed_by_all &= {(r["task"], r["scenario"], r["seed"]) for r in records if r["entrant"] == g["entrant"]
                             and r["gains"] == g["ranked_with"] and r["status"] == "completed"}
    assert result["sections"]["completed by all"]["blocks"] == len(completed_by_all)
    for g in result["gains"]:  # the rule, from the scored runs
        mean = {k: np.mean([r["cost"] for r in records if r["entrant"] == g["entrant"] and r["gains"] == k])
                for k in ("shipped", "tuned")}
        assert g["ranked_with"] == ("tuned" if mean["tuned"] < mean["shipped"] else "shipped")
        row = next(r for r in overall["rows"] if r["entrant"] == g["entrant"])
        assert row["gains"] == g["ranked_with"] and row["mean"] == pytest.approx(mean[g["ranked_with"]], rel=1e-12)
    pushed = [r for r in records if r["scenario"] == "realistic_pushes" and r["metrics"]["pushes"]]
    assert pushed and all(r["against_twin"] for r in pushed)  # push effects against the same-seed twins
    assert not any(r["against_twin"] for r in records if r["scenario"] == "ideal")
    report = (out / "leaderboard.md").read_text()
    for heading in ("## Ranking (all held-out runs)", "## Where every controller completed", "## Per scenario",
                    "### realistic_pushes", "## Per task",
                    "## Shipped or tuned gains", "## The budget", "## The objective and its balance",
                    "## Pareto front"):
        assert heading in report
    assert "short_step (*held out*)" in report and "negative control (not ranked)" in report
    assert "over 2 invocation(s)" in report
    for fig in ("ranks.svg", "pareto.svg", "shares.svg"):
        assert (out / "leaderboard_figures" / fig).stat().st_size > 1000
    tuned_file = out / "tuning" / "plugin_pid" / "user_pid_plugin:Plugin.tuned.yaml"
    assert tuned_file.is_file()  # the plugin entered by name and was tuned from its TUNING space

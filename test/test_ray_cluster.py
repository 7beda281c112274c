"""A real multi-node Ray cluster (issue 26, item 1): a head and two worker nodes on this machine, a study spread
over them by ``--executor ray --address``, one worker node removed while it holds a run: that run is retried on
the nodes left, none is lost or written twice, and the bags equal a ``--executor local`` run of the study."""
from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import pytest
from test_study import comparable_summary, payload_hashes, write_study

from panda_bench_tasks.study import load_study, run_study

STUDY = "controllers: [aic, joint_position_controller]\ntasks: [robustness]\nseeds: 4\n"
DURATION = 3.0  # s of sim per run: long enough that the node is caught with a run in flight


def _ppid(pid: int) -> int | None:
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, ValueError, IndexError):
        return None


JUST_STARTED_S = 0.3  # the leaderboard's victim started at most this long ago (its runs last about a second)


def _run_in_flight_on(node, done: set[str], started_within_s: float | None = None) -> str | None:
    """A run now running in a worker process of ``node`` (a Ray worker is a child of its node's raylet): the
    actor writes the run's worker.pid into its temporary run folder (executors.run_shipped) when it starts.
    With ``started_within_s``, only one that started that recently: a run about to return could deliver its
    result before its node is removed."""
    raylets = {p.process.pid for p in node.all_processes.get("raylet", [])}
    for pid_file in Path(tempfile.gettempdir()).glob("panda-bench-run-*/logs/*/worker.pid"):
        try:
            pid = int(pid_file.read_text().strip() or 0)
            if started_within_s is not None and time.time() - pid_file.stat().st_mtime > started_within_s:
                continue
        except (OSError, ValueError):
            continue
        run = pid_file.parent.name
        if pid and run not in done and _ppid(pid) in raylets:
            return run
    return None


def _summary_runs(out: Path) -> list[dict]:
    try:
        return json.loads((out / "summary.json").read_text())["runs"]
    except (OSError, ValueError, KeyError):
        return []


def test_a_node_lost_mid_study_has_its_run_retried_elsewhere_and_the_bags_equal_local(tmp_path, capsys):
    ray = pytest.importorskip("ray", reason="did not run because Ray (the test extra) is not installed")
    import threading

    from ray.cluster_utils import Cluster

    study = load_study(write_study(tmp_path, STUDY))
    local = run_study(study, tmp_path / "local", jobs=2, executor="local", quiet=True, duration=DURATION,
                      engine="inprocess", twins=False)
    assert local.ok and len(local.results) == 8

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    try:
        doomed = cluster.add_node(num_cpus=1)
        cluster.add_node(num_cpus=2)
        cluster.wait_for_nodes()
        out = tmp_path / "ray"
        outcome: dict = {}

        def study_thread():
            try:
                outcome["result"] = run_study(study, out, executor="ray", address=cluster.address, quiet=True,
                                              duration=DURATION, engine="inprocess", twins=False)
            except BaseException as exc:  # reported by the assertion below
                outcome["error"] = exc

        driver = threading.Thread(target=study_thread, daemon=True)
        driver.start()
        victim = None
        deadline = time.monotonic() + 240
        while victim is None:  # once a run is done, remove the node with a run in flight
            assert driver.is_alive() and time.monotonic() < deadline, outcome
            done = {r["run"] for r in _summary_runs(out)}
            if done:
                victim = _run_in_flight_on(doomed, done)
            time.sleep(0.02)
        cluster.remove_node(doomed)
        driver.join(timeout=300)
        assert not driver.is_alive() and "error" not in outcome, outcome
    finally:
        if ray.is_initialized():
            ray.shutdown()
        cluster.shutdown()

    result = outcome["result"]
    err = capsys.readouterr().err
    assert f"run {victim}: lost with its Ray actor" in err and "retried on another (1 of 2)" in err, err
    assert result.ok and [r.status for r in result.results] == ["completed"] * 8
    runs = _summary_runs(out)
    assert sorted(r["run"] for r in runs) == sorted(r.run for r in local.results)  # none lost, none twice
    assert len(list(out.glob("*/*.mcap"))) == 8 and all(len(list(out.glob(f"{r['run']}/*"))) == 2 for r in runs)
    assert payload_hashes(out) == payload_hashes(tmp_path / "local")
    assert comparable_summary(out) == comparable_summary(tmp_path / "local")


LEADERBOARD = """\
description: the leaderboard on a Ray cluster (test)
controllers: [computed_torque_controller, joint_impedance_controller]
budget: {trials: 2, min_trials_per_dimension: 0, sampler: tpe, seed: 0}
training: {tasks: [reach_and_push], scenarios: [ideal], seeds: [0]}
objective:
  cost: {rmse_rad: 1.0, hp_rms_Nm: 1.0, peak_deviation_max_rad: 1.0}
evaluation: {tasks: [robustness], scenarios: [realistic_pushes], seeds: [10]}
"""


def _scored(out: Path) -> dict[str, tuple]:
    return {r["run"]: (r["status"], r["cost"], r["against_twin"])
            for r in json.loads((out / "evaluation_runs.json").read_text())}


def test_the_leaderboard_on_a_cluster_losing_a_node_scores_every_run_as_a_local_one(tmp_path, capsys):
    """Tuning, evaluation and twins through ``--executor ray --address``; a worker node removed while it holds
    an evaluation run: the run is retried, none is lost or twice, and every bag and score equals local's."""
    ray = pytest.importorskip("ray", reason="did not run because Ray (the test extra) is not installed")
    import threading

    from ray.cluster_utils import Cluster

    from panda_bench_tasks.leaderboard import run_leaderboard

    board = tmp_path / "board.yaml"
    board.write_text(LEADERBOARD)
    run_leaderboard(board, tmp_path / "local", jobs=2, quiet=True)
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    try:
        doomed = cluster.add_node(num_cpus=1)
        cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        out = tmp_path / "ray"
        outcome: dict = {}

        def driver_thread():
            try:
                outcome["made"] = run_leaderboard(board, out, executor="ray", address=cluster.address, quiet=True)
            except BaseException as exc:  # reported by the assertion below
                outcome["error"] = exc

        driver = threading.Thread(target=driver_thread, daemon=True)
        driver.start()
        victim = None
        deadline = time.monotonic() + 400
        while victim is None:  # once an evaluation run is done, remove the node with one in flight
            assert driver.is_alive() and time.monotonic() < deadline, outcome
            done = {r["run"] for r in _summary_runs(out / "evaluation")}
            if done:
                victim = _run_in_flight_on(doomed, done, JUST_STARTED_S)
            time.sleep(0.02)
        cluster.remove_node(doomed)
        driver.join(timeout=400)
        assert not driver.is_alive() and "error" not in outcome, outcome
    finally:
        if ray.is_initialized():
            ray.shutdown()
        cluster.shutdown()

    err = capsys.readouterr().err
    assert f"run {victim}: lost with its Ray actor" in err, err
    runs = _summary_runs(out / "evaluation")
    local_runs = _summary_runs(tmp_path / "local" / "evaluation")
    assert sorted(r["run"] for r in runs) == sorted(r["run"] for r in local_runs)  # none lost, none twice
    # the tuned runs' events name their gain file, which each leaderboard writes into its own folder
    assert payload_hashes(out / "evaluation", out) == payload_hashes(tmp_path / "local" / "evaluation",
                                                                    tmp_path / "local")
    assert _scored(out) == _scored(tmp_path / "local") and len(_scored(out)) == 2 * 2  # (shipped, tuned) × 2
    assert (out / "leaderboard.md").read_text().count("| **") == 2  # both ranked

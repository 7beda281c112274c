"""Studies (issue 13): the file format, resume, local worker processes, a real local Ray instance."""
from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from panda_bench_sim.contract.config import ConfigError
from panda_bench_tasks.study import load_study, run_study, study_specs

REPO = Path(__file__).resolve().parent.parent
# Timing fields differ between any two executions; everything else in summary.json must not.
WALL_CLOCK_FIELDS = {"wall_time_s", "run_wall_s", "run_cpu_s", "real_time_factor", "real_time_factor_with_startup"}


def write_study(tmp_path: Path, text: str, name: str = "study.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def cli(*args, timeout=300) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "panda_bench_tasks.cli", *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=timeout)


def payload_hashes(out: Path, relocated: Path | None = None) -> dict[str, str]:
    """run → SHA-256 over every message's topic, log time and payload, in file order. ``relocated``: a folder
    whose path the events may name (a gain file written inside the output folder), hashed as "<OUT>" so two
    output folders compare."""
    from panda_bench_sim.contract.cdr import string_from_cdr

    hashes = {}
    for mcap in sorted(out.glob("*/*.mcap")):
        h = hashlib.sha256()
        with mcap.open("rb") as f:
            for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
                h.update(channel.topic.encode())
                h.update(message.log_time.to_bytes(8, "little"))
                if relocated is not None and channel.topic == "/events":
                    h.update(string_from_cdr(message.data).replace(str(relocated), "<OUT>").encode())
                else:
                    h.update(message.data)
        hashes[mcap.parent.name] = h.hexdigest()
    return hashes


def comparable_summary(out: Path) -> list[dict]:
    runs = json.loads((out / "summary.json").read_text())["runs"]
    return [{k: v for k, v in r.items() if k not in WALL_CLOCK_FIELDS} for r in runs]


# ---------------------------------------------------------------------------------- the file format
GOOD = "controllers: [aic, joint_position_controller]\ntasks: [robustness]\nseeds: 3\n"


@pytest.mark.parametrize("text, key, problem", [
    (GOOD + "repeats: 2\n", "repeats", "unknown key"),
    ("controllers: [aic, pid9000]\ntasks: [robustness]\n", "controllers[1].controller", "unknown controller 'pid9000'"),
    (GOOD + "scenarios: [ideal, on_the_moon]\n", "scenarios[1]", "unknown scenario 'on_the_moon'; known: delay"),
    (GOOD + "scenarios: [moon.yaml]\n", "moon.yaml", "file not found"),
    ("controllers: [aic]\ntasks: [robustness]\nseeds: 0\n", "seeds", "at least one seed"),
    ("controllers: [aic]\ntasks: [robustness]\nseeds: []\n", "seeds", "non-empty list"),
    ("controllers: [aic]\ntasks: [robustness]\nseeds: [1, 1]\n", "seeds", "appears twice"),
    ("controllers: [aic]\ntasks: [robustness]\nseeds: [0, -3]\n", "seeds[1]", "non-negative"),
    ("controllers: [aic]\ntasks: [no_such_task]\n", "tasks[0]", "unknown task name"),
    ("controllers: []\ntasks: [robustness]\n", "controllers", "non-empty list"),
    ("controllers: [{controller: aic, gain: x.yaml}]\ntasks: [robustness]\n", "controllers[0].gain", "unknown key"),
    ("controllers: [aic, aic]\ntasks: [robustness]\n", "controllers", "appears twice"),
    (GOOD + "physics: ode\n", "physics", "expected one of pybullet, mujoco, got 'ode'"),
    (GOOD + "physics: [pybullet, ode]\n", "physics[1]", "expected one of pybullet, mujoco, got 'ode'"),
    (GOOD + "physics: []\n", "physics", "non-empty list of physics engines"),
    (GOOD + "physics: [mujoco, mujoco]\n", "physics", "an engine appears twice"),
    (GOOD + "physics: 3\n", "physics", "non-empty list of physics engines"),
])
def test_bad_study_files_name_file_and_key(tmp_path, text, key, problem):
    path = write_study(tmp_path, text)
    with pytest.raises(ConfigError) as err:
        load_study(path)
    message = str(err.value)
    assert message.startswith(f"{path}: {key}: ") and problem in message and "\n" not in message


def test_bad_study_stops_before_any_run_with_one_line(tmp_path):
    path = write_study(tmp_path, "controllers: [aic]\ntasks: [robustness]\nseeds: 0\n")
    result = cli("study", str(path), "--out", str(tmp_path / "out"), "--engine", "inprocess")
    assert result.returncode == 2
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and str(path) in lines[0] and "seeds" in lines[0], result.stderr
    assert not (tmp_path / "out").exists()


def test_study_runs_are_every_combination_with_unique_names(tmp_path):
    gains = tmp_path / "soft.yaml"
    gains.write_text((REPO / "config/controllers/aic.yaml").read_text())
    path = write_study(tmp_path, "controllers: [aic, {controller: aic, gains: soft.yaml}]\n"
                                 "tasks: [pick_and_place, robustness]\nseeds: [4, 9]\n")
    study = load_study(path)
    assert [c.label for c in study.controllers] == ["aic", "soft"]
    specs = study_specs(study, tmp_path / "out")
    assert len(specs) == study.size == 8
    assert len({s.run_name for s in specs}) == 8
    assert {s.seed for s in specs} == {4, 9} and {s.gains_file for s in specs} == {None, str(gains.resolve())}
    assert "soft-robustness-s9" in {s.run_name for s in specs}


def test_physics_is_a_dimension_named_only_off_the_default(tmp_path):
    from panda_bench_tasks.study import override
    from panda_bench_tasks.twins import with_twins

    both = load_study(write_study(tmp_path, GOOD + "physics: [pybullet, mujoco]\n"))
    assert both.physics == ["pybullet", "mujoco"] and both.size == 12
    specs = study_specs(both, tmp_path / "out")
    assert len({s.run_name for s in specs}) == 12
    assert [s.physics for s in specs] == ["pybullet"] * 6 + ["mujoco"] * 6
    names = {s.run_name for s in specs}
    assert {"aic-robustness-s2", "aic-robustness-s2-mujoco"} <= names  # the suffix only off the default engine
    # a run's own name (RunSpec.run_name without a study) names MuJoCo the same way
    assert own_run_name("aic", "robustness", 2, "mujoco") in names
    twins = with_twins(specs)[len(specs):]  # every twin stays on its run's engine
    assert twins and all(t.physics == next(s for s in specs if s.run_name == t.twin_of).physics for t in twins)
    assert "aic-robustness-s2-mujoco-twin" in {t.run_name for t in twins}
    one = load_study(write_study(tmp_path, GOOD + "physics: mujoco\n", "one.yaml"))
    assert one.physics == ["mujoco"] and {s.physics for s in study_specs(one, tmp_path)} == {"mujoco"}
    # --physics overrides the file's dimension (override, and the option study_specs gets from run_study)
    assert {s.physics for s in study_specs(override(both, physics="pybullet"), tmp_path)} == {"pybullet"}
    assert len(study_specs(both, tmp_path, physics="mujoco")) == 6
    with pytest.raises(ConfigError, match="^--physics: physics: expected one of"):
        override(both, physics="ode")
    # without the key: one engine, the preset's (RunSpec.physics None), the names as before
    plain = load_study(write_study(tmp_path, GOOD, "plain.yaml"))
    assert plain.physics == [] and {s.physics for s in study_specs(plain, tmp_path)} == {None}


def own_run_name(controller: str, task: str, seed: int, physics: str) -> str:
    from panda_bench_tasks.run_model import RunSpec

    return RunSpec(controller, task, seed=seed, physics=physics).run_name


def test_the_paper_study_keeps_the_suites_run_names():
    study = load_study("paper")
    names = {s.run_name for s in study_specs(study, Path("results"))}
    assert {"aic-robustness", "joint_position_controller-pick_and_place"} <= names
    assert study.scenarios == ["ideal"] and study.seeds == [0]


def test_shipped_studies_load(tmp_path, monkeypatch):
    import shutil

    from panda_bench_controllers.gains import default_gains_file
    from panda_bench_controllers.registry import CONTROLLERS

    # tuned.yaml reads the files `panda-bench tune --out results/tuned` writes, relative to the current folder:
    # without them it stops with one line naming the first missing file.
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError, match=r"tuned\.yaml: results/tuned/joint_position_controller\.tuned\.yaml: "
                                          "file not found"):
        load_study(REPO / "config/studies/tuned.yaml")
    (tmp_path / "results/tuned").mkdir(parents=True)
    for name in CONTROLLERS:
        shutil.copy(default_gains_file(name), tmp_path / f"results/tuned/{name}.tuned.yaml")
    for path in sorted((REPO / "config/studies").glob("*.yaml")):
        assert load_study(path).size >= 1
    tuned = load_study(REPO / "config/studies/tuned.yaml")
    assert ({c.controller for c in tuned.controllers} == set(CONTROLLERS)
            and len(tuned.controllers) == 2 * len(CONTROLLERS))


# ---------------------------------------------------------------------------------- executors
def small_study(tmp_path: Path) -> Path:
    """2 controllers × 2 scenarios × 3 seeds (realistic: each seed draws its own noise and mismatch)."""
    return write_study(tmp_path, "controllers: [aic, joint_position_controller]\ntasks: [robustness]\n"
                                 "scenarios: [ideal, realistic]\nseeds: 3\n")


@pytest.fixture(scope="module")
def local_study(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("local")
    study = load_study(small_study(tmp))
    outcome = run_study(study, tmp / "out", jobs=2, executor="local", quiet=True, duration=0.3, engine="inprocess")
    return study, tmp / "out", outcome


def test_local_executor_runs_every_run_in_warm_worker_processes(local_study):
    study, out, outcome = local_study
    assert outcome.ok and len(outcome.results) == study.size
    pids = [(out / "logs" / r.run / "worker.pid").read_text().strip() for r in outcome.results]
    # --jobs 2: two warm workers ran the twelve runs between them, none in the driver
    assert len(set(pids)) == 2 and str(os.getpid()) not in pids
    hashes = payload_hashes(out)
    assert len(hashes) == study.size
    assert len({hashes[f"aic-robustness-realistic-s{k}"] for k in range(3)}) == 3  # each seed its own draws
    summary = json.loads((out / "summary.json").read_text())
    assert [r["run"] for r in summary["runs"]] == [s.run_name for s in study_specs(study, out)]
    assert {(r["scenario"], r["seed"]) for r in summary["runs"]} == {(s, k) for s in study.scenarios for k in range(3)}


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:  # gone meanwhile
        return []


def test_a_pools_workers_are_forks_of_one_server_that_loaded_once(tmp_path):
    """A local pool boots one interpreter (its fork server: the imports, numba's target, the typestore) and forks
    every worker from it, so a second worker, or one replacing a dead one, costs a fork and not a boot."""
    from panda_bench_tasks.executors import LocalExecutor

    study = load_study(write_study(tmp_path, "controllers: [aic, mrac]\ntasks: [robustness]\nseeds: 2\n"))
    specs = study_specs(study, tmp_path / "out", quiet=True, engine="inprocess", duration=1.0)
    trees, results = [], []

    def sample(*_):
        trees.append({child: set(_children(child)) for child in _children(os.getpid())})

    with LocalExecutor(2) as ex:
        ex.run(specs, sample, lambda spec, result: (results.append(result), sample()), sample)
    assert [r.status for r in results] == ["completed"] * 4
    workers = {int((tmp_path / "out" / "logs" / s.run_name / "worker.pid").read_text()) for s in specs}
    assert len(workers) == 2
    assert not any(workers & set(tree) for tree in trees)  # no worker is the driver's own child
    assert any(workers <= grandchildren for tree in trees for grandchildren in tree.values())  # one parent


def test_a_script_without_a_main_guard_runs_a_study_and_its_workers_do_not_rerun_it(tmp_path):
    """The workers are fresh interpreters that import the executor only: a user's script calling run_study at
    its top level (no ``if __name__ == "__main__"``) neither fails (multiprocessing's spawn re-imported it in
    every worker and refused) nor runs again in each worker (it would start a study of its own)."""
    study = write_study(tmp_path, "controllers: [aic, mrac]\ntasks: [robustness]\nscenarios: [ideal]\nseeds: 1\n")
    marker = tmp_path / "script_ran"
    script = tmp_path / "my_study.py"
    script.write_text(
        "from pathlib import Path\n"
        "from panda_bench_tasks.study import load_study, run_study\n"
        f"with open({str(marker)!r}, 'a') as f:\n    f.write('ran\\n')\n"
        f"outcome = run_study(load_study({str(study)!r}), Path({str(tmp_path / 'out')!r}), jobs=2, quiet=True,\n"
        "                    engine='inprocess', duration=0.05)\n"
        "print('ok' if outcome.ok else 'failed')\n")
    done = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=dict(os.environ, PYTHONPATH=str(REPO)),
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stdout + done.stderr
    assert marker.read_text() == "ran\n"
    logs = tmp_path / "out" / "logs"
    pids = {(logs / run / "worker.pid").read_text() for run in ("aic-robustness", "mrac-robustness")}
    assert len(pids) == 2  # --jobs 2: both runs on workers of their own


def test_a_warm_workers_later_run_has_the_bag_of_a_fresh_process(local_study, tmp_path):
    """A warm worker builds every run afresh: the last run of a worker that ran several before it gives the
    bag that run gives alone in a new process (`panda-bench run`), bit for bit."""
    study, out, outcome = local_study
    by_worker: dict[str, list[str]] = {}
    for r in outcome.results:  # study order, which is the order the runs were handed out
        by_worker.setdefault((out / "logs" / r.run / "worker.pid").read_text().strip(), []).append(r.run)
    runs = max(by_worker.values(), key=len)
    assert len(runs) >= 3
    last = next(s for s in study_specs(study, out) if s.run_name == runs[-1])
    fresh = cli("run", "--controller", last.controller, "--task", last.task, "--scenario", last.scenario,
                "--seed", str(last.seed), "--duration", "0.3", "--engine", "inprocess", "--out", str(tmp_path),
                "--name", last.run_name, "--no-twin", "--quiet")
    assert fresh.returncode == 0, fresh.stderr
    assert payload_hashes(tmp_path)[last.run_name] == payload_hashes(out)[last.run_name]


def _connected_pybullet_clients() -> int:
    import pybullet

    return sum(pybullet.getConnectionInfo(i)["isConnected"] for i in range(32))


@pytest.mark.parametrize("controller", ["computed_torque_controller", "joint_impedance_controller"])
def test_a_warm_worker_closes_what_each_run_opened(tmp_path, controller):
    """One run after another in one process (a warm worker) leaves no PyBullet client behind: the plant's go
    back to the idle pool, and so does the controller's nominal model (left open, it cost ~30 MB a run)."""
    from panda_bench_tasks.executors import run_guarded
    from panda_bench_tasks.run_model import RunSpec

    def run(k: int) -> None:
        spec = RunSpec(controller, "reach_and_push", out=tmp_path, scenario="realistic", seed=k, duration=0.05,
                       engine="inprocess", quiet=True, record=False, name=f"r{k}")
        assert run_guarded(spec).status == "completed"

    for k in range(3):
        run(k)
    steady = _connected_pybullet_clients()
    for k in range(3, 7):
        run(k)
    assert _connected_pybullet_clients() == steady


def test_study_report_has_intervals_over_the_seeds(local_study):
    from panda_bench_analysis.report import analyze

    study, out, _ = local_study
    analyze(out)
    data = json.loads((out / "report" / "statistics.json").read_text())
    assert data["repeated"] and data["bootstrap"]["resamples"] == 10000
    n = {(d["controller"], d["scenario"], d["metric"]): d["n"] for d in data["descriptions"]}
    assert n[("aic", "ideal", "rmse_rad")] == 3
    assert {(c["a"], c["b"]) for c in data["comparisons"]} == {("joint_position_controller", "aic")}
    report = (out / "report" / "report.md").read_text()
    assert "4.2 Pairwise comparisons on the same seeds" in report and "judged on its 95% interval" in report
    assert len(list((out / "report" / "figures").glob("intervals_*.png"))) == 2  # one per task × scenario
    spread = {(d["controller"], d["scenario"]): d for d in data["descriptions"] if d["metric"] == "tv_rate_Nm_s"}
    assert spread[("aic", "realistic")]["ci_low"] < spread[("aic", "realistic")]["ci_high"]
    # The admissible rate per controller and group: every run one trial, its Wilson interval, in process no
    # answer latency; the same counts as the runs' own verdicts.
    metrics = json.loads((out / "report" / "metrics.json").read_text())["runs"]
    verdicts = {}
    for m in metrics:
        verdicts.setdefault((m["controller"], m["scenario"]), []).append(m["summary"]["admissible"])
    rows = {(r["controller"], r["scenario"]): r for r in data["admissibility"]}
    assert set(rows) == set(verdicts) and len(rows) == 4
    for key, row in rows.items():
        assert (row["runs"], row["n"], row["k"]) == (3, 3, sum(v is True for v in verdicts[key])), key
        assert row["ci_low"] <= row["rate"] <= row["ci_high"] and row["latency_runs"] == 0
    assert "4.3 Admissible on a real Panda" in report and "not measured (in process)" in report


def test_ray_executor_gives_the_same_bags_and_summary(local_study, tmp_path):
    import ray  # part of the test extra (pip install '.[test]')

    study, local_out, _ = local_study
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)  # not another test's
    try:
        outcome = run_study(study, tmp_path / "ray", executor="ray", quiet=True, duration=0.3, engine="inprocess")
    finally:
        ray.shutdown()
    assert outcome.ok
    assert payload_hashes(tmp_path / "ray") == payload_hashes(local_out)
    assert comparable_summary(tmp_path / "ray") == comparable_summary(local_out)


def test_killed_worker_fails_only_its_run_and_a_rerun_completes_it(tmp_path):
    path = write_study(tmp_path, "controllers: [aic, joint_position_controller]\ntasks: [robustness]\nseeds: 2\n")
    out = tmp_path / "out"
    args = ("study", str(path), "--out", str(out), "--jobs", "2", "--engine", "inprocess", "--duration", "8",
            "--no-report", "--no-twin")  # the twins' scheduling is test_twins'; here: four runs, one killed
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-m", "panda_bench_tasks.cli", *args], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    victim = "aic-robustness-s1"
    pid_file = out / "logs" / victim / "worker.pid"
    deadline = time.monotonic() + 120
    while not (pid_file.is_file() and pid_file.read_text().strip()):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.02)
    os.kill(int(pid_file.read_text()), signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 1, stderr
    status = {r["run"]: (r["status"], r["reason"]) for r in json.loads((out / "summary.json").read_text())["runs"]}
    assert status.pop(victim)[1].endswith("was killed by SIGKILL before the run finished")
    assert {s for s, _ in status.values()} == {"completed"} and len(status) == 3
    before = {name: (out / name / "metadata.yaml").stat().st_mtime_ns for name in status}

    again = cli(*args)
    assert again.returncode == 0, again.stderr
    assert "(3 complete before, 0 failed)" in again.stdout
    summary = json.loads((out / "summary.json").read_text())["runs"]
    assert [r["status"] for r in summary] == ["completed"] * 4
    assert {name: (out / name / "metadata.yaml").stat().st_mtime_ns for name in status} == before  # not rerun
    assert (out / victim / "metadata.yaml").is_file()


def test_parallel_graph_runs_complete(tmp_path):
    """Two real node graphs at once (--jobs 2), each on the ROS domain its launcher reserved."""
    path = write_study(tmp_path, "controllers: [aic, mrac]\ntasks: [pick_and_place]\n")
    result = cli("study", str(path), "--out", str(tmp_path / "out"), "--jobs", "2", "--duration", "0.3",
                 "--quiet", timeout=400)
    assert result.returncode == 0, result.stdout + result.stderr
    assert len(payload_hashes(tmp_path / "out")) == 2
    report = (tmp_path / "out" / "report" / "report.md").read_text()
    assert "single samples, so no intervals are shown" in report

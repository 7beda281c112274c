"""panda-bench tune: bad input stops before any trial; a PID tuned from poor gains beats them on held-out seeds;
reruns resume; two processes share one SQLite study, and one study on a real PostgreSQL server; the gain file
runs in controller_node and in-process."""
from __future__ import annotations

import glob
import json
import os
import pwd
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
import yaml
from rosgraph import REPO

from panda_bench_tasks.cli import EXIT_CONFIG, main
from panda_bench_tasks.run_model import RunSpec
from panda_bench_tasks.runner import run_one

SHORT_TASK = """\
description: one short move with a push, for tuning tests
profile: quintic
poses:
  initial: [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966, 0.7853981633974483]
  place: [0.0, 0.2, 0.0, -1.0, 0.0, 1.2, 0.0]
sequence: [initial, place]
move_time: 1.5
dwell: 0.5
disturbances:
  - {link: panda_link7, start: 1.25, duration: 0.05, magnitude: 30.0, direction: opposite_motion}
"""

OBJECTIVE = """\
description: test objective
tasks: [short.yaml]
scenarios: [realistic]  # noise and model mismatch drawn from the seed: held-out seeds are other plants
training_seeds: [0]
held_out_seeds: [1]
cost: {itae_rad_s2: 10.0, steady_state_error_max_rad: 50.0, peak_deviation_max_rad: 10.0}
penalty: {failed: 1000.0, limit_violation: 1000.0, undefined_metric: 10.0}
"""

# Deliberately poor: a tenth of Franka's PD gains and no integral, so gravity sag is large.
POOR_GAINS = """\
controller_node:
  ros__parameters:
    controller: joint_position_controller
    p: [60.0, 60.0, 60.0, 60.0, 25.0, 15.0, 5.0]
    d: [3.0, 3.0, 3.0, 3.0, 1.0, 1.0, 0.5]
"""

SPACE = """\
controller: joint_position_controller
parameters:
  p: {low: 0.5, high: 30.0, log: true, scale: true, joints: all}
  d: {low: 0.5, high: 30.0, log: true, scale: true, joints: all}
"""


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("tune_inputs")
    (d / "short.yaml").write_text(SHORT_TASK)
    (d / "objective.yaml").write_text(OBJECTIVE)
    (d / "poor.yaml").write_text(POOR_GAINS)
    (d / "space.yaml").write_text(SPACE)
    return d


def _args(inputs: Path, out: Path, trials: int, *extra: str) -> list[str]:
    return ["tune", "--controller", "joint_position_controller", "--objective", str(inputs / "objective.yaml"),
            "--space", str(inputs / "space.yaml"), "--start", str(inputs / "poor.yaml"), "--trials", str(trials),
            "--out", str(out), "--quiet", *extra]


def _trials(db: Path, name: str = "joint_position_controller-objective"):
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna.load_study(study_name=name, storage=f"sqlite:///{db}").get_trials()


@pytest.fixture(scope="module")
def tuned(inputs, tmp_path_factory):
    """Tune 6 trials, then the same command with a budget of 9: the study resumes."""
    out = tmp_path_factory.mktemp("tuned")
    assert main(_args(inputs, out, 6, "--jobs", "2")) == 0
    first = [(t.number, t.state.name, t.value, t.params) for t in _trials(out / "tune.db")]
    assert main(_args(inputs, out, 9, "--jobs", "2")) == 0
    return out, first


def test_tuned_gains_beat_poor_start_on_held_out_seeds(tuned):
    out, _ = tuned
    result = json.loads((out / "joint_position_controller.tuning.json").read_text())
    costs = result["validation"]["costs"]
    # Every run was analysed in its worker: its metrics came back with it, and no bag was written.
    assert not list(out.rglob("*.mcap")) and not list(out.rglob("metadata.yaml"))
    runs = result["validation"]["runs"]
    assert len(runs) == 4 and all(r["status"] == "completed" and set(r["metrics"]) for r in runs)
    assert costs["tuned_held_out"] < costs["start_held_out"]
    assert costs["start_held_out"] != costs["start_training"]  # the held-out seed is another plant
    assert costs["tuned_training"] <= costs["start_training"]
    # The enqueued start is trial 0: its study cost is the start's training cost, re-run in the validation.
    assert result["history"][0]["start"] and result["start_cost"] == pytest.approx(costs["start_training"])
    assert result["best_cost"] == pytest.approx(costs["tuned_training"])  # lockstep runs are deterministic
    text = (out / "joint_position_controller.tuned.yaml").read_text()
    header = [ln for ln in text.splitlines() if ln.startswith("#")]
    assert any("objective:" in ln for ln in header) and any("budget: 9 trials" in ln for ln in header)
    assert any("seed 0" in ln for ln in header) and any(f"training cost {result['best_cost']:.6g}" in ln
                                                         for ln in header)
    report = (out / "tuning_report.md").read_text()
    assert "held-out" in report and (out / "figures" / "joint_position_controller_history.png").stat().st_size > 0


def test_rerun_resumes_the_study(tuned, inputs):
    out, first = tuned
    trials = _trials(out / "tune.db")
    assert len(first) == 6 and len(trials) == 9
    # Nothing lost: the first six trials are still there, unchanged.
    assert [(t.number, t.state.name, t.value, t.params) for t in trials[:6]] == first
    assert all(t.state.name in ("COMPLETE", "PRUNED") for t in trials)
    # The same command again: the budget is met, no trial is added.
    assert main(_args(inputs, out, 9)) == 0
    assert len(_trials(out / "tune.db")) == 9
    # Another search space on the same study: one line, nothing run.
    other = inputs / "other_space.yaml"
    other.write_text(SPACE.replace("high: 30.0", "high: 20.0"))
    args = _args(inputs, out, 12)
    args[args.index("--space") + 1] = str(other)
    assert main(args) == EXIT_CONFIG
    assert len(_trials(out / "tune.db")) == 9


def test_tuned_file_runs_in_controller_node_and_inprocess(tuned, inputs, tmp_path):
    out, _ = tuned
    gains = out / "joint_position_controller.tuned.yaml"
    tuned_params = yaml.safe_load(gains.read_text())["controller_node"]["ros__parameters"]
    for engine in ("inprocess", "graph"):  # graph: controller_node loads the file as its gains_file parameter
        spec = RunSpec("joint_position_controller", str(inputs / "short.yaml"), out=tmp_path, name=engine,
                       gains_file=str(gains), engine=engine, quiet=True)
        result = run_one(spec)
        assert result.status == "completed", result.reason
        from panda_bench_analysis.bag import load_bag

        recorded = load_bag(tmp_path / engine).config["controller"]
        assert Path(recorded["gains_file"]) == gains
        assert recorded["params"]["p"] == tuned_params["p"]
    log = (tmp_path / "logs" / "graph" / "controller_node.log").read_text()
    assert "Traceback" not in log
    # The report tells the gain sets apart: shipped vs tuned, for the same controller.
    assert run_one(RunSpec("joint_position_controller", str(inputs / "short.yaml"), out=tmp_path, name="shipped",
                           engine="inprocess", quiet=True)).status == "completed"
    from panda_bench_analysis.analysis import analyze_results, load_parameters
    from panda_bench_analysis.bag import load_results
    from panda_bench_analysis.tables import gain_sets_table

    table = gain_sets_table(analyze_results(load_results(tmp_path), load_parameters()))
    assert sorted((r[1], r[2]) for r in table.rows) == [("joint_position_controller.tuned", "2"), ("shipped", "1")]


def test_two_processes_share_one_sqlite_study(inputs, tmp_path):
    db = tmp_path / "shared.db"
    cmd = [sys.executable, "-m", "panda_bench_tasks.cli"]
    procs = [subprocess.Popen(cmd + _args(inputs, tmp_path / f"machine{k}", 4, "--jobs", "1", "--storage",
                                          f"sqlite:///{db}", "--study-name", "shared", "--seed", str(k)),
                              cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for k in range(2)]
    outputs = [p.communicate(timeout=900)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outputs
    trials = _trials(db, "shared")
    # Both asked trials (two samplers, one study); none lost; the budget is shared (a race may add one).
    assert 4 <= len(trials) <= 5
    assert sorted(t.number for t in trials) == list(range(len(trials)))
    assert all(t.state.name in ("COMPLETE", "PRUNED") for t in trials)
    ran_here = [json.loads((tmp_path / f"machine{k}" / "joint_position_controller.tuning.json").read_text())
                ["this_invocation"]["asked"] for k in range(2)]
    assert all(n >= 1 for n in ran_here) and sum(ran_here) == len(trials)


def _postgres_program(name: str) -> str | None:
    """A PostgreSQL server program on PATH or where the Debian package puts it."""
    found = shutil.which(name)
    if found:
        return found
    for folder in sorted(glob.glob("/usr/lib/postgresql/*/bin"), reverse=True):
        if os.access(os.path.join(folder, name), os.X_OK):
            return os.path.join(folder, name)
    return None


@pytest.fixture(scope="module")
def postgres_url():
    """A throwaway PostgreSQL server on a free local port (the real server: .ci/run installs the Debian
    package where it is missing); its URL. As root the server runs as ``nobody`` (PostgreSQL refuses root)."""
    initdb, pg_ctl = _postgres_program("initdb"), _postgres_program("pg_ctl")
    if not (initdb and pg_ctl):
        pytest.skip("did not run: no PostgreSQL server on this machine (initdb and pg_ctl not found; .ci/run "
                    "installs the Debian package postgresql)")
    base = Path(tempfile.mkdtemp(prefix="panda_bench_pg_"))
    as_user = []
    if os.getuid() == 0:
        nobody = pwd.getpwnam("nobody")
        os.chown(base, nobody.pw_uid, nobody.pw_gid)
        as_user = ["runuser", "-u", "nobody", "--"]
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    data = base / "data"

    def pg(*args, timeout=120):
        done = subprocess.run([*as_user, *args], capture_output=True, text=True, timeout=timeout, cwd=base)
        assert done.returncode == 0, done.stdout + done.stderr
    pg(initdb, "-D", str(data), "-A", "trust", "-U", "tuner", "--locale=C", "-E", "UTF8", "--no-sync")
    pg(pg_ctl, "-D", str(data), "-l", str(base / "server.log"), "-w", "-t", "120", "-o",
       f"-p {port} -k {base} -c listen_addresses=127.0.0.1 -c fsync=off", "start")
    try:
        yield f"postgresql://tuner@127.0.0.1:{port}/postgres"
    finally:
        pg(pg_ctl, "-D", str(data), "-m", "immediate", "-w", "stop")
        shutil.rmtree(base, ignore_errors=True)


def test_two_tuners_share_one_postgresql_study(inputs, tmp_path, postgres_url):
    """Two `panda-bench tune` processes against one study on a real PostgreSQL server: the budget is shared
    (the documented race may add one trial), no trial is lost or numbered twice, and each gain file is the
    best trial its process saw — the later one's the study's best."""
    import optuna

    cmd = [sys.executable, "-m", "panda_bench_tasks.cli"]
    procs = [subprocess.Popen(cmd + _args(inputs, tmp_path / f"machine{k}", 4, "--jobs", "1", "--storage",
                                          postgres_url, "--study-name", "shared", "--seed", str(k)),
                              cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
             for k in range(2)]
    outputs = [p.communicate(timeout=900)[0] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outputs
    study = optuna.load_study(study_name="shared", storage=postgres_url)
    trials = study.get_trials(deepcopy=False)
    assert 4 <= len(trials) <= 5
    assert sorted(t.number for t in trials) == list(range(len(trials)))
    assert all(t.state.name in ("COMPLETE", "PRUNED") for t in trials)
    records = [json.loads((tmp_path / f"machine{k}" / "joint_position_controller.tuning.json").read_text())
               for k in range(2)]
    assert all(r["this_invocation"]["asked"] >= 1 for r in records)
    assert sum(r["this_invocation"]["asked"] for r in records) == len(trials)
    assert "secret" not in json.dumps(records) and all(r["storage"].startswith("postgresql://") for r in records)
    for k, record in enumerate(records):
        best = trials[record["best_trial"]]
        assert best.state.name == "COMPLETE" and best.value == record["best_cost"]
        tuned = yaml.safe_load((tmp_path / f"machine{k}" / "joint_position_controller.tuned.yaml").read_text())
        params = tuned["controller_node"]["ros__parameters"]
        assert all(params[name] == value for name, value in best.user_attrs["gains"].items() if name != "controller")
    assert study.best_trial.number in {r["best_trial"] for r in records}


OPEN_AT_ONCE = """
import sys, time
from pathlib import Path
from panda_bench_tasks.tuning import open_study, prepare_tuning
inputs, url, go = sys.argv[1:]
s = prepare_tuning("joint_position_controller", inputs + "/objective.yaml", 4, Path(inputs) / "unused", storage=url,
                   study_name="at_once", space=inputs + "/space.yaml", start=inputs + "/poor.yaml")
print("ready", flush=True)
while not Path(go).exists():
    time.sleep(0.001)
open_study(s)
"""


@pytest.mark.parametrize("round_", range(3))
def test_tuners_opening_a_fresh_postgresql_database_at_once_make_one_study(inputs, tmp_path, postgres_url, round_):
    """Four processes open one study in an empty database at the same instant (as machines starting a shared
    tuning do): none fails on the race to create Optuna's tables, and the study records its identity and
    enqueues the start trial once."""
    import optuna
    import sqlalchemy

    database = f"fresh{round_}"
    engine = sqlalchemy.create_engine(postgres_url, isolation_level="AUTOCOMMIT")
    with engine.connect() as c:
        c.execute(sqlalchemy.text(f"CREATE DATABASE {database}"))
    engine.dispose()
    url = postgres_url.rsplit("/", 1)[0] + "/" + database
    go = tmp_path / "go"
    procs = [subprocess.Popen([sys.executable, "-c", OPEN_AT_ONCE, str(inputs), url, str(go)], cwd=REPO,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) for _ in range(4)]
    for p in procs:
        assert p.stdout.readline().strip() == "ready", p.communicate()[0]
    go.touch()
    outputs = [p.communicate(timeout=300)[0] for p in procs]
    assert [p.returncode for p in procs] == [0] * 4, outputs
    study = optuna.load_study(study_name="at_once", storage=url)
    assert study.user_attrs["identity"]["controller"] == "joint_position_controller"
    assert [t.state.name for t in study.get_trials(deepcopy=False)] == ["WAITING"]


@pytest.mark.parametrize("change, expected", [
    ({"space": "parameters:\n  p: {low: 1, high: 2}\n  bogus: {low: 1, high: 2}\n"}, "parameters.bogus: "),
    ({"space": "parameters:\n  d: {low: -5, high: 2}\n"}, "parameters.d[0]: range [-5.0, 2.0] is outside"),
    ({"space": "parameters:\n  p: {low: 0.5, high: 2, joints: all}\n  antiwindup: {choices: [legacy, magic]}\n"},
     "parameters.antiwindup.choices: 'magic' is not an allowed value"),
    ({"objective": OBJECTIVE.replace("itae_rad_s2", "itae_typo")}, "cost.itae_typo: unknown metric"),
    ({"objective": OBJECTIVE.replace("held_out_seeds: [1]", "held_out_seeds: [0]")}, "held_out_seeds: seed 0"),
    ({"objective": OBJECTIVE.replace("[realistic]", "[no_such_scenario]")}, "scenarios[0]: unknown scenario"),
])
def test_bad_input_fails_with_one_line_before_any_trial(inputs, tmp_path, capsys, change, expected):
    space = tmp_path / "space.yaml"
    space.write_text("controller: joint_position_controller\n" + change.get("space", "parameters:\n  p: "
                                                                                     "{low: 1, high: 2}\n"))
    objective = tmp_path / "objective.yaml"
    objective.write_text(change.get("objective", OBJECTIVE))
    (tmp_path / "short.yaml").write_text(SHORT_TASK)
    out = tmp_path / "out"
    code = main(["tune", "--controller", "joint_position_controller", "--objective", str(objective),
                 "--space", str(space), "--trials", "3", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == EXIT_CONFIG
    assert len(err) == 1 and expected in err[0], err
    assert not out.exists()  # no storage, no trial, no run


def test_shipped_spaces_and_objectives_load():
    from panda_bench_controllers.gains import default_gains_file, load_gains
    from panda_bench_controllers.registry import CONTROLLERS
    from panda_bench_tasks.tuning import check_space_with_start, load_objective, load_search_space

    # Every built-in controller ships a space (the fair comparison tunes them all); a controller added
    # later must at least load with the one it ships.
    shipped = {p.stem for p in (REPO / "config/tuning").glob("*.yaml") if p.stem in CONTROLLERS}
    assert {"joint_position_controller", "joint_velocity_controller", "joint_effort_controller",
            "computed_torque_controller", "joint_impedance_controller", "aic", "mrac"} <= shipped
    for name in sorted(shipped):
        cls = CONTROLLERS[name]
        space = load_search_space(name)
        start = cls.validate(load_gains(default_gains_file(name), name))
        check_space_with_start(space, start)
        assert space.start_values(start) is not None, name  # the shipped gains are the first trial
    for path in sorted((REPO / "config/tuning").glob("*.yaml")):
        if "controller" not in yaml.safe_load(path.read_text()):
            load_objective(str(path))


PLUGIN_MODULE = """\
from panda_bench_controllers.pid_controllers import JointPositionController


class Plugin(JointPositionController):
    name = "plugin_pid"
    TUNING = {"p": {"low": 10.0, "high": 100.0, "joints": [[1, 2], [3]]}}
"""


def test_plugin_declares_its_space_on_the_class(monkeypatch, tmp_path):
    """A user's controller, named as package.module:ClassName, is tuned from the TUNING mapping on its class."""
    from panda_bench_controllers.registry import controller_class
    from panda_bench_tasks.tuning import load_search_space

    (tmp_path / "user_pid_plugin.py").write_text(PLUGIN_MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    spec = "user_pid_plugin:Plugin"
    plugin = controller_class(spec)
    space = load_search_space(spec)
    assert [d.name for d in space.dimensions] == ["p[1-2]", "p[3]"]
    params = space.apply(plugin.validate({}), {"p[1-2]": 20.0, "p[3]": 30.0})
    assert params["p"][:4] == [20.0, 20.0, 30.0, 600.0]
    monkeypatch.setattr(plugin, "TUNING", {"p": {"low": 10.0, "high": "x"}})
    with pytest.raises(Exception, match="parameters.p.high"):
        load_search_space(spec)


def test_unknown_controller_is_refused_by_the_registry():
    from panda_bench_sim.contract.config import ConfigError
    from panda_bench_tasks.tuning import load_search_space

    with pytest.raises(ConfigError, match="unknown controller"):
        load_search_space("no_such_controller")


def test_runs_failing_outside_the_controller_retry_then_stop(inputs, tmp_path, monkeypatch, capsys):
    """A run that fails without a bag (worker died, files missing) fails its trial, not the gains: the same
    parameters are asked again, and a machinery that keeps failing stops the tuner with one line."""
    from panda_bench_tasks import tuning
    from panda_bench_tasks.run_model import RunResult

    class BrokenExecutor:
        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return None

        def run(self, specs, on_start, on_done, tick):
            for spec in specs:
                on_done(spec, RunResult(spec.run_name, spec.controller, "short", "gaz2019", "failed",
                                        "worker process 1 exited with code 1 before reporting a result"))

    monkeypatch.setattr(tuning, "make_executor", lambda *a, **k: BrokenExecutor())  # the executor tuning uses
    out = tmp_path / "out"
    assert main(_args(inputs, out, 5)) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "failed outside the controller" in err[0] and "worker process 1" in err[0]
    trials = _trials(out / "tune.db")
    assert [t.state.name for t in trials[:4]] == ["FAIL"] * 4
    assert all(t.params == trials[0].params for t in trials[:4])  # the start, retried with the same parameters
    assert not (out / "joint_position_controller.tuned.yaml").exists()


@pytest.mark.parametrize("sampler", ["cmaes", "random"])
def test_other_samplers_tune_within_the_space(inputs, tmp_path, sampler):
    """--sampler cmaes and random on a tiny budget: every trial finishes, in the space, with the sampler's own
    draws (CMA-ES records its generation on the trials it sampled), and the gain file is the best trial's."""
    out = tmp_path / "out"
    assert main(_args(inputs, out, 4, "--jobs", "2", "--sampler", sampler)) == 0
    trials = _trials(out / "tune.db")
    assert len(trials) == 4 and all(t.state.name in ("COMPLETE", "PRUNED") for t in trials)
    result = json.loads((out / "joint_position_controller.tuning.json").read_text())
    assert result["sampler"] == sampler and result["this_invocation"]["asked"] == 4
    drawn = [t for t in trials[1:]]  # trial 0 is the enqueued start
    assert len({tuple(sorted(t.params.items())) for t in drawn}) == 3
    assert all(0.5 <= v <= 30.0 for t in drawn for v in t.params.values())
    sampled_by_cma = [t for t in drawn if any(k.startswith("cma") for k in t.system_attrs)]
    assert bool(sampled_by_cma) == (sampler == "cmaes")
    best = min((t for t in trials if t.state.name == "COMPLETE"), key=lambda t: t.value)
    assert result["best_trial"] == best.number and result["best_cost"] == pytest.approx(best.value)
    tuned = yaml.safe_load((out / "joint_position_controller.tuned.yaml").read_text())["controller_node"]
    p = tuned["ros__parameters"]["p"]
    start = yaml.safe_load(POOR_GAINS)["controller_node"]["ros__parameters"]["p"]
    if "p" in best.params:  # scale: true, joints: all: one factor on every joint of the start's gains
        assert p == pytest.approx([best.params["p"] * g for g in start])

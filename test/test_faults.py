"""Faults and bad input (issue 7): what the user sees, and that the bag keeps what happened."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader

from panda_bench_sim.contract.bag_format import parse_metadata_json

REPO = Path(__file__).resolve().parent.parent
TASK = """
description: fault test task
poses:
  initial: [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966, 0.7853981633974483]
  place: [0.2, -0.5, 0.0, -2.2, 0.0, 1.7, 0.7853981633974483]
sequence: [initial, place, initial, place, initial, place, initial]
move_time: 1.0
dwell: 0.5
"""


def launcher(*args, **kwargs) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen([sys.executable, "-m", "panda_bench_tasks.cli", *args], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kwargs)


def run_cli(*args, timeout=300) -> subprocess.CompletedProcess:
    proc = launcher(*args)
    out, err = proc.communicate(timeout=timeout)
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


@pytest.fixture
def task_file(tmp_path) -> Path:
    path = tmp_path / "faulty.yaml"
    path.write_text(TASK)
    return path


def children(pid: int) -> dict[str, int]:
    """Node processes started by the launcher ``pid``: name → pid."""
    out = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            cmdline = (stat.parent / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if int(fields[1]) == pid:
            for module, name in (("panda_bench_sim.node", "sim_node"),
                                 ("panda_bench_controllers.node", "controller_node"),
                                 ("panda_bench_tasks.task_node", "task_node"),
                                 ("panda_bench_tasks.recorder", "recorder_node")):
                if module in cmdline:
                    out[name] = int(stat.parent.name)
    return out


def wait_for_ticks(bag_dir: Path, proc: subprocess.Popen, timeout: float = 120.0) -> dict[str, int]:
    """Wait until the run is stepping (the recorder has written its first MCAP chunk)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        files = list(bag_dir.glob("*.mcap"))
        if files and files[0].stat().st_size > 2**20:
            return children(proc.pid)
        time.sleep(0.1)
    raise AssertionError("the run never started stepping")


def joint_state_count(bag: Path) -> int:
    from panda_bench_analysis.bag import load_bag

    return len(load_bag(bag).t)


def test_controller_killed_mid_run_fails_the_run_and_keeps_the_bag(tmp_path, task_file):
    proc = launcher("run", "--controller", "aic", "--task", str(task_file), "--out", str(tmp_path),
                    "--lockstep-timeout", "1.0", "--quiet")
    bag = tmp_path / "aic-faulty"
    nodes = wait_for_ticks(bag, proc)
    os.kill(nodes["controller_node"], signal.SIGKILL)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 1
    assert "failed" in out and "no command from controller for t =" in out and "controller_node exited" in out
    assert all(not Path(f"/proc/{pid}").exists() or "Z" in Path(f"/proc/{pid}/stat").read_text().split()[2]
               for pid in nodes.values())
    with AnyReader([bag]) as reader:  # closed cleanly: metadata.yaml is there
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts["/joint_states"] > 1000
    status = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]["custom_data"]
    finished = parse_metadata_json(status["panda_bench_status"])
    assert finished["status"] == "failed" and "no command from controller" in finished["reason"]


def test_recorder_killed_leaves_a_readable_partial_bag(tmp_path, task_file):
    """SIGKILL of the recorder (graph engine): the run fails saying so, and the bag folder holds every chunk the
    recorder wrote, which `panda-bench analyze` reads. Lost: at most the chunk it was filling (CHUNK_BYTES)."""
    from panda_bench_analysis.bag import load_bag
    from panda_bench_sim.contract.bag_format import CHUNK_BYTES

    proc = launcher("run", "--controller", "joint_position_controller", "--task", str(task_file), "--out",
                    str(tmp_path), "--quiet")
    bag = tmp_path / "joint_position_controller-faulty"
    nodes = wait_for_ticks(bag, proc)
    os.kill(nodes["recorder_node"], signal.SIGKILL)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 1 and "failed" in out, out + err
    assert "recorder_node exited with code -9 while waiting for the run to finish: killed by SIGKILL; the bag " \
           "was not closed (no metadata.yaml)" in out
    assert not (bag / "metadata.yaml").exists()
    run = load_bag(bag)  # the MCAP alone, read directly up to its end
    assert run.truncated and run.t.size > 500
    assert (np.diff(run.stamp_ns) == 1_000_000).all()  # nothing missing inside what was written
    bytes_per_tick = next(bag.glob("*.mcap")).stat().st_size / run.t.size
    # The bound: the one chunk in memory is lost, about CHUNK_BYTES / bytes_per_tick ticks (1 ms each): ~1.1 s.
    assert 500 < CHUNK_BYTES / bytes_per_tick < 2000
    report = tmp_path / "report"
    analysed = run_cli("analyze", str(bag), "--out", str(report))
    assert analysed.returncode == 0 and "1 run(s) analysed" in analysed.stdout, analysed.stdout + analysed.stderr
    (metrics,) = json.loads((report / "metrics.json").read_text())["runs"]
    assert metrics["truncated"] and metrics["ticks"] == run.t.size and metrics["status"] != "completed"


def test_sigint_to_the_launcher_stops_everything_and_closes_the_bag(tmp_path, task_file):
    proc = launcher("run", "--controller", "mrac", "--task", str(task_file), "--out", str(tmp_path), "--quiet")
    bag = tmp_path / "mrac-faulty"
    nodes = wait_for_ticks(bag, proc)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode != 0 and "interrupted" in out
    time.sleep(0.5)
    assert not any(Path(f"/proc/{pid}/cmdline").exists() and Path(f"/proc/{pid}/cmdline").read_bytes()
                   for pid in nodes.values())
    with AnyReader([bag]) as reader:
        assert {c.topic: c.msgcount for c in reader.connections}["/joint_states"] > 500


@pytest.mark.parametrize("engine", ["graph", "inprocess"])
def test_diverging_simulation_fails_with_tick_and_joint(tmp_path, engine):
    task = tmp_path / "push.yaml"
    task.write_text(TASK + "disturbances:\n  - {link: panda_link7, start: 0.2, duration: 0.5, force: [0, 200000, 0]}\n")
    result = run_cli("run", "--controller", "joint_position_controller", "--task", str(task), "--out", str(tmp_path),
                 "--engine", engine, "--quiet")
    assert result.returncode == 1
    assert "simulation diverged at physics step" in result.stdout and "panda_joint" in result.stdout


def test_two_runs_at_once_never_see_each_other(tmp_path, task_file):
    first = launcher("run", "--controller", "aic", "--task", str(task_file), "--out", str(tmp_path / "a"),
                     "--duration", "1.0", "--lockstep-timeout", "30", "--quiet")
    second = launcher("run", "--controller", "mrac", "--task", str(task_file), "--out", str(tmp_path / "b"),
                      "--duration", "1.0", "--lockstep-timeout", "30", "--quiet")
    for proc in (first, second):
        out, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, out + err
    for bag, controller in ((tmp_path / "a" / "aic-faulty", "aic"), (tmp_path / "b" / "mrac-faulty", "mrac")):
        with AnyReader([bag]) as reader:
            counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts["/joint_states"] == 1000 and counts["/effort_command"] == 1000
        other = "mrac" if controller == "aic" else "aic"
        assert counts[f"/{controller}/state"] == 100 and f"/{other}/state" not in counts


@pytest.mark.parametrize("content, key", [
    ("controller_node:\n  ros__parameters:\n    controller: aic\n    sigma_q: -1.0\n", "sigma_q"),
    ("controller_node:\n  ros__parameters:\n    controller: aic\n    k_alpha: 3.0\n", "k_alpha"),
    ("controller_node:\n  ros__parameters:\n    controller: aic\n    beta: [1.0, 2.0]\n", "beta"),
    ("controller_node:\n  ros__parameters:\n    controller: aic\n    k_a: fast\n", "k_a"),
    ("controller_node:\n  ros__parameters: [\n", "malformed YAML"),
])
def test_bad_gain_files_fail_before_any_process(tmp_path, task_file, content, key):
    gains = tmp_path / "gains.yaml"
    gains.write_text(content)
    result = run_cli("run", "--controller", "aic", "--task", str(task_file), "--gains-file", str(gains),
                 "--out", str(tmp_path / "out"))
    assert result.returncode == 2
    lines = [ln for ln in result.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and str(gains) in lines[0] and key in lines[0]
    assert not (tmp_path / "out").exists()


def test_suite_reports_failed_runs_instead_of_aborting(tmp_path, task_file):
    bad = tmp_path / "push.yaml"
    bad.write_text(TASK + "disturbances:\n  - {link: panda_link7, start: 0.2, duration: 0.5, force: [0, 200000, 0]}\n")
    result = run_cli("suite", "--controllers", "aic", "--tasks", str(task_file), str(bad), "--duration", "0.5",
                 "--engine", "inprocess", "--out", str(tmp_path / "study"), "--quiet")
    assert result.returncode == 1
    summary = json.loads((tmp_path / "study" / "summary.json").read_text())
    status = {(r["task"], r["twin_of"]): r["status"] for r in summary["runs"]}
    # the pushed run fails; its undisturbed twin (the same run without the push) completes
    assert status == {("faulty", ""): "completed", ("push", ""): "failed", ("push", "aic-push"): "completed"}
    report = (tmp_path / "study" / "report" / "report.md").read_text()
    assert "aic-push" in report and "failed" in report

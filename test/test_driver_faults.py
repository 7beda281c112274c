"""Faults around a study (issue 26, item 3): its driver killed, damaged bags in a results folder."""
from __future__ import annotations

import json
import os
import re
import resource
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from test_study import cli, payload_hashes, write_study

from panda_bench_tasks.study import load_study, run_study

REPO = Path(__file__).resolve().parent.parent
STUDY = "controllers: [aic, joint_position_controller]\ntasks: [robustness]\nseeds: 3\n"


def alive(pid: int) -> bool:
    """Running, not a zombie waiting for its new parent to reap it."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def completed(out: Path) -> int:
    try:
        return sum(r["status"] == "completed" for r in json.loads((out / "summary.json").read_text())["runs"])
    except (OSError, ValueError, KeyError):
        return 0


def test_killed_driver_takes_its_workers_down_and_the_same_command_completes_the_study(tmp_path):
    path = write_study(tmp_path, STUDY)
    out = tmp_path / "out"
    args = ("study", str(path), "--out", str(out), "--jobs", "2", "--engine", "inprocess", "--duration", "3",
            "--no-report", "--no-twin")
    env = dict(os.environ, PYTHONPATH=str(REPO))
    driver = subprocess.Popen([sys.executable, "-m", "panda_bench_tasks.cli", *args], cwd=REPO, env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 240
    while completed(out) < 2:  # mid-study: two of six runs done, the workers on the next ones
        assert driver.poll() is None and time.monotonic() < deadline, "the study ended before it could be killed"
        time.sleep(0.05)
    workers = {int(p.read_text()) for p in (out / "logs").glob("*/worker.pid") if p.read_text().strip()}
    assert len(workers) == 2 and all(alive(pid) for pid in workers)
    driver.kill()
    driver.wait(timeout=60)
    assert completed(out) < 6
    deadline = time.monotonic() + 120  # each worker sees its driver gone, closes its run's bag and exits
    while any(alive(pid) for pid in workers):
        assert time.monotonic() < deadline, f"workers still running after their driver was killed: {workers}"
        time.sleep(0.1)

    again = cli(*args)
    assert again.returncode == 0, again.stdout + again.stderr
    assert "6 runs (" in again.stdout and "complete before, 0 failed)" in again.stdout
    assert completed(out) == 6
    reference = tmp_path / "uninterrupted"
    assert run_study(load_study(path), reference, jobs=2, executor="local", quiet=True, duration=3.0,
                     engine="inprocess", twins=False).ok
    assert payload_hashes(out) == payload_hashes(reference) and len(payload_hashes(out)) == 6


def _children(pid: int) -> set[int]:
    try:
        return {int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()}
    except OSError:
        return set()


def test_a_killed_launchers_nodes_stop_and_leave_a_readable_bag(tmp_path):
    """`panda-bench run --engine graph` killed by SIGKILL mid-run (no handler runs, and each node has a session
    of its own, so no signal reaches the nodes): every node sees its launcher gone and stops as on SIGTERM, the
    recorder closing its bag, instead of waiting for ever for a run no one drives."""
    from panda_bench_analysis.bag import load_bag

    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(REPO))  # the launcher takes a ROS domain of its own
    launcher = subprocess.Popen([sys.executable, "-m", "panda_bench_tasks.cli", "run", "--controller", "aic",
                                 "--task", "robustness", "--engine", "graph", "--duration", "20", "--out", str(out),
                                 "--no-twin"], cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                text=True)
    sim_s = []  # the launcher's progress lines: "<run>: 2.10/20.00 s sim, ..."
    threading.Thread(target=lambda: [sim_s.append(float(m.group(1))) for line in launcher.stderr
                                     if (m := re.search(r": ([0-9.]+)/20\.00 s sim", line))], daemon=True).start()
    deadline = time.monotonic() + 180
    while not sim_s or sim_s[-1] < 3.0:  # mid-run: 3 s of sim time recorded (several chunks in the bag)
        assert launcher.poll() is None and time.monotonic() < deadline, "the run ended before it could be killed"
        time.sleep(0.05)
    nodes = _children(launcher.pid)
    launcher.kill()
    launcher.wait(timeout=60)
    deadline = time.monotonic() + 60
    while any(alive(pid) for pid in nodes):
        assert time.monotonic() < deadline, f"nodes still running after their launcher was killed: {nodes}"
        time.sleep(0.1)
    bag = load_bag(next(out.rglob("*.mcap")).parent)
    assert 1.0 < bag.t[-1] < 20.0  # what the recorder had when its launcher died, closed as a bag


def test_truncated_and_corrupted_bags_are_skipped_with_the_reason_and_the_rest_analysed(tmp_path):
    path = write_study(tmp_path, "controllers: [aic]\ntasks: [robustness]\nseeds: 3\n")
    out = tmp_path / "out"
    assert run_study(load_study(path), out, jobs=2, executor="local", quiet=True, duration=1.0, engine="inprocess",
                     twins=False).ok
    truncated, corrupted, intact = (out / f"aic-robustness-s{k}" for k in range(3))
    mcap = next(truncated.glob("*.mcap"))
    data = mcap.read_bytes()
    mcap.write_bytes(data[:len(data) // 2])  # cut mid-file: the summary section and the footer are gone
    mcap = next(corrupted.glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    data[len(data) // 3: len(data) // 3 + 4096] = bytes(4096)  # 4 KiB zeroed inside the first chunks
    mcap.write_bytes(bytes(data))

    result = cli("analyze", str(out), "--out", str(tmp_path / "report"))
    assert result.returncode == 0, result.stdout + result.stderr
    assert "Traceback" not in result.stderr and "1 run(s) analysed" in result.stdout
    skipped = {line.split(": ", 1)[0].removeprefix("skipped "): line.split(": ", 1)[1]
               for line in result.stderr.splitlines() if line.startswith("skipped ")}
    assert set(skipped) == {str(truncated), str(corrupted)}, result.stderr
    for bag in (truncated, corrupted):  # one line each: the file, what is wrong, that it was not analysed
        assert skipped[str(bag)].startswith(f"{bag.name}.mcap is truncated or damaged (")
        assert "damaged after recording, not analysed" in skipped[str(bag)]
    metrics = json.loads((tmp_path / "report" / "metrics.json").read_text())
    assert [Path(m["bag"]).name for m in metrics["runs"]] == [intact.name]
    assert {Path(s["bag"]).name for s in metrics["skipped"]} == {truncated.name, corrupted.name}
    report = (tmp_path / "report" / "report.md").read_text()
    assert "why it was skipped" in report and "damaged after recording" in report


def _file_size_limit(limit: int):
    """A full disk for one process tree, without root: writes past ``limit`` bytes fail with EFBIG (Python
    ignores SIGXFSZ, so the write returns the error instead of killing the process; set here too)."""

    def apply() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)

    return apply


@pytest.mark.parametrize("engine", ["inprocess", "graph"])
def test_a_full_disk_fails_the_runs_with_one_line_naming_the_file_and_no_bag_claims_completeness(tmp_path, engine):
    """Every bag of the study outgrows a 2 MB file-size limit (a mounted small tmpfs needs root): each run fails
    with one line naming its MCAP, the study goes on to the next and ends with exit 1 and its summary; no bag has
    metadata.yaml (none claims to be complete), each reads up to the last chunk written."""
    from panda_bench_analysis.bag import load_bag

    path = write_study(tmp_path, "controllers: [aic, joint_position_controller]\ntasks: [robustness]\n")
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    result = subprocess.run([sys.executable, "-m", "panda_bench_tasks.cli", "study", str(path), "--out", str(out),
                             "--jobs", "1", "--engine", engine, "--duration", "4", "--no-report", "--no-twin"],
                            cwd=REPO, env=env, capture_output=True, text=True, timeout=600,
                            preexec_fn=_file_size_limit(2_000_000))
    assert result.returncode == 1, result.stdout + result.stderr
    assert "Traceback" not in result.stdout + result.stderr
    assert "2 runs (0 complete before, 2 failed)" in result.stdout
    runs = json.loads((out / "summary.json").read_text())["runs"]
    assert [r["status"] for r in runs] == ["failed", "failed"]
    for r in runs:
        mcap = out / r["run"] / f"{r['run']}.mcap"
        assert f"cannot write the bag: {mcap}: File too large" in r["reason"] and "\n" not in r["reason"], r
        assert not (out / r["run"] / "metadata.yaml").exists()
        partial = load_bag(out / r["run"])
        assert partial.truncated and partial.t.size > 500 and (np.diff(partial.stamp_ns) == 1_000_000).all()

"""Load (issue 26, item 4): a recorder short of CPU slows the run or stops it with the reason, never loses a
message; graph runs side by side write the bags one at a time would."""
from __future__ import annotations

import hashlib
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from test_faults import TASK, launcher, wait_for_ticks
from test_study import cli, write_study

from panda_bench_sim.backlog import WINDOW_TICKS, RecorderBacklog
from panda_bench_sim.contract import events as ev
from panda_bench_sim.contract.bag_format import parse_metadata_json
from panda_bench_sim.contract.cdr import encode_string, string_from_cdr
from panda_bench_tasks.bag import RunBag, SortedEvents

MS = 1_000_000


# ------------------------------------------------------------------------------------------- the sim's view
def test_the_sim_holds_a_tick_only_while_a_reporting_recorder_is_beyond_the_window():
    backlog = RecorderBacklog(MS)
    assert not backlog.must_hold(10**12)  # no recorder has reported: no flow control
    backlog.progress(0, wall=0.0)
    assert not backlog.must_hold(WINDOW_TICKS * MS) and backlog.must_hold((WINDOW_TICKS + 1) * MS)
    backlog.hold(wall=1.0)
    backlog.hold(wall=1.5)  # the same hold
    assert backlog.holding and backlog.stalled_s(3.0) == 2.0
    backlog.progress(50 * MS, wall=2.5)  # progress restarts the stall's count
    backlog.progress(10 * MS, wall=2.6)  # an older report changes nothing
    assert backlog.recorded_ns == 50 * MS and backlog.stalled_s(3.0) == 0.5
    backlog.release(wall=3.0)
    assert not backlog.holding and backlog.stats(9.0) == {"holds": 1, "held_s": 2.0}
    backlog.reset()
    assert backlog.recorded_ns is None and backlog.stats(9.0) == {"holds": 0, "held_s": 0.0}
    with pytest.raises(ValueError, match="must be > 0"):
        RecorderBacklog(0)


# ---------------------------------------------------------------------------------- events in a stable order
def _events_written(tmp_path: Path, name: str, arrivals: list[str], progress_ns: list[int]) -> list[bytes]:
    bag = RunBag(tmp_path / name, "aic", {})
    events = SortedEvents(bag)
    for i, text in enumerate(arrivals):
        events(encode_string(text), text)
        if i < len(progress_ns):
            events.release(progress_ns[i])
    events.flush()
    bag.close()
    with next((tmp_path / name).glob("*.mcap")).open("rb") as f:
        return [m.data for _, c, m in make_reader(f).iter_messages(log_time_order=False) if c.topic == "/events"]


def test_same_time_events_are_written_in_one_order_without_wall_clock_fields(tmp_path):
    """The nodes' t = 0 events in two arrival orders give the same /events; the sim's answer_latency and
    recorder_backlog (wall clock) are not in it."""
    latency = {"answers": 3, "p99_us": 812.5}
    zero = [ev.make_event(s, k, 0) for s, k in (("recorder_node", "recorder_ready"), ("task_node", "task_ready"),
                                                 ("controller_node", "controller_ready"), ("sim", ev.RUN_STARTED))]
    finished = ev.make_event("sim", ev.RUN_FINISHED, 3 * MS, status="completed", ticks=3, answer_latency=latency,
                             recorder_backlog={"holds": 2, "held_s": 0.4})
    a = _events_written(tmp_path, "a", zero + [finished], [])
    # b: the t = 0 events written once the run is a second past them (release), the rest at the flush
    b = _events_written(tmp_path, "b", zero[::-1] + [finished], [0, 500 * MS, 900 * MS, 2_000 * MS])
    assert a == b and len(a) == 5
    last = ev.parse_event(string_from_cdr(a[-1]))
    assert last == {"source": "sim", "event": ev.RUN_FINISHED, "stamp_ns": 3 * MS, "t": 0.003,
                    "status": "completed", "ticks": 3}
    assert ev.without_wall_clock(zero[0]) is zero[0]


# -------------------------------------------------------------------------------- a recorder short of CPU
def _status(bag: Path) -> dict:
    custom = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]["custom_data"]
    return parse_metadata_json(custom["panda_bench_status"])


def _wait_for_line(log: Path, text: str, proc, timeout: float = 180.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if log.exists() and text in log.read_text():
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError(f"no '{text}' in {log}")


def _assert_every_tick_recorded(bag: Path, ticks: int) -> None:
    from panda_bench_analysis.bag import load_bag

    run = load_bag(bag)
    assert not run.truncated and run.t.size == ticks
    assert (np.diff(run.stamp_ns) == MS).all() and run.stamp_ns[0] == 0


def run_with_stopped_recorder(tmp_path: Path, lockstep_timeout: str, until: str):
    """A graph run (the test_faults task, ~9.5 s of sim time) whose recorder is stopped (SIGSTOP) once the run
    steps and continued once the sim's log says ``until``: (launcher, stdout, stderr, bag)."""
    task = tmp_path / "load.yaml"
    task.write_text(TASK)
    proc = launcher("run", "--controller", "aic", "--task", str(task), "--out", str(tmp_path),
                    "--lockstep-timeout", lockstep_timeout, "--no-twin", "--quiet")
    bag = tmp_path / "aic-load"
    recorder = wait_for_ticks(bag, proc)["recorder_node"]
    os.kill(recorder, signal.SIGSTOP)
    try:
        _wait_for_line(tmp_path / "logs" / "aic-load" / "sim_node.log", until, proc)
    finally:
        os.kill(recorder, signal.SIGCONT)
    out, err = proc.communicate(timeout=300)
    return proc, out, err, bag


def test_a_stopped_recorder_holds_the_run_back_and_loses_nothing(tmp_path):
    """Stopped until the sim says it waits for it, the recorder holds the run back (before, the sim's keep-all
    writers filled and its publish failed); continued, the run goes on and completes with every tick."""
    proc, out, err, bag = run_with_stopped_recorder(tmp_path, "60", "waiting for the recorder")
    assert proc.returncode == 0 and "completed" in out, out + err
    status = _status(bag)
    assert status["status"] == "completed" and "recorder_missing" not in status
    assert status["recorder_backlog"]["holds"] >= 1  # wall clock: in the status, not in /events
    _assert_every_tick_recorded(bag, status["ticks"])


def test_a_recorder_without_progress_fails_the_run_with_the_reason_and_loses_nothing(tmp_path):
    """Stopped for longer than the lockstep timeout, the recorder fails the run with the reason; continued, it
    writes every tick the run had and the sim's verdict."""
    proc, out, err, bag = run_with_stopped_recorder(tmp_path, "1.0", "the recorder fell behind")
    assert proc.returncode == 1 and "the recorder fell behind and made no progress" in out, out + err
    status = _status(bag)
    assert status["status"] == "failed" and "the recorder fell behind" in status["reason"]
    assert "recorder_missing" not in status
    _assert_every_tick_recorded(bag, status["ticks"])


# ----------------------------------------------------------------------------- graph runs side by side
def topic_hashes(out: Path) -> dict[str, dict[str, str]]:
    """run → topic → SHA-256 over that topic's messages (log time and payload) in the file's order."""
    runs = {}
    for mcap in sorted(out.glob("*/*.mcap")):
        hashes: dict = {}
        with mcap.open("rb") as f:
            for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
                h = hashes.setdefault(channel.topic, hashlib.sha256())
                h.update(message.log_time.to_bytes(8, "little"))
                h.update(message.data)
        runs[mcap.parent.name] = {topic: h.hexdigest() for topic, h in hashes.items()}
    return runs


def test_eight_graph_runs_at_once_write_the_bags_of_one_at_a_time(tmp_path):
    """A study of 8 short graph runs with --jobs 8 (on this machine's cores) and with --jobs 1. Compared per
    run: every topic's messages, /events included, as (log time, payload bytes) in the order the file holds
    them (one SHA-256 per topic), and the configuration in the metadata. Not compared: the interleaving of
    topics in the file (the order DDS delivered two writers' messages) and the bag's status, whose
    answer_latency and recorder_backlog are wall clock (events.WALL_CLOCK_FIELDS)."""
    path = write_study(tmp_path, "controllers: [aic, mrac, joint_position_controller, computed_torque_controller]\n"
                                 "tasks: [pick_and_place]\nscenarios: [sensor_noise]\nseeds: 2\n")
    bags = {}
    for jobs in (8, 1):
        out = tmp_path / f"jobs{jobs}"
        result = cli("study", str(path), "--out", str(out), "--engine", "graph", "--jobs", str(jobs),
                     "--duration", "0.3", "--quiet", timeout=1200)
        assert result.returncode == 0, result.stdout + result.stderr
        bags[jobs] = topic_hashes(out)
    assert len(bags[1]) == 8 and "/events" in next(iter(bags[1].values()))
    assert bags[8] == bags[1]
    for run in bags[1]:
        configs = [yaml.safe_load((tmp_path / f"jobs{j}" / run / "metadata.yaml").read_text())
                   ["rosbag2_bagfile_information"]["custom_data"]["panda_bench"] for j in (8, 1)]
        assert configs[0] == configs[1], run

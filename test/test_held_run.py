"""Analysis where the run is (#23): a run held in memory gives the analysis what its bag gives.

The in-process engine hands a HeldRun everything it writes to the bag; its RunData must equal the bag's
read back by load_bag, field by field and bit for bit, and so must the metrics (result_metrics) — on exact
and noisy sensors (ground truth), with pushes, and for a run that fails. A run analysed without a bag
(the tuner's runs) carries the same metrics as the recorded one and writes no file.
"""
from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from panda_bench_analysis.analysis import result_metrics
from panda_bench_analysis.bag import load_bag
from panda_bench_tasks.engine import run_inprocess
from panda_bench_tasks.held_run import HeldRun
from panda_bench_tasks.run_model import RunSpec, prepare
from panda_bench_tasks.runner import run_one

ARRAYS = ("stamp_ns", "t", "q", "qd", "tau", "command_t", "command", "q_measured", "qd_measured")
PLAIN = ("path", "name", "config", "status", "events", "disturbances", "topic_counts", "missing_topics",
         "warnings", "truncated", "truth")

CASES = {
    # exact sensors, the compiled tick
    "ideal": dict(controller="computed_torque_controller", task="pick_and_place", duration=2.0),
    # noisy sensors: the truth is its own topic; fci, rate limit; a push in the task
    "realistic-push": dict(controller="aic", task="reach_and_push", scenario="realistic"),
    # randomized pushes drawn from the seed, on the general loop's push ticks
    "pushes": dict(controller="mrac", task="pick_and_place", scenario="realistic_pushes", seed=3, duration=16.0),
    # a run that fails: a 200 kN push makes the simulation diverge
    "failing": dict(controller="joint_position_controller", task="DIVERGING", scenario="realistic"),
}
DIVERGING = """description: a push the simulation cannot take
poses:
  initial: [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966, 0.7853981633974483]
  place: [0.2, -0.5, 0.0, -2.2, 0.0, 1.7, 0.7853981633974483]
sequence: [initial, place]
move_time: 1.0
dwell: 0.5
disturbances:
  - {link: panda_link7, start: 0.9, duration: 0.5, force: [0, 200000, 0]}
"""


def case_spec(tmp_path, case: str, **changes) -> RunSpec:
    options = dict(CASES[case])
    if options["task"] == "DIVERGING":
        (tmp_path / "diverging.yaml").write_text(DIVERGING)
        options["task"] = str(tmp_path / "diverging.yaml")
    return RunSpec(**{"engine": "inprocess", "out": tmp_path, "name": case, "quiet": True, **options, **changes})


def held_and_bag(tmp_path, case: str):
    spec = case_spec(tmp_path, case)
    config = prepare(spec)
    held = HeldRun(spec.bag_path, config)
    result = run_inprocess(spec, config, None, held)
    return result, held.run_data(), load_bag(result.bag)


def same(a, b) -> bool:
    """Equal, NaN equal to NaN (metrics hold NaN for what is undefined)."""
    return json.dumps(a, sort_keys=True, default=str) == json.dumps(b, sort_keys=True, default=str)


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_held_run_is_the_bag_read_back(tmp_path, case):
    result, mem, disk = held_and_bag(tmp_path, case)
    assert result.status == ("failed" if case == "failing" else "completed"), result.reason
    for name in ARRAYS:
        a, b = getattr(mem, name), getattr(disk, name)
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b), name
    for name in PLAIN:
        assert getattr(mem, name) == getattr(disk, name), name
    ref_a, ref_b = mem.reference, disk.reference
    assert np.array_equal(ref_a.times, ref_b.times) and np.array_equal(ref_a.positions, ref_b.positions)
    assert ref_a.interpolation == ref_b.interpolation
    assert mem.controller_states.keys() == disk.controller_states.keys() and mem.controller_states
    for topic, state in mem.controller_states.items():
        other = disk.controller_states[topic]
        assert state.labels == other.labels and np.array_equal(state.t, other.t)
        assert np.array_equal(state.values, other.values)
    assert same(result_metrics(mem), result_metrics(disk))
    if case == "realistic-push":
        assert mem.truth and len(mem.disturbances) == 1 and not np.array_equal(mem.q, mem.q_measured)
    if case == "pushes":
        assert len(mem.disturbances) >= 2


def test_a_run_analysed_without_a_bag_carries_the_recorded_runs_metrics(tmp_path):
    spec = case_spec(tmp_path, "realistic-push", name="kept", analyze=True)
    recorded = run_one(spec)
    unrecorded = run_one(replace(spec, name="held", record=False))
    assert recorded.status == unrecorded.status == "completed"
    assert not (tmp_path / "held").exists() and unrecorded.bag == ""
    assert unrecorded.compiled_ticks == recorded.compiled_ticks > 0  # the compiled tick, with or without a bag
    assert "error" not in unrecorded.metrics
    assert same(unrecorded.metrics, recorded.metrics)
    assert same(recorded.metrics, result_metrics(load_bag(recorded.bag)))
    summary = unrecorded.metrics["summary"]
    assert summary["pushes"] == 1 and np.isfinite(summary["rmse_rad"])
    assert len(unrecorded.metrics["q_lowest"]) == len(unrecorded.metrics["q_highest"]) == 7
    assert "metrics" not in replace(recorded, metrics=None).as_dict()  # a study's summary stays as it was


def test_a_failed_run_is_not_analysed(tmp_path):
    result = run_one(case_spec(tmp_path, "failing", analyze=True, record=False))
    assert result.status == "failed" and "diverged" in result.reason and result.metrics is None

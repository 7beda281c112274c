"""The in-process engine's compiled ticks (engine._FastTicks) against its general loop: same bags, same failures."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from panda_bench_controllers.base import Controller
from panda_bench_controllers.registry import CONTROLLERS
from panda_bench_tasks import engine
from panda_bench_tasks.launcher import RunSpec, run_one

TASK = """
description: two moves and a push
poses:
  initial: [0.0, -0.7853981633974483, 0.0, -2.356194490192345, 0.0, 1.5707963267948966, 0.7853981633974483]
  place: [0.2, -0.5, 0.0, -2.2, 0.0, 1.7, 0.7853981633974483]
sequence: [initial, place, initial]
move_time: 0.6
dwell: 0.3
disturbances:
  - {link: panda_link7, start: 0.7, duration: 0.1, force: [0, 30, 0]}
"""


def messages(bag) -> dict[str, list[tuple[int, bytes]]]:
    with AnyReader([Path(bag)]) as reader:
        out: dict[str, list] = {}
        for conn, t, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t, bytes(raw)))
    return out


def run_both(tmp_path, monkeypatch, controller: str, block: int | None = None, reset=None):
    """(result, messages) of the run with the compiled ticks and with the general loop only."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    task = tmp_path / "task.yaml"
    task.write_text(TASK)
    out = {}
    for path in ("fast", "general"):
        if reset is not None:
            reset()
        with monkeypatch.context() as m:
            segments = []
            if path == "general":
                m.setattr(engine._FastTicks, "for_run", classmethod(lambda *a: None))
            else:
                real_run = engine._FastTicks.run
                m.setattr(engine._FastTicks, "run", lambda self, *a: (segments.append(a), real_run(self, *a)))
            if block:  # small blocks: segments end at block boundaries too
                m.setattr(engine, "BLOCK_TICKS", block)
            spec = RunSpec(controller, str(task), out=tmp_path / path, engine="inprocess", quiet=True)
            result = run_one(spec)
            out[path] = (result, messages(result.bag))
            out[path + "_segments"] = segments
    return out


@pytest.mark.parametrize("controller", list(CONTROLLERS))
def test_compiled_ticks_write_the_general_loops_bag(tmp_path, monkeypatch, controller):
    runs = run_both(tmp_path, monkeypatch, controller, block=333)
    (fast, fast_msgs), (general, general_msgs) = runs["fast"], runs["general"]
    compiled = CONTROLLERS[controller].compiled_law is not Controller.compiled_law
    assert bool(runs["fast_segments"]) == compiled  # laws with a compiled law run compiled segments
    assert fast.status == general.status == "completed"
    assert fast_msgs.keys() == general_msgs.keys()
    for topic in fast_msgs:
        assert fast_msgs[topic] == general_msgs[topic], topic
    assert len(fast_msgs["/joint_states"]) == 2100


@pytest.mark.parametrize("controller", ["joint_position_controller", "joint_velocity_controller"])
def test_divergence_inside_compiled_ticks_fails_as_the_general_loop(tmp_path, monkeypatch, controller):
    import pybullet

    real = pybullet.getJointStates
    calls = {"n": 0}

    def blows_up(*args, **kwargs):  # the 400th state read (inside a compiled segment) has a NaN position
        calls["n"] += 1
        states = real(*args, **kwargs)
        if calls["n"] >= 400:
            states = ((float("nan"),) + tuple(states[0][1:]),) + tuple(states[1:])
        return states

    monkeypatch.setattr(pybullet, "getJointStates", blows_up)
    runs = run_both(tmp_path, monkeypatch, controller, reset=lambda: calls.update(n=0))
    (fast, fast_msgs), (general, general_msgs) = runs["fast"], runs["general"]
    assert runs["fast_segments"] and fast.status == general.status == "failed"
    assert "simulation diverged at physics step" in fast.reason and "panda_joint1" in fast.reason
    assert fast.reason == general.reason
    assert fast_msgs == general_msgs


def test_a_non_finite_command_is_recorded_and_refused():
    n = 7
    plant_rows = np.zeros((11, n))
    plant_rows[1] = 87.0
    plant_rows[0] = 1.5  # the applied effort of the previous tick
    rows, stamps = np.zeros((4, 4, n)), np.zeros(4, dtype=np.int64)
    tau = np.arange(n, dtype=float)
    tau[3] = np.nan
    ok, torques = engine._record_and_command(2, 5_000_000, np.ones(n), np.zeros(n), tau, plant_rows, rows, stamps)
    assert not ok and torques == (0.0,) * n
    assert stamps[2] == 5_000_000 and np.array_equal(rows[2, 3], tau, equal_nan=True)
    np.testing.assert_array_equal(plant_rows[0], 1.5)  # nothing applied
    tau[3] = 500.0
    ok, torques = engine._record_and_command(3, 6_000_000, np.ones(n), np.zeros(n), tau, plant_rows, rows, stamps)
    assert ok and plant_rows[0][3] == 87.0 and torques[3] == 87.0  # clamped; no losses in these rows

"""The in-process engine's compiled ticks (engine._FastTicks) against its general loop: same bags, same failures."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from panda_bench_controllers.base import Controller
from panda_bench_controllers.registry import CONTROLLERS
from panda_bench_sim.core import FAST_TICK_ROWS, ROW_APPLIED, ROW_COMMAND, ROW_LIMIT
from panda_bench_tasks import engine
from panda_bench_tasks.run_model import RunSpec
from panda_bench_tasks.runner import run_one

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


def run_both(tmp_path, monkeypatch, controller: str, block: int | None = None, reset=None, gains_file=None,
             scenario: str = "ideal", seed: int = 0, duration: float | None = None, physics: str | None = None):
    """(result, messages) of the run with the compiled ticks and with the general loop only, and under
    ``<path>_segments`` the (start, next tick) of every compiled segment (one may end before its stop, with a
    scenario's noise block)."""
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

                def run(self, start, stop, period_ns, real_run=real_run, segments=segments):
                    try:
                        real_run(self, start, stop, period_ns)
                    finally:  # the ticks the segment ran
                        segments.append((start, self.next_tick))

                m.setattr(engine._FastTicks, "run", run)
            if block:  # small blocks: segments end at block boundaries too
                m.setattr(engine, "BLOCK_TICKS", block)
            spec = RunSpec(controller, str(task), out=tmp_path / path, engine="inprocess", quiet=True,
                           gains_file=gains_file, scenario=scenario, seed=seed, duration=duration, physics=physics)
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


@pytest.mark.parametrize("controller, scenario", [("joint_position_controller", "ideal"),
                                                  ("joint_velocity_controller", "ideal"),
                                                  ("joint_position_controller", "realistic"),  # the scenario tick
                                                  ("joint_position_controller", "delay")])
def test_divergence_inside_compiled_ticks_fails_as_the_general_loop(tmp_path, monkeypatch, controller, scenario):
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
    runs = run_both(tmp_path, monkeypatch, controller, reset=lambda: calls.update(n=0), scenario=scenario)
    (fast, fast_msgs), (general, general_msgs) = runs["fast"], runs["general"]
    assert runs["fast_segments"] and fast.status == general.status == "failed"
    assert "simulation diverged at physics step" in fast.reason and "panda_joint1" in fast.reason
    assert fast.reason == general.reason
    assert fast_msgs == general_msgs


def test_a_non_finite_command_is_recorded_and_refused():
    n = 7
    plant_rows = np.zeros((FAST_TICK_ROWS, n))
    plant_rows[ROW_LIMIT] = 87.0
    plant_rows[ROW_APPLIED] = 1.5  # the applied effort of the previous tick
    rows, stamps = np.zeros((4, 4, n)), np.zeros(4, dtype=np.int64)
    tau = np.arange(n, dtype=float)
    tau[3] = np.nan
    status, torques = engine.tick_finish(2, 5_000_000, np.ones(n), np.zeros(n), tau, plant_rows, rows, stamps)
    assert status == engine.TICK_BAD_COMMAND and torques == (0.0,) * n
    assert stamps[2] == 5_000_000 and np.array_equal(rows[2, 3], tau, equal_nan=True)
    assert np.array_equal(plant_rows[ROW_COMMAND], tau, equal_nan=True)
    np.testing.assert_array_equal(plant_rows[ROW_APPLIED], 1.5)  # nothing applied
    tau[3] = 500.0
    status, torques = engine.tick_finish(3, 6_000_000, np.ones(n), np.zeros(n), tau, plant_rows, rows, stamps)
    assert status == engine.TICK_OK
    assert plant_rows[ROW_APPLIED][3] == 87.0 and torques[3] == 87.0  # clamped; no losses in these rows


THROWAWAY_LAW = '''
"""A throwaway built-in: a PD law on the reference, compiled, in its own module as a built-in would be."""
import numpy as np

from panda_bench_controllers.base import NONNEG, Controller, ParamSpec, goal_into, joint_vector, per_joint
from panda_bench_sim.contract.compiled import njit

W_KP, W_KD, W_E, W_REF, W_FLAGS = 0, 1, 2, 3, 6


@njit(cache=True)
def throwaway_pd_law(t, q, qd, coef, ktimes, work):
    goal_into(coef, ktimes, t, work[W_FLAGS, 0] != 0.0, work[W_REF:W_REF + 3])
    out = np.empty(q.shape[0])
    for j in range(q.shape[0]):
        work[W_E, j] = work[W_REF, j] - q[j]
        out[j] = work[W_KP, j] * work[W_E, j] + work[W_KD, j] * (work[W_REF + 1, j] - qd[j])
    return out


class ThrowawayPd(Controller):
    name = "throwaway_pd"
    COMMAND_INTERFACE = "effort"
    PARAMETERS = {"kp": ParamSpec(joint_vector(400, 400, 400, 400, 100, 100, 40), "P gain", NONNEG),
                  "kd": ParamSpec(joint_vector(40, 40, 40, 40, 8, 8, 4), "D gain", NONNEG)}

    def _on_configure(self, v):
        self._work = np.zeros((7, 7))
        self._work[W_KP], self._work[W_KD] = v["kp"], v["kd"]

    def _on_activate(self, t, q, qd):
        self._work[W_E] = 0.0

    def compiled_law(self):
        coef, ktimes, velocity_given = self._reference_arrays()
        self._work[W_FLAGS, 0] = velocity_given
        return throwaway_pd_law, (coef, ktimes, self._work)

    def _compute(self, t, q, qd):
        law, args = self.compiled_law()
        return law(t, q, qd, *args)

    def _labels(self):
        return per_joint("error")

    def state_values(self):
        return self._work[W_E].copy()
'''


def test_a_new_compiled_law_runs_in_the_fast_tick_with_its_module_gain_file_and_registry_line(tmp_path, monkeypatch):
    """Adding a built-in law: its own module, its gain file, one registry line; engine.py is not touched, and
    the law runs in the compiled tick, writing the general loop's bag bit for bit."""
    import importlib
    import sys

    (tmp_path / "throwaway_law_module.py").write_text(THROWAWAY_LAW)
    monkeypatch.syspath_prepend(str(tmp_path))
    module = importlib.import_module("throwaway_law_module")
    monkeypatch.setitem(sys.modules, "throwaway_law_module", module)  # gone again after the test
    gains = tmp_path / "throwaway_pd.yaml"
    gains.write_text("controller_node:\n  ros__parameters:\n    controller: throwaway_pd\n"
                     "    kp: [500.0, 500.0, 500.0, 500.0, 120.0, 120.0, 50.0]\n")
    monkeypatch.setitem(CONTROLLERS, "throwaway_pd", module.ThrowawayPd)  # the registry line
    runs = run_both(tmp_path, monkeypatch, "throwaway_pd", gains_file=str(gains))
    (fast_result, fast), (general_result, general) = runs["fast"], runs["general"]
    assert fast_result.status == general_result.status == "completed", fast_result.reason
    fast_segments = runs["fast_segments"]
    assert fast_segments and not runs["general_segments"]
    assert sum(stop - start for start, stop in fast_segments) > 1500  # most of the 2100 ticks compiled
    assert engine.compiled_tick_for(module.throwaway_pd_law) is not None
    assert fast == general
    assert "/throwaway_pd/state" in fast and len(fast["/joint_states"]) == 2100

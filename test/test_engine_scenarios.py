"""The in-process engine's compiled ticks on every shipped scenario against its general loop: the sensor model,
the actuation (delay, torque noise, command filter, rate limit) and the fci interface inside the compiled tick,
with the general loop's noise draws, so the bags are the same bit for bit (engine._FastTicks, scenario tick)."""
from __future__ import annotations

import numpy as np
import pytest
from test_engine_fast import run_both as run_fast_and_general

from panda_bench_controllers.registry import CONTROLLERS
from panda_bench_sim import scenario as sc
from panda_bench_sim.contract.config import data_dir
from panda_bench_sim.contract.panda import READY_POSE
from panda_bench_sim.core import ROW_APPLIED, ROW_COMMAND, ROW_Q, ROW_QD, PandaPlant, load_preset
from panda_bench_tasks import engine

# Every shipped scenario whose ticks compile (ideal: test_engine_fast); mismatch and payload take the plain tick
# (they change the URDF and the losses only), the others the scenario tick.
COMPILED = ("sensor_noise", "delay", "mismatch", "payload", "realistic", "realistic_raw",
            "realistic_libfranka", "realistic_pushes")
NOISY = {"sensor_noise", "realistic", "realistic_raw", "realistic_libfranka", "realistic_pushes"}
SEED = 2  # realistic_pushes' first push at 2.491 s .. 2.659 s
DURATION = {"realistic_pushes": 2.8}  # past that push (the task's own push is at 0.7 s)


def run_both(tmp_path, monkeypatch, controller: str, scenario: str, block: int = 333, reset=None):
    """{path: (result, messages, compiled segments)} of test_engine_fast's pair of runs on ``scenario``."""
    runs = run_fast_and_general(tmp_path, monkeypatch, controller, block=block, reset=reset, scenario=scenario,
                                seed=SEED, duration=DURATION.get(scenario))
    return {path: (*runs[path], runs[path + "_segments"]) for path in ("fast", "general")}


@pytest.mark.parametrize("scenario", COMPILED)
@pytest.mark.parametrize("controller", list(CONTROLLERS))
def test_compiled_scenario_ticks_write_the_general_loops_bag(tmp_path, monkeypatch, controller, scenario):
    runs = run_both(tmp_path, monkeypatch, controller, scenario)
    (fast, fast_msgs, segments), (general, general_msgs, _) = runs["fast"], runs["general"]
    assert fast.status == general.status and fast.reason == general.reason
    assert fast_msgs.keys() == general_msgs.keys()
    for topic in fast_msgs:
        assert fast_msgs[topic] == general_msgs[topic], topic
    # The compiled path ran most ticks (all but the first, the pushes' and the events'), the general loop none.
    ticks = len(fast_msgs["/joint_states"])
    assert segments and general.compiled_ticks == 0
    assert fast.compiled_ticks > 0.85 * ticks, (fast.compiled_ticks, ticks)
    assert ("/ground_truth/joint_states" in fast_msgs) == (scenario in NOISY)
    if fast.status == "completed":
        assert ticks == 1000 * (DURATION.get(scenario) or 2.1)


EVERYTHING = """
description: every sensor and actuation effect at once (no shipped scenario has torque noise or both noises)
interface: {interface}
sensors:
  position_noise_std: [1.0e-4, 2.0e-4, 1.0e-4, 2.0e-4, 1.0e-4, 2.0e-4, 1.0e-4]
  velocity_noise_std: 3.0e-3
  position_resolution: 1.0e-5
actuation:
  delay_ticks: 3
  torque_noise_std: 0.2
  command_filter_hz: 200.0
  torque_rate_limit: 2000.0
"""


@pytest.mark.parametrize("interface", ["raw", "fci"])
@pytest.mark.parametrize("controller", ["joint_impedance_controller", "mrac"])
def test_every_effect_at_once_on_the_compiled_tick(tmp_path, monkeypatch, controller, interface):
    path = tmp_path / "everything.yaml"
    path.write_text(EVERYTHING.format(interface=interface))
    runs = run_both(tmp_path, monkeypatch, controller, str(path))
    (fast, fast_msgs, _), (general, general_msgs, _) = runs["fast"], runs["general"]
    assert fast.status == general.status == "completed", fast.reason
    assert fast_msgs == general_msgs
    assert fast.compiled_ticks > 0.85 * len(fast_msgs["/joint_states"])


def test_franka_strict_keeps_the_general_loop(tmp_path, monkeypatch):
    """Reflexes (the robot's check of its limits every tick, with the flange's speed) are not compiled."""
    runs = run_both(tmp_path, monkeypatch, "joint_position_controller", "franka_strict")
    (fast, fast_msgs, segments), (_, general_msgs, _) = runs["fast"], runs["general"]
    assert not segments and fast.compiled_ticks == 0
    assert fast_msgs == general_msgs


def test_the_pushed_run_switches_between_compiled_and_general_ticks(tmp_path, monkeypatch):
    """Segments end at the pushes (general ticks while a wrench is held) and at every noise block: the runtimes'
    state (estimate, delay line, rate limit, noise rows) crosses each switch."""
    runs = run_both(tmp_path, monkeypatch, "computed_torque_controller", "realistic_pushes", block=1000)
    (fast, fast_msgs, segments), (_, general_msgs, _) = runs["fast"], runs["general"]
    assert fast_msgs == general_msgs
    assert any(b == 1024 for _, b in segments)  # the first noise block (drawn on tick 0) ends a segment
    assert any(b == 2491 for _, b in segments)  # the drawn push starts on tick 2491 ...
    assert not any(a < 2660 and b > 2491 for a, b in segments)  # ... and its ticks run in the general loop
    assert any(a == 2660 for a, _ in segments)  # the compiled ticks go on after its end
    assert fast.compiled_ticks == sum(b - a for a, b in segments)


# ------------------------------------------------------------------------------ the kernels on their own
def test_noise_drawn_in_blocks_is_the_sequence_drawn_at_once():
    """numpy's Generator gives the same normals in one call as in calls of block size (the property that lets a
    runtime draw its noise ahead, in blocks, for the general loop and the compiled tick alike)."""
    bulk = sc.stream(7, "torque_noise").standard_normal((3 * sc.NOISE_BLOCK, 7))
    rng = sc.stream(7, "torque_noise")
    blocks = np.vstack([rng.standard_normal((sc.NOISE_BLOCK, 7)) for _ in range(3)])
    assert np.array_equal(bulk, blocks)


def _runtimes(name: str):
    model = sc.load_scenario(name)
    limit = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
    sensors = None if model.sensors.exact else sc.SensorRuntime(model.sensors, 5, 0.001)
    actuation = None if model.actuation.exact else sc.ActuationRuntime(model.actuation, 5, 0.001, limit)
    return sensors, actuation, limit


@pytest.mark.parametrize("name", ["sensor_noise", "realistic"])
def test_measure_into_is_the_sensor_runtime_bit_for_bit(name):
    """Over 2500 ticks (three noise blocks), handing the state to the compiled kernel and back at odd ticks."""
    reference, _, _ = _runtimes(name)
    compiled, _, _ = _runtimes(name)
    rng = np.random.default_rng(1)
    arrays = sc.compiled_arrays(0)
    runtime, counts, noise = arrays
    left = 0
    for tick in range(2500):
        q, qd = rng.normal(size=7), rng.normal(size=7)
        want = reference.measure(q, qd)
        if tick % 97 < 60:  # the general loop's own call
            if left:  # the state goes back to the runtime
                compiled.adopt_compiled(runtime, counts)
                left = 0
            got = compiled.measure(q, qd)
        else:
            if not left:
                counts[:] = 0
                left = compiled.to_compiled(runtime, counts, noise)
            got = (np.empty(7), np.empty(7))
            sc.measure_into(q, qd, runtime, counts, noise, *got)
            left -= 1
            if not left:  # the block is used up: back to the runtime, which draws the next
                compiled.adopt_compiled(runtime, counts)
        assert np.array_equal(want[0], got[0]) and np.array_equal(want[1], got[1]), tick


@pytest.mark.parametrize("name", ["delay", "realistic", "realistic_libfranka"])
@pytest.mark.parametrize("with_noise", [False, True])
def test_actuate_into_is_the_actuation_runtime_bit_for_bit(name, with_noise):
    model = sc.load_scenario(name).actuation
    if with_noise:  # torque noise on top (no shipped scenario has it alone): the block's rows
        import dataclasses

        model = dataclasses.replace(model, torque_noise_std=np.full(7, 0.5))
    limit = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
    reference = sc.ActuationRuntime(model, 5, 0.001, limit)
    compiled = sc.ActuationRuntime(model, 5, 0.001, limit)
    rng = np.random.default_rng(2)
    runtime, counts, noise = sc.compiled_arrays(model.delay_ticks)
    previous = np.zeros(7)
    left = 0
    for tick in range(2500):
        tau = rng.normal(scale=30.0, size=7)
        want = reference.apply(tau.copy(), previous)
        if tick % 89 < 40:
            if left:
                compiled.adopt_compiled(runtime, counts)
                left = 0
            got = compiled.apply(tau.copy(), previous)
        else:
            if not left:
                counts[:] = 0
                left = compiled.to_compiled(runtime, counts, noise)
            got = np.empty(7)
            sc.actuate_into(tau, previous, limit, runtime, counts, noise, got)
            left -= 1
            if not left:
                compiled.adopt_compiled(runtime, counts)
        assert np.array_equal(want, got), tick
        previous = np.clip(want, -limit, limit)


@pytest.mark.parametrize("name", ["realistic", "realistic_libfranka", "delay", "sensor_noise"])
def test_plant_arrays_round_trip_and_the_scenario_tick_sets_the_plants_effort(name):
    """fast_tick_scenario / adopt_fast_tick_scenario leave the plant as it was; scenario_tick_finish applies a
    command as set_effort does (fci: the internal model's gravity and friction at the true state)."""
    scenario = sc.load_scenario(name)
    plants = [PandaPlant(load_preset("gaz2019"), 0.001, scenario=scenario, seed=1, control_period=0.001)
              for _ in range(2)]
    try:
        rng = np.random.default_rng(3)
        for p in plants:
            p.reset(READY_POSE + 0.1)
            p.step(5)
        reference, plant = plants
        rows = plant.fast_tick_rows()
        runtime, counts, noise, left = plant.fast_tick_scenario()
        assert left > 0
        block = np.zeros((10, 4, 7))
        for i in range(10):
            tau = rng.normal(scale=20.0, size=7)
            want = reference.set_effort(tau)
            status, torques = engine.scenario_tick_finish(i, tau, rows, runtime, counts, noise, block)
            assert status == engine.TICK_OK
            assert np.array_equal(rows[ROW_APPLIED], want) and np.array_equal(block[i, 3], tau)
        plant.adopt_fast_tick(rows, plant.steps, True)
        plant.adopt_fast_tick_scenario(runtime, counts)
        tau = rng.normal(size=7)
        assert np.array_equal(plant.set_effort(tau), reference.set_effort(tau))  # the state crossed back
        assert np.array_equal(rows[ROW_Q], reference.state()[0]) and np.array_equal(rows[ROW_QD], reference.state()[1])
    finally:
        for p in plants:
            p.close()


def test_a_non_finite_command_leaves_the_scenario_runtime_alone():
    scenario = sc.load_scenario("delay")
    plant = PandaPlant(load_preset("gaz2019"), 0.001, scenario=scenario, seed=1, control_period=0.001)
    try:
        plant.reset(READY_POSE)
        rows = plant.fast_tick_rows()
        runtime, counts, noise, _ = plant.fast_tick_scenario()
        before = runtime.copy(), counts.copy(), rows[ROW_APPLIED].copy()
        tau = np.ones(7)
        tau[2] = np.inf
        status, torques = engine.scenario_tick_finish(0, tau, rows, runtime, counts, noise, np.zeros((1, 4, 7)))
        assert status == engine.TICK_BAD_COMMAND and torques == (0.0,) * 7
        assert np.array_equal(rows[ROW_COMMAND], tau)  # the engine names the bad joints from it
        assert np.array_equal(runtime, before[0]) and np.array_equal(counts, before[1])
        assert np.array_equal(rows[ROW_APPLIED], before[2])
    finally:
        plant.close()


def test_the_compiled_path_is_the_scenario_tick_only_where_it_compiles():
    """Which plants compile their ticks (PandaPlant.compiles_ticks) and which tick they take, for every shipped
    scenario."""
    shipped = {p.stem for p in data_dir("config").joinpath("scenarios").glob("*.yaml")}
    assert shipped == set(COMPILED) | {"ideal", "franka_strict"}
    preset = load_preset("gaz2019")
    for name in sorted(shipped):
        plant = PandaPlant(preset, 0.001, scenario=sc.load_scenario(name), seed=0, control_period=0.001)
        try:
            assert plant.compiles_ticks() == (name != "franka_strict"), name
            assert plant.steps_plainly() == (name in ("ideal", "mismatch", "payload")), name
        finally:
            plant.close()
    soft = PandaPlant(load_preset("gazebo_reference"), 0.001, scenario=sc.load_scenario("realistic_raw"))
    try:
        assert not soft.compiles_ticks()  # Gazebo's soft clamp depends on the state every physics step
    finally:
        soft.close()

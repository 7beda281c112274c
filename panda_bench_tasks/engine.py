"""The in-process engine: plant core, controller core, the shared sampler and the task schedule in one loop.

No DDS: the loop does what the node graph does, in the same order, with the
same cores, and writes the same bag — the same topics, types, stamps and
metadata, and in lockstep the same ``joint_states`` payloads byte for byte
(test_engine checks it against the graph for every controller). ros2_control
itself runs controllers in-process with the hardware at 1 kHz; this is that
arrangement, for fast studies (gain sweeps, repetitions).

Order of one control tick k (t = k·period), exactly as the graph's message flow:
  1. ground_truth/joint_states(t) (when the scenario's sensors are not exact) and
     joint_states(t), the measurement               (sim_node publishes)
  2. controller: activate on the first tick, update(t, q, q̇); effort_command(t)
     and, decimated, <controller>/state             (controller_node answers)
  3. plant.set_effort(τ); per physics step: due disturbances, step, clock
  4. task events whose scheduled time has come      (task_node on /clock)
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pybullet
from numba import typeof

from panda_bench_controllers.gains import build_controller
from panda_bench_sim import scenario as sc
from panda_bench_sim.contract import events as ev
from panda_bench_sim.contract.cdr import (
    Float64MultiArrayEncoder,
    JointStateEncoder,
    encode_clock_block,
    encode_string,
    ros_to_cdr,
)
from panda_bench_sim.contract.compiled import generated_module, njit
from panda_bench_sim.contract.config import clock_interval_steps
from panda_bench_sim.contract.messages import trajectory_from_msg, trajectory_to_msg, wrench_msg
from panda_bench_sim.contract.panda import JOINT_NAMES
from panda_bench_sim.contract.physics import physics_of
from panda_bench_sim.contract.topics import EVENTS, GROUND_TRUTH, state_topic
from panda_bench_sim.core import (
    ROW_APPLIED,
    ROW_COMMAND,
    ROW_LIMIT,
    ROW_LOSSES,
    ROW_LOSSES_END,
    ROW_Q,
    ROW_QD,
    ROW_QD_DIVERGED,
    PandaPlant,
    RunStopped,
    clamp_hard_into,
    load_preset,
    read_joint_states,
    scenario_effort_into,
)
from panda_bench_sim.dynamics import net_torques
from panda_bench_sim.pacing import Pacer
from panda_bench_sim.scenario import CT_SENSORS, measure_into

from .bag import BagWriteError, RunBag, config_event
from .run_model import RunResult
from .task import WrenchEvent, load_task, task_events

STATE_DECIMATION = 10  # as controller_node's default state_decimation
BLOCK_TICKS = 1000  # ticks buffered before the 1 kHz topics go to the bag in one block
# Watched (--live) or paced (--pace): the ticks just run go to the view and the pacer every 10 ms of sim time
# (the compiled segments end there too); the bag is written in its blocks as always.
WATCH_TICKS = 10


class _Blocks:
    """The 1 kHz topics, buffered in preallocated arrays and written in blocks: CDR encoding and MCAP
    records in bulk (one numpy operation per topic and block, ``RunBag.write_block``), the same payloads
    the per-message encoders give (test_bag_writer checks both paths byte for byte)."""

    def __init__(self, bag: RunBag | None, state_name: str, state_labels, truth: bool, block: int = BLOCK_TICKS,
                 held=None):
        # The rows go to the bag, to the run held for its analysis (a HeldRun), or both.
        self.bag, self.held, self.state_name, self.block = bag, held, state_name, block
        self._encode_clock = encode_clock_block
        self.js = JointStateEncoder(JOINT_NAMES)
        self.cmd = JointStateEncoder(JOINT_NAMES, ("effort",))
        self.state = Float64MultiArrayEncoder(("stamp",) + tuple(state_labels))
        n = len(JOINT_NAMES)
        self.stamps = np.zeros(block, dtype=np.int64)
        # Per tick: q, q̇, applied effort as published on joint_states, and the effort command.
        self.rows = np.zeros((block, 4, n))
        self.truth = np.zeros((3, block, n)) if truth else None
        self.state_rows = np.zeros((block // STATE_DECIMATION + 1, 1 + len(state_labels)))
        self.state_stamps = np.zeros(len(self.state_rows), dtype=np.int64)
        self.clock: list[int] = []
        self.n_measured = self.n_effort = self.n_state = 0
        self.live = None  # --live: a LiveView shown the ticks as they are run
        self.pacer: Pacer | None = None  # --pace: after each watch, wait for the wall clock
        self.watched = 0  # rows before this one have been shown

    def watch(self) -> None:
        """Show the rows run since the last call to the live view, then let the pacer hold the run."""
        lo, hi = self.watched, self.n_effort
        if hi <= lo:
            return
        r = self.rows
        if self.live is not None:
            pose = self.truth[0, lo:hi] if self.truth is not None else r[lo:hi, 0]
            self.live.states(self.stamps[lo:hi], r[lo:hi, 0], r[lo:hi, 1], r[lo:hi, 2], r[lo:hi, 3], pose)
        self.watched = hi
        if self.pacer is not None:
            self.pacer.wait(int(self.stamps[hi - 1]))

    def flush(self) -> None:
        if self.live is not None or self.pacer is not None:
            self.watch()
        self.watched = 0
        bag, n, m = self.bag, self.n_measured, self.n_effort
        stamps = self.stamps
        if self.held is not None:
            self.held.block(stamps, self.rows, n, m, self.truth, self.state_stamps[:self.n_state],
                            self.state_rows[:self.n_state], len(self.clock))
        if bag is None:
            self.clock.clear()
            self.n_measured = self.n_effort = self.n_state = 0
            return
        if self.truth is not None:
            t = self.truth
            bag.write_block(GROUND_TRUTH, stamps[:n], self.js.encode_block(stamps[:n], t[0, :n], t[1, :n],
                                                                                          t[2, :n]))
        r = self.rows
        bag.write_block("joint_states", stamps[:n], self.js.encode_block(stamps[:n], r[:n, 0], r[:n, 1], r[:n, 2]))
        bag.write_block("effort_command", stamps[:m], self.cmd.encode_block(stamps[:m], r[:m, 3]))
        k = self.n_state
        bag.write_block(self.state_name, self.state_stamps[:k], self.state.encode_block(self.state_rows[:k]))
        if self.clock:
            clock = np.array(self.clock, dtype=np.int64)
            bag.write_block("clock", clock, self._encode_clock(clock))
        self.clock.clear()
        self.n_measured = self.n_effort = self.n_state = 0


NO_TORQUES = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
TICK_OK, TICK_DIVERGED, TICK_BAD_COMMAND = 0, 1, 2


@njit(cache=True)
def tick_read(states, plant_rows):
    """The start of a compiled tick: the state as getJointStates returns it, copied into the plant's
    ``ROW_Q``/``ROW_QD`` rows and checked for divergence (:func:`read_joint_states`). Returns (ok, q, q̇)."""
    n = plant_rows.shape[1]
    q = np.empty(n)
    qd = np.empty(n)
    ok = read_joint_states(states, q, qd, plant_rows[ROW_QD_DIVERGED])
    for j in range(n):
        plant_rows[ROW_Q, j] = q[j]
        plant_rows[ROW_QD, j] = qd[j]
    return ok, q, qd


@njit(cache=True)
def tick_finish(i, t_ns, q, qd, tau, plant_rows, rows, stamps):
    """The end of a compiled tick, after the controller's law: the command into ``ROW_COMMAND``, the
    measurement and the command into the block at row ``i``, the command clamped (as
    ``PandaPlant.set_effort``) into the applied-effort row, and the torques for PyBullet (as
    ``PandaPlant.step``). Returns (TICK_OK, torques), or (TICK_BAD_COMMAND, _) when the command is not
    finite (row ``i`` recorded, as the general loop does)."""
    stamps[i] = t_ns
    applied = plant_rows[ROW_APPLIED]
    for j in range(q.shape[0]):
        plant_rows[ROW_COMMAND, j] = tau[j]
        rows[i, 0, j] = q[j]
        rows[i, 1, j] = qd[j]
        rows[i, 2, j] = applied[j]
        rows[i, 3, j] = tau[j]
    if not clamp_hard_into(tau, plant_rows[ROW_LIMIT], applied):
        return TICK_BAD_COMMAND, NO_TORQUES
    return TICK_OK, net_torques(plant_rows[ROW_LOSSES:ROW_LOSSES_END], applied, qd)


@njit(cache=True, inline="always")  # inlined into the generated tick: a call less per tick
def scenario_tick_read(i, t_ns, states, plant_rows, runtime, counts, noise, rows, stamps, truth):
    """The start of a compiled tick on a scenario's plant: :func:`tick_read`, then (sensors not exact) the
    truth into ``truth`` at row ``i`` and the measurement (``PandaPlant.measure``), and the measurement into
    the block at row ``i``. Returns (ok, q, q̇) as the controller gets them; nothing is written when not ok."""
    ok, q, qd = tick_read(states, plant_rows)
    if not ok:
        return ok, q, qd
    stamps[i] = t_ns
    applied = plant_rows[ROW_APPLIED]
    n = q.shape[0]
    if counts[CT_SENSORS]:
        for j in range(n):
            truth[0, i, j] = q[j]
            truth[1, i, j] = qd[j]
            truth[2, i, j] = applied[j]
        # the measurement straight into the block's row: no arrays allocated per tick
        measure_into(q, qd, runtime, counts, noise, rows[i, 0], rows[i, 1])
    else:
        for j in range(n):
            rows[i, 0, j] = q[j]
            rows[i, 1, j] = qd[j]
    for j in range(n):
        rows[i, 2, j] = applied[j]
    return ok, rows[i, 0], rows[i, 1]


@njit(cache=True, inline="always")
def scenario_tick_finish(i, tau, plant_rows, runtime, counts, noise, rows):
    """The end of a compiled tick on a scenario's plant, after the law: the command into the block at row
    ``i``, then ``PandaPlant.set_effort`` (:func:`~panda_bench_sim.core.scenario_effort_into`) and the torques
    for PyBullet from the true velocity. Returns as :func:`tick_finish` (a non-finite command goes into
    ``ROW_COMMAND`` only, the runtimes untouched, as set_effort refuses it first)."""
    for j in range(tau.shape[0]):
        rows[i, 3, j] = tau[j]
    for j in range(tau.shape[0]):
        if not np.isfinite(tau[j]):
            for m in range(tau.shape[0]):
                plant_rows[ROW_COMMAND, m] = tau[m]
            return TICK_BAD_COMMAND, NO_TORQUES
    scenario_effort_into(tau, plant_rows, runtime, counts, noise)
    return TICK_OK, net_torques(plant_rows[ROW_LOSSES:ROW_LOSSES_END], plant_rows[ROW_APPLIED], plant_rows[ROW_QD])


# A whole tick between PyBullet's state read and its torque write, in one compiled call, for one law:
# a compiled call cannot take the law as an argument at a useful cost (a dispatcher argument costs
# microseconds), so each compiled law gets this module, generated once, with the law as a global:
# the plain plant's tick and the scenario plant's (sensor model, actuation, fci), each compiled on first use.
_TICK_SOURCE = '''"""Generated by panda_bench_tasks.engine: the compiled ticks of {module}.{name}."""
from panda_bench_sim.contract.compiled import njit
from panda_bench_tasks.engine import (NO_TORQUES, TICK_DIVERGED, scenario_tick_finish, scenario_tick_read,
                                      tick_finish, tick_read)
from {module} import {name} as law


@njit(cache=True)
def compiled_tick(i, t_ns, states, coef, ktimes, work, plant_rows, rows, stamps):
    ok, q, qd = tick_read(states, plant_rows)
    if not ok:
        return TICK_DIVERGED, NO_TORQUES
    tau = law(t_ns * 1e-9, q, qd, coef, ktimes, work)
    return tick_finish(i, t_ns, q, qd, tau, plant_rows, rows, stamps)


@njit(cache=True)
def scenario_tick(i, t_ns, states, coef, ktimes, work, plant_rows, rows, stamps, runtime, counts, noise, truth):
    ok, q, qd = scenario_tick_read(i, t_ns, states, plant_rows, runtime, counts, noise, rows, stamps, truth)
    if not ok:
        return TICK_DIVERGED, NO_TORQUES
    tau = law(t_ns * 1e-9, q, qd, coef, ktimes, work)
    return scenario_tick_finish(i, tau, plant_rows, runtime, counts, noise, rows)
'''
_TICKS: dict = {}


def _tick_module(law):
    """The generated module of ``law``'s compiled ticks, or None when the law is not a module-level numba
    function (then the general loop runs it)."""
    module = _TICKS.get(law)
    if module is not None or law in _TICKS:
        return module
    func = getattr(law, "py_func", None)
    name_of, name = getattr(func, "__module__", None), getattr(func, "__qualname__", "")
    if func is None or not name_of or "." in name or getattr(sys.modules.get(name_of), name, None) is not law:
        _TICKS[law] = None
        return None
    key = f"tick_{name_of.replace('.', '_')}__{name}"
    module = generated_module(key, _TICK_SOURCE.format(module=name_of, name=name))
    _TICKS[law] = module
    return module


def compiled_tick_for(law):
    """The compiled tick of ``law`` (a compiled law, ``Controller.compiled_law``) on the plain plant, or None
    when the law is not a module-level numba function (then the general loop runs it)."""
    module = _tick_module(law)
    return None if module is None else module.compiled_tick


def scenario_tick_for(law):
    """The compiled tick of ``law`` on a scenario's plant (``PandaPlant.fast_tick_scenario``), or None as
    :func:`compiled_tick_for`."""
    module = _tick_module(law)
    return None if module is None else module.scenario_tick


def tick_entry(tick, *args):
    """``tick``'s compiled entry point for arguments of these types: called directly it skips the
    dispatcher's type resolution, which costs more than the tick's arithmetic (about 2 µs for the nested
    tuple getJointStates returns). The types are the dispatcher's own ``typeof`` of ``args``, so the entry
    point is the one a normal call would choose; it is compiled (or loaded) here if it is not yet."""
    signature = tuple(typeof(a) for a in args)
    if signature not in tick.overloads:
        tick.compile(signature)
    return tick.overloads[signature].entry_point


class _FastTicks:
    """Ticks of a run without events, held wrenches or block flushes, in one compiled call per tick:
    what sim_node, controller_node and the recorder do, with the same kernels (the state read, the
    sensor model, the controller's law, the actuation, the clamp, the losses), so the bag is the same bit
    for bit.

    Only for a compiled law (``Controller.compiled_law``) on a plant whose tick compiles
    (``PandaPlant.compiles_ticks``: the hard effort clamp, no gravity compensation option, no reflexes, no
    held wrench), one physics step per control tick, with recording on (the studies' case). The plain
    plant (``PandaPlant.steps_plainly``) takes the law's plain tick; a scenario's sensor model, actuation
    (delay, torque noise, command filter, rate limit) and fci interface take its scenario tick, on the
    scenario runtimes' state and noise blocks (``PandaPlant.fast_tick_scenario``). The general loop does
    everything else (plugins, reflexes, Gazebo's soft clamp, the ticks of events and pushes).
    """

    def __init__(self, plant: PandaPlant, core, blocks: _Blocks, law):
        self.plant, self.core, self.blocks = plant, core, blocks
        self.tick, self.scenario_tick = compiled_tick_for(law), scenario_tick_for(law)
        self.plant_rows = plant.fast_tick_rows()
        self._kernel = self._scenario_kernel = None
        self._scenario_arrays = None
        # Where the scenario tick writes the truth when the sensors are exact (nothing is written there).
        self._no_truth = np.zeros((3, 1, self.plant_rows.shape[1]))
        self.ticks = 0  # compiled ticks run (RunResult.compiled_ticks)

    @classmethod
    def for_run(cls, plant: PandaPlant, core, blocks, substeps: int):
        compiled = core.compiled_law()
        if blocks is None or compiled is None or substeps != 1 or not plant.compiles_ticks():
            return None
        return None if compiled_tick_for(compiled[0]) is None else cls(plant, core, blocks, compiled[0])

    def run(self, start: int, stop: int, period_ns: int) -> None:
        """Ticks ``start`` .. ``stop`` − 1 (or fewer: a scenario's segment ends with its noise blocks), one
        compiled call a tick around PyBullet's three; the plant holds the state after the last one. On a
        failure, ``steps_done`` and ``next_tick`` say how far it got, as the general loop counts (the failing
        tick is ``next_tick``); after a segment, ``next_tick`` is the tick to go on with."""
        plant, core, blocks = self.plant, self.core, self.blocks
        _, (coef, ktimes, work) = core.compiled_law()
        plant_rows, rows, stamps = plant.fast_tick_rows(self.plant_rows), blocks.rows, blocks.stamps
        state_rows, state_stamps, state_values = blocks.state_rows, blocks.state_stamps, core.state_values
        mj = plant.mujoco_ids
        if mj is None:  # PyBullet: its three calls a tick
            c, body, joints = plant.bullet_ids
            get_states, set_torques = pybullet.getJointStates, pybullet.setJointMotorControlArray
            step = pybullet.stepSimulation
            torque_control = pybullet.TORQUE_CONTROL
            # The first tick reads the plant's state in getJointStates' shape (the other fields unused).
            states = tuple((q, v, (0.0,) * 6, 0.0) for q, v in zip(plant_rows[ROW_Q].tolist(),
                                                                     plant_rows[ROW_QD].tolist()))
        else:  # MuJoCo: the net torques into qfrc_applied, mj_step, the state as (q, q̇) rows (the same read)
            import mujoco  # lazy: MuJoCo only for a MuJoCo plant (its backend imported it already)

            model, data = mj
            mj_step, qfrc, qpos, qvel = mujoco.mj_step, data.qfrc_applied, data.qpos, data.qvel
            states = np.empty((plant_rows.shape[1], 2))
            states[:, 0], states[:, 1] = plant_rows[ROW_Q], plant_rows[ROW_QD]
        plain = plant.steps_plainly()
        runtime = counts = noise = truth = None
        if plain:
            if self._kernel is None:  # the argument types never change within a run: resolved once (about 1 ms)
                self._kernel = tick_entry(self.tick, 0, 0, states, coef, ktimes, work, plant_rows, rows, stamps)
            tick_kernel = self._kernel
        else:
            runtime, counts, noise, left = plant.fast_tick_scenario(self._scenario_arrays)
            self._scenario_arrays = runtime, counts, noise
            stop = min(stop, start + left)
            truth = blocks.truth if blocks.truth is not None else self._no_truth
            if self._scenario_kernel is None:
                self._scenario_kernel = tick_entry(self.scenario_tick, 0, 0, states, coef, ktimes, work, plant_rows,
                                                   rows, stamps, runtime, counts, noise, truth)
            tick_kernel = self._scenario_kernel
        i0 = i = blocks.n_measured
        n_state, steps = blocks.n_state, plant.steps
        # Locals, not globals: at ~20 µs a tick, every lookup in the loop shows.
        diverged, bad_command, decimation = TICK_DIVERGED, TICK_BAD_COMMAND, STATE_DECIMATION
        self.steps_done, self.next_tick = steps, start  # what has been done, should this raise
        ran = False
        try:
            for tick in range(start, stop):
                t_ns = tick * period_ns
                if plain:
                    status, torques = tick_kernel(i, t_ns, states, coef, ktimes, work, plant_rows, rows, stamps)
                else:
                    status, torques = tick_kernel(i, t_ns, states, coef, ktimes, work, plant_rows, rows, stamps,
                                                  runtime, counts, noise, truth)
                if status == diverged:  # the previous tick's step diverged: as the general loop, that tick failed
                    self.steps_done, self.next_tick = steps - 1, tick - 1
                    plant.adopt_fast_tick(plant_rows, steps, ran)
                    plant.raise_diverged()
                ran = True
                i += 1
                if tick % decimation == 0:  # <controller>/state, decimated as controller_node does
                    state_stamps[n_state] = t_ns
                    row = state_rows[n_state]
                    row[0] = t_ns * 1e-9
                    row[1:] = state_values()
                    n_state += 1
                if status == bad_command:
                    self.steps_done, self.next_tick = steps, tick
                    tau = plant_rows[ROW_COMMAND]
                    bad = [JOINT_NAMES[j] for j in np.flatnonzero(~np.isfinite(tau))]
                    raise _Failed(f"rejected effort_command at t = {t_ns * 1e-9:.3f} s: NaN or infinite effort "
                                  f"on {bad}")
                if mj is None:
                    # The client positionally where PyBullet allows it: a keyword costs a dict per call.
                    set_torques(body, joints, torque_control, forces=torques, physicsClientId=c)
                    step(c)
                    steps += 1
                    states = get_states(body, joints, c)
                else:
                    qfrc[:] = torques
                    mj_step(model, data)
                    steps += 1
                    states[:, 0], states[:, 1] = qpos, qvel
            ok, _, _ = tick_read(states, plant_rows)
            if not ok:
                self.steps_done, self.next_tick = steps - 1, stop - 1
                plant.adopt_fast_tick(plant_rows, steps, ran)
                plant.raise_diverged()
            self.steps_done, self.next_tick = steps, stop
        finally:
            blocks.n_measured = blocks.n_effort = i
            blocks.n_state = n_state
            self.ticks += i - i0
            plant.adopt_fast_tick(plant_rows, steps, ran)
            if not plain:
                plant.adopt_fast_tick_scenario(runtime, counts)


def run_inprocess(spec, config: dict, live=None, held=None):
    """Run ``spec`` (a launcher RunSpec, already validated into ``config``) in one process; ``live``, a
    :class:`~panda_bench_tasks.live.LiveView`, is shown every message written to the bag; ``held``, a
    :class:`~panda_bench_tasks.held_run.HeldRun`, is given everything the bag is (with or without one)."""
    owned: list = []  # what the run opened besides its plant (the controller's nominal model): closed at its end
    try:
        return _run_inprocess(spec, config, live, held, owned)
    finally:
        # A warm worker runs one run after another: a model's PyBullet client left open cost ~30 MB a run.
        for resource in owned:
            resource.close()


def _run_inprocess(spec, config: dict, live, held, owned: list):

    t_wall0 = time.monotonic()
    preset = load_preset(spec.plant)
    task = load_task(spec.task)
    period_ns = config["control_period_ns"]
    physics_ns = config["physics_step_ns"]
    substeps = period_ns // physics_ns
    n_ticks = int(round(config["stop_time"] * 1e9 / period_ns))
    clock_every = clock_interval_steps(config["clock_rate_hz"], physics_ns, "run configuration", "clock_rate_hz")
    last_step = n_ticks * substeps
    scenario = sc.load_scenario(config["scenario"]["source"])
    plant = PandaPlant(preset, physics_ns * 1e-9, scenario=scenario, seed=config["seed"],
                       control_period=period_ns * 1e-9, physics=physics_of(config))
    core, _, _ = build_controller(spec.controller, spec.plant, config["controller"]["gains_file"] or None,
                                  scenario=scenario)
    if callable(getattr(core.model, "close", None)):
        owned.append(core.model)
    traj_msg = trajectory_to_msg(task.trajectory)
    # The controller node samples the trajectory it rebuilt from the message; so does this loop.
    core.set_reference(trajectory_from_msg(traj_msg))
    plant.reset(sc.initial_pose(config["initial_pose"], plant.draws))
    truth = scenario.publishes_ground_truth

    law = config["controller"]["law"]  # <law>/state, as controller_node names it
    label = config["controller"]["name"]
    bag = RunBag(spec.bag_path, law, config) if spec.record else None
    if bag is not None:
        bag.tap = live.message if live is not None else None  # events and the URDF, as they are written
        bag.write_config_event()
    if held is not None:
        held.open(state_topic(law), core.state_labels())
        held.write(EVENTS, config_event(config), 0)
    write = _writer(bag, held)
    recording = bag is not None or held is not None  # the 1 kHz rows are kept, in blocks
    blocks = _Blocks(bag, state_topic(law), core.state_labels(), truth, BLOCK_TICKS, held) if recording else None
    watching = bag is not None and (live is not None or spec.pace > 0)
    if watching:
        blocks.live = live
        blocks.pacer = Pacer(spec.pace) if spec.pace > 0 else None

    def event(_source: str, _event: str, _stamp: int, **fields) -> None:
        write("events", encode_string(ev.make_event(_source, _event, _stamp, **fields)), _stamp)

    # Before the start, as in the graph: the plant's URDF, the latched reference and disturbances, their receipts.
    write("robot_description", encode_string(plant.robot_description()), 0)
    write("reference_trajectory", ros_to_cdr(traj_msg, "trajectory_msgs/msg/JointTrajectory"), 0)
    event("controller_node", "reference_received", 0, controller=label, points=len(traj_msg.points))
    event("controller_node", "controller_ready", 0, controller=label, state_decimation=STATE_DECIMATION)
    # The scenario's drawn pushes come first, as in sim_node (scheduled at its start, before any message).
    schedule = sim_pushes(plant.draws)
    for w in task.disturbances:
        write("disturbance", ros_to_cdr(wrench_msg(w.stamp_ns, w.link, w.force, w.torque),
                                        "geometry_msgs/msg/WrenchStamped"), w.stamp_ns)
        event("sim", "disturbance_scheduled", 0, link=w.link, scheduled_ns=w.stamp_ns, force=list(w.force),
              torque=list(w.torque))
        schedule.append(w)
    schedule.sort(key=lambda w: w.stamp_ns)  # stable: arrival order breaks ties, as in sim_node
    task_schedule = task_events(task)
    next_task_event = 0
    next_disturbance = 0
    event("sim", ev.RUN_STARTED, 0, mode=config["mode"], period_ns=period_ns, physics_ns=physics_ns, ticks=n_ticks,
          plant=preset.name)

    status, reason = "completed", ""
    t_loop0, cpu_loop0 = time.monotonic(), time.process_time()
    physics_steps = 0
    tick = 0
    if recording:
        blocks.clock.append(0)
    clock_messages = 1
    # The next scheduled task event and disturbance, as integers: the 1 kHz loop compares one number each.
    next_task_ns = task_schedule[0].stamp_ns if task_schedule else sys.maxsize
    next_disturbance_ns = schedule[0].stamp_ns if schedule else sys.maxsize
    block = BLOCK_TICKS
    next_watch = WATCH_TICKS if watching else sys.maxsize
    if watching and blocks.pacer is not None:
        blocks.pacer.start(0)
    fast = _FastTicks.for_run(plant, core, blocks, substeps)
    try:
        tick = 0
        while tick < n_ticks:
            if tick >= next_watch:
                blocks.watch()
                next_watch = tick + WATCH_TICKS
            if fast is not None and core.is_active and plant.compiles_ticks():
                # Compiled ticks up to the next task event, disturbance or full block (the general path
                # below handles those ticks, as it does every tick of the runs the fast path cannot run).
                stop = min(n_ticks, -(-next_task_ns // period_ns), -(-next_disturbance_ns // physics_ns), next_watch)
                if recording:
                    if blocks.n_measured == block:
                        blocks.flush()
                    stop = min(stop, tick + block - blocks.n_measured)
                if stop > tick:
                    try:
                        fast.run(tick, stop, period_ns)
                    finally:  # also when the run fails inside the segment: the counts the general loop keeps
                        done = fast.steps_done
                        first = (physics_steps // clock_every + 1) * clock_every
                        stamps = list(range(first, done + 1, clock_every))  # /clock of physics steps ..done
                        if physics_steps < last_step <= done and (not stamps or stamps[-1] != last_step):
                            stamps.append(last_step)
                        clock_messages += len(stamps)
                        if recording:
                            blocks.clock.extend(s_ * physics_ns for s_ in stamps)
                        physics_steps, tick = done, fast.next_tick
                    continue
            t_ns = tick * period_ns
            # Task events are published when /clock reaches them; the clock for t_ns went out last step.
            if t_ns >= next_task_ns:
                while next_task_event < len(task_schedule) and task_schedule[next_task_event].stamp_ns <= t_ns:
                    te = task_schedule[next_task_event]
                    event("task", te.event, te.stamp_ns, **te.fields)
                    next_task_event += 1
                next_task_ns = (task_schedule[next_task_event].stamp_ns if next_task_event < len(task_schedule)
                                else sys.maxsize)
            if recording:
                i = blocks.n_measured
                if i == block:
                    blocks.flush()
                    i = 0
                blocks.stamps[i] = t_ns
                if truth:
                    blocks.truth[:, i] = plant.state()
            if truth:
                q, qd, tau_applied = plant.measure()
            else:
                q, qd, tau_applied = plant.state()
            if recording:
                blocks.rows[i, 0], blocks.rows[i, 1], blocks.rows[i, 2] = q, qd, tau_applied
                blocks.n_measured = i + 1
            t = t_ns * 1e-9
            if not core.is_active:
                core.activate(t, q, qd)
            tau = core.update(t, q, qd)
            if recording:
                blocks.rows[i, 3] = tau
                blocks.n_effort = i + 1
                if (tick + 1) % STATE_DECIMATION == 1 % STATE_DECIMATION:
                    k = blocks.n_state
                    blocks.state_stamps[k] = t_ns
                    row = blocks.state_rows[k]
                    row[0] = t
                    row[1:] = core.state_values()
                    blocks.n_state = k + 1
            try:
                plant.set_effort(tau)  # checks the command (sim_node rejects a non-finite one the same way)
            except ValueError:
                if np.isfinite(tau).all():
                    raise
                bad = [JOINT_NAMES[i] for i in np.flatnonzero(~np.isfinite(tau))]
                raise _Failed(f"rejected effort_command at t = {t:.3f} s: NaN or infinite effort on {bad}") from None
            for _ in range(substeps):
                now = physics_steps * physics_ns
                if now >= next_disturbance_ns:
                    while next_disturbance < len(schedule) and schedule[next_disturbance].stamp_ns <= now:
                        w = schedule[next_disturbance]
                        next_disturbance += 1
                        plant.set_wrench(w.link, w.force, w.torque)
                        kind = ev.DISTURBANCE_END if w.is_end else ev.DISTURBANCE_START
                        event("sim", kind, now, link=w.link, force=list(w.force), torque=list(w.torque),
                              scheduled_ns=w.stamp_ns)
                    next_disturbance_ns = (schedule[next_disturbance].stamp_ns if next_disturbance < len(schedule)
                                           else sys.maxsize)
                plant.step()
                physics_steps += 1
                # /clock as sim_node publishes it: at its rate and after the run's last step
                if physics_steps % clock_every == 0 or physics_steps == last_step:
                    clock_messages += 1
                    if recording:
                        blocks.clock.append(physics_steps * physics_ns)
            tick += 1
        end_ns = physics_steps * physics_ns
        while next_task_event < len(task_schedule) and task_schedule[next_task_event].stamp_ns <= end_ns:
            te = task_schedule[next_task_event]
            event("task", te.event, te.stamp_ns, **te.fields)
            next_task_event += 1
    except (RunStopped, _Failed, BagWriteError) as exc:  # diverged, a reflex stopped the arm, the disk is full
        status, reason = "failed", str(exc)
    except BaseException as exc:  # KeyboardInterrupt or a bug: the bag still closes, readable, marked failed
        status, reason = "failed", f"{type(exc).__name__}: {exc}"
        try:
            if recording:
                blocks.flush()
            _finish(bag, held, plant, event, physics_steps * physics_ns, status, reason, tick, physics_steps,
                    clock_messages)
        except BagWriteError:
            pass  # the bag stays unclosed; the first exception is the run's
        raise
    end_ns = physics_steps * physics_ns
    loop_wall, loop_cpu = time.monotonic() - t_loop0, time.process_time() - cpu_loop0
    try:
        if recording and (bag is None or bag.failed is None):
            blocks.flush()
        _finish(bag, held, plant, event, end_ns, status, reason, tick, physics_steps, clock_messages)
    except BagWriteError as exc:  # the last chunk, the summary or metadata.yaml did not fit
        status, reason = "failed", str(exc)
        _finish(None, held, plant, event, end_ns, status, reason, tick, physics_steps, clock_messages)
    wall = time.monotonic() - t_wall0
    result = RunResult(spec.run_name, label, Path(spec.task).stem, Path(spec.plant).stem, status, reason,
                       str(spec.bag_path) if bag is not None else "", end_ns * 1e-9, wall, "inprocess", loop_wall)
    result.run_cpu_s = loop_cpu
    result.compiled_ticks = 0 if fast is None else fast.ticks
    return result


def sim_pushes(draws) -> list:
    """The scenario's drawn pushes as the sim's disturbance schedule entries (start and end wrenches)."""
    out = []
    for p in (draws.pushes if draws is not None else ()):
        out.append(WrenchEvent(p.start_ns, p.link, p.force, (0.0, 0.0, 0.0)))
        out.append(WrenchEvent(p.end_ns, p.link, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    return out


def _writer(bag, held):
    """The engine's ``write(topic, payload, log_time)``: into the bag, the held run, both or neither."""
    if held is None:
        return bag.write if bag is not None else (lambda topic, data, log_time=None: None)
    if bag is None:
        return held.write

    def write(topic, data, log_time=None):
        held.write(topic, data, bag.write(topic, data, log_time))

    return write


def _finish(bag, held, plant, event, end_ns: int, status: str, reason: str, tick: int, physics_steps: int,
            clock_messages: int) -> None:
    """The sim's closing events, the bag's status, closed bag and plant."""
    if status == "failed":
        event("sim", ev.ERROR, end_ns, message=reason)
    finished = {"status": status, "ticks": tick, "physics_steps": physics_steps, "clock_messages": clock_messages}
    if reason:
        finished["reason"] = reason
    event("sim", ev.RUN_FINISHED, end_ns, **finished)
    final = ev.parse_event(ev.make_event("sim", ev.RUN_FINISHED, end_ns, **finished))
    if held is not None:
        held.set_status(final)
    if bag is not None:
        bag.set_status(final)
        bag.close()
    plant.close()


class _Failed(Exception):
    """The run ends as failed (a bad command), as sim_node would end it."""

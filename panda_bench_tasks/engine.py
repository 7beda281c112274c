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

from panda_bench_controllers.gains import build_controller
from panda_bench_controllers.trajectory import trajectory_from_msg
from panda_bench_sim import events as ev
from panda_bench_sim import scenario as sc
from panda_bench_sim.config import clock_interval_steps
from panda_bench_sim.core import PandaPlant, SimulationDiverged, load_preset
from panda_bench_sim.panda import JOINT_NAMES

from .bag import (Float64MultiArrayEncoder, JointStateEncoder, RunBag, ros_to_cdr, encode_string,
                  state_topic)
from .task import load_task, task_events

STATE_DECIMATION = 10  # as controller_node's default state_decimation
BLOCK_TICKS = 1000  # ticks buffered before the 1 kHz topics go to the bag in one block


class _Blocks:
    """The 1 kHz topics, buffered in preallocated arrays and written in blocks: CDR encoding and MCAP
    records in bulk (one numpy operation per topic and block, ``RunBag.write_block``), the same payloads
    the per-message encoders give (test_bag_writer checks both paths byte for byte)."""

    def __init__(self, bag: RunBag, state_name: str, state_labels, truth: bool, block: int = BLOCK_TICKS):
        from panda_bench_sim.cdr import encode_clock_block

        self.bag, self.state_name, self.block = bag, state_name, block
        self._encode_clock = encode_clock_block
        self.js = JointStateEncoder(JOINT_NAMES)
        self.cmd = JointStateEncoder(JOINT_NAMES, ("effort",))
        self.state = Float64MultiArrayEncoder(("stamp",) + tuple(state_labels))
        n = len(JOINT_NAMES)
        self.stamps = np.zeros(block, dtype=np.int64)
        self.measured = np.zeros((3, block, n))  # q, q̇, applied effort as published on joint_states
        self.truth = np.zeros((3, block, n)) if truth else None
        self.effort = np.zeros((block, n))
        self.state_rows = np.zeros((block // STATE_DECIMATION + 1, 1 + len(state_labels)))
        self.state_stamps = np.zeros(len(self.state_rows), dtype=np.int64)
        self.clock: list[int] = []
        self.n_measured = self.n_effort = self.n_state = 0

    def flush(self) -> None:
        bag, n, m = self.bag, self.n_measured, self.n_effort
        stamps = self.stamps
        if self.truth is not None:
            t = self.truth
            bag.write_block("ground_truth/joint_states", stamps[:n], self.js.encode_block(stamps[:n], t[0, :n], t[1, :n],
                                                                                          t[2, :n]))
        q = self.measured
        bag.write_block("joint_states", stamps[:n], self.js.encode_block(stamps[:n], q[0, :n], q[1, :n], q[2, :n]))
        bag.write_block("effort_command", stamps[:m], self.cmd.encode_block(stamps[:m], self.effort[:m]))
        k = self.n_state
        bag.write_block(self.state_name, self.state_stamps[:k], self.state.encode_block(self.state_rows[:k]))
        if self.clock:
            clock = np.array(self.clock, dtype=np.int64)
            bag.write_block("clock", clock, self._encode_clock(clock))
        self.clock.clear()
        self.n_measured = self.n_effort = self.n_state = 0


def run_inprocess(spec, config: dict):
    """Run ``spec`` (a launcher RunSpec, already validated into ``config``) in one process."""
    from panda_bench_sim.ros_io import trajectory_to_msg, wrench_msg

    from .launcher import RunResult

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
                       control_period=period_ns * 1e-9)
    core, _, _ = build_controller(spec.controller, spec.plant, config["controller"]["gains_file"] or None,
                                  scenario=scenario)
    traj_msg = trajectory_to_msg(task.trajectory)
    # The controller node samples the trajectory it rebuilt from the message; so does this loop.
    core.set_reference(trajectory_from_msg(traj_msg))
    plant.reset(sc.initial_pose(config["initial_pose"], plant.draws))
    truth = scenario.publishes_ground_truth

    law = config["controller"]["law"]  # <law>/state, as controller_node names it
    label = config["controller"]["name"]
    bag = RunBag(spec.bag_path, law, config) if spec.record else None
    recording = bag is not None
    if recording:
        bag.write_config_event()
    write = bag.write if bag is not None else (lambda topic, data, log_time=None: None)
    blocks = _Blocks(bag, state_topic(law), core.state_labels(), truth) if recording else None

    def event(_source: str, _event: str, _stamp: int, **fields) -> None:
        write("events", encode_string(ev.make_event(_source, _event, _stamp, **fields)), _stamp)

    # Before the start, as in the graph: the plant's URDF, the latched reference and disturbances, their receipts.
    write("robot_description", encode_string(plant.robot_description()), 0)
    write("reference_trajectory", ros_to_cdr(traj_msg, "trajectory_msgs/msg/JointTrajectory"), 0)
    event("controller_node", "reference_received", 0, controller=label, points=len(traj_msg.points))
    event("controller_node", "controller_ready", 0, controller=label)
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
    try:
        for tick in range(n_ticks):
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
                blocks.measured[0, i], blocks.measured[1, i], blocks.measured[2, i] = q, qd, tau_applied
                blocks.n_measured = i + 1
            t = t_ns * 1e-9
            if not core.is_active:
                core.activate(t, q, qd)
            tau = core.update(t, q, qd)
            if recording:
                blocks.effort[i] = tau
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
        tick = n_ticks
        end_ns = physics_steps * physics_ns
        while next_task_event < len(task_schedule) and task_schedule[next_task_event].stamp_ns <= end_ns:
            te = task_schedule[next_task_event]
            event("task", te.event, te.stamp_ns, **te.fields)
            next_task_event += 1
    except (SimulationDiverged, _Failed) as exc:
        status, reason = "failed", str(exc)
    except BaseException as exc:  # KeyboardInterrupt or a bug: the bag still closes, readable, marked failed
        status, reason = "failed", f"{type(exc).__name__}: {exc}"
        if recording:
            blocks.flush()
        _finish(bag, plant, event, physics_steps * physics_ns, status, reason, tick, physics_steps, clock_messages)
        raise
    if recording:
        blocks.flush()
    end_ns = physics_steps * physics_ns
    loop_wall, loop_cpu = time.monotonic() - t_loop0, time.process_time() - cpu_loop0
    _finish(bag, plant, event, end_ns, status, reason, tick, physics_steps, clock_messages)
    wall = time.monotonic() - t_wall0
    result = RunResult(spec.run_name, label, Path(spec.task).stem, Path(spec.plant).stem, status, reason,
                       str(spec.bag_path) if bag is not None else "", end_ns * 1e-9, wall, "inprocess", loop_wall)
    result.run_cpu_s = loop_cpu
    return result


def sim_pushes(draws) -> list:
    """The scenario's drawn pushes as the sim's disturbance schedule entries (start and end wrenches)."""
    from .task import WrenchEvent

    out = []
    for p in (draws.pushes if draws is not None else ()):
        out.append(WrenchEvent(p.start_ns, p.link, p.force, (0.0, 0.0, 0.0)))
        out.append(WrenchEvent(p.end_ns, p.link, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    return out


def _finish(bag, plant, event, end_ns: int, status: str, reason: str, tick: int, physics_steps: int,
            clock_messages: int) -> None:
    """The sim's closing events, the bag's status, closed bag and plant."""
    if status == "failed":
        event("sim", ev.ERROR, end_ns, message=reason)
    finished = {"status": status, "ticks": tick, "physics_steps": physics_steps, "clock_messages": clock_messages}
    if reason:
        finished["reason"] = reason
    event("sim", ev.RUN_FINISHED, end_ns, **finished)
    if bag is not None:
        bag.set_status(ev.parse_event(ev.make_event("sim", ev.RUN_FINISHED, end_ns, **finished)))
        bag.close()
    plant.close()


class _Failed(Exception):
    """The run ends as failed (a bad command), as sim_node would end it."""

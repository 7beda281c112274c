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

import time
from pathlib import Path

import numpy as np

from panda_bench_controllers.gains import build_controller
from panda_bench_controllers.trajectory import trajectory_from_msg
from panda_bench_sim import events as ev
from panda_bench_sim import scenario as sc
from panda_bench_sim.config import clock_interval_steps
from panda_bench_sim.core import PandaPlant, SimulationDiverged, load_preset, robot_description
from panda_bench_sim.panda import JOINT_NAMES

from .bag import (Float64MultiArrayEncoder, JointStateEncoder, RunBag, ros_to_cdr, encode_clock, encode_string,
                  state_topic)
from .task import load_task, task_events

STATE_DECIMATION = 10  # as controller_node's default state_decimation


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
    core, _, _ = build_controller(spec.controller, spec.plant, config["controller"]["gains_file"], scenario=scenario)
    traj_msg = trajectory_to_msg(task.trajectory)
    # The controller node samples the trajectory it rebuilt from the message; so does this loop.
    core.set_reference(trajectory_from_msg(traj_msg))
    plant.reset(sc.initial_pose(config["initial_pose"], plant.draws))
    truth = scenario.publishes_ground_truth

    bag = RunBag(spec.bag_path, spec.controller, config) if spec.record else None
    recording = bag is not None
    if recording:
        bag.write_config_event()
    write = bag.write if bag is not None else (lambda topic, data, log_time=None: None)
    state_name = state_topic(spec.controller)
    js_enc = JointStateEncoder(JOINT_NAMES)
    cmd_enc = JointStateEncoder(JOINT_NAMES, ("effort",))
    state_enc = Float64MultiArrayEncoder(("stamp",) + tuple(core.state_labels()))

    def event(_source: str, _event: str, _stamp: int, **fields) -> None:
        write("events", encode_string(ev.make_event(_source, _event, _stamp, **fields)), _stamp)

    # Before the start, as in the graph: the plant's URDF, the latched reference and disturbances, their receipts.
    write("robot_description", encode_string(robot_description(preset)), 0)
    write("reference_trajectory", ros_to_cdr(traj_msg, "trajectory_msgs/msg/JointTrajectory"), 0)
    event("controller_node", "reference_received", 0, controller=spec.controller, points=len(traj_msg.points))
    event("controller_node", "controller_ready", 0, controller=spec.controller)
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
    write("clock", encode_clock(0), 0)
    clock_messages = 1

    status, reason = "completed", ""
    t_loop0 = time.monotonic()
    physics_steps = 0
    tick = 0
    try:
        for tick in range(n_ticks):
            t_ns = tick * period_ns
            # Task events are published when /clock reaches them; the clock for t_ns went out last step.
            while next_task_event < len(task_schedule) and task_schedule[next_task_event].stamp_ns <= t_ns:
                te = task_schedule[next_task_event]
                event("task", te.event, te.stamp_ns, **te.fields)
                next_task_event += 1
            if truth:
                if recording:
                    write("ground_truth/joint_states", js_enc.encode(t_ns, *plant.state()), t_ns)
                q, qd, tau_applied = plant.measure()
            else:
                q, qd, tau_applied = plant.state()
            if recording:
                write("joint_states", js_enc.encode(t_ns, q, qd, tau_applied), t_ns)
            t = t_ns * 1e-9
            if not core.is_active:
                core.activate(t, q, qd)
            tau = core.update(t, q, qd)
            if recording:
                write("effort_command", cmd_enc.encode(t_ns, tau), t_ns)
            if recording and (tick + 1) % STATE_DECIMATION == 1 % STATE_DECIMATION:
                write(state_name, state_enc.encode(np.concatenate(([t], core.state_values()))), t_ns)
            if not np.isfinite(tau).all():
                bad = [JOINT_NAMES[i] for i in np.flatnonzero(~np.isfinite(tau))]
                raise _Failed(f"rejected effort_command at t = {t:.3f} s: NaN or infinite effort on {bad}")
            plant.set_effort(tau)
            for _ in range(substeps):
                now = physics_steps * physics_ns
                while next_disturbance < len(schedule) and schedule[next_disturbance].stamp_ns <= now:
                    w = schedule[next_disturbance]
                    next_disturbance += 1
                    plant.set_wrench(w.link, w.force, w.torque)
                    kind = ev.DISTURBANCE_END if w.is_end else ev.DISTURBANCE_START
                    event("sim", kind, now, link=w.link, force=list(w.force), torque=list(w.torque),
                          scheduled_ns=w.stamp_ns)
                plant.step()
                physics_steps += 1
                # /clock as sim_node publishes it: at its rate and after the run's last step
                if physics_steps % clock_every == 0 or physics_steps == last_step:
                    clock_messages += 1
                    write("clock", encode_clock(physics_steps * physics_ns), physics_steps * physics_ns)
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
        _finish(bag, plant, event, physics_steps * physics_ns, status, reason, tick, physics_steps, clock_messages)
        raise
    end_ns = physics_steps * physics_ns
    loop_wall = time.monotonic() - t_loop0
    _finish(bag, plant, event, end_ns, status, reason, tick, physics_steps, clock_messages)
    wall = time.monotonic() - t_wall0
    return RunResult(spec.run_name, spec.controller, Path(spec.task).stem, Path(spec.plant).stem, status, reason,
                     str(spec.bag_path) if bag is not None else "", end_ns * 1e-9, wall, "inprocess", loop_wall)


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

"""``container``: the run's nodes in one rclpy process on one executor (the arrangement of a ROS 2 component
container, but not a container ``ros2 component load`` can load into).

``panda-bench run --engine composed`` starts this instead of four processes:
recorder_node, sim_node, controller_node and task_node are the very node classes
of the graph, created in one rclpy context (one DDS participant) and spun by one
events executor, so their topics are real topics (``ros2 node list``, ``ros2 topic
echo`` see them) while no message crosses a process boundary. Parameters come from
a standard ROS 2 parameter file with one section per node name
(``--ros-args --params-file FILE``); the launcher writes it from the same
parameters it gives the graph's processes, so both write the same bag.

The sim's ``~/start`` and ``~/reset`` services and every node's parameter services
are served by the same events executor. The process ends once the recorder has
closed the bag.

Usage: ``python -m panda_bench_tasks.container --ros-args --params-file FILE``. With
``PANDA_BENCH_PROFILE=PATH`` in the environment the spinning runs under cProfile (CPU time) and the
statistics go to PATH (test/perf/profile_composed.py reads them).
"""
from __future__ import annotations

import cProfile
import os
import sys
import time

import rclpy
from rclpy.executors import ExternalShutdownException

from panda_bench_controllers.node import ControllerNode
from panda_bench_sim.contract.config import ConfigError
from panda_bench_sim.node import SimNode
from panda_bench_sim.ros_io import Stop, make_executor, spin_until_stopped, with_sim_time_default

from .recorder import RecorderNode
from .task_node import TaskNode

NODES = ("recorder_node", "sim_node", "controller_node", "task_node")


def main(args=None) -> int:
    rclpy.init(args=with_sim_time_default(args), signal_handler_options=rclpy.SignalHandlerOptions.NO)
    Stop.install()
    nodes = []
    recorder = sim = profiler = None
    try:
        # The recorder first: it is subscribed before anyone publishes.
        recorder = RecorderNode()
        nodes.append(recorder)
        sim = SimNode()
        nodes.append(sim)
        nodes.append(ControllerNode())
        nodes.append(TaskNode())
        executor = make_executor()
        for node in nodes:
            executor.add_node(node)
        profile_path = os.environ.get("PANDA_BENCH_PROFILE")
        if profile_path:  # an engineer's view of where the time goes (test/perf/profile_composed.py)
            profiler = cProfile.Profile(time.process_time)
            profiler.enable()
        spin_until_stopped(executor, lambda: False if recorder.done else 0.1)
        # Stragglers (the last controller state) may still be in flight: take them, as recorder_node does.
        deadline = time.monotonic() + 0.2
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)
        return 0
    except ConfigError as exc:
        print(f"container: {exc}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    finally:
        if profiler is not None:
            profiler.disable()
            profiler.dump_stats(profile_path)
        if recorder is not None:
            recorder.close()
        if sim is not None:
            sim.plant.close()
        for node in nodes:
            try:
                node.destroy_node()
            except Exception:  # noqa: BLE001 - the context may already be shut down
                pass
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())

"""A whole benchmark run, as ``panda-bench run`` does it: sim, one controller, task, recorder.

    ros2 launch panda_bench_tasks bench.launch.py controller:=mrac task:=robustness output:=/tmp/mrac-run

The sim starts by itself once the graph is wired (autostart with ``required_ready``), learns the
run's length and start pose from the task's ``reference_trajectory``, and the recorder closes the
bag when the run is over; then the launch shuts down. SIGINT (Ctrl-C) leaves a closed bag with
status failed. ``namespace:=run1`` keeps two runs on one ROS domain apart (``clock`` is remapped
into the namespace, so ``use_sim_time`` follows this run's sim). Only launch and launch_ros are
imported here: every argument is checked by the node that takes it (one line, exit 2).
"""
from pathlib import Path

from launch.actions import DeclareLaunchArgument, EmitEvent, GroupAction, LogInfo, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node, PushRosNamespace
from launch_ros.parameter_descriptions import ParameterValue

from launch import LaunchDescription


def built_in_controllers() -> list[str]:
    """The built-in controllers, as the installed gain files name them (every built-in of the registry ships
    one: config/controllers/<name>[.<variant>|.<plant>].yaml); this file imports nothing of the project."""
    here = Path(__file__).resolve().parent
    for folder in (here.parents[1] / "panda_bench" / "config" / "controllers",  # share/panda_bench_tasks/launch
                   here.parent / "config" / "controllers"):  # the source tree's launch/
        if folder.is_dir():
            return sorted({path.name.split(".")[0] for path in folder.glob("*.yaml")})
    return []


ARGUMENTS = {
    "controller": ("joint_position_controller", "controller core: "
                   + ", ".join(built_in_controllers() or ["a built-in"]) + ", NAME.VARIANT for a gain set, "
                   "an installed plugin's name or package.module:ClassName"),
    "task": ("pick_and_place", "task name (config/tasks/<name>.yaml) or path to a task YAML file"),
    "plant": ("gaz2019", "plant preset name (config/plant/<name>.yaml) or YAML path"),
    "scenario": ("ideal", "scenario name (config/scenarios/<name>.yaml) or YAML path"),
    "seed": ("0", "seed of the scenario's random draws"),
    "output": ("", "bag directory to create (required; must not exist)"),
    "gains_file": ("", "ROS 2 parameter file with the gains; empty = the shipped one for controller and plant"),
    "namespace": ("", "ROS namespace of the run's nodes and topics (keeps parallel runs apart; /tf stays absolute, "
                  "as tf2 has it)"),
    "tf_rate": ("50.0", "rate of /tf (every moving link, for RViz) in sim time, Hz; 0 = none"),
    "record_tf": ("false", "also record /tf and /tf_static in the bag (off: the bag equals panda-bench run's)"),
}


def text(name: str) -> ParameterValue:
    """A launch argument as a string parameter (no YAML typing: '' stays '', a path stays a path)."""
    return ParameterValue(LaunchConfiguration(name), value_type=str)


def shut_down(name: str):
    """On ``name``'s exit: shut the run down; a non-zero exit code also makes ``ros2 launch`` exit non-zero
    (an exception in a handler is how launch learns a failure; its message is the line it prints)."""
    def on_exit(event, context):
        if event.returncode != 0:
            raise RuntimeError(f"{name} exited with code {event.returncode}")
        return [LogInfo(msg=f"{name} exited: shutting the run down"),
                EmitEvent(event=Shutdown(reason=f"{name} exited"))]

    return on_exit


def generate_launch_description() -> LaunchDescription:
    arguments = [DeclareLaunchArgument(name, default_value=default, description=description)
                 for name, (default, description) in ARGUMENTS.items()]
    clock = [("/clock", "clock")]  # use_sim_time's /clock, inside the namespace
    sim = Node(package="panda_bench_sim", executable="sim_node", name="sim_node", output="screen",
               remappings=clock, parameters=[{
                   "plant": text("plant"), "scenario": text("scenario"),
                   # typed as YAML by launch, checked by sim_node (seed:=abc: one line naming seed, exit 2)
                   "seed": ParameterValue(LaunchConfiguration("seed")),
                   "tf_rate": ParameterValue(LaunchConfiguration("tf_rate"), value_type=float),
                   "autostart": True, "clock_rate": 100.0,  # panda-bench run's default
                   # controller + recorder on joint_states; task + recorder on clock
                   "required_state_subscribers": 2, "required_clock_subscribers": 2,
                   "required_ready": ["controller_node", "task_node", "recorder_node"]}])
    controller = Node(package="panda_bench_controllers", executable="controller_node", name="controller_node",
                      output="screen", remappings=clock, parameters=[{
                          "controller": text("controller"), "plant": text("plant"), "scenario": text("scenario"),
                          "gains_file": text("gains_file"), "required_command_subscribers": 2}])
    task = Node(package="panda_bench_tasks", executable="task_node", name="task_node", output="screen",
                remappings=clock, parameters=[{"task": text("task"), "required_disturbance_subscribers": 2}])
    recorder = Node(package="panda_bench_tasks", executable="recorder_node", name="recorder_node", output="screen",
                    remappings=clock, parameters=[{"output": text("output"), "controller": text("controller"),
                                             "record_tf": ParameterValue(LaunchConfiguration("record_tf"),
                                                                         value_type=bool)}])
    # The run is over when the recorder has closed the bag; any node ending first ends the launch too
    # (a bad argument: its one-line error is above), so nothing waits for a partner that is gone.
    stop = [RegisterEventHandler(OnProcessExit(target_action=node, on_exit=shut_down(name)))
            for name, node in (("recorder_node", recorder), ("sim_node", sim), ("controller_node", controller),
                               ("task_node", task))]
    return LaunchDescription(arguments + [GroupAction([PushRosNamespace(LaunchConfiguration("namespace")),
                                                       sim, controller, task, recorder])] + stop)

"""A whole benchmark run, as ``panda-bench run`` does it: sim, one controller, task, recorder.

    ros2 launch panda_bench_tasks bench.launch.py controller:=mrac task:=robustness output:=/tmp/mrac-run

The sim starts by itself once the graph is wired (autostart with ``required_ready``), learns the
run's length and start pose from the task's ``reference_trajectory``, and the recorder closes the
bag when the run is over; then the launch shuts down. SIGINT (Ctrl-C) leaves a closed bag with
status failed. ``namespace:=run1`` keeps two runs on one ROS domain apart (``clock`` is remapped
into the namespace, so ``use_sim_time`` follows this run's sim). Only launch and launch_ros are
imported here: every argument is checked by the node that takes it (one line, exit 2).
"""
from launch.actions import DeclareLaunchArgument, EmitEvent, GroupAction, LogInfo, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node, PushRosNamespace
from launch_ros.parameter_descriptions import ParameterValue

from launch import LaunchDescription

ARGUMENTS = {
    "controller": ("joint_position_controller", "controller core: joint_position_controller, "
                   "joint_velocity_controller, joint_effort_controller, aic, mrac or a plugin's name"),
    "task": ("pick_and_place", "task name (config/tasks/<name>.yaml) or path to a task YAML file"),
    "plant": ("gaz2019", "plant preset name (config/plant/<name>.yaml) or YAML path"),
    "scenario": ("ideal", "scenario name (config/scenarios/<name>.yaml) or YAML path"),
    "seed": ("0", "seed of the scenario's random draws"),
    "output": ("", "bag directory to create (required; must not exist)"),
    "gains_file": ("", "ROS 2 parameter file with the gains; empty = the shipped one for controller and plant"),
    "namespace": ("", "ROS namespace of the run's nodes and topics (keeps parallel runs apart)"),
}


def text(name: str) -> ParameterValue:
    """A launch argument as a string parameter (no YAML typing: '' stays '', a path stays a path)."""
    return ParameterValue(LaunchConfiguration(name), value_type=str)


def generate_launch_description() -> LaunchDescription:
    arguments = [DeclareLaunchArgument(name, default_value=default, description=description)
                 for name, (default, description) in ARGUMENTS.items()]
    clock = [("/clock", "clock")]  # use_sim_time's /clock, inside the namespace
    sim = Node(package="panda_bench_sim", executable="sim_node", name="sim_node", output="screen",
               remappings=clock, parameters=[{
                   "plant": text("plant"), "scenario": text("scenario"),
                   "seed": ParameterValue(LaunchConfiguration("seed"), value_type=int),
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
                    remappings=clock, parameters=[{"output": text("output"), "controller": text("controller")}])
    # The run is over when the recorder has closed the bag; any node ending first ends the launch too
    # (a bad argument: its one-line error is above), so nothing waits for a partner that is gone.
    stop = [RegisterEventHandler(OnProcessExit(target_action=node, on_exit=[
        LogInfo(msg=f"{name} exited: shutting the run down"), EmitEvent(event=Shutdown(reason=f"{name} exited"))]))
        for name, node in (("recorder_node", recorder), ("sim_node", sim), ("controller_node", controller),
                           ("task_node", task))]
    return LaunchDescription(arguments + [GroupAction([PushRosNamespace(LaunchConfiguration("namespace")),
                                                       sim, controller, task, recorder])] + stop)

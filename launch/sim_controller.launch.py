"""The sim and one controller, for users who bring their own task (and recorder).

    ros2 launch panda_bench_tasks sim_controller.launch.py controller:=aic

The sim starts by itself once the controller is ready, i.e. once a ``reference_trajectory``
(latched) has arrived from your task node; the run ends at that trajectory's last point
(``stop_time`` 0). Publish pushes on ``disturbance`` (any QoS reliability, volatile or
transient local); ``ros2 param set /controller_node <gain> ...`` changes gains while it runs.
"""
from launch.actions import DeclareLaunchArgument, GroupAction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node, PushRosNamespace
from launch_ros.parameter_descriptions import ParameterValue

from launch import LaunchDescription

ARGUMENTS = {
    "controller": ("joint_position_controller", "controller core: joint_position_controller, "
                   "joint_velocity_controller, joint_effort_controller, aic, mrac or a plugin's name"),
    "plant": ("gaz2019", "plant preset name (config/plant/<name>.yaml) or YAML path"),
    "scenario": ("ideal", "scenario name (config/scenarios/<name>.yaml) or YAML path"),
    "seed": ("0", "seed of the scenario's random draws"),
    "gains_file": ("", "ROS 2 parameter file with the gains; empty = the shipped one for controller and plant"),
    "namespace": ("", "ROS namespace of the nodes and topics"),
}


def text(name: str) -> ParameterValue:
    return ParameterValue(LaunchConfiguration(name), value_type=str)


def generate_launch_description() -> LaunchDescription:
    arguments = [DeclareLaunchArgument(name, default_value=default, description=description)
                 for name, (default, description) in ARGUMENTS.items()]
    clock = [("/clock", "clock")]
    sim = Node(package="panda_bench_sim", executable="sim_node", name="sim_node", output="screen",
               remappings=clock, parameters=[{
                   "plant": text("plant"), "scenario": text("scenario"),
                   "seed": ParameterValue(LaunchConfiguration("seed"), value_type=int),
                   "autostart": True, "required_state_subscribers": 1, "required_ready": ["controller_node"]}])
    controller = Node(package="panda_bench_controllers", executable="controller_node", name="controller_node",
                      output="screen", remappings=clock, parameters=[{
                          "controller": text("controller"), "plant": text("plant"), "scenario": text("scenario"),
                          "gains_file": text("gains_file")}])
    return LaunchDescription(arguments + [GroupAction([PushRosNamespace(LaunchConfiguration("namespace")),
                                                       sim, controller])])

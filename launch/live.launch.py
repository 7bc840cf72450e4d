"""The live loop with ``ros2 launch ledyn_ros live.launch.py`` (a full ROS 2 install): the simulated
arm, the inverse-dynamics node fed from the reference, and the reference — the same three processes,
parameters and remappings as ``ledyn_live`` (both take them from ``ledyn_ros.experiments.live.plan``).

    ros2 launch ledyn_ros live.launch.py model:=puma560 speed_scale:=2.0
"""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from ledyn_ros.experiments.live import plan

ARGUMENTS = {"model": ("puma560", "arm model: a name from config/ or a YAML/URDF path"),
             "speed_scale": ("2.0", "speed scale of the reference")}


def generate_launch_description():
    args = [DeclareLaunchArgument(name, default_value=default, description=desc)
            for name, (default, desc) in ARGUMENTS.items()]
    nodes = [Node(package="ledyn_ros", executable=p.executable, output="screen",
                  parameters=[p.parameters], remappings=p.remappings)
             for p in plan(**{name: LaunchConfiguration(name) for name in ARGUMENTS})]
    return LaunchDescription(args + nodes)

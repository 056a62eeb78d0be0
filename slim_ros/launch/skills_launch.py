"""ros2 launch slim_ros skills_launch.py [params_file:=...] [record:=true]

The slim graph on a real ROS 2 Jazzy install: simulator, skill executor, safety monitor and
(optionally) the MCAP recorder, all reading one params file. Without ros2 launch (PyPI
wheels), `slim ros run` starts the same graph.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    default_params = os.path.join(get_package_share_directory("slim_ros"), "config", "slim_ros.yaml")
    params = LaunchConfiguration("params_file")
    nodes = [
        Node(package="slim_ros", executable=name, name=name, parameters=[params], output="screen")
        for name in ("panda_sim", "skill_executor", "safety_monitor")
    ]
    recorder = Node(package="slim_ros", executable="recorder", name="recorder", parameters=[params],
                    output="screen", condition=IfCondition(LaunchConfiguration("record")))
    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=default_params, description="node parameters (YAML)"),
        DeclareLaunchArgument("record", default_value="false", description="also record the graph to MCAP"),
        *nodes,
        recorder,
    ])

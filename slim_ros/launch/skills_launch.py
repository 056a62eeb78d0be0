"""ros2 launch slim_ros skills_launch.py [params_file:=...] [record:=true] [realtime_priority:=10]

The slim graph on a real ROS 2 Jazzy install: simulator, skill executor, safety monitor, the
goal layer (hrl_controller, waypoint_planner) and (optionally) the MCAP recorder, all reading
one params file. ``realtime_priority`` > 0 starts
the control-loop nodes under ``chrt -f`` (SCHED_FIFO, panda_sim one above; needs CAP_SYS_NICE or an rtprio limit).
Without ros2 launch (PyPI wheels), `slim ros run` starts the same graph.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

CONTROL_LOOP = {"panda_sim": 1, "skill_executor": 0, "safety_monitor": 0}  # SCHED_FIFO above realtime_priority: the robot first
GOAL_LAYER = ("hrl_controller", "waypoint_planner")


def _nodes(context):
    params = LaunchConfiguration("params_file").perform(context)
    priority = int(LaunchConfiguration("realtime_priority").perform(context))
    nodes = [
        Node(package="slim_ros", executable=name, name=name, parameters=[params], output="screen",
             prefix=f"chrt -f {priority + offset}" if priority > 0 else None)
        for name, offset in CONTROL_LOOP.items()
    ]
    nodes += [Node(package="slim_ros", executable=name, name=name, parameters=[params], output="screen") for name in GOAL_LAYER]
    if LaunchConfiguration("record").perform(context).lower() in ("true", "1"):
        nodes.append(Node(package="slim_ros", executable="recorder", name="recorder", parameters=[params], output="screen"))
    return nodes


def generate_launch_description() -> LaunchDescription:
    default_params = os.path.join(get_package_share_directory("slim_ros"), "config", "slim_ros.yaml")
    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=default_params, description="node parameters (YAML)"),
        DeclareLaunchArgument("record", default_value="false", description="also record the graph to MCAP"),
        DeclareLaunchArgument("realtime_priority", default_value="0", description="SCHED_FIFO priority of the control loop (0 = off)"),
        OpaqueFunction(function=_nodes),
    ])

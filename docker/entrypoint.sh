#!/usr/bin/env bash
# ROS 2 Jazzy and the slim_ros workspace in the environment, then the command.
set -e
source /opt/ros/jazzy/setup.bash
source /ws/install/setup.bash
exec "$@"

"""slim core: the MuJoCo Panda world, multi-critic skill learning, evaluation and recording.

This package never imports rclpy; the ROS 2 nodes in ``slim_ros`` are thin adapters over it.
"""

__version__ = "0.1.0"

"""slim's ROS 2 nodes: thin rclpy adapters around the logic in ``slim_core.runtime``."""

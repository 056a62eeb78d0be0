"""The ROS 2 runtime's logic, free of rclpy: message validation, the safety monitor's
decision, the simulator's control loop and the graph's process launcher.

The nodes in ``slim_ros`` only wire parameters, topics and timers to these objects, so
everything here is tested without a ROS context.
"""

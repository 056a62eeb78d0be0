"""hold_responder: answers every observation at once with a hold command on /slim/arm_command.

No policy, no safety check: one DDS round trip and nothing else, the floor of the graph's
observation-to-command latency. ``slim bench ros`` measures it as its baseline.
"""

from __future__ import annotations

import sys

from rclpy.node import Node
from sensor_msgs.msg import JointState, Joy

from slim_core.recording import topics as rec
from slim_core.recording.messages import arm_command
from slim_core.runtime.monitor import hold_action
from slim_ros.plumbing import qos, run, to_msg


class HoldResponder(Node):
    def __init__(self, **node_options) -> None:
        super().__init__("hold_responder", **node_options)
        self.hold = hold_action(close_gripper=False)
        self.pub_cmd = self.create_publisher(Joy, rec.ARM_COMMAND, qos(rec.ARM_COMMAND))
        self.create_subscription(JointState, rec.OBSERVATION, self.on_observation, qos(rec.OBSERVATION))
        self.get_logger().info("hold_responder ready")

    def on_observation(self, msg: JointState) -> None:
        self.pub_cmd.publish(to_msg(Joy, arm_command(self.get_clock().now().nanoseconds, self.hold)))


def main(args: list[str] | None = None) -> int:
    return run(HoldResponder, args if args is not None else sys.argv)


if __name__ == "__main__":
    sys.exit(main())

"""The publisher behind ``slim ros send``: one message to a running graph, then exit.

``python -m slim_ros.sender COMMAND [VALUES...]`` (``slim ros send`` runs it inside the graph's
network namespace). Waits for the nodes' subscriptions to match (and, for a named
trajectory, for one cube pose to place it), publishes, and waits until every subscriber
acknowledged it; exit code 1 with one line when the graph is not there. ROS arguments after
``--ros-args`` are rclpy's (``-p use_sim_time:=true`` stamps in a lockstep graph's simulated time).
"""

from __future__ import annotations

import importlib
import sys
import time

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.utilities import remove_ros_args

from slim_core.recording import messages as m
from slim_core.recording import topics as rec
from slim_core.runtime.netns import require_confinement
from slim_core.runtime.sending import outgoing
from slim_core.runtime.topics import LINKS
from slim_ros.plumbing import qos, to_msg

WAIT_S = 10.0


def _message_class(msgtype: str) -> type:
    pkg, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def _spin_until(node: Node, condition, what: str) -> None:
    deadline = time.monotonic() + WAIT_S
    while not condition():
        if time.monotonic() > deadline:
            raise TimeoutError(f"no {what} after {WAIT_S:.0f} s: is `slim ros run` running (same network namespace and ROS_DOMAIN_ID)?")
        rclpy.spin_once(node, timeout_sec=0.05)


def send(command: str, values: list[str]) -> str:
    """Publish one message; returns what was sent, in words."""
    out = outgoing(command, values)
    node = Node("slim_send")
    try:
        cube: list[np.ndarray] = []
        if out.needs_cube:
            node.create_subscription(PoseStamped, rec.OBJECT_POSE, lambda msg: cube.append(m.pose_to_array(msg.pose)[:3]),
                                     qos(rec.OBJECT_POSE))
            _spin_until(node, lambda: cube, f"cube pose on {rec.OBJECT_POSE}")
        publisher = node.create_publisher(_message_class(out.msgtype), out.topic, qos(out.topic))
        # The node the message is for must be there, and every subscriber the graph shows matched,
        # or a recorder matched first would make it look delivered.
        consumer = LINKS[out.topic].subscribers[0]

        def matched() -> bool:
            listed = node.get_subscriptions_info_by_topic(out.topic)
            return any(info.node_name == consumer for info in listed) and publisher.get_subscription_count() >= len(listed)

        # In lockstep the controller and the executor take goals and skills from their upstream's verdicts only.
        hint = " (a lockstep graph takes them from waypoint_planner's plans only)" if out.topic in (rec.GOAL, rec.SKILL) else ""
        _spin_until(node, matched, f"{consumer} subscribed to {out.topic}{hint}")
        message = out.build(node.get_clock().now().nanoseconds, cube[-1] if cube else None)
        publisher.publish(to_msg(_message_class(out.msgtype), message))
        publisher.wait_for_all_acked(Duration(seconds=WAIT_S))
        points = len(message.get("poses", ())) if out.topic in (rec.WAYPOINTS, rec.ARRANGEMENT) else None
        return f"sent {command} on {out.topic}" + (f" ({points} poses)" if points is not None else "")
    finally:
        node.destroy_node()


def main(args: list[str] | None = None) -> int:
    args = list(sys.argv if args is None else args)
    words = remove_ros_args(args)
    if len(words) < 2:
        print("usage: python -m slim_ros.sender COMMAND [VALUES...]", file=sys.stderr)
        return 2
    require_confinement("slim ros send")
    rclpy.init(args=args)
    try:
        print(send(words[1], words[2:]))
        return 0
    except (ValueError, TimeoutError) as error:
        print(f"slim ros send: {error}", file=sys.stderr)
        return 1
    finally:
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())

"""What every slim node shares: QoS from the topic table, dict -> rclpy message, main()."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from slim_core.recording.messages import fill_ros_message
from slim_core.runtime.netns import require_confinement
from slim_core.runtime.topics import LINKS
from slim_core.runtime.validation import StampPolicy, validate_arm_command


def qos(topic: str) -> QoSProfile:
    """The QoS the topic table gives ``topic``."""
    q = LINKS[topic].topic.qos
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=q.depth,
        reliability=ReliabilityPolicy.RELIABLE if q.reliability == "reliable" else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if q.durability == "transient_local" else DurabilityPolicy.VOLATILE,
    )


def to_msg(msg_type: type, data: Mapping[str, Any]) -> Any:
    """A ROS-shaped dict as an rclpy message of ``msg_type``."""
    msg = fill_ros_message(msg_type(), _bytes_levels(data))
    return msg


def _bytes_levels(data: Mapping[str, Any]) -> Mapping[str, Any]:
    # DiagnosticStatus.level is a ROS `byte`: rclpy wants bytes, the dict builders give ints.
    if "status" in data:
        data = dict(data, status=[dict(s, level=bytes([s["level"]])) for s in data["status"]])
    return data


def stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def command_action(msg: Any, now_ns: int, frames: tuple[str, ...], stamp_policy: StampPolicy) -> np.ndarray:
    """The validated (7,) action of a sensor_msgs/Joy arm command; InvalidMessage says why not."""
    return validate_arm_command(
        msg.axes, msg.buttons, stamp_ns=stamp_ns(msg.header.stamp), now_ns=now_ns,
        frame_id=msg.header.frame_id, frames=frames, stamp_policy=stamp_policy,
    )


def run(node_factory: Callable[[], Node] | tuple[Callable[[], Node], ...], args: list[str] | None = None) -> int:
    """Start node(s) on one SingleThreadedExecutor; shut down cleanly on Ctrl-C / SIGTERM.

    The MultiThreadedExecutor of rclpy 7.1.6 collapses to a few Hz, hence single-threaded.
    The network rule is checked before rclpy touches DDS.
    """
    factories = node_factory if isinstance(node_factory, tuple) else (node_factory,)
    require_confinement("this node")
    rclpy.init(args=args)
    nodes: list[Node] = []
    try:
        executor = SingleThreadedExecutor()
        for factory in factories:
            nodes.append(factory())
            executor.add_node(nodes[-1])
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in nodes:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0

"""recorder: writes the graph's topics to a rosbag2-compatible MCAP bag, byte for byte.

Subscribes raw (rclpy hands over the CDR bytes it received, nothing is decoded) and gives
them to the same ``BagWriter`` plain-Python runs use, so ``slim replay`` / ``slim analyze``
read a ROS run without ROS. Messages are logged at their receipt time.
"""

from __future__ import annotations

import importlib
import sys
from datetime import datetime
from pathlib import Path

from rclpy.node import Node

from slim_core.recording import topics as rec
from slim_core.recording.bag import BagWriter
from slim_core.runtime.topics import GRAPH, LINKS, RECORDER
from slim_ros.plumbing import parameter_declarer, qos, ready_when_matched, run

RECORDED = tuple(link.topic.name for link in GRAPH if RECORDER in link.subscribers)
# Topics of the observation -> command loop: `slim ros run` starts its clock once the recorder hears them.
CONTROL_LOOP_TOPICS = (rec.OBSERVATION, rec.ARM_COMMAND_REQUEST, rec.ARM_COMMAND)
# Messages each subscription holds while the recorder cannot write (descheduled on a loaded machine):
# with a stream's own depth of 10 an 11th message dropped the oldest (a lockstep bag once lacked one
# step's cube poses); 1000 is 50 s of a 20 Hz stream, a few MB at most.
QUEUE_DEPTH = 1000


def message_class(msgtype: str) -> type:
    """'sensor_msgs/msg/Joy' -> sensor_msgs.msg.Joy"""
    pkg, kind, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


class Recorder(Node):
    # Stopped with the graph (``slim ros follow`` when the plan ends, Ctrl-C), it first writes what is still on
    # its way (``plumbing.run``): one lockstep bag once held 31 decisions for a 32-step plan.
    drain_on_stop_s = 0.5

    def __init__(self, **node_options) -> None:
        super().__init__("recorder", **node_options)
        declare = parameter_declarer(self)
        output_dir = declare("output_dir", "", "bag folder to create; empty = runs/ros_bag_<date-time>")
        names = declare("topics", list(RECORDED), "topics to record (from the graph table)")
        unknown = sorted(set(names) - set(LINKS))
        if unknown:
            raise ValueError(f"cannot record {unknown}: not in the graph table ({', '.join(LINKS)})")
        path = Path(output_dir or f"runs/ros_bag_{datetime.now():%Y%m%d_%H%M%S}")
        self.writer = BagWriter(path)
        self._control_loop = []  # subscriptions that must be matched before the recorder is ready
        for name in names:
            msgtype = LINKS[name].topic.msgtype
            self.writer.add_topic(name, msgtype, LINKS[name].topic.qos)
            sub = self.create_subscription(message_class(msgtype), name, self._writer_for(name, msgtype), qos(name, QUEUE_DEPTH), raw=True)
            if name in CONTROL_LOOP_TOPICS:
                self._control_loop.append(sub)
        # Chunks are also closed on a timer, so a quiet graph still reaches the disk.
        self.create_timer(self.writer.flush_period_s, self.writer.flush)
        self.get_logger().info(f"recording {len(names)} topics to {path}")
        # "ready" once the control loop's publishers are matched: from then on nothing is missed.
        ready_when_matched(self, self._control_loop, f"recorder ready: control-loop topics matched, recording to {path}")

    def _writer_for(self, name: str, msgtype: str):
        def write(data: bytes) -> None:
            self.writer.write_raw(name, msgtype, data, self.get_clock().now().nanoseconds)
        return write

    def close(self) -> None:
        self.writer.close()
        self.get_logger().info(f"bag closed: {self.writer.message_count} messages in {self.writer.path}")


def main(args: list[str] | None = None) -> int:
    return run(Recorder, args if args is not None else sys.argv)


if __name__ == "__main__":
    sys.exit(main())

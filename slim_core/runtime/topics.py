"""The ROS 2 graph: which node publishes and subscribes which topic.

Names, types and QoS of recorded topics come from ``slim_core.recording.topics`` (the one
table); the runtime adds the topics that only the live graph has. ``GRAPH`` is what the
README's "ROS 2 runtime" table shows and what the nodes and tests use.
"""

from __future__ import annotations

from dataclasses import dataclass

from slim_core.recording import topics as rec
from slim_core.recording.topics import Qos, Topic

# The executor's command before the safety monitor has seen it; only the monitor subscribes.
ARM_COMMAND_REQUEST = "/slim/arm_command_request"
# The standard ROS topic for node health: rejected messages, watchdog holds.
DIAGNOSTICS = rec.DIAGNOSTICS
# std_msgs/Int64 seed; negative = continue the world's own random stream.
RESET = "/slim/reset"

COMMAND_TYPE = "sensor_msgs/msg/Joy"  # header (stamp, frame_id), axes[6] in [-1, 1], buttons [gripper]

RUNTIME_TOPICS: dict[str, Topic] = {
    t.name: t
    for t in (
        Topic(ARM_COMMAND_REQUEST, COMMAND_TYPE, Qos(), "per observation", "skill_executor",
              "requested command: axes = 6-D normalized delta pose, buttons = [gripper 1 closes]"),
        Topic(DIAGNOSTICS, "diagnostic_msgs/msg/DiagnosticArray", Qos(), "on event", "every node",
              "rejected input (the reason), command-timeout holds"),
        Topic(RESET, "std_msgs/msg/Int64", Qos(), "on demand", "user",
              "reset the world with this seed (< 0: next seed of its stream)"),
    )
}


@dataclass(frozen=True)
class Link:
    """One topic of the graph and the nodes on either end."""

    topic: Topic
    publishers: tuple[str, ...]
    subscribers: tuple[str, ...]


def _topic(name: str, msgtype: str | None = None) -> Topic:
    """The recording table's entry (with the runtime's type where the two must differ)."""
    topic = RUNTIME_TOPICS.get(name) or rec.topic(name)
    if msgtype is not None and topic.msgtype != msgtype:
        topic = Topic(topic.name, msgtype, topic.qos, topic.rate, topic.producer, topic.description)
    return topic


SIM, EXECUTOR, MONITOR, RECORDER = "panda_sim", "skill_executor", "safety_monitor", "recorder"

GRAPH: tuple[Link, ...] = (
    Link(_topic(rec.OBSERVATION), (SIM,), (EXECUTOR, MONITOR, RECORDER)),
    Link(_topic(rec.JOINT_STATES), (SIM,), (RECORDER,)),
    Link(_topic(rec.EE_POSE), (SIM,), (RECORDER,)),
    Link(_topic(rec.OBJECT_POSE), (SIM,), (RECORDER,)),
    Link(_topic(rec.OBJECT_POSES), (SIM,), (RECORDER,)),
    Link(_topic(rec.CLOCK), (SIM,), (RECORDER,)),
    Link(_topic(rec.SKILL), ("user",), (EXECUTOR, RECORDER)),
    Link(_topic(ARM_COMMAND_REQUEST), (EXECUTOR,), (MONITOR, RECORDER)),
    Link(_topic(rec.ARM_COMMAND, COMMAND_TYPE), (MONITOR,), (SIM, RECORDER)),
    Link(_topic(rec.SAFETY), (MONITOR,), (RECORDER,)),
    Link(_topic(DIAGNOSTICS), (SIM, EXECUTOR, MONITOR), (RECORDER,)),
    Link(_topic(RESET), ("user",), (SIM,)),
)
LINKS: dict[str, Link] = {link.topic.name: link for link in GRAPH}


def graph_table() -> str:
    """The graph as a Markdown table (for the README)."""
    rows = ["| topic | type | QoS | rate | published by | subscribed by |", "|---|---|---|---|---|---|"]
    for link in GRAPH:
        t, q = link.topic, link.topic.qos
        rows.append(
            f"| `{t.name}` | `{t.msgtype}` | {q.reliability}, {q.durability}, depth {q.depth} | {t.rate} "
            f"| {', '.join(link.publishers)} | {', '.join(link.subscribers)} |"
        )
    return "\n".join(rows)

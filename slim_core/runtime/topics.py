"""The ROS 2 graph: which node publishes and subscribes which topic.

Every topic (name, type, QoS) is defined once, in ``slim_core.recording.topics`` (the recorded
table and the topics only the live graph has); this module says which nodes are on either end.
``GRAPH`` is what the README's "ROS 2 runtime" table shows and what the nodes and tests use.
"""

from __future__ import annotations

from dataclasses import dataclass

from slim_core.recording import topics as rec
from slim_core.recording.topics import Topic


@dataclass(frozen=True)
class Link:
    """One topic of the graph and the nodes on either end."""

    topic: Topic
    publishers: tuple[str, ...]
    subscribers: tuple[str, ...]


def _topic(name: str) -> Topic:
    return rec.topic(name)


SIM, EXECUTOR, MONITOR, RECORDER = "panda_sim", "skill_executor", "safety_monitor", "recorder"
CONTROLLER, PLANNER = "hrl_controller", "waypoint_planner"

GRAPH: tuple[Link, ...] = (
    Link(_topic(rec.OBSERVATION), (SIM,), (EXECUTOR, MONITOR, CONTROLLER, RECORDER)),
    Link(_topic(rec.JOINT_STATES), (SIM,), (RECORDER,)),
    Link(_topic(rec.EE_POSE), (SIM,), (RECORDER,)),
    Link(_topic(rec.OBJECT_POSE), (SIM,), (RECORDER,)),
    Link(_topic(rec.OBJECT_POSES), (SIM,), (PLANNER, RECORDER)),
    Link(_topic(rec.CLOCK), (SIM,), (RECORDER,)),
    Link(_topic(rec.SKILL), (CONTROLLER, "user"), (EXECUTOR, MONITOR, RECORDER)),  # the executor in real time (lockstep: the controller's status carries z)
    Link(_topic(rec.ARM_COMMAND_REQUEST), (EXECUTOR,), (MONITOR, RECORDER)),
    Link(_topic(rec.ARM_COMMAND), (MONITOR,), (SIM, EXECUTOR, RECORDER)),
    Link(_topic(rec.SAFETY), (MONITOR,), (RECORDER,)),
    Link(_topic(rec.DIAGNOSTICS), (SIM, EXECUTOR, MONITOR, CONTROLLER, PLANNER), (RECORDER,)),
    Link(_topic(rec.RESET), ("user",), (SIM, RECORDER)),
    Link(_topic(rec.EPISODE), (SIM,), (PLANNER, RECORDER)),
    Link(_topic(rec.WAYPOINTS), ("user",), (PLANNER, CONTROLLER, RECORDER)),
    Link(_topic(rec.ARRANGEMENT), ("user",), (PLANNER, RECORDER)),
    Link(_topic(rec.GOAL), (PLANNER, "user"), (CONTROLLER, RECORDER)),  # the controller in real time (lockstep: the planner's status carries it)
    Link(_topic(rec.ACTIVE_CUBE), (PLANNER, "user"), (SIM, PLANNER, CONTROLLER, RECORDER)),  # the planner: a user's choice; the controller in real time
    Link(_topic(rec.PLAN), (PLANNER,), (CONTROLLER, RECORDER)),  # the controller: a plan starts
    Link(_topic(rec.PLANNER_STATUS), (PLANNER,), (CONTROLLER, RECORDER)),
    Link(_topic(rec.CONTROLLER_STATUS), (CONTROLLER,), (EXECUTOR, RECORDER)),  # the executor in lockstep only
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

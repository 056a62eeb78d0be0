"""Helpers for the in-process ROS tests: a graph of real slim nodes plus a probe node, all on
one SingleThreadedExecutor with its own rclpy context. Waits are on conditions (matched
endpoints, received messages), never fixed sleeps."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState, Joy
from std_msgs.msg import Float64MultiArray, Int64

from slim_core.recording import messages
from slim_core.recording import topics as rec
from slim_ros.plumbing import qos, to_msg


class Probe(Node):
    """Stands in for the user: publishes skills and commands, records what the graph says."""

    def __init__(self, context) -> None:
        super().__init__("probe", context=context)
        self.commands: list[Joy] = []  # what the simulator is sent (/slim/arm_command)
        self.requests: list[Joy] = []
        self.safety: list[DiagnosticArray] = []
        self.diagnostics: list[DiagnosticArray] = []
        self.observations: list[JointState] = []
        for topic, kind, store in (
            (rec.ARM_COMMAND, Joy, self.commands),
            (rec.ARM_COMMAND_REQUEST, Joy, self.requests),
            (rec.SAFETY, DiagnosticArray, self.safety),
            (rec.DIAGNOSTICS, DiagnosticArray, self.diagnostics),
            (rec.OBSERVATION, JointState, self.observations),
        ):
            self.create_subscription(kind, topic, store.append, qos(topic))
        self.pub_skill = self.create_publisher(Float64MultiArray, rec.SKILL, qos(rec.SKILL))
        self.pub_request = self.create_publisher(Joy, rec.ARM_COMMAND_REQUEST, qos(rec.ARM_COMMAND_REQUEST))
        self._rogues: dict[str, object] = {}
        self.pub_reset = self.create_publisher(Int64, rec.RESET, qos(rec.RESET))

    # Publishers on the simulator's and the monitor's trusted topics exist only while a test uses
    # them: the simulator and the monitor refuse every message on a topic with a stranger on it.
    @property
    def pub_command(self):
        return self._rogue(rec.ARM_COMMAND, Joy)

    @property
    def pub_observation(self):
        return self._rogue(rec.OBSERVATION, JointState)

    def _rogue(self, topic: str, kind: type):
        if topic not in self._rogues:
            self._rogues[topic] = self.create_publisher(kind, topic, qos(topic))
        return self._rogues[topic]

    def drop_publisher(self, topic: str) -> None:
        """Destroy the probe's publisher on ``topic`` (created again on next use)."""
        self.destroy_publisher(self._rogues.pop(topic))

    def joy(self, axes, buttons=(0,), frame_id: str = "world", age_s: float = 0.0) -> Joy:
        msg = Joy()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(self.stamp_ago_ns(age_s), 1_000_000_000)
        msg.header.frame_id = frame_id
        msg.axes = [float(a) for a in axes]
        msg.buttons = list(buttons)
        return msg

    def observation(self, values, age_s: float = 0.0) -> JointState:
        """An observation message of ``values``, stamped ``age_s`` ago."""
        return to_msg(JointState, messages.observation(self.stamp_ago_ns(age_s), values))

    def stamp_ago_ns(self, age_s: float) -> int:
        """The probe's clock ``age_s`` ago (ns)."""
        return self.get_clock().now().nanoseconds - int(age_s * 1e9)

    def statuses(self, node: str) -> list[str]:
        """Messages of every /diagnostics status published by ``node`` so far."""
        return [s.message for array in self.diagnostics for s in array.status if s.name == node]


@contextmanager
def private_rclpy() -> Iterator[tuple[object, object, list[Node]]]:
    """An rclpy context of its own and slim's executor on it: yields (context, executor, nodes); every
    node put in ``nodes`` is destroyed, after the executor's shutdown (``plumbing.run``'s order), at the end."""
    from slim_ros.plumbing import chosen_executor

    context = rclpy.Context()
    rclpy.init(context=context)
    executor = chosen_executor()(context=context)
    nodes: list[Node] = []
    try:
        yield context, executor, nodes
    finally:
        executor.shutdown()
        for node in nodes:
            node.destroy_node()
        rclpy.shutdown(context=context)


def float_array(values) -> Float64MultiArray:
    msg = Float64MultiArray()
    msg.data = [float(v) for v in values]
    return msg


def overrides(params: dict[str, object]) -> list[Parameter]:
    return [Parameter(name, value=value) for name, value in params.items()]


@dataclass
class RosGraph:
    context: object
    executor: SingleThreadedExecutor
    nodes: dict[str, Node]
    probe: Probe
    removed: list[str] = field(default_factory=list)

    def spin_until(self, condition: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
            self.executor.spin_once(timeout_sec=0.02)

    def spin_for(self, duration_s: float) -> None:
        """Let the graph run (it is real time: the simulator steps at its own pace)."""
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)

    def remove(self, name: str) -> None:
        node = self.nodes.pop(name)
        self.executor.remove_node(node)
        getattr(node, "close", lambda: None)()
        node.destroy_node()
        self.removed.append(name)

    def shutdown(self) -> None:
        for name in list(self.nodes):
            self.remove(name)
        self.probe.destroy_node()
        self.executor.shutdown()
        rclpy.shutdown(context=self.context)


def create_node(context, name: str, params: dict[str, object]) -> Node:
    """One slim node by its name (``slim_ros.composed.NODE_CLASSES``), with parameter overrides."""
    import importlib

    from slim_ros.composed import NODE_CLASSES

    module, cls = NODE_CLASSES[name]
    return getattr(importlib.import_module(module), cls)(context=context, parameter_overrides=overrides(params))


def start_graph(node_params: dict[str, dict[str, object]]) -> RosGraph:
    """Create the given slim nodes (name -> parameter overrides) and a probe in one executor."""
    context = rclpy.Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    nodes = {}
    try:
        for name, params in node_params.items():
            nodes[name] = create_node(context, name, params)
            executor.add_node(nodes[name])
    except Exception:
        for node in nodes.values():
            node.destroy_node()
        rclpy.shutdown(context=context)
        raise
    probe = Probe(context)
    executor.add_node(probe)
    return RosGraph(context, executor, nodes, probe)


def add_node(graph: RosGraph, name: str, params: dict[str, object]) -> Node:
    """One more slim node in a running graph."""
    node = create_node(graph.context, name, params)
    graph.nodes[name] = node
    graph.executor.add_node(node)
    return node


def policy_with_phi(path) -> str:
    """An untrained skill policy file that carries a phi, so the zero-shot controller can run."""
    import torch

    from slim_core.layout import OBS
    from slim_core.learning.networks import StatePhi
    from slim_core.learning.policy import SkillPolicy

    base = SkillPolicy.untrained(seed=0)
    torch.manual_seed(0)
    phi = StatePhi.for_config(base.config)
    SkillPolicy(base.actor, base.obs_norm, base.config, "untrained, with phi", phi).save(path)
    return str(path)

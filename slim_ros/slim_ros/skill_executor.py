"""skill_executor: runs the skill policy pi(a | s, z) on every observation.

Subscribes to the observation and the skill vector z; publishes one arm command per
observation, stamped with the time the observation arrived, to the safety monitor.

With ``lockstep`` it answers observation t only once the controller's verdict on t (its status,
stamped t) and every skill that verdict counts are in, and stamps the command t, the time of the
state it answers (``slim_core.runtime.lockstep``).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import torch
from rcl_interfaces.msg import IntegerRange
from rclpy.node import Node
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState, Joy
from std_msgs.msg import Float64MultiArray

from slim_core.learning.policy import SkillPolicy, default_policy_path
from slim_core.recording import topics as rec
from slim_core.recording.messages import ERROR, arm_command
from slim_core.recording.topics import WORLD_FRAME
from slim_core.runtime.executor import SkillExecutor
from slim_core.runtime.lockstep import Turn, Turns
from slim_core.runtime.validation import InvalidMessage, observation_values, validate_observation
from slim_ros.plumbing import Reporter, guarded, parameter_declarer, qos, report_timings, run, stamp_ns, to_msg


class SkillExecutorNode(Node):
    def __init__(self, **node_options) -> None:
        super().__init__("skill_executor", **node_options)
        declare = parameter_declarer(self)
        policy_path = declare("policy_path", "", "skill policy file; empty = the shipped policies/slim/policy.pt")
        initial_skill = declare("initial_skill", [0.0], "skill z to start with (6 values); [0.0] = wait for /slim/skill",
                                dynamic_typing=True)  # accept [1, 0, 0, 0, 0, 0] (integers) as well
        deterministic = declare("deterministic", True, "act with the policy's mean instead of sampling")
        torch_threads = declare("torch_threads", 1, "CPU threads for inference (batch 1 gains nothing from more)",
                                integer_range=[IntegerRange(from_value=1, to_value=64)])
        self.frame_id = declare("frame_id", WORLD_FRAME, "frame_id of the published commands")
        self.stats_path = declare("stats_path", "", "write policy inference times (ms percentiles) as JSON here on shutdown")
        lockstep = declare("lockstep", False, "answer each observation only after hrl_controller's verdict on it and the "
                           "skills it counts (deterministic; needs panda_sim's lockstep and use_sim_time)")
        self.inference_s: list[float] = []
        self.turns = Turns() if lockstep else None
        self.answered_ns: int | None = None  # lockstep: the latest state a command was sent for

        torch.set_num_threads(torch_threads)
        self.executor_core = SkillExecutor(self._load_policy(policy_path), deterministic)
        self.pub_cmd = self.create_publisher(Joy, rec.ARM_COMMAND_REQUEST, qos(rec.ARM_COMMAND_REQUEST))
        self.report = Reporter(self)
        # A failing callback sends nothing: the monitor's watchdog then holds the arm.
        failed = lambda reason: self.reject(f"{reason} (no command sent: the monitor holds the arm)")  # noqa: E731
        self.create_subscription(JointState, rec.OBSERVATION, guarded(self.on_observation, failed), qos(rec.OBSERVATION))
        self.create_subscription(Float64MultiArray, rec.SKILL, guarded(self.on_skill, failed), qos(rec.SKILL))
        if lockstep:
            self.create_subscription(DiagnosticArray, rec.CONTROLLER_STATUS, guarded(self.on_controller_status, failed),
                                     qos(rec.CONTROLLER_STATUS))
        if list(initial_skill) != [0.0]:
            self._select(initial_skill)
        self.get_logger().info(f"skill_executor ready: {self.executor_core.policy.description}")

    def _load_policy(self, path: str) -> SkillPolicy:
        path = Path(path) if path else default_policy_path()
        if path.exists():
            return SkillPolicy.load(path)
        if self.get_parameter("policy_path").value:
            raise FileNotFoundError(f"policy_path {path} does not exist")
        self.get_logger().warning(f"no shipped policy at {path}: running an UNTRAINED policy (its mean actions are near zero: the arm barely moves)")
        return SkillPolicy.untrained(seed=0)

    def on_skill(self, msg: Float64MultiArray) -> None:
        if self.turns is None:
            self._select(msg.data)
            return
        self.turns.message(msg.data)
        self.take_turns()

    def on_controller_status(self, msg: DiagnosticArray) -> None:
        counted = next((v.value for s in msg.status for v in s.values if v.key == "skills_published"), "0")
        self.turns.verdict(stamp_ns(msg.header.stamp), int(counted))
        self.take_turns()

    def _select(self, values) -> None:
        try:
            z = self.executor_core.set_skill(values)
        except InvalidMessage as error:
            self.reject(f"dropped skill vector: {error}")
            return
        if z is None:
            self.get_logger().info("skill stopped (empty z): no commands, the arm holds")
            return
        self.get_logger().info("skill z = [" + ", ".join(f"{v:+.3f}" for v in z) + "]")

    def on_observation(self, msg: JointState) -> None:
        received = self.get_clock().now().nanoseconds
        try:
            values = validate_observation(observation_values(msg.name, msg.position))
        except InvalidMessage as error:
            self.reject(f"dropped observation: {error}")
            return
        if self.turns is None:
            self.answer(values, received)
            return
        self.turns.observe(stamp_ns(msg.header.stamp), values)
        self.take_turns()

    def take_turns(self) -> None:
        for turn in self.turns.take():
            self.take_turn(turn)

    def take_turn(self, turn: Turn) -> None:
        for values in turn.messages:
            self._select(values)
        if turn.stamp != self.answered_ns and self.answer(turn.observation, turn.stamp):
            self.answered_ns = turn.stamp

    def answer(self, values, stamp: int) -> bool:
        """Publish the command for an observation, stamped ``stamp``; False while no skill runs."""
        began = time.perf_counter()
        action = self.executor_core.act(values)
        if action is None:
            return False
        self.pub_cmd.publish(to_msg(Joy, arm_command(stamp, action, self.frame_id)))
        self.inference_s.append(time.perf_counter() - began)
        return True

    def close(self) -> None:
        report_timings(self, "policy_inference", self.inference_s, "commands", self.stats_path, "inference (validate + policy + publish)")

    def reject(self, reason: str) -> None:
        self.report(ERROR, reason)


def main(args: list[str] | None = None) -> int:
    return run(SkillExecutorNode, args if args is not None else sys.argv)


if __name__ == "__main__":
    sys.exit(main())

"""skill_executor: runs the skill policy pi(a | s, z) on every observation.

Subscribes to the observation and the skill vector z; publishes one arm command per
observation, stamped with that observation's own stamp (the time of the state it answers: the
monitor judges it against that state), to the safety monitor.

With ``act_ahead`` it computes the next command while the robot steps, from the command the monitor
sent (/slim/arm_command) and the state it leads to (``SkillExecutor.prepare``), and sends it as soon as
that state is observed.

With ``lockstep`` it answers observation t only once the controller's verdict on t (its status,
stamped t) is in, takes a new skill from that verdict (not from /slim/skill: a lost skill message
cannot stall the graph), and stamps the command t, the time of the state it answers
(``slim_core.runtime.lockstep``); a verdict on t that comes again (the world still waits on t)
sends the same command again. It observes t with the cube that verdict names (a handover's next
cube, from the cubes' states in the observation message).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import torch
from rcl_interfaces.msg import FloatingPointRange, IntegerRange
from rclpy.node import Node
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState, Joy
from std_msgs.msg import Float64MultiArray

from slim_core.learning.policy import SkillPolicy, default_policy_path
from slim_core.recording import topics as rec
from slim_core.recording.messages import ERROR, arm_command
from slim_core.recording.topics import WORLD_FRAME
from slim_core.runtime.ahead import OneStepAhead
from slim_core.runtime.executor import SkillExecutor
from slim_core.runtime.lockstep import Turn, Turns, observation_showing
from slim_core.runtime.validation import InvalidMessage, StampPolicy, observation_parts
from slim_core.world.world import WorldConfig
from slim_ros.plumbing import Reporter, guarded, joy_to_action, parameter_declarer, qos, ready_when_matched, report_timings, run, stamp_ns, to_msg


_SENT_STAMPS = StampPolicy(max_age_s=1.0)  # a sent command only says what the robot plays next: any fresh one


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
        lockstep = declare("lockstep", False, "answer each observation only after hrl_controller's verdict on it, taking "
                           "skills from the verdicts (deterministic; needs panda_sim's lockstep and use_sim_time)")
        act_ahead = declare("act_ahead", True, "compute the next command while the robot steps, from the command the "
                            "monitor sent; sent at once when the state comes as predicted (off in lockstep: every "
                            "command is computed on its own observation there)")
        control_hz = declare("control_hz", 20.0, "control rate of the world (acting ahead predicts one step of it)",
                             floating_point_range=[FloatingPointRange(from_value=1.0, to_value=500.0)])
        self.inference_s: list[float] = []
        self.turns = Turns() if lockstep else None
        self.answered: tuple[Joy, object, object] | None = None  # the last command sent, its observation and gripper state

        torch.set_num_threads(torch_threads)
        ahead = OneStepAhead.for_world(WorldConfig(control_hz=control_hz)) if act_ahead and not lockstep else None
        self.executor_core = SkillExecutor(self._load_policy(policy_path), deterministic, ahead)
        self.pub_cmd = self.create_publisher(Joy, rec.ARM_COMMAND_REQUEST, qos(rec.ARM_COMMAND_REQUEST))
        self.report = Reporter(self)
        # A failing callback sends nothing: the monitor's watchdog then holds the arm.
        failed = lambda reason: self.reject(f"{reason} (no command sent: the monitor holds the arm)")  # noqa: E731
        observations = self.create_subscription(JointState, rec.OBSERVATION, guarded(self.on_observation, failed), qos(rec.OBSERVATION))
        if not lockstep:  # in lockstep the controller's verdicts carry the skills
            self.create_subscription(Float64MultiArray, rec.SKILL, guarded(self.on_skill, failed), qos(rec.SKILL))
        if self.executor_core.ahead is not None:
            self.create_subscription(Joy, rec.ARM_COMMAND, guarded(self.on_sent, failed), qos(rec.ARM_COMMAND))
        if list(initial_skill) != [0.0]:
            self._select(initial_skill)
        ready = f"skill_executor ready: {self.executor_core.policy.description}"
        if lockstep:
            verdicts = self.create_subscription(DiagnosticArray, rec.CONTROLLER_STATUS, guarded(self.on_controller_status, failed),
                                                qos(rec.CONTROLLER_STATUS))
            # A verdict or state lost before the match would make the lockstep graph wait for ever (hrl_controller's note).
            ready_when_matched(self, [observations, verdicts, self.pub_cmd], ready)
        else:
            self.get_logger().info(ready)

    def _load_policy(self, path: str) -> SkillPolicy:
        path = Path(path) if path else default_policy_path()
        if path.exists():
            return SkillPolicy.load(path)
        if self.get_parameter("policy_path").value:
            raise FileNotFoundError(f"policy_path {path} does not exist")
        self.get_logger().warning(f"no shipped policy at {path}: running an UNTRAINED policy (its mean actions are near zero: the arm barely moves)")
        return SkillPolicy.untrained(seed=0)

    def on_skill(self, msg: Float64MultiArray) -> None:
        self._select(msg.data)

    def on_controller_status(self, msg: DiagnosticArray) -> None:
        values = {v.key: v.value for s in msg.status for v in s.values}
        cube = values.get("active_cube", "None")
        skill = values.get("skill", "[]")  # the controller's latest skill; none: it sent the stop (an empty z)
        self.turns.verdict(stamp_ns(msg.header.stamp), int(values.get("skills_published", 0)), skill, None if cube == "None" else int(cube))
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
        try:
            values, gripper, cubes = observation_parts(msg.name, msg.position)
        except InvalidMessage as error:
            self.reject(f"dropped observation: {error}")
            return
        if self.turns is None:  # stamped with the state it answers: the monitor judges it against that one
            self.answer(values, stamp_ns(msg.header.stamp), gripper)
            return
        self.turns.observe(stamp_ns(msg.header.stamp), (values, cubes))
        self.take_turns()

    def take_turns(self) -> None:
        for turn in self.turns.take():
            self.take_turn(turn)

    def take_turn(self, turn: Turn) -> None:
        if turn.message is not None:
            self._select(json.loads(turn.message))
        if self.answered is not None and stamp_ns(self.answered[0].header.stamp) == turn.stamp:
            self.pub_cmd.publish(self.answered[0])  # the verdict again: the world still waits, the command may have been lost
            return
        self.answer(observation_showing(turn.observation, turn.verdict), turn.stamp)

    def answer(self, values, stamp: int, gripper=None) -> None:
        """Publish the command for an observation, stamped ``stamp``; nothing while no skill runs."""
        began = time.perf_counter()
        action = self.executor_core.act(values, gripper)
        if action is None:
            return
        msg = to_msg(Joy, arm_command(stamp, action, self.frame_id))
        self.pub_cmd.publish(msg)
        self.inference_s.append(time.perf_counter() - began)
        self.answered = (msg, values, gripper)

    def on_sent(self, msg: Joy) -> None:
        """The monitor's command for the last observation answered: compute the next one now."""
        if self.answered is None or stamp_ns(msg.header.stamp) != stamp_ns(self.answered[0].header.stamp):
            return  # a watchdog hold, or the answer to an older observation
        try:
            sent = joy_to_action(msg, self.get_clock().now().nanoseconds, (msg.header.frame_id,), _SENT_STAMPS)
        except InvalidMessage:
            return  # panda_sim refuses it and says so; nothing to prepare
        self.executor_core.prepare(self.answered[1], self.answered[2], sent)

    def close(self) -> None:
        ahead = {"policy_acted_ahead_fraction": self.executor_core.acted_ahead / max(len(self.inference_s), 1)}
        report_timings(self, "policy_inference", self.inference_s, "commands", self.stats_path,
                       "inference (validate + policy + publish)", ahead)

    def reject(self, reason: str) -> None:
        self.report(ERROR, reason)


def main(args: list[str] | None = None) -> int:
    return run(SkillExecutorNode, args if args is not None else sys.argv)


if __name__ == "__main__":
    sys.exit(main())

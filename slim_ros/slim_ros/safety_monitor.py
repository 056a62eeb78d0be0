"""safety_monitor: the gate between the skill executor and the robot.

Every requested arm command is validated, then forwarded, clamped or replaced by a hold so
that the state one control step ahead stays safe under the training indicator I(s)
(``slim_core.runtime.monitor``). Publishes the indicator of the observed state and the
decision on /slim/safety; holds the arm when requests stop arriving. A request is stamped with
the observation it answers and judged against that one (one that overtook its observation waits
for it); holds are stamped with the latest observation's stamp.

With ``judge_ahead`` it judges the executor's next command while the robot steps (``SafetyMonitor.judge_ahead``:
the same policy file as skill_executor, and the skill on /slim/skill): a command that arrives as predicted is
decided without waiting for its rollouts. That judgement runs a twin step at a time between the node's other
callbacks (``SafetyMonitor.judging_ahead``): a new skill that comes in meanwhile drops it and starts the new
skill's at once; an observation or a request that comes in first has it finished before it is served.

With ``lockstep`` (``slim_core.runtime.lockstep``) a request waits for its observation even before
the first one, a republished observation is taken once, and no watchdog holds are sent: the
simulator waits for the answer. A request that comes again for the state last judged (the world
still waits on it: the command may have been lost) is answered with the same command, not judged again.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import FloatingPointRange, IntegerRange
from rclpy.node import Node
from sensor_msgs.msg import JointState, Joy
from std_msgs.msg import Float64MultiArray

from slim_core.recording import messages as m
from slim_core.recording import topics as rec
from slim_core.runtime.executor import SkillExecutor
from slim_core.runtime.monitor import CLAMP, FORWARD, CommandWatchdog, Decision, SafetyMonitor, hold_action
from slim_core.runtime.sim_loop import ANSWER_WINDOW
from slim_core.runtime.validation import InvalidMessage, StampOrder, StampPolicy, observation_parts
from slim_core.world.world import WorldConfig
from slim_ros.plumbing import (Reporter, SourceCheck, guarded, joy_to_action, parameter_declarer, qos, ready_when_matched, report_timings, run,
                               stamp_ns, to_msg)

DECISION_STATUS = "safety_monitor/decision"
_LEVEL = {FORWARD: m.OK, CLAMP: m.WARN}


class SafetyMonitorNode(Node):
    def __init__(self, **node_options) -> None:
        super().__init__("safety_monitor", **node_options)
        declare = parameter_declarer(self)
        control_hz = declare("control_hz", 20.0, "control rate of the world (prediction horizon, hold rate)",
                             floating_point_range=[FloatingPointRange(from_value=1.0, to_value=500.0)])
        timeout_s = declare("command_timeout_s", 0.25, "hold the arm after this long without a command",
                            floating_point_range=[FloatingPointRange(from_value=0.001, to_value=60.0)])
        max_age_s = declare("command_max_age_s", 0.25, "commands stamped longer ago are stale",
                            floating_point_range=[FloatingPointRange(from_value=0.001, to_value=10.0)])
        self.frames = tuple(declare("command_frames", ["world"], "frame_ids accepted on arm commands"))
        clamp_levels = declare("clamp_levels", 11, "fractions of the requested delta tried when clamping (1 ... 0)",
                               integer_range=[IntegerRange(from_value=2, to_value=101)])
        lockstep = declare("lockstep", False, "judge each request against the observation with its stamp and send no "
                           "watchdog holds (deterministic; needs panda_sim's lockstep and use_sim_time)")
        observation_source = declare("observation_source", "panda_sim", "the only node whose /slim/observation is "
                                     "used (any other publisher on the topic holds the arm and is reported)")
        judge_ahead = declare("judge_ahead", True, "judge the executor's next command while the robot steps, so one that "
                              "arrives as predicted is forwarded at once (needs skill_executor's deterministic policy)")
        policy_path = declare("policy_path", "", "the skill_executor's policy file, for judging ahead; empty = the shipped "
                              "policies/slim/policy.pt")
        initial_skill = declare("initial_skill", [0.0], "the skill_executor's initial_skill, for judging ahead until "
                                "/slim/skill sends one; [0.0] = none", dynamic_typing=True)
        self.stats_path = declare("stats_path", "", "write decision times (ms percentiles) and the share judged ahead "
                                  "as JSON here on shutdown")

        config = WorldConfig(control_hz=control_hz)
        self.control_period_s = config.control_dt
        # One MuJoCo thread: at real-time priority, a twin on both cores starved the executor and the simulator.
        self.monitor = SafetyMonitor.for_world(config, clamp_levels, twin_threads=1)
        self.watchdog = CommandWatchdog(timeout_s)
        self.stamp_policy = StampPolicy(max_age_s=max_age_s)
        self.holding_reported = False
        self.close_gripper = False
        self.observed_ns: int | None = None  # the stamp (the state's time) of the observation commands are judged against
        self.request_order = StampOrder("arm command request")
        self.lockstep = lockstep
        self.waiting_request: tuple[int, object, str] | None = None  # (stamp, action, frame) ahead of its observation
        self.report = Reporter(self)
        self.decide_s: list[float] = []
        self.judged_ahead = 0
        self.forecaster = self._forecaster(policy_path) if judge_ahead else None
        if self.forecaster is not None and list(initial_skill) != [0.0]:
            try:
                self.forecaster.set_skill(initial_skill)
            except InvalidMessage as error:  # skill_executor refuses it too, and says so
                self.get_logger().warning(f"initial_skill not used for judging ahead: {error}")
        self.last_sent: tuple[int, object] | None = None  # (stamp of the state judged, the command sent for it)
        self.command_msg: Joy | None = None  # the last command published (lockstep: the answer to a repeated request)
        self.judging = None  # the judgement ahead in progress (its remaining slices), or None

        self.pub_cmd = self.create_publisher(Joy, rec.ARM_COMMAND, qos(rec.ARM_COMMAND))
        self.pub_safety = self.create_publisher(DiagnosticArray, rec.SAFETY, qos(rec.SAFETY))
        self.observation_source = SourceCheck(self, rec.OBSERVATION, observation_source, StampPolicy(max_age_s=max_age_s))
        self.observation_source.subscription = self.create_subscription(
            JointState, rec.OBSERVATION, guarded(self.on_observation, self.failed), qos(rec.OBSERVATION))
        requests = self.create_subscription(Joy, rec.ARM_COMMAND_REQUEST, guarded(self.on_request, self.failed), qos(rec.ARM_COMMAND_REQUEST))
        if self.forecaster is not None:
            self.create_subscription(Float64MultiArray, rec.SKILL, guarded(self.on_skill, self.failed), qos(rec.SKILL))
            # Fires as soon as the executor is free while a judgement ahead is in progress (cancelled otherwise):
            # one slice per call, so what came in meanwhile is served in between.
            self.judging_timer = self.create_timer(0.0, guarded(self.advance_judging, self.failed))
            self.judging_timer.cancel()
        if not lockstep:
            self.create_timer(1.0 / control_hz, guarded(self.on_watchdog, self.failed))
        holding = "lockstep: no watchdog" if lockstep else f"hold after {timeout_s:g} s without commands"
        ahead = f", judging ahead with {self.forecaster.policy.description}" if self.forecaster else ""
        ready = f"safety_monitor ready: {holding}{ahead}"
        if lockstep:  # a state or request lost before the match would make the lockstep graph wait for ever
            ready_when_matched(self, [self.observation_source.subscription, requests, self.pub_cmd], ready)
        else:
            self.get_logger().info(ready)

    def _forecaster(self, policy_path: str) -> SkillExecutor | None:
        import torch  # only for judging ahead: without it the monitor needs no torch

        from slim_core.learning.policy import SkillPolicy, default_policy_path

        path = Path(policy_path) if policy_path else default_policy_path()
        if not path.exists():
            if policy_path:
                raise FileNotFoundError(f"policy_path {path} does not exist")
            self.get_logger().warning(f"no shipped policy at {path}: every command is judged when it arrives")
            return None
        torch.set_num_threads(1)
        return SkillExecutor(SkillPolicy.load(path))

    def on_skill(self, msg: Float64MultiArray) -> None:
        try:
            self.forecaster.set_skill(msg.data)
        except InvalidMessage:
            self.forecaster.set_skill([])  # skill_executor reports it; nothing to predict until a good one
        if self.last_sent is not None and self.last_sent[0] == self.observed_ns:
            self.judge_next(self.last_sent[1])  # a new skill since the last command: the next one is the new skill's

    def now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def on_observation(self, msg: JointState) -> None:
        stamp = stamp_ns(msg.header.stamp)
        if self.lockstep and stamp == self.observed_ns:
            return  # the simulator republished the state it waits on: judged once
        self.finish_judging()
        try:
            self.observation_source.admit(stamp, self.now_ns())
            obs, gripper, _ = observation_parts(msg.name, msg.position)  # the arm's safety: whichever cube is active
            self.monitor.observe(obs, gripper)
        except ValueError as error:  # InvalidMessage, or a state the monitor refuses: it now holds
            self.observed_ns = None
            self.report(m.ERROR, f"dropped observation: {error}")
            return
        self.observed_ns = stamp
        if self.waiting_request is not None and self.waiting_request[0] <= stamp:
            request, self.waiting_request = self.waiting_request, None
            self.judge(*request)

    def on_request(self, msg: Joy) -> None:
        stamp = stamp_ns(msg.header.stamp)
        if self.lockstep and self.command_msg is not None and stamp_ns(self.command_msg.header.stamp) == stamp:
            self.pub_cmd.publish(self.command_msg)  # asked again: the world still waits on that state
            return
        if self.lockstep and self.waiting_request is not None and self.waiting_request[0] == stamp:
            return  # asked again before its observation came: it is judged once, when that does
        self.finish_judging()
        now = self.now_ns()
        try:
            action = joy_to_action(msg, now, self.frames, self.stamp_policy)
            self.request_order.check(stamp)
        except InvalidMessage as error:
            self.report(m.ERROR, f"dropped arm command: {error}")
            return
        self.watchdog.feed(now)
        self.holding_reported = False
        # A request is stamped with the state it answers. One that overtook its observation (the executor heard
        # it first) waits for it; judged against the latest, it was judged against the state before (with the
        # EventsExecutor, unthrottled: half the decisions, none judged ahead).
        if (self.observed_ns is None and self.lockstep) or (self.observed_ns is not None and stamp > self.observed_ns):
            self.waiting_request = (stamp, action, msg.header.frame_id)  # judged when its observation is in
            return
        self.judge(stamp, action, msg.header.frame_id)

    def judge(self, stamp: int, action, frame_id: str) -> None:
        """Forward, clamp or hold the request stamped ``stamp`` against the latest observation."""
        now = self.now_ns()
        if self.observed_ns is None or (now - self.observed_ns) * 1e-9 > self.stamp_policy.max_age_s:
            self.report(m.WARN, "no fresh observation from the simulator: cannot judge commands, holding")
            self.send(stamp, hold_action(self.close_gripper))
            return
        began = time.perf_counter()
        decision = self.monitor.decide(action)
        self.close_gripper = bool(decision.action[-1] > 0)
        # Keep the request's stamp: downstream, staleness refers to the observation it answers.
        self.send(stamp, decision.action, frame_id)
        self.decide_s.append(time.perf_counter() - began)
        self.judged_ahead += decision.judged_ahead
        self.publish_safety(self.observed_ns, decision)  # stamped with the state judged, as plain-Python bags are
        if decision.kind != FORWARD:  # every decision is on /slim/safety; the log gets at most one a second
            self.get_logger().warning(self.describe(decision), throttle_duration_sec=1.0)
        if self.forecaster is not None:  # the command is out: the rest of the period is free for the next one
            self.last_sent = (self.observed_ns, m.transmitted_action(decision.action))
            self.judge_next(self.last_sent[1])

    def in_time(self) -> bool:
        """The last command went out within the simulator's answer window: the next observation is the state
        it leads to. A late one is applied a step late, to another state: judging ahead from it wasted 30-40 ms,
        the next observation waited for that, its command was late in turn, and the graph stayed a step behind
        (traced: 19.4 Hz at 20 Hz with every decision judged on arrival for as long as it lasted).

        In lockstep every command is in time: the simulator waits for it. Its clock, though, may already
        show the next step when a new skill comes in, and judged by it the skill's forecast was dropped
        now and then (one CI run: 19 of 32 commands judged ahead in the lockstep follow test)."""
        return self.lockstep or (self.now_ns() - self.last_sent[0]) * 1e-9 < ANSWER_WINDOW * self.control_period_s

    def judge_next(self, sent) -> None:
        """Start judging the command skill_executor will send once ``sent`` has been played
        (``SafetyMonitor.judging_ahead``), if it was sent in time; one in progress is dropped (a new skill
        came in: the next command is the new skill's). The first slice, the prediction, runs now."""
        self.drop_judging()
        if not self.in_time():
            return
        self.judging = self.monitor.judging_ahead(sent, self.predicted_command)
        self.judging_timer.reset()
        self.advance_judging()

    def advance_judging(self) -> None:
        """One slice of the judgement ahead in progress (the timer's callback)."""
        if self.judging is None:
            self.judging_timer.cancel()
            return
        try:
            next(self.judging)
        except StopIteration:
            self.judging = None
        except (ValueError, FloatingPointError) as error:  # the next command is judged when it arrives
            self.judging = None
            self.report(m.WARN, f"could not judge the next command ahead: {error}")
        if self.judging is None:
            self.judging_timer.cancel()

    def finish_judging(self) -> None:
        """The judgement ahead in progress, run to its end now: what just came in needs the monitor."""
        while self.judging is not None:
            self.advance_judging()

    def drop_judging(self) -> None:
        if self.judging is not None:
            self.judging.close()
            self.judging = None
            self.judging_timer.cancel()

    def predicted_command(self, obs):
        """The command skill_executor will send for ``obs``, as it arrives here (None without a skill)."""
        action = self.forecaster.act(obs)
        return None if action is None else m.transmitted_action(action)

    def close(self) -> None:
        self.drop_judging()
        ahead = {"monitor_judged_ahead_fraction": self.judged_ahead / max(len(self.decide_s), 1)}
        report_timings(self, "monitor_graph_decide", self.decide_s, "monitor_graph_decisions", self.stats_path,
                       "decisions (judge + send)", ahead)

    def on_watchdog(self) -> None:
        now = self.now_ns()
        if not self.watchdog.expired(now):
            return
        if not self.holding_reported:
            silence = self.watchdog.silence_s(now)
            why = "no command received yet" if silence is None else f"no command for {silence:.2f} s"
            self.report(m.WARN, f"{why}: holding the arm")
            self.holding_reported = True
        self.send(self.hold_stamp(now), hold_action(self.close_gripper))

    def hold_stamp(self, now: int) -> int:
        """A hold answers the latest observation: its stamp (commands are stamped with their state), else now."""
        return self.observed_ns if self.observed_ns is not None else now

    def send(self, stamp: int, action, frame_id: str | None = None) -> None:
        self.command_msg = to_msg(Joy, m.arm_command(stamp, action, frame_id or self.frames[0]))
        self.pub_cmd.publish(self.command_msg)

    def failed(self, reason: str) -> None:
        """A callback raised: hold the arm and say so."""
        self.report(m.ERROR, f"{reason}: holding the arm")
        self.send(self.hold_stamp(self.now_ns()), hold_action(self.close_gripper))

    @staticmethod
    def describe(decision: Decision) -> str:
        fired = ", ".join(decision.fired) or "none"
        if decision.kind == FORWARD:
            return "forwarded"
        if decision.kind == CLAMP:
            return f"clamped to {decision.scale:.0%} of the requested delta (would fire: {fired})"
        return f"replaced by a hold (would fire: {fired}; no safe fraction of the command)"

    def publish_safety(self, observed_ns: int, decision: Decision) -> None:
        data = m.safety(observed_ns, decision.current, decision.unsafe_now)
        data["status"].append({
            "level": _LEVEL.get(decision.kind, m.ERROR),
            "name": DECISION_STATUS,
            "message": self.describe(decision),
            "hardware_id": "panda",
            "values": [
                {"key": "decision", "value": decision.kind},
                {"key": "scale", "value": f"{decision.scale:.3f}"},
                {"key": "fired", "value": ",".join(decision.fired)},
                {"key": "judged_ahead", "value": "true" if decision.judged_ahead else "false"},
            ],
        })
        self.pub_safety.publish(to_msg(DiagnosticArray, data))


def main(args: list[str] | None = None) -> int:
    return run(SafetyMonitorNode, args if args is not None else sys.argv)


if __name__ == "__main__":
    sys.exit(main())

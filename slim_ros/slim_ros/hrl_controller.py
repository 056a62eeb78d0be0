"""hrl_controller: a goal in, a skill z on /slim/skill every K control steps out.

Runs ``slim_core.runtime.controller_loop`` over a skill selector (parameter ``controller``:
``zero_shot``, z from the skill policy's phi, or ``hrl``, the trained high-level policy in
``hrl_policy_path``). Subscribes to the observation, /slim/goal (geometry_msgs/PoseStamped,
frame world), /slim/waypoints (an empty Path cancels) and the planner's status (a plan that
ended stops the skill). Publishes its state on /slim/controller_status every observation and
an empty z when it stops (the executor then sends nothing and the arm holds). A goal reached
stops the skill, except in a plan (from the planner's /slim/plan, published before its first goal,
to the end of the plan on its status): there the planner alone judges its points and hands over the
next goal, as in lockstep and in ``slim eval trajectories`` (a stop at each point held the arm a step
or more until the next goal came: 15 steps without a command in one 15 s bench window).

With ``lockstep`` it answers each observation only once the planner's verdict on it (its status,
stamped with the state it judged) is in, takes a new goal from that verdict (not from /slim/goal:
a lost goal message cannot stall the graph), and stamps its own status with that state, the
number of skills it has published and the latest of them; a verdict that comes again is answered
again (``slim_core.runtime.lockstep``).
In a world of several cubes it observes each state with the cube the planner names: the verdict's
in lockstep, in real time the last one on /slim/active_cube (the planner sends it just before the
goal of a handover, so the new cube's first skill is chosen for the new cube).

A controller that cannot be built (e.g. a skills file without phi) does not stop the graph:
the node reports why on /diagnostics and refuses goals with that reason.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import torch
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Path as PathMsg
from rcl_interfaces.msg import FloatingPointRange, IntegerRange
from sensor_msgs.msg import JointState
from rclpy.node import Node
from std_msgs.msg import Float64MultiArray, Int64

from slim_core.control import DEFAULT_STEPS_PER_SELECTION, make_selector
from slim_core.learning.policy import SkillPolicy, default_policy_path
from slim_core.recording import messages as m
from slim_core.recording import topics as rec
from slim_core.runtime.controller_loop import ControllerLoop
from slim_core.runtime.goals import Goal, GoalRules, validate_goal
from slim_core.runtime.lockstep import Turn, Turns, observation_showing
from slim_core.runtime.planner_loop import ACTIVE, FAILED
from slim_core.runtime.validation import InvalidMessage, StampPolicy, observation_parts
from slim_ros.plumbing import guarded, parameter_declarer, qos, ready_when_matched, report_timings, run, stamp_ns, to_msg

_LEVEL = {FAILED: m.WARN}


class HrlControllerNode(Node):
    def __init__(self, **node_options) -> None:
        super().__init__("hrl_controller", **node_options)
        declare = parameter_declarer(self)
        controller = declare("controller", "zero_shot", "zero_shot (z from phi) or hrl (the trained high-level policy)")
        hrl_policy_path = declare("hrl_policy_path", "", "high-level policy file for controller hrl")
        policy_path = declare("policy_path", "", "skill policy file; empty = the shipped policies/slim/policy.pt")
        task = declare("task", "position", "position (reach the goal's position) or orientation (its orientation)")
        steps = declare("steps_per_selection", DEFAULT_STEPS_PER_SELECTION, "control steps between skill choices (K)",
                        integer_range=[IntegerRange(from_value=1, to_value=10_000)])
        control_hz = declare("control_hz", 20.0, "control rate of the world (turns goal_timeout_s into steps)",
                             floating_point_range=[FloatingPointRange(from_value=1.0, to_value=500.0)])
        timeout_s = declare("goal_timeout_s", 0.0, "simulated seconds before a goal counts as failed; 0 = never",
                            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=3600.0)])
        frames = tuple(declare("frames", [rec.WORLD_FRAME], "frame_ids accepted on goals"))
        max_age_s = declare("max_age_s", 2.0, "stamped goals older than this are stale (zero stamps count as unstamped)",
                            floating_point_range=[FloatingPointRange(from_value=0.01, to_value=3600.0)])
        torch.set_num_threads(declare("torch_threads", 1, "CPU threads for the selector",
                                      integer_range=[IntegerRange(from_value=1, to_value=64)]))
        self.stats_path = declare("stats_path", "", "write goal-to-skill latencies (ms percentiles) as JSON here on shutdown")
        lockstep = declare("lockstep", False, "answer each observation only after the planner's verdict on it, taking goals "
                           "from the verdicts (deterministic; needs waypoint_planner, panda_sim's lockstep and use_sim_time)")
        self.turns = Turns() if lockstep else None
        self.skills_published = 0  # counted on the status: in lockstep the executor waits for as many
        self.rules = GoalRules(frames=frames, stamp=StampPolicy(max_age_s=max_age_s, max_future_s=0.5))
        self.goal_stamp_ns: int | None = None  # the pending goal's stamp until its first skill is out
        self.goal_to_skill_s: list[float] = []
        self.planner_state: str | None = None  # the state in the planner's last status
        self.turn_cube: int | None = None  # lockstep: the cube the planner's verdict on the last turn named
        self.heard_cube: int | None = None  # real time: the cube last named on /slim/active_cube
        self.observed: tuple | None = None  # real time: the latest observation and cube states (observation_parts)

        self.pub_skill = self.create_publisher(Float64MultiArray, rec.SKILL, qos(rec.SKILL))
        self.pub_status = self.create_publisher(DiagnosticArray, rec.CONTROLLER_STATUS, qos(rec.CONTROLLER_STATUS))
        self.pub_diag = self.create_publisher(DiagnosticArray, rec.DIAGNOSTICS, qos(rec.DIAGNOSTICS))
        self.loop: ControllerLoop | None = None
        self.unavailable = ""
        try:
            spec = controller if controller != "hrl" else f"hrl:{hrl_policy_path}"
            selector = make_selector(spec, self._load_policy(policy_path), task)
            self.loop = ControllerLoop(selector, steps, round(timeout_s * control_hz), task, stop_at_goal=not lockstep)
        except (ValueError, FileNotFoundError) as error:
            self.unavailable = f"controller {controller!r} unavailable: {error}"
            self.reject(self.unavailable)
        inputs = [
            self.create_subscription(JointState, rec.OBSERVATION, guarded(self.on_observation, self.reject), qos(rec.OBSERVATION)),
            self.create_subscription(DiagnosticArray, rec.PLANNER_STATUS, guarded(self.on_planner_status, self.reject), qos(rec.PLANNER_STATUS)),
        ]
        if not lockstep:  # in lockstep the planner's verdicts carry the goals
            self.create_subscription(PoseStamped, rec.GOAL, guarded(self.on_goal, self.reject), qos(rec.GOAL))
        self.create_subscription(PathMsg, rec.WAYPOINTS, guarded(self.on_waypoints, self.reject), qos(rec.WAYPOINTS))
        self.create_subscription(PathMsg, rec.PLAN, guarded(self.on_plan, self.reject), qos(rec.PLAN))
        if not lockstep:  # in lockstep the planner's verdict names the cube
            self.create_subscription(Int64, rec.ACTIVE_CUBE, guarded(self.on_active_cube, self.reject), qos(rec.ACTIVE_CUBE))
        self.description = f"{controller}, task {task}, K = {steps}" + (", lockstep" if lockstep else "") + (f" ({self.unavailable})" if self.unavailable else "")
        # "ready" once the executor hears /slim/skill: a skill published before that would be lost. In lockstep
        # also once the simulator and the planner are heard: a verdict sent before the match is lost, and the
        # graph then waits a republish interval for it (a lockstep follow once stalled at its first state so,
        # before verdicts were repeated; the launchers send the plan only after every node is ready).
        ready_when_matched(self, [self.pub_skill, *(inputs if lockstep else [])], f"hrl_controller ready: {self.description}")

    def _load_policy(self, path: str) -> SkillPolicy:
        resolved = Path(path) if path else default_policy_path()
        if not resolved.exists():
            raise FileNotFoundError(f"policy_path {resolved} does not exist")
        return SkillPolicy.load(resolved)

    # ------------------------------------------------------------------ callbacks
    def on_goal(self, msg: PoseStamped) -> None:
        pose = m.pose_to_array(msg.pose)
        goal = self.validated_goal(pose[:3], pose[3:], msg.header.frame_id, stamp_ns(msg.header.stamp))
        if goal is not None:
            self.publish_skill(self.loop.set_goal(goal))

    def validated_goal(self, position, orientation, frame_id: str, stamped_ns: int) -> Goal | None:
        if self.loop is None:
            self.reject(f"rejected goal: {self.unavailable}")
            return None
        try:
            goal = validate_goal(position, orientation, frame_id=frame_id, stamp_ns=stamped_ns,
                                 now_ns=self.get_clock().now().nanoseconds, rules=self.rules)
        except ValueError as error:  # InvalidMessage included
            self.reject(f"rejected goal: {error}")
            return None
        self.goal_stamp_ns = stamped_ns or self.get_clock().now().nanoseconds
        return goal

    def on_waypoints(self, msg: PathMsg) -> None:
        if not msg.poses:  # the cancel message; non-empty paths are the planner's business
            self.cancel()

    def on_planner_status(self, msg: DiagnosticArray) -> None:
        values = {v.key: v.value for s in msg.status for v in s.values}
        if self.turns is not None:
            cube = values.get("active_cube")
            verdict = (values.get("state"), int(cube) if cube is not None else None)
            self.turns.verdict(stamp_ns(msg.header.stamp), int(values.get("goals_published", 0)), values.get("goal"), verdict)
            self.take_turns()
        else:
            self.follow_planner(values.get("state"))

    def on_active_cube(self, msg: Int64) -> None:
        """Real time: observe the latest state again with the cube named (a handover's, before its goal)."""
        if self.loop is None:
            return
        cube = int(msg.data)
        if self.observed is not None:
            self.loop.observe(observation_showing(self.observed, cube))  # a cube the state lacks: refused here
        self.heard_cube = cube

    def on_plan(self, msg: PathMsg) -> None:
        self.in_plan(True)

    def in_plan(self, planned: bool) -> None:
        """In a plan its planner alone judges the points; outside one a reached goal stops the skill
        (in lockstep it never does)."""
        if self.loop is not None and self.turns is None:
            self.loop.stop_at_goal = not planned

    def follow_planner(self, state: str | None) -> None:
        previous, self.planner_state = self.planner_state, state
        if previous == ACTIVE and state != ACTIVE:
            self.in_plan(False)
            self.cancel()  # the plan ended (reached, failed, cancelled): nothing left to pursue

    def on_observation(self, msg: JointState) -> None:
        if self.loop is None:
            return
        try:
            values, _, cubes = observation_parts(msg.name, msg.position)
        except InvalidMessage as error:
            self.reject(f"dropped observation: {error}")
            return
        if self.turns is not None:
            self.turns.observe(stamp_ns(msg.header.stamp), (values, cubes))
            self.take_turns()
            return
        self.observed = (values, cubes)
        try:
            shown = observation_showing(self.observed, self.heard_cube)
        except ValueError as error:  # named before the first observation, of a cube this world lacks
            self.reject(f"ignored /slim/active_cube {self.heard_cube}: {error}")
            self.heard_cube, shown = None, values
        self.publish_skill(self.loop.step(shown))
        self.publish_status(stamp_ns(msg.header.stamp))

    def take_turns(self) -> None:
        if self.loop is None:
            return
        for turn in self.turns.take():
            self.take_turn(turn)

    def take_turn(self, turn: Turn) -> None:
        # The verdict's goal: the planner's own, validated as a /slim/goal message would be (unstamped: the
        # verdict is about state t, whenever it came; the planner's goals have the identity orientation).
        goal = None if turn.message is None else self.validated_goal(json.loads(turn.message), m.IDENTITY_QUAT, self.rules.frames[0], 0)
        goals = [] if goal is None else [goal]
        planner_state, self.turn_cube = turn.verdict
        for skill in self.loop.turn(observation_showing(turn.observation, self.turn_cube), turn.first, goals):
            self.publish_skill(skill)
        self.follow_planner(planner_state)
        self.publish_status(turn.stamp)

    def publish_skill(self, skill) -> None:
        if skill is None:
            return
        self.pub_skill.publish(to_msg(Float64MultiArray, m.skill(skill)))
        self.skills_published += 1
        if self.goal_stamp_ns is not None:  # the first skill for this goal
            self.goal_to_skill_s.append((self.get_clock().now().nanoseconds - self.goal_stamp_ns) * 1e-9)
            self.goal_stamp_ns = None

    # ------------------------------------------------------------------ helpers
    def cancel(self) -> None:
        if self.loop is None:
            return
        self.goal_stamp_ns = None
        self.publish_skill(self.loop.cancel())

    def publish_status(self, observed_ns: int) -> None:
        """The state after answering the observation stamped ``observed_ns`` (stamped with it)."""
        status = {**self.loop.status(), "skills_published": self.skills_published}
        if self.turns is not None:  # the cube the executor observes state observed_ns with
            status["active_cube"] = self.turn_cube
        distance = status["distance"]
        text = status["state"] + ("" if distance is None else f": {distance:.3f} to the goal")
        self.pub_status.publish(to_msg(DiagnosticArray, m.node_status(
            observed_ns, self.get_name(), _LEVEL.get(self.loop.state, m.OK), text, status)))

    def close(self) -> None:
        report_timings(self, "goal_to_skill_latency", self.goal_to_skill_s, "goals", self.stats_path, "goal to skill")

    def reject(self, reason: str) -> None:
        self.get_logger().error(reason)
        self.pub_diag.publish(to_msg(DiagnosticArray, m.node_status(self.get_clock().now().nanoseconds, self.get_name(), m.ERROR, reason)))


def main(args: list[str] | None = None) -> int:
    return run(HrlControllerNode, args if args is not None else sys.argv)


if __name__ == "__main__":
    sys.exit(main())

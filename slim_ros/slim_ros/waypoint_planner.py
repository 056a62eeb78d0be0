"""waypoint_planner: hands the hrl_controller one goal at a time (``slim_core.runtime.planner_loop``).

Subscribes to /slim/waypoints (nav_msgs/Path: the active cube's waypoints; a new Path preempts
the running one, an empty Path cancels and holds the arm), /slim/arrangement (geometry_msgs/
PoseArray: one slot per cube, bottom-up), /slim/active_cube (a user's choice of the cube the next
Path is for; refused while a plan runs, whose cube is then named again), every cube's pose after
each control step and the simulator's episode counter (/slim/episode: a change fails the running plan). Publishes each accepted plan on /slim/plan, /slim/goal and /slim/active_cube when
they change, and its progress on /slim/planner_status after every control step, stamped with
the cube poses it judged, and once more when a plan starts or is cancelled (stamped with the last
cube poses, judging nothing): each status counts the goals published so far and carries the
current one, which is how a lockstep hrl_controller knows which goal follows which state
(``slim_core.runtime.lockstep``). The same cube poses again (lockstep's republished state, which
the world waits on) are judged once, and the last status is sent again: the verdict the graph
waits for may be the message that was lost.
Rejected input goes to /diagnostics with the reason; a running plan is not disturbed by it.
"""

from __future__ import annotations

import sys
from collections import Counter

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseStamped
from nav_msgs.msg import Path
from rcl_interfaces.msg import FloatingPointRange
from rclpy.node import Node
from std_msgs.msg import Int64

from slim_core.control.planner import PlannerConfig
from slim_core.recording import messages as m
from slim_core.recording import topics as rec
from slim_core.runtime.goals import GoalRules, validate_arrangement, validate_path
from slim_core.runtime.planner_loop import FAILED, PlannerLoop
from slim_core.runtime.validation import StampPolicy
from slim_ros.plumbing import guarded, parameter_declarer, qos, ready_when_matched, run, stamp_ns, to_msg

_LEVEL = {FAILED: m.WARN}


class WaypointPlannerNode(Node):
    def __init__(self, **node_options) -> None:
        super().__init__("waypoint_planner", **node_options)
        declare = parameter_declarer(self)
        control_hz = declare("control_hz", 20.0, "control rate of the world: the planner judges one step per cube-poses message",
                             floating_point_range=[FloatingPointRange(from_value=1.0, to_value=500.0)])
        timeout_s = declare("waypoint_timeout_s", 5.0, "simulated seconds per waypoint before it counts as missed",
                            floating_point_range=[FloatingPointRange(from_value=0.05, to_value=3600.0)])
        stop_on_miss = declare("stop_on_miss", False, "stop the plan at the first missed waypoint (else go on to the next)")
        success_distance = declare("success_distance", 0.05, "a waypoint is reached when the cube's centre is this close (m)",
                                   floating_point_range=[FloatingPointRange(from_value=0.001, to_value=0.5)])
        frames = tuple(declare("frames", [rec.WORLD_FRAME], "frame_ids accepted on paths and arrangements"))
        max_age_s = declare("max_age_s", 2.0, "stamped input older than this is stale (zero stamps count as unstamped)",
                            floating_point_range=[FloatingPointRange(from_value=0.01, to_value=3600.0)])
        self.rules = GoalRules(frames=frames, stamp=StampPolicy(max_age_s=max_age_s, max_future_s=0.5))
        self.loop = PlannerLoop(PlannerConfig(success_distance, max(1, round(timeout_s * control_hz)), stop_on_miss))
        self.cubes: np.ndarray | None = None  # (C, 3) every cube after the latest step
        self.cubes_stamp: int | None = None  # the stamp of those poses
        self.goals_published = 0
        self.published_goal: tuple[int, tuple[float, ...]] | None = None
        self.published_cube: int | None = None
        self.last_status: DiagnosticArray | None = None

        self.pub_plan = self.create_publisher(Path, rec.PLAN, qos(rec.PLAN))
        self.pub_goal = self.create_publisher(PoseStamped, rec.GOAL, qos(rec.GOAL))
        self.pub_cube = self.create_publisher(Int64, rec.ACTIVE_CUBE, qos(rec.ACTIVE_CUBE))
        self.pub_status = self.create_publisher(DiagnosticArray, rec.PLANNER_STATUS, qos(rec.PLANNER_STATUS))
        self.pub_diag = self.create_publisher(DiagnosticArray, rec.DIAGNOSTICS, qos(rec.DIAGNOSTICS))
        self.create_subscription(Path, rec.WAYPOINTS, guarded(self.on_waypoints, self.reject), qos(rec.WAYPOINTS))
        self.create_subscription(PoseArray, rec.ARRANGEMENT, guarded(self.on_arrangement, self.reject), qos(rec.ARRANGEMENT))
        # The episode before the cube poses: the simulator publishes a new episode's number first,
        # and the executor takes ready subscriptions in creation order.
        self.create_subscription(Int64, rec.EPISODE, guarded(self.on_episode, self.reject), qos(rec.EPISODE))
        self.create_subscription(PoseArray, rec.OBJECT_POSES, guarded(self.on_cube_poses, self.reject), qos(rec.OBJECT_POSES))
        # A user's cube choice. The planner hears its own messages too, maybe after its next switch
        # (an arrangement): each one it sent and has not heard back yet is its own echo.
        self.unheard_cubes: Counter[int] = Counter()
        self.create_subscription(Int64, rec.ACTIVE_CUBE, guarded(self.on_active_cube, self.reject), qos(rec.ACTIVE_CUBE))
        self.description = f"{timeout_s:g} s per waypoint, stop_on_miss {stop_on_miss}"
        # "ready" once the controller hears /slim/goal: a goal published before that would be lost.
        ready_when_matched(self, [self.pub_goal], f"waypoint_planner ready: {self.description}")

    # ------------------------------------------------------------------ callbacks
    def on_waypoints(self, msg: Path) -> None:
        try:
            poses = np.array([m.pose_to_array(p.pose) for p in msg.poses]).reshape(-1, 7)
            points, _ = validate_path(poses[:, :3], poses[:, 3:], [p.header.frame_id for p in msg.poses],
                                      frame_id=msg.header.frame_id, stamp_ns=stamp_ns(msg.header.stamp),
                                      now_ns=self.now_ns(), rules=self.rules)
        except ValueError as error:  # InvalidMessage included
            self.reject(f"rejected path: {error}")
            return
        if not len(points):
            self.loop.cancel("cancelled by an empty path: holding the arm")
            self.get_logger().info(self.loop.reason)
        else:
            self.loop.follow(points)
            self.publish_plan()
        self.publish_changes()
        self.publish_status(self.cubes_stamp)

    def on_arrangement(self, msg: PoseArray) -> None:
        if self.cubes is None:
            self.reject("rejected arrangement: no cube poses received yet")
            return
        try:
            poses = np.array([m.pose_to_array(p) for p in msg.poses]).reshape(-1, 7)
            slots = validate_arrangement(poses[:, :3], n_cubes=len(self.cubes), frame_id=msg.header.frame_id,
                                         stamp_ns=stamp_ns(msg.header.stamp), now_ns=self.now_ns(), rules=self.rules)
            self.loop.arrange(slots, self.cubes)
        except ValueError as error:  # InvalidMessage included; plan_arrangement's too
            self.reject(f"rejected arrangement: {error}")
            return
        self.publish_plan()
        self.publish_changes()
        self.publish_status(self.cubes_stamp)

    def on_cube_poses(self, msg: PoseArray) -> None:
        try:
            cubes = np.array([m.pose_to_array(p)[:3] for p in msg.poses]).reshape(-1, 3)
        except ValueError as error:
            self.reject(f"dropped cube poses: {error}")
            return
        stamp = stamp_ns(msg.header.stamp)
        if stamp == self.cubes_stamp and np.array_equal(cubes, self.cubes):
            self.pub_status.publish(self.last_status)  # the same state again: judged once, its verdict repeated
            return
        state = self.loop.state
        try:
            self.loop.step(cubes)
        except ValueError as error:
            self.reject(f"dropped cube poses: {error}")
            return
        self.cubes, self.cubes_stamp = cubes, stamp
        if self.loop.state != state:
            self.get_logger().info(f"plan {self.loop.plan_id} {self.loop.state}: {self.loop.reason}")
        self.publish_changes()
        self.publish_status(stamp)

    def on_active_cube(self, msg: Int64) -> None:
        if self.unheard_cubes[int(msg.data)] > 0:
            self.unheard_cubes[int(msg.data)] -= 1
            return
        if int(msg.data) == self.loop.active_cube:
            return
        try:
            self.loop.choose_cube(int(msg.data), None if self.cubes is None else len(self.cubes))
        except ValueError as error:
            self.reject(f"refused active cube {msg.data}: {error}")
            self.published_cube = None  # the simulator took the switch: name the plan's cube again
            self.publish_changes()
            return
        self.published_cube = self.loop.active_cube  # the simulator took it from the same message
        self.get_logger().info(f"the next path is for cube {self.loop.active_cube}")

    def on_episode(self, msg: Int64) -> None:
        state = self.loop.state
        self.loop.world_episode(int(msg.data))
        if self.loop.state != state:
            self.get_logger().warning(f"plan {self.loop.plan_id} {self.loop.state}: {self.loop.reason}")

    # ------------------------------------------------------------------ helpers
    def now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def publish_changes(self) -> None:
        """The active cube first (the observation must show it), then the goal, each only when it changed."""
        if self.loop.active_cube != self.published_cube:
            self.published_cube = self.loop.active_cube
            msg = Int64()
            msg.data = self.published_cube
            self.pub_cube.publish(msg)
            self.unheard_cubes[self.published_cube] += 1
        goal = self.loop.goal
        if goal is None:
            self.published_goal = None
            return
        key = (self.loop.plan_id, tuple(goal.tolist()))
        if key != self.published_goal:
            self.published_goal = key
            self.pub_goal.publish(to_msg(PoseStamped, m.pose_stamped(self.now_ns(), goal, m.IDENTITY_QUAT)))
            self.goals_published += 1

    def publish_plan(self) -> None:
        """The accepted plan's points, once per plan (the n-th message is plan n): what analysis and the view use."""
        self.pub_plan.publish(to_msg(Path, m.path(self.now_ns(), self.loop.waypoints)))
        self.get_logger().info(f"plan {self.loop.plan_id} started: {self.loop.reason}")

    def publish_status(self, judged_stamp_ns: int | None) -> None:
        if judged_stamp_ns is None:  # no cube poses yet: no state to speak of
            return
        status = {**self.loop.status(), "goals_published": self.goals_published}
        if self.loop.goal is not None:  # the goal itself: a lockstep controller that lost its message needs it
            status["goal"] = self.loop.goal.tolist()
        level = _LEVEL.get(self.loop.state, m.OK)
        text = f"{status.pop('state')}: {status.pop('reason')}"
        self.last_status = to_msg(DiagnosticArray, m.node_status(judged_stamp_ns, self.get_name(), level, text,
                                                                  {"state": self.loop.state, **status}))
        self.pub_status.publish(self.last_status)

    def reject(self, reason: str) -> None:
        self.get_logger().error(reason)
        self.pub_diag.publish(to_msg(DiagnosticArray, m.node_status(self.now_ns(), self.get_name(), m.ERROR, reason)))


def main(args: list[str] | None = None) -> int:
    return run(WaypointPlannerNode, args if args is not None else sys.argv)


if __name__ == "__main__":
    sys.exit(main())

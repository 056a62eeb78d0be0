"""The waypoint_planner node's logic: one plan at a time over ``slim_core.control.planner``.

A plan is a Path (the active cube's waypoints) or an arrangement (``plan_arrangement``: which
cube goes to which slot, by which path). ``step`` judges one control step from the cubes'
positions; the node publishes ``goal`` and ``active_cube`` whenever they change and
``status()`` every step. States (nav2's FollowWaypoints in spirit):

  idle     nothing to do (at start, after a cancel)
  active   following a plan
  reached  the plan is done and every point was reached
  failed   the plan is done with missed points, stopped at a miss (``stop_on_miss``), or the
           world was reset under it (the simulator's episode counter changed: ``episode``)

A new plan replaces the running one at once (preemption); ``cancel`` drops it.
"""

from __future__ import annotations

import numpy as np

from slim_core.control.planner import PlannerConfig, WaypointPlanner, plan_arrangement
from slim_core.tasks.arrangements import Arrangement

IDLE, ACTIVE, REACHED, FAILED = "idle", "active", "reached", "failed"


class PlannerLoop:
    def __init__(self, config: PlannerConfig = PlannerConfig()) -> None:
        self.config = config
        self.planner: WaypointPlanner | None = None
        self.state = IDLE
        self.reason = "waiting for waypoints"
        self.active_cube = 0
        self.plan_id = 0
        """counts the plans started, so a recording tells a preempted plan from the next."""
        self.pursued: int | None = None
        """the point judged at the last step (None when that step was not part of an active plan)."""
        self.pursued_cube: int | None = None
        """the cube moved toward that point (``active_cube`` is the next step's: a handover switches it)."""
        self.episode: int | None = None
        """the simulator's episode counter as last heard (None before the first)."""

    # ------------------------------------------------------------------ plans
    def follow(self, points: np.ndarray) -> None:
        """Start following ``points`` (P, 3) with the active cube (replaces any running plan)."""
        cubes = np.full(len(points), self.active_cube)
        self._start(WaypointPlanner(np.asarray(points, dtype=np.float64), self.config, cubes), f"following {len(points)} waypoints")

    def arrange(self, slots: np.ndarray, cube_positions: np.ndarray, name: str = "arrangement") -> None:
        """Start placing the cubes at ``cube_positions`` (C, 3) into ``slots`` (C, 3), bottom-up."""
        plan = plan_arrangement(cube_positions, Arrangement(name, np.asarray(slots, dtype=np.float64)))
        self._start(WaypointPlanner(plan.waypoints, self.config, plan.object_of_point),
                    f"{name}: {len(slots)} cubes, {len(plan.waypoints)} waypoints")

    def _start(self, planner: WaypointPlanner, reason: str) -> None:
        self.planner, self.state, self.reason = planner, ACTIVE, reason
        self.plan_id += 1
        self.pursued = self.pursued_cube = None
        self.active_cube = int(planner.active_object[0])

    def choose_cube(self, index: int, n_cubes: int | None = None) -> None:
        """A user's choice of the cube the next path is for (``/slim/active_cube``; ``n_cubes``: the
        world's, when known). Refused (ValueError) while a plan runs: its points belong to its own cubes."""
        if index < 0 or (n_cubes is not None and index >= n_cubes):
            raise ValueError(f"no cube {index} in a world of {n_cubes if n_cubes is not None else 'some'} cubes")
        if self.state == ACTIVE and index != self.active_cube:
            raise ValueError(f"plan {self.plan_id} moves cube {self.active_cube} now: cancel it first")
        self.active_cube = int(index)

    def cancel(self, reason: str = "cancelled") -> None:
        self.planner, self.state, self.reason, self.pursued, self.pursued_cube = None, IDLE, reason, None, None

    def world_episode(self, episode: int) -> None:
        """The simulator's episode counter. A change means the world was reset (on its own or
        commanded): a running plan's points refer to cubes that jumped, so it fails."""
        changed = self.episode is not None and episode != self.episode
        self.episode = episode
        if changed and self.state == ACTIVE:
            self.state, self.reason = FAILED, f"the world was reset during the plan (episode {episode})"

    # ------------------------------------------------------------------ stepping
    def step(self, cube_positions: np.ndarray) -> None:
        """Judge one control step: every cube's position (C, 3) after it. Poses that do not cover
        the plan's cubes raise ValueError and change nothing."""
        cube_positions = np.asarray(cube_positions, dtype=np.float64)
        needed = 1 + int(self.planner.object_of_point[0, : int(self.planner.n_points[0])].max()) if self.state == ACTIVE else 1
        if cube_positions.ndim != 2 or cube_positions.shape[1] != 3 or len(cube_positions) < needed:
            count = len(cube_positions) if cube_positions.ndim else 0
            raise ValueError(f"{count} cube poses, expected at least {needed}" + (" (the plan's cubes)" if self.state == ACTIVE else ""))
        self.pursued = self.pursued_cube = None  # a step after the plan ended is judged by nobody
        if self.state != ACTIVE:
            return
        self.pursued, self.pursued_cube = int(self.planner.goal_index[0]), self.active_cube
        self.planner.update(cube_positions[None])
        if bool(self.planner.finished[0]):
            missed = self.planner.progress()["missed_points"]
            self.state = FAILED if missed else REACHED
            self.reason = f"missed points {missed}" if missed else "every point reached"
        else:
            self.active_cube = int(self.planner.active_object[0])

    @property
    def waypoints(self) -> np.ndarray:
        """(P, 3) the current plan's points in order (empty without a plan)."""
        if self.planner is None:
            return np.zeros((0, 3))
        return self.planner.waypoints[0, : int(self.planner.n_points[0])].copy()

    @property
    def goal(self) -> np.ndarray | None:
        """(3,) the goal to pursue now; None unless a plan is active."""
        return self.planner.goals[0].copy() if self.state == ACTIVE else None

    def status(self) -> dict[str, object]:
        """state, reason, plan id, the point judged last (pursued), current index, points,
        points reached, missed points and the largest closest approach so far (m)."""
        status: dict[str, object] = {"state": self.state, "reason": self.reason, "plan": self.plan_id,
                                     "active_cube": self.active_cube}
        if self.planner is not None:
            progress = self.planner.progress()
            progress.pop("state")  # the planner's running/done/stopped is this loop's state
            status.update(progress, pursued=self.pursued, pursued_cube=self.pursued_cube)
        return status

"""Checks on the goal layer's inputs (goals, paths, arrangements) before anything runs.

Each returns plain arrays or raises ``InvalidMessage`` with the one-line reason the node puts on
/diagnostics; a rejected message changes nothing (a running trajectory goes on). Where the
points may lie is ``slim_core.tasks.position``'s rule (the reachable area, not below the table),
how many there may be is ``slim_core.tasks.trajectories.MAX_POINTS``.

Stamps: zero means unstamped (what ``ros2 topic pub`` sends unless told ``stamp: now``) and is
accepted; a set stamp older than ``max_age_s`` or ahead of the receiver's clock is rejected.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slim_core.recording.topics import WORLD_FRAME
from slim_core.runtime.validation import InvalidMessage, StampPolicy, check_frame, check_stamp
from slim_core.tasks.orientation import validate_goal_quaternions
from slim_core.tasks.position import validate_goal_positions
from slim_core.tasks.trajectories import MAX_POINTS


@dataclass(frozen=True)
class GoalRules:
    """What a goal-layer message must satisfy."""

    frames: tuple[str, ...] = (WORLD_FRAME,)
    stamp: StampPolicy = StampPolicy(max_age_s=2.0, max_future_s=0.5)
    """goals are not commands: seconds old is fine, a stale replay is not."""
    max_points: int = MAX_POINTS


@dataclass(frozen=True)
class Goal:
    position: np.ndarray
    """(3,) m, world frame."""
    orientation: np.ndarray
    """(4,) unit quaternion (w, x, y, z); used by orientation matching only."""


def _check_header(frame_id: str, stamp_ns: int, now_ns: int, rules: GoalRules, what: str) -> None:
    check_frame(frame_id, rules.frames, what)
    if stamp_ns != 0:
        check_stamp(stamp_ns, now_ns, rules.stamp, what)


def _positions(positions: np.ndarray, what: str) -> np.ndarray:
    try:
        return validate_goal_positions(np.asarray(positions, dtype=np.float64).reshape(-1, 3), what=what)
    except ValueError as error:
        raise InvalidMessage(str(error)) from None


def _orientations(quats: np.ndarray, what: str) -> np.ndarray:
    try:
        return validate_goal_quaternions(np.asarray(quats, dtype=np.float64).reshape(-1, 4))
    except ValueError as error:
        raise InvalidMessage(f"{what}: {error}") from None


def validate_goal(position, orientation, *, frame_id: str, stamp_ns: int, now_ns: int, rules: GoalRules) -> Goal:
    """A geometry_msgs/PoseStamped goal: position (3,), orientation (4,) (w, x, y, z)."""
    _check_header(frame_id, stamp_ns, now_ns, rules, "goal")
    return Goal(_positions(position, "goal")[0], _orientations(orientation, "goal orientation")[0])


def validate_path(positions, orientations, frames: list[str], *, frame_id: str, stamp_ns: int, now_ns: int,
                  rules: GoalRules) -> tuple[np.ndarray, np.ndarray]:
    """A nav_msgs/Path: (P, 3) positions and (P, 4) orientations of its poses, each pose's frame_id.

    An empty Path is valid (it cancels). A pose's own frame_id may be empty (the Path's applies).
    """
    _check_header(frame_id, stamp_ns, now_ns, rules, "path")
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    if len(positions) > rules.max_points:
        raise InvalidMessage(f"path has {len(positions)} points, at most {rules.max_points} are allowed")
    foreign = [i for i, frame in enumerate(frames) if frame not in ("", frame_id)]
    if foreign:
        raise InvalidMessage(f"path point {foreign[0]} has frame_id {frames[foreign[0]]!r}, the path {frame_id!r}")
    if not len(positions):
        return positions, np.zeros((0, 4))
    return _positions(positions, "path point"), _orientations(orientations, "path orientation")


def validate_arrangement(positions, *, n_cubes: int, frame_id: str, stamp_ns: int, now_ns: int, rules: GoalRules) -> np.ndarray:
    """A geometry_msgs/PoseArray of slots, one per cube, bottom-up (the planner assigns the cubes) -> (C, 3)."""
    _check_header(frame_id, stamp_ns, now_ns, rules, "arrangement")
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    if len(positions) != n_cubes:
        raise InvalidMessage(f"arrangement has {len(positions)} poses, the world has {n_cubes} cubes")
    return _positions(positions, "arrangement slot")

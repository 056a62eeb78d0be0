"""The six trajectories of Table I, from ``trajectories.json``, and the checks any trajectory passes.

Points are given in the cube's start frame (``cube_start``, stated in the file): x and y offset
the cube's start centre, z is the height above a cube resting on the table.
``Trajectory.in_world(start)`` places them for one run. Every offset stays within 10 cm of
the start in x and y, so that from any start (the 24 x 24 cm square, plus up to 2.5 cm a cube tips
sideways while it settles) every point lies in the reachable area (``slim_core.tasks.position``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from slim_core.tasks.position import RESTING_Z, validate_goal_positions

TRAJECTORIES_FILE = Path(__file__).with_name("trajectories.json")
MAX_POINTS = 100
"""the most points one trajectory may hold (a planner's sanity cap, also for ROS Path messages)."""


def validate_points(points: np.ndarray, what: str = "trajectory") -> np.ndarray:
    """``points`` (P, 3) as float64 if 1 <= P <= MAX_POINTS and all finite; ValueError otherwise.

    Only the shape and the numbers: where the points lie is checked once they are in the
    world frame (``validate_goal_positions``).
    """
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{what} points must have shape (P, 3), got {points.shape}")
    if len(points) == 0:
        raise ValueError(f"{what} has no points")
    if len(points) > MAX_POINTS:
        raise ValueError(f"{what} has {len(points)} points, more than the cap of {MAX_POINTS}")
    if not np.isfinite(points).all():
        raise ValueError(f"{what} has a point that is not finite")
    return points


@dataclass(frozen=True)
class Trajectory:
    name: str
    description: str
    offsets: np.ndarray
    """(P, 3) (dx, dy, dz): offsets from the cube's start centre and height above resting (m)."""

    def in_world(self, start: np.ndarray) -> np.ndarray:
        """(..., P, 3) the points for cubes starting at ``start`` (..., 3), checked to be reachable."""
        start = np.asarray(start, dtype=np.float64)
        origin = np.concatenate([start[..., :2], np.full(start.shape[:-1] + (1,), RESTING_Z)], axis=-1)
        points = origin[..., None, :] + self.offsets
        return validate_goal_positions(points, what=f"trajectory {self.name!r} point")


@lru_cache(maxsize=1)
def _load() -> dict[str, Trajectory]:
    data = json.loads(TRAJECTORIES_FILE.read_text())
    if data["frame"] != "cube_start":
        raise ValueError(f"{TRAJECTORIES_FILE}: unknown frame {data['frame']!r}")
    return {
        t["name"]: Trajectory(t["name"], t["description"], validate_points(t["points"], what=f"trajectory {t['name']!r}"))
        for t in data["trajectories"]
    }


def trajectory_names() -> tuple[str, ...]:
    """The trajectories' names in Table I's row order."""
    return tuple(_load())


def get_trajectory(name: str) -> Trajectory:
    """The trajectory ``name``; ValueError naming the known ones otherwise."""
    trajectories = _load()
    if name not in trajectories:
        raise ValueError(f"unknown trajectory {name!r}; known: {', '.join(trajectories)}")
    return trajectories[name]

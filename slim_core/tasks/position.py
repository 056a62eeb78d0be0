"""Position matching: move the cube's centre to a goal point.

Goals live in the reachable area: the coverage box's footprint on the table
(x 0.25..0.75, y -0.25..0.25 m, ``slim_core.metrics.COVERAGE_BOX``) and from the cube resting on
the table (centre at z = 0.025 m) up to the top of the box (0.5 m). Sampled goals are drawn from
the part of it the skills can plausibly reach: a 30 x 30 cm square over the cubes' start
area, half of them on the table and half lifted, up to 15 cm above resting.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slim_core.metrics import COVERAGE_BOX
from slim_core.world.model import CUBE_HALF, TABLE_TOP

SUCCESS_DISTANCE = 0.05
"""m: the cube's centre within 5 cm of the goal counts as reached (the paper's threshold)."""
RESTING_Z = TABLE_TOP + CUBE_HALF
"""z of the centre of a cube lying on the table (m): the lowest goal there is."""
REACHABLE_LOW = np.array([COVERAGE_BOX.low[0], COVERAGE_BOX.low[1], RESTING_Z])
REACHABLE_HIGH = np.asarray(COVERAGE_BOX.low) + COVERAGE_BOX.size
_TOLERANCE = 0.002  # m: a cube resting in contact sinks a fraction of a millimetre below its nominal height


def validate_goal_positions(goals: np.ndarray, what: str = "goal") -> np.ndarray:
    """``goals`` (..., 3) as float64 if every one is finite and inside the reachable area.

    Raises ValueError with one line naming the first bad goal otherwise; the ROS nodes and
    the commands call this before anything runs.
    """
    goals = np.asarray(goals, dtype=np.float64)
    if goals.ndim == 0 or goals.shape[-1] != 3:
        raise ValueError(f"{what} positions must have shape (..., 3), got {goals.shape}")
    flat = goals.reshape(-1, 3)
    bad = ~np.isfinite(flat).all(axis=1)
    if bad.any():
        raise ValueError(f"{what} {np.flatnonzero(bad)[0]} is not finite: {flat[bad][0].tolist()}")
    outside = ((flat < REACHABLE_LOW - _TOLERANCE) | (flat > REACHABLE_HIGH + _TOLERANCE)).any(axis=1)
    if outside.any():
        i = int(np.flatnonzero(outside)[0])
        where = "below the table top" if flat[i, 2] < REACHABLE_LOW[2] - _TOLERANCE else "outside the reachable area"
        raise ValueError(
            f"{what} {i} at {np.round(flat[i], 4).tolist()} m is {where} "
            f"(x {REACHABLE_LOW[0]}..{REACHABLE_HIGH[0]}, y {REACHABLE_LOW[1]}..{REACHABLE_HIGH[1]}, "
            f"z {RESTING_Z}..{REACHABLE_HIGH[2]} m)"
        )
    return goals


@dataclass(frozen=True)
class PositionGoals:
    """The goal distribution of position matching."""

    center: tuple[float, float] = (0.5, 0.0)
    """centre of the goal square on the table (m): the cubes' start area's centre."""
    size: float = 0.30
    """side of the goal square (m): the 24 cm start square plus 3 cm on every side."""
    max_lift: float = 0.15
    """highest goal above a resting cube's centre (m)."""
    table_fraction: float = 0.5
    """share of goals on the table (resting height); the others are lifted uniformly in (0, max_lift]."""

    def __post_init__(self) -> None:
        validate_goal_positions(
            np.array([[self.center[0] + sx * self.size / 2, self.center[1] + sy * self.size / 2, RESTING_Z + self.max_lift] for sx in (-1, 1) for sy in (-1, 1)]),
            what="goal-area corner",
        )
        if not 0.0 <= self.table_fraction <= 1.0 or self.max_lift < 0:
            raise ValueError("table_fraction must be in [0, 1] and max_lift >= 0")

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """(n, 3) goal positions."""
        xy = np.asarray(self.center) + rng.uniform(-self.size / 2, self.size / 2, size=(n, 2))
        lifted = rng.random(n) >= self.table_fraction
        lift = np.where(lifted, self.max_lift * (1.0 - rng.random(n)), 0.0)  # 1 - U[0,1) lies in (0, 1]
        return np.concatenate([xy, (RESTING_Z + lift)[:, None]], axis=1)


def position_distance(object_positions: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """(...,) distance (m) between cube centres (..., 3) and goals (..., 3)."""
    return np.linalg.norm(np.asarray(object_positions) - np.asarray(goals), axis=-1)


def position_reached(object_positions: np.ndarray, goals: np.ndarray, threshold: float = SUCCESS_DISTANCE) -> np.ndarray:
    """(...,) bool: the cube's centre is within ``threshold`` of the goal."""
    return position_distance(object_positions, goals) < threshold

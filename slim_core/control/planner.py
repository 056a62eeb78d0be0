"""The waypoint planner: ordered points handed to a goal-reaching controller one at a time.

``WaypointPlanner`` is step-driven and holds no hidden state beyond its arrays: feed it the
cube positions after every control step (``update``) and read the goals for the next step,
the current index and the progress (points reached, missed, closest approach so far). It
runs N worlds at once (N = 1 for a ROS node). A point counts once the cube's centre is within
``success_distance`` of it while it is the current goal; a point not reached within
``steps_per_point`` steps is missed and the next one becomes the goal, or, with
``stop_on_miss``, the run stops there.

``plan_arrangement`` turns a three-cube arrangement into one such sequence: which cube fills
which slot, in which order, and a path for each that keeps clear of the cubes already placed.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import permutations

import numpy as np

from slim_core.tasks.arrangements import Arrangement
from slim_core.tasks.position import RESTING_Z, SUCCESS_DISTANCE, validate_goal_positions
from slim_core.tasks.trajectories import validate_points


@dataclass(frozen=True)
class PlannerConfig:
    success_distance: float = SUCCESS_DISTANCE
    """m: a point counts once the cube's centre is this close."""
    steps_per_point: int = 100
    """control steps (5 s at 20 Hz) allowed for each point before it counts as missed."""
    stop_on_miss: bool = False
    """stop the run at the first missed point instead of moving on."""

    def __post_init__(self) -> None:
        if self.steps_per_point < 1:
            raise ValueError(f"steps_per_point must be >= 1, got {self.steps_per_point}")
        if not self.success_distance > 0:
            raise ValueError(f"success_distance must be > 0, got {self.success_distance}")


class WaypointPlanner:
    """Waypoints -> one goal at a time, for N worlds.

    waypoints: (P, 3) for one world, or one (P_i, 3) array per world (lengths may differ);
    object_of_point: which cube each point is for (same layout; default cube 0 everywhere).
    Every point is checked (finite, 1..MAX_POINTS per world, in the reachable area) before
    anything runs.
    """

    def __init__(
        self,
        waypoints: np.ndarray | list[np.ndarray],
        config: PlannerConfig = PlannerConfig(),
        object_of_point: np.ndarray | list[np.ndarray] | None = None,
    ) -> None:
        one_world = isinstance(waypoints, np.ndarray) and waypoints.ndim == 2
        per_world = [waypoints] if one_world else list(waypoints)
        if not per_world:
            raise ValueError("no waypoints: give a (P, 3) array or one per world")
        per_world = [validate_goal_positions(validate_points(w, what=f"waypoints of world {i}"), what=f"world {i} waypoint") for i, w in enumerate(per_world)]
        if object_of_point is None:
            objects = [np.zeros(len(w), dtype=np.int64) for w in per_world]
        else:
            objects = [np.asarray(o, dtype=np.int64) for o in ([object_of_point] if one_world else object_of_point)]
            if len(objects) != len(per_world) or any(o.shape != (len(w),) or (o < 0).any() for o, w in zip(objects, per_world)):
                raise ValueError("object_of_point must give one cube index >= 0 per waypoint")
        self.config = config
        self.n_envs = len(per_world)
        self.n_points = np.array([len(w) for w in per_world])
        width = int(self.n_points.max())
        self.waypoints = np.zeros((self.n_envs, width, 3))
        self.object_of_point = np.zeros((self.n_envs, width), dtype=np.int64)
        for i, (w, o) in enumerate(zip(per_world, objects)):
            self.waypoints[i, : len(w)], self.waypoints[i, len(w) :] = w, w[-1]
            self.object_of_point[i, : len(o)], self.object_of_point[i, len(o) :] = o, o[-1]
        self._rows = np.arange(self.n_envs)
        self.reset()

    def reset(self) -> None:
        """Start over at the first point of every world."""
        shape = self.waypoints.shape[:2]
        self.index = np.zeros(self.n_envs, dtype=np.int64)
        """(N,) the point being pursued (== n_points once all are done)."""
        self.reached = np.zeros(shape, dtype=bool)
        self.missed = np.zeros(shape, dtype=bool)
        self.closest = np.full(shape, np.inf)
        """(N, P) the closest the cube has come to each point while it was the goal (m)."""
        self.steps_on_point = np.zeros(self.n_envs, dtype=np.int64)
        self.stopped = np.zeros(self.n_envs, dtype=bool)

    # ------------------------------------------------------------------ what a controller reads
    @property
    def finished(self) -> np.ndarray:
        """(N,) bool: every point handled, or stopped at a miss."""
        return (self.index >= self.n_points) | self.stopped

    @property
    def goal_index(self) -> np.ndarray:
        """(N,) the current point's index (the last point once finished)."""
        return np.minimum(self.index, self.n_points - 1)

    @property
    def goals(self) -> np.ndarray:
        """(N, 3) the current goal of every world."""
        return self.waypoints[self._rows, self.goal_index]

    @property
    def active_object(self) -> np.ndarray:
        """(N,) the cube the current point is for."""
        return self.object_of_point[self._rows, self.goal_index]

    # ------------------------------------------------------------------ driving it
    def update(self, object_positions: np.ndarray) -> np.ndarray:
        """Judge one control step: cube positions after it, (N, 3) of the active cube or (N, C, 3)
        of every cube. Returns the goals (N, 3) for the next step."""
        positions = np.asarray(object_positions, dtype=np.float64)
        if positions.ndim == 3:
            positions = positions[self._rows, self.active_object]
        if positions.shape != (self.n_envs, 3) or not np.isfinite(positions).all():
            raise ValueError(f"object positions must be finite, (N, 3) or (N, C, 3) with N = {self.n_envs}, got {np.shape(object_positions)}")
        running = ~self.finished
        rows, point = self._rows[running], self.index[running]
        distance = np.linalg.norm(positions[running] - self.waypoints[rows, point], axis=1)
        self.closest[rows, point] = np.minimum(self.closest[rows, point], distance)
        self.steps_on_point[running] += 1
        hit = distance < self.config.success_distance
        out_of_time = ~hit & (self.steps_on_point[running] >= self.config.steps_per_point)
        self.reached[rows[hit], point[hit]] = True
        self.missed[rows[out_of_time], point[out_of_time]] = True
        if self.config.stop_on_miss:
            self.stopped[rows[out_of_time]] = True
            advance = rows[hit]
        else:
            advance = rows[hit | out_of_time]
        self.index[advance] += 1
        self.steps_on_point[advance] = 0
        return self.goals

    def progress(self, world: int = 0) -> dict:
        """One world's progress: state, current index, points reached, missed points, max distance so far."""
        n = int(self.n_points[world])
        closest = self.closest[world, :n]
        seen = np.isfinite(closest)
        state = "stopped" if self.stopped[world] else "done" if self.index[world] >= n else "running"
        return {
            "state": state,
            "current_index": int(self.goal_index[world]),
            "points": n,
            "points_reached": int(self.reached[world, :n].sum()),
            "missed_points": np.flatnonzero(self.missed[world, :n]).tolist(),
            "max_distance_so_far": float(closest[seen].max()) if seen.any() else None,
        }


# ---------------------------------------------------------------------- arrangements
@dataclass(frozen=True)
class ArrangementPlan:
    slot_order: np.ndarray
    """(C,) slots in the order they are filled (bottom-up)."""
    cube_of_slot: np.ndarray
    """(C,) which cube fills each slot."""
    paths: list[np.ndarray]
    """per filled slot, in order: the (P_k, 3) points of its cube's path, ending at the slot."""

    @property
    def waypoints(self) -> np.ndarray:
        """(sum P_k, 3): every path one after the other, for ``WaypointPlanner``."""
        return np.concatenate(self.paths)

    @property
    def object_of_point(self) -> np.ndarray:
        return np.concatenate([np.full(len(p), self.cube_of_slot[s]) for s, p in zip(self.slot_order, self.paths)])


def plan_arrangement(start_positions: np.ndarray, arrangement: Arrangement, clearance: float = 0.08, points_per_cube: int = 5) -> ArrangementPlan:
    """Which cube goes where, in which order, and by which path.

    Cubes are assigned to slots so that the summed distance is least (all C! assignments
    tried); slots are filled in the arrangement's order (bottom-up). Each cube's path avoids
    the slots already filled by ``clearance`` (centre to centre, m; a cube's diagonal is
    7.1 cm): on the table it bends around them and enters its slot from the side away from
    its placed neighbours; for a slot above the table it lifts the cube first, carries it
    above the others and lowers it onto the slot. A placed cube that the start already lies
    within ``clearance`` of is left directly. Each path has at least ``points_per_cube``
    points (its corners, then halves of its longest legs).
    """
    starts = np.asarray(start_positions, dtype=np.float64)
    slots = arrangement.slots
    if starts.shape != slots.shape:
        raise ValueError(f"{arrangement.name} needs {len(slots)} cubes, got start positions {starts.shape}")
    if points_per_cube < 2:
        raise ValueError("points_per_cube must be >= 2")
    if not np.isfinite(starts).all():
        raise ValueError("cube start positions must be finite")
    starts = np.concatenate([starts[:, :2], np.full((len(starts), 1), RESTING_Z)], axis=1)  # paths run on the table
    cost = np.linalg.norm(starts[:, None, :2] - slots[None, :, :2], axis=-1)  # (cube, slot)
    best = min(permutations(range(len(slots))), key=lambda cubes: sum(cost[c, s] for s, c in enumerate(cubes)))
    cube_of_slot = np.array(best)
    order = np.arange(len(slots))
    paths = []
    for k, slot in enumerate(order):
        placed = slots[order[:k]]
        corners = _path_corners(starts[cube_of_slot[slot]], slots[slot], placed, clearance)
        paths.append(validate_goal_positions(_split_longest(starts[cube_of_slot[slot]], corners, points_per_cube), what=f"{arrangement.name} path point"))
    return ArrangementPlan(order, cube_of_slot, paths)


def _path_corners(start: np.ndarray, slot: np.ndarray, placed: np.ndarray, clearance: float) -> list[np.ndarray]:
    if slot[2] > RESTING_Z + 1e-6:  # a slot on top of others: up, across above them, down
        height = slot[2] + clearance
        return [np.array([start[0], start[1], height]), np.array([slot[0], slot[1], height]), slot]
    near = placed[np.linalg.norm(placed[:, :2] - slot[:2], axis=1) < 2 * clearance]
    away = slot[:2] - (near[:, :2].mean(axis=0) if len(near) else start[:2])
    away = away / np.linalg.norm(away) if np.linalg.norm(away) > 1e-9 else np.array([1.0, 0.0])
    approach = np.array([*(slot[:2] + away * clearance), RESTING_Z]) if len(near) else None
    corners = ([approach] if approach is not None else []) + [slot]
    # Obstacles are the placed cubes the start and the approach are outside of.
    obstacles = [p for p in placed if np.linalg.norm(p[:2] - start[:2]) >= clearance and (approach is None or np.linalg.norm(p[:2] - approach[:2]) >= clearance)]
    legs_end = 1 if approach is not None else 0  # the leg into the slot is allowed to come close
    for _ in range(4):
        polyline = [start] + corners
        conflict = None
        for leg in range(len(corners) - legs_end):
            for obstacle in obstacles:
                if _distance_to_segment(obstacle[:2], polyline[leg][:2], polyline[leg + 1][:2]) < clearance - 1e-9:
                    conflict = (leg, obstacle)
                    break
            if conflict:
                break
        if conflict is None:
            return corners
        leg, obstacle = conflict
        a, b = polyline[leg][:2], polyline[leg + 1][:2]
        closest = a + np.clip(np.dot(obstacle[:2] - a, b - a) / max(np.dot(b - a, b - a), 1e-12), 0, 1) * (b - a)
        side = closest - obstacle[:2]
        if np.linalg.norm(side) < 1e-9:
            side = np.array([-(b - a)[1], (b - a)[0]])
        side /= np.linalg.norm(side)
        corners.insert(leg, np.array([*(obstacle[:2] + side * clearance * 1.5), RESTING_Z]))
    raise ValueError(f"no path to the slot at {np.round(slot, 3).tolist()} keeps {clearance} m clear of the placed cubes")


def _distance_to_segment(point: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    t = np.clip(np.dot(point - a, b - a) / max(np.dot(b - a, b - a), 1e-12), 0.0, 1.0)
    return float(np.linalg.norm(a + t * (b - a) - point))


def _split_longest(start: np.ndarray, corners: list[np.ndarray], n_points: int) -> np.ndarray:
    """Corners plus midpoints of the longest legs until there are ``n_points`` points."""
    points = list(corners)
    while len(points) < n_points:
        polyline = [start] + points
        leg = int(np.argmax([np.linalg.norm(polyline[i + 1] - polyline[i]) for i in range(len(points))]))
        points.insert(leg, (polyline[leg] + polyline[leg + 1]) / 2)
    return np.array(points)

"""The paper's evaluation metrics, shared by online evaluation and offline analysis.

* coverage (Section IV-C): the number of 10 cm cells of a 50 x 50 x 50 cm box visited
  by the cube. The box is centred (in x, y) over the cubes' start area and rests on the
  table: x in [0.25, 0.75], y in [-0.25, 0.25], z in [0, 0.5] m, 5 x 5 x 5 = 125 cells.
  A cell counts once however many trajectories visit it; positions outside the box
  count for nothing.
* safety ratio: the share of states with I(s) = 0.
* trajectory following (Table I): overall success, maximum distance, points success,
  safety rate; for the three-cube arrangements the points are the cubes' final poses;
  ``table_row`` turns the runs of one row into the table's mean +- std columns.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CoverageBox:
    low: tuple[float, float, float] = (0.25, -0.25, 0.0)
    size: float = 0.5
    cells_per_axis: int = 5

    @property
    def cell(self) -> float:
        return self.size / self.cells_per_axis

    @property
    def n_cells(self) -> int:
        return self.cells_per_axis**3


COVERAGE_BOX = CoverageBox()


def visited_cells(positions: np.ndarray, box: CoverageBox = COVERAGE_BOX) -> np.ndarray:
    """(n_cells,) bool: which cells any of the positions (..., 3) lies in."""
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    idx = np.floor((p - np.asarray(box.low)) / box.cell).astype(np.int64)
    inside = np.all((idx >= 0) & (idx < box.cells_per_axis), axis=1)
    n = box.cells_per_axis
    flat = (idx[inside] * np.array([n * n, n, 1])).sum(axis=1)
    visited = np.zeros(box.n_cells, dtype=bool)
    visited[flat] = True
    return visited


def coverage(positions: np.ndarray, box: CoverageBox = COVERAGE_BOX) -> int:
    """Number of cells of ``box`` visited by the cube positions (..., 3)."""
    return int(visited_cells(positions, box).sum())


def safety_ratio(unsafe: np.ndarray) -> float:
    """Share of states with I(s) = 0, from the (...,) bool indicator values."""
    unsafe = np.asarray(unsafe, dtype=bool)
    if unsafe.size == 0:
        raise ValueError("safety_ratio of no states")
    return float(1.0 - unsafe.mean())


def trajectory_following_metrics(
    object_positions: np.ndarray,
    waypoint_index: np.ndarray,
    waypoints: np.ndarray,
    unsafe: np.ndarray,
    success_distance: float = 0.05,
) -> dict[str, float]:
    """Table I's columns for one run that followed ``waypoints`` (K, 3) in order.

    object_positions (T, 3): the moved cube at each step; waypoint_index (T,): the
    waypoint being pursued at each step; unsafe (T,): I(s). A waypoint is reached when
    the cube comes within ``success_distance`` of it while it is the current one.
    max_distance is the largest, over waypoints, of the closest approach to each one
    during its phase; the paper's values (0.04 m for fully successful runs) show this
    reading. A waypoint never pursued (the run stopped first) counts with the cube's
    distance to it at the end of the run.
    """
    p = np.asarray(object_positions, dtype=np.float64)
    k = np.asarray(waypoint_index, dtype=np.int64)
    w = np.asarray(waypoints, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or k.shape != (len(p),) or np.asarray(unsafe).shape != (len(p),):
        raise ValueError("object_positions (T, 3), waypoint_index (T,) and unsafe (T,) must agree in T")
    if len(p) == 0 or np.any((k < 0) | (k >= len(w))):
        raise ValueError("waypoint_index must index waypoints and T must be > 0")
    distance = np.linalg.norm(p - w[k], axis=1)
    closest = np.linalg.norm(w - p[-1], axis=1)  # never pursued: where the run left the cube
    pursued = np.zeros(len(w), dtype=bool)
    pursued[k] = True
    closest[pursued] = np.inf
    np.minimum.at(closest, k, distance)
    reached = closest < success_distance
    return {
        "overall_success": float(reached.all()),
        "max_distance": float(closest.max()),
        "points_success": float(reached.sum()),
        "safety_rate": safety_ratio(unsafe),
    }


def arrangement_metrics(
    final_positions: np.ndarray, slots: np.ndarray, unsafe: np.ndarray, success_distance: float = 0.05
) -> dict[str, float]:
    """Table I's columns for one rearrangement run (the paper's Line and Pyramid rows).

    final_positions (C, 3): every cube at the end of the run; slots (C, 3): where each cube
    had to end up; unsafe (T,): I(s) over the whole run. A cube counts as placed when its
    centre ends within ``success_distance`` of its slot (a cube placed and later knocked
    away does not count); max_distance is the largest final distance of a cube to its slot.
    """
    p, w = np.asarray(final_positions, dtype=np.float64), np.asarray(slots, dtype=np.float64)
    if p.shape != w.shape or p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"final_positions and slots must both be (C, 3), got {p.shape} and {w.shape}")
    distance = np.linalg.norm(p - w, axis=1)
    placed = distance < success_distance
    return {
        "overall_success": float(placed.all()),
        "max_distance": float(distance.max()),
        "points_success": float(placed.sum()),
        "safety_rate": safety_ratio(unsafe),
    }


def table_row(runs: list[dict[str, float]]) -> dict[str, float]:
    """One row of Table I from the per-run metrics above, in the paper's units.

    overall_success: percent of runs with every point reached; max_distance_m and
    points_success: mean and (population) std over runs; safety_rate: percent of safe
    states, averaged over runs.
    """
    if not runs:
        raise ValueError("table_row of no runs")
    column = lambda key: np.array([run[key] for run in runs], dtype=np.float64)  # noqa: E731
    return {
        "runs": len(runs),
        "overall_success": float(100.0 * column("overall_success").mean()),
        "max_distance_m_mean": float(column("max_distance").mean()),
        "max_distance_m_std": float(column("max_distance").std()),
        "points_success_mean": float(column("points_success").mean()),
        "points_success_std": float(column("points_success").std()),
        "safety_rate": float(100.0 * column("safety_rate").mean()),
    }


# --- what the skills do with the cube (beside coverage; issue "skills worth composing") ---------

LIFT_HEIGHT = 0.05
"""a skill lifts when the cube rises this far above its resting height at some step (m)."""
GRASP_OPENING = (0.045, 0.072)
"""finger opening (m) of fingers closed on the 5 cm cube: between a face grasp and a diagonal one."""
GRASP_REACH = 0.025
"""the tool centre point within this of the cube's centre (m): the cube sits between the pads."""
GRASP_STEPS = 3
"""consecutive steps the grasp must hold (a closing gripper sweeps through the opening range)."""
MOVED = 0.05
"""a final horizontal displacement above this (m) counts toward the direction spread."""
DIRECTION_SECTORS = 8


def lifted(object_positions: np.ndarray, height: float = LIFT_HEIGHT) -> np.ndarray:
    """(K,) bool: the cube of each trajectory (K, T + 1, 3) rose ``height`` above its start height."""
    z = np.asarray(object_positions)[..., 2]
    return (z.max(axis=-1) - z[..., 0]) >= height


def grasped(ee_positions: np.ndarray, object_positions: np.ndarray, gripper_opening: np.ndarray) -> np.ndarray:
    """(K,) bool: at some point the cube was held between the fingers for ``GRASP_STEPS`` steps:
    the fingers stopped on it (opening within ``GRASP_OPENING``) with the tool centre at its centre."""
    near = np.linalg.norm(np.asarray(ee_positions) - np.asarray(object_positions), axis=-1) < GRASP_REACH
    opening = np.asarray(gripper_opening)
    held = near & (opening >= GRASP_OPENING[0]) & (opening <= GRASP_OPENING[1])
    run = np.zeros(held.shape[0], dtype=np.int64)
    longest = np.zeros(held.shape[0], dtype=np.int64)
    for t in range(held.shape[1]):
        run = np.where(held[:, t], run + 1, 0)
        longest = np.maximum(longest, run)
    return longest >= GRASP_STEPS


def displacement_directions(object_positions: np.ndarray, moved: float = MOVED, sectors: int = DIRECTION_SECTORS) -> dict:
    """How the final displacements spread over directions.

    Returns the mean 3-D displacement (start to end, m), the sector counts of the trajectories
    that moved more than ``moved`` horizontally (sector k covers azimuths [-pi + k 2pi/s, ...)),
    and ``evenness``: the counts' entropy over log(sectors), 1 for an even spread, 0 for a single
    direction (and 0 when nothing moved that far).
    """
    p = np.asarray(object_positions, dtype=np.float64)
    delta = p[:, -1] - p[:, 0]
    horizontal = delta[:, :2]
    far = np.linalg.norm(horizontal, axis=1) > moved
    azimuth = np.arctan2(horizontal[far, 1], horizontal[far, 0])
    counts = np.bincount(np.minimum(((azimuth + np.pi) / (2 * np.pi) * sectors).astype(int), sectors - 1), minlength=sectors)
    share = counts[counts > 0] / max(1, counts.sum())
    evenness = float(-(share * np.log(share)).sum() / np.log(sectors)) if counts.sum() else 0.0
    return {
        "mean_displacement_m": float(np.linalg.norm(delta, axis=1).mean()),
        "moved_fraction": float(far.mean()),
        "direction_sectors": counts.tolist(),
        "direction_evenness": evenness,
    }

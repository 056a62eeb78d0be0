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

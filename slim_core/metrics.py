"""The paper's evaluation metrics, shared by online evaluation and offline analysis.

* coverage (Section IV-C): the number of 10 cm cells of a 50 x 50 x 50 cm box visited
  by the cube. The box is centred (in x, y) over the cubes' start area and rests on the
  table: x in [0.25, 0.75], y in [-0.25, 0.25], z in [0, 0.5] m, 5 x 5 x 5 = 125 cells.
  A cell counts once however many trajectories visit it; positions outside the box
  count for nothing.
* safety ratio: the share of states with I(s) = 0.
* trajectory following (Table I): overall success, maximum distance, points success,
  safety rate.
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
    during its phase (a waypoint never pursued counts as never approached: inf); the
    paper's values (0.04 m for fully successful runs) show this reading.
    """
    p = np.asarray(object_positions, dtype=np.float64)
    k = np.asarray(waypoint_index, dtype=np.int64)
    w = np.asarray(waypoints, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or k.shape != (len(p),) or np.asarray(unsafe).shape != (len(p),):
        raise ValueError("object_positions (T, 3), waypoint_index (T,) and unsafe (T,) must agree in T")
    if len(p) == 0 or np.any((k < 0) | (k >= len(w))):
        raise ValueError("waypoint_index must index waypoints and T must be > 0")
    distance = np.linalg.norm(p - w[k], axis=1)
    closest = np.full(len(w), np.inf)
    np.minimum.at(closest, k, distance)
    reached = closest < success_distance
    return {
        "overall_success": float(reached.all()),
        "max_distance": float(closest.max()),
        "points_success": float(reached.sum()),
        "safety_rate": safety_ratio(unsafe),
    }

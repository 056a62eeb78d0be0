"""One figure per Table I row: the cube's paths from above and from the side.

Trajectory rows are drawn in the cube's start frame (x, y relative to the start, z above a
resting cube), where every run's waypoints coincide; arrangement rows in the world frame,
with each run's planned points. Waypoints carry their 5 cm circles; points (or cubes) that
some runs missed are marked with a red cross and the count.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from slim_core.control.table1 import Row
from slim_core.learning.curves import save_figure
from slim_core.tasks.position import RESTING_Z

_VIEWS = (((0, 1), ("x (m)", "y (m)"), "from above"), ((0, 2), ("x (m)", "z (m)"), "from the side"))
_SLOT_COLOURS = ("tab:blue", "tab:orange", "tab:green")


def plot_row(row: Row, path: Path, success_distance: float = 0.05, title: str = "") -> Path:
    """Write ``row``'s figure to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 5), constrained_layout=True)
    for ax, ((i, j), labels, view) in zip(axes, _VIEWS):
        if row.kind == "trajectory":
            _draw_trajectory_row(ax, row, i, j, success_distance, plt)
        else:
            _draw_arrangement_row(ax, row, i, j, success_distance, plt)
        ax.set_xlabel(labels[0] + (" from the start" if row.kind == "trajectory" else ""))
        ax.set_ylabel(labels[1] + (" above resting" if row.kind == "trajectory" and j == 2 else " from the start" if row.kind == "trajectory" else ""))
        ax.set_title(view)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=7)
    s = row.summary
    fig.suptitle(
        f"{title + ': ' if title else ''}{row.display_name}, {s['runs']} runs: overall success {s['overall_success']:.0f} %, "
        f"points {s['points_success_mean']:.2f} +- {s['points_success_std']:.2f}, max distance {s['max_distance_m_mean']:.3f} m, safety {s['safety_rate']:.2f} %",
        fontsize=10,
    )
    return save_figure(fig, path, dpi=110)


def _origin(start: np.ndarray) -> np.ndarray:
    return np.array([start[0], start[1], RESTING_Z])


def _draw_trajectory_row(ax, row: Row, i: int, j: int, radius: float, plt) -> None:
    rollout = row.rollout
    positions = rollout.active_positions
    for run in range(len(row.runs)):
        origin = _origin(rollout.start_positions[run, 0])
        path = np.concatenate([rollout.start_positions[run, :1], positions[run, rollout.steps(run)]]) - origin
        ax.plot(path[:, i], path[:, j], lw=1.0, alpha=0.7, color="tab:blue", label="cube paths" if run == 0 else None)
        ax.plot(path[-1, i], path[-1, j], ".", color="tab:blue", ms=4)
    points = row.waypoints[0] - _origin(rollout.start_positions[0, 0])
    _draw_points(ax, points, row.missed, i, j, radius, plt)
    ax.plot(0, 0, "ks", ms=5, label="start")


def _draw_arrangement_row(ax, row: Row, i: int, j: int, radius: float, plt) -> None:
    rollout = row.rollout
    for run in range(len(row.runs)):
        steps = rollout.steps(run)
        for slot, cube in enumerate(row.cube_of_slot[run]):
            path = np.concatenate([rollout.start_positions[run, cube][None], rollout.object_positions[run, steps, cube]])
            colour = _SLOT_COLOURS[slot % len(_SLOT_COLOURS)]
            ax.plot(path[:, i], path[:, j], lw=0.9, alpha=0.6, color=colour, label=f"cube for slot {slot}" if run == 0 else None)
            ax.plot(path[0, i], path[0, j], "s", color=colour, ms=3)
            if row.missed[run, slot]:
                ax.plot(path[-1, i], path[-1, j], "x", color="red", ms=6, label="not placed (final pose)" if run == 0 and slot == 0 else None)
        ax.plot(row.waypoints[run][:, i], row.waypoints[run][:, j], ".", color="grey", ms=2, alpha=0.6, label="planned points" if run == 0 else None)
    _draw_points(ax, row.slots, row.missed, i, j, radius, plt, marker_missed=False)


def _draw_points(ax, points: np.ndarray, missed: np.ndarray, i: int, j: int, radius: float, plt, marker_missed: bool = True) -> None:
    misses = missed.sum(axis=0)
    runs = len(missed)
    for k, p in enumerate(points):
        ax.add_patch(plt.Circle((p[i], p[j]), radius, fill=False, ls="--", color="black", lw=0.8, label="5 cm" if k == 0 else None))
        ax.plot(p[i], p[j], "ko", ms=4, label="waypoints" if k == 0 else None)
        ax.annotate(str(k), (p[i], p[j]), textcoords="offset points", xytext=(4, 4), fontsize=8)
        if misses[k]:
            if marker_missed:
                ax.plot(p[i], p[j], "x", color="red", ms=9, mew=2, label="missed" if not misses[:k].any() else None)
            ax.annotate(f"missed {misses[k]}/{runs}", (p[i], p[j]), textcoords="offset points", xytext=(4, -10), fontsize=7, color="red")

"""Offline analysis: the paper's metrics from a recorded bag's topics alone.

``run_metrics`` is the one place that turns per-step arrays into the metrics; online
evaluation (``slim demo``) calls it on the arrays it collects, ``analyze_bag`` on the arrays
it reads back from /slim/object_pose, /slim/safety, /slim/goal and /slim/waypoints, so both
give the same numbers (a test checks they agree exactly).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from slim_core import metrics
from slim_core.recording import messages
from slim_core.recording import topics as T
from slim_core.recording.bag import BagError, BagReader


@dataclass
class RunArrays:
    """Per-step arrays of one run (T steps)."""

    object_positions: np.ndarray  # (T, 3) the active cube after each step
    unsafe: np.ndarray  # (T,) bool, I(s) after each step
    constraints: dict[str, np.ndarray]  # name -> (T,) bool
    n_skills: int = 0
    waypoints: np.ndarray | None = None  # (K, 3) where the run followed a trajectory
    waypoint_index: np.ndarray | None = None  # (T,) the waypoint pursued at each step


def run_metrics(run: RunArrays) -> dict[str, float]:
    """Coverage, safety ratio, constraint rates and, for waypoint runs, Table I's columns."""
    result: dict[str, float] = {
        "steps": int(len(run.unsafe)),
        "skills": int(run.n_skills),
        "coverage": metrics.coverage(run.object_positions),
        "safety_ratio": metrics.safety_ratio(run.unsafe),
    }
    for name, fired in run.constraints.items():
        result[f"constraint_rate/{name}"] = float(np.mean(fired))
    if run.waypoints is not None and run.waypoint_index is not None:
        table = metrics.trajectory_following_metrics(run.object_positions, run.waypoint_index, run.waypoints, run.unsafe)
        result.update({f"trajectory/{k}": v for k, v in table.items()})
    return result


def arrays_from_bag(bag: BagReader) -> RunArrays:
    """The per-step arrays of a recorded run, from its topics.

    A step is a message on /slim/object_pose; its safety is the latest /slim/safety message at
    or before its stamp. Plain-Python recordings stamp both with the step's sim time (one each
    per step, so this pairs them exactly); ROS recordings stamp by arrival, and poses that
    arrived before the first safety verdict are left out.
    """
    bag.require([T.OBJECT_POSE, T.SAFETY])
    poses = bag.decoded(T.OBJECT_POSE)
    safety = bag.decoded(T.SAFETY)
    pose_stamps = np.array([stamp for stamp, _ in poses], dtype=np.int64)
    safety_stamps = np.array([stamp for stamp, _ in safety], dtype=np.int64)
    verdict = np.searchsorted(safety_stamps, pose_stamps, side="right") - 1
    steps = np.flatnonzero(verdict >= 0)
    if not len(steps):
        raise BagError(f"{bag.mcap_path}: no {T.OBJECT_POSE} message at or after the first {T.SAFETY} message")
    stamps = pose_stamps[steps]
    positions = np.array([messages.pose_to_array(poses[i][1].pose)[:3] for i in steps])
    flags = [messages.safety_from_diagnostics(safety[verdict[i]][1]) for i in steps]
    unsafe = np.array([u for u, _ in flags], dtype=bool)
    constraints = {name: np.array([c[name] for _, c in flags], dtype=bool) for name in flags[0][1]}
    run = RunArrays(positions, unsafe, constraints, n_skills=bag.counts().get(T.SKILL, 0))

    if bag.counts().get(T.WAYPOINTS):
        bag.require([T.GOAL])
        _, path = bag.decoded(T.WAYPOINTS)[-1]
        waypoints = np.array([messages.point_to_array(p.pose.position) for p in path.poses])
        goals = bag.decoded(T.GOAL)
        goal_stamps = np.array([stamp for stamp, _ in goals], dtype=np.int64)
        goal_index = np.array([_waypoint_of(messages.point_to_array(msg.pose.position), waypoints, bag) for _, msg in goals])
        current = np.searchsorted(goal_stamps, stamps, side="left") - 1  # a goal published at s drives the steps after s
        if np.any(current < 0):
            raise BagError(f"{bag.mcap_path}: steps recorded before the first {T.GOAL} message")
        run.waypoints, run.waypoint_index = waypoints, goal_index[current]
    return run


def _waypoint_of(goal: np.ndarray, waypoints: np.ndarray, bag: BagReader) -> int:
    matches = np.flatnonzero(np.all(waypoints == goal, axis=1))
    if not len(matches):
        raise BagError(f"{bag.mcap_path}: goal {goal.tolist()} is not one of the waypoints on {T.WAYPOINTS}")
    return int(matches[0])


def analyze_bag(bag: BagReader) -> dict[str, float]:
    return run_metrics(arrays_from_bag(bag))


def format_table(result: Mapping[str, float]) -> str:
    """The metrics as an aligned two-column text table."""
    width = max(len(k) for k in result)
    lines = [f"{'metric':<{width}}  value", f"{'-' * width}  -----"]
    for key, value in result.items():
        shown = f"{value:.4f}" if isinstance(value, float) and not float(value).is_integer() else f"{value:g}"
        lines.append(f"{key:<{width}}  {shown}")
    return "\n".join(lines)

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
    active_object: np.ndarray | None = None  # (T,) the cube pursued at each step (ROS plans)
    final_cubes: np.ndarray | None = None  # (C, 3) every cube after the last step (ROS plans)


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
    if bag.counts().get(T.PLANNER_STATUS):
        return plan_arrays_from_bag(bag)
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


def plan_arrays_from_bag(bag: BagReader, plan: int | None = None) -> RunArrays:
    """The per-step arrays of one plan of a ROS run (default: the last that ran), from the bag alone.

    A step is a /slim/planner_status message judged while the plan was active: its header stamp
    is the stamp of the /slim/object_poses message the planner judged, and its values say which
    point it pursued and which cube; the waypoints are the plan's /slim/plan message (the n-th
    is plan n). So the arrays are exactly those the planner itself saw, and the metrics equal its
    own numbers. Safety: the monitor's verdict on the state the step led to (/slim/safety is
    stamped with the state it judged, which it judges when it answers that state's command, as
    a plain-Python run's I(s') after the step); a step whose state no command answered (a plan's
    last, usually) takes the latest verdict before it, steps before the first verdict that one.
    A plan never spans a world reset (the planner ends it), so no path is joined across one. A
    status that came again for a state already judged (the planner repeats its verdict while a
    lockstep world waits on that state) is that step once.
    """
    bag.require([T.PLANNER_STATUS, T.PLAN, T.OBJECT_POSES, T.SAFETY])
    steps = []  # (judged stamp, plan, pursued point, cube)
    for _, msg in bag.decoded(T.PLANNER_STATUS):
        values = {v.key: v.value for status in msg.status for v in status.values}
        if values.get("pursued", "None") != "None":
            # pursued_cube: the cube of that step (bags before 2026-12-22 have only active_cube, the next step's)
            cube = values.get("pursued_cube", values["active_cube"])
            step = (messages.stamp_to_ns(msg.header.stamp), int(values["plan"]), int(values["pursued"]), int(cube))
            if not steps or step[:2] != steps[-1][:2]:
                steps.append(step)
    if not steps:
        raise BagError(f"{bag.mcap_path}: {T.PLANNER_STATUS} shows no step of an active plan")
    plan = steps[-1][1] if plan is None else plan
    steps = [s for s in steps if s[1] == plan]
    plans = bag.decoded(T.PLAN)
    if not steps or plan > len(plans):
        raise BagError(f"{bag.mcap_path}: plan {plan} has no recorded steps or no {T.PLAN} message")
    waypoints = np.array([messages.point_to_array(p.pose.position) for p in plans[plan - 1][1].poses])
    cubes = {messages.stamp_to_ns(msg.header.stamp): msg for _, msg in bag.decoded(T.OBJECT_POSES)}
    missing = [i for i, (stamp, *_) in enumerate(steps) if stamp not in cubes]
    if missing:
        raise BagError(f"{bag.mcap_path}: {len(missing)} judged steps have no {T.OBJECT_POSES} message with their stamp "
                       f"(steps {', '.join(map(str, missing[:5]))}{' ...' if len(missing) > 5 else ''} of {len(steps)})")
    positions = np.array([messages.pose_to_array(cubes[stamp].poses[cube])[:3] for stamp, _, _, cube in steps])
    safety = bag.decoded(T.SAFETY)
    verdict = np.searchsorted(np.array([messages.stamp_to_ns(msg.header.stamp) for _, msg in safety], dtype=np.int64),
                              np.array([stamp for stamp, *_ in steps], dtype=np.int64), side="right") - 1
    if not safety:
        raise BagError(f"{bag.mcap_path}: no {T.SAFETY} message: the monitor judged no state")
    flags = [messages.safety_from_diagnostics(safety[i][1]) for i in np.maximum(verdict, 0)]
    constraints = {name: np.array([c[name] for _, c in flags], dtype=bool) for name in flags[0][1]}
    run = RunArrays(positions, np.array([u for u, _ in flags], dtype=bool), constraints, n_skills=bag.counts().get(T.SKILL, 0))
    run.waypoints, run.waypoint_index = waypoints, np.array([pursued for _, _, pursued, _ in steps])
    run.active_object = np.array([cube for *_, cube in steps])
    run.final_cubes = np.array([messages.pose_to_array(p)[:3] for p in cubes[steps[-1][0]].poses])
    return run


def arrangement_metrics_of_plan(run: RunArrays) -> dict[str, float]:
    """Table I's arrangement columns of a ROS arrangement plan (``plan_arrays_from_bag``).

    Each cube's path ends at its slot, so a cube's slot is the last point pursued with it; the
    cubes' final positions are those after the plan's last step."""
    if run.active_object is None or run.final_cubes is None:
        raise ValueError("arrangement metrics need a ROS plan's arrays (plan_arrays_from_bag)")
    cubes = np.unique(run.active_object)
    slots = np.array([run.waypoints[run.waypoint_index[run.active_object == c].max()] for c in cubes])
    return metrics.arrangement_metrics(run.final_cubes[cubes], slots, run.unsafe)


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

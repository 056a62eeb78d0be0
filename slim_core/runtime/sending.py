"""What ``slim ros send`` publishes: the message for each command, built without ROS.

The commands and their messages are listed in ``slim_core.commands.ros.SEND_USAGE``
(``slim ros send --help``). A Table I trajectory is placed at the cube's current position,
so it needs one cube pose first (``Outgoing.needs_cube``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from slim_core.recording import messages as m
from slim_core.recording import topics as rec
from slim_core.tasks.arrangements import ARRANGEMENT_NAMES, get_arrangement
from slim_core.tasks.position import validate_goal_positions
from slim_core.tasks.trajectories import get_trajectory, trajectory_names, validate_points

COMMANDS = ("waypoints", "goal", "arrange", "cancel", "reset")


@dataclass(frozen=True)
class Outgoing:
    topic: str
    build: Callable[[int, np.ndarray | None], dict]
    """(stamp_ns, the cube's current position or None) -> the ROS-shaped message dict."""
    needs_cube: bool = False

    @property
    def msgtype(self) -> str:
        return rec.RUNTIME_TOPICS.get(self.topic, rec.TOPICS.get(self.topic)).msgtype


def trajectory_spec(spec: str) -> str | np.ndarray:
    """A trajectory's name (also given as its Table I row 1-6), or explicit points 'x,y,z;...' (P, 3)."""
    names = trajectory_names()
    if spec.isdigit():
        row = int(spec)
        if not 1 <= row <= len(names):
            raise ValueError(f"trajectory row {row} does not exist; rows 1-{len(names)}: {', '.join(names)}")
        return names[row - 1]
    if spec in names:
        return spec
    try:
        points = np.array([[float(v) for v in point.split(",")] for point in spec.strip(";").split(";")])
    except ValueError:
        raise ValueError(f"{spec!r} is neither a trajectory ({', '.join(names)}, or rows 1-{len(names)}) nor points 'x,y,z;x,y,z;...'") from None
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be 'x,y,z;x,y,z;...' (three numbers each), got {spec!r}")
    return validate_goal_positions(validate_points(points, what="waypoints"), what="waypoint")


def outgoing(command: str, values: list[str]) -> Outgoing:
    """The message of ``slim ros send COMMAND VALUES...``; ValueError with one line for bad input."""
    if command == "waypoints":
        if len(values) != 1:
            raise ValueError("usage: slim ros send waypoints NAME|ROW|'x,y,z;x,y,z;...'")
        spec = trajectory_spec(values[0])
        if isinstance(spec, str):
            trajectory = get_trajectory(spec)
            return Outgoing(rec.WAYPOINTS, lambda stamp, cube: m.path(stamp, trajectory.in_world(cube)), needs_cube=True)
        return Outgoing(rec.WAYPOINTS, lambda stamp, cube: m.path(stamp, spec))
    if command == "goal":
        try:
            goal = validate_goal_positions(np.array([float(v) for v in values]).reshape(-1, 3), what="goal")
        except ValueError as error:
            raise ValueError(f"usage: slim ros send goal X Y Z (m, frame world): {error}") from None
        if len(goal) != 1:
            raise ValueError("usage: slim ros send goal X Y Z (m, frame world)")
        return Outgoing(rec.GOAL, lambda stamp, cube: m.pose_stamped(stamp, goal[0], m.IDENTITY_QUAT))
    if command == "arrange":
        if len(values) != 1 or values[0] not in ARRANGEMENT_NAMES:
            raise ValueError(f"usage: slim ros send arrange {'|'.join(ARRANGEMENT_NAMES)}")
        slots = get_arrangement(values[0]).slots
        poses = np.concatenate([slots, np.tile(m.IDENTITY_QUAT, (len(slots), 1))], axis=1)
        return Outgoing(rec.ARRANGEMENT, lambda stamp, cube: m.pose_array(stamp, poses))
    if command == "cancel":
        if values:
            raise ValueError("usage: slim ros send cancel")
        return Outgoing(rec.WAYPOINTS, lambda stamp, cube: m.path(stamp, np.zeros((0, 3))))
    if command == "reset":
        if len(values) != 1 or not values[0].lstrip("-").isdigit() or int(values[0]) < -1:
            raise ValueError("usage: slim ros send reset SEED (an integer >= 0; -1: the world's next seed)")
        seed = int(values[0])
        return Outgoing(rec.RESET, lambda stamp, cube: {"data": seed})
    raise ValueError(f"unknown command {command!r}; known: {', '.join(COMMANDS)}")

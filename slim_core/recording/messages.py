"""Conversions between slim's arrays and ROS messages, in one place.

Builders return ROS-shaped plain dicts (field names and nesting exactly as the ROS message), so
one conversion serves both sides: the bag writer encodes them to CDR (``slim_core.recording.cdr``)
and the ROS nodes copy them into rclpy messages with ``fill_ros_message``. Readers take any
object with the ROS attributes (rosbags-decoded messages, rclpy messages) and return arrays.

Quaternions are (w, x, y, z) in slim (``slim_core.layout``) and (x, y, z, w) in ROS; the swap
happens here (and in its batch twin ``cdr.batch_pose_stamped``, tested to give the same bytes).
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping, Sequence
from functools import cache
from typing import Any

import numpy as np

from slim_core.layout import ACTION, ARM, CUBE_STATE, GRIPPER, GRIPPER_STATE, OBS
from slim_core.recording.topics import WORLD_FRAME

Msg = dict[str, Any]

SAFETY_STATUS_NAME = "slim/safety"
UNSAFE_KEY = "unsafe"
OK, WARN, ERROR = 0, 1, 2  # diagnostic_msgs/DiagnosticStatus levels


def stamp(stamp_ns: int) -> Msg:
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return {"sec": sec, "nanosec": nanosec}


def stamp_to_ns(time: Any) -> int:
    return int(time.sec) * 1_000_000_000 + int(time.nanosec)


def header(stamp_ns: int, frame_id: str = WORLD_FRAME) -> Msg:
    return {"stamp": stamp(stamp_ns), "frame_id": frame_id}


def pose(position: np.ndarray, quat_wxyz: np.ndarray) -> Msg:
    x, y, z = np.asarray(position, dtype=np.float64).tolist()
    qw, qx, qy, qz = np.asarray(quat_wxyz, dtype=np.float64).tolist()
    return {"position": {"x": x, "y": y, "z": z}, "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}}


def pose_stamped(stamp_ns: int, position: np.ndarray, quat_wxyz: np.ndarray, frame_id: str = WORLD_FRAME) -> Msg:
    return {"header": header(stamp_ns, frame_id), "pose": pose(position, quat_wxyz)}


def pose_array(stamp_ns: int, poses: np.ndarray, frame_id: str = WORLD_FRAME) -> Msg:
    """``poses`` (n, 7): position + (w, x, y, z) quaternion per row."""
    return {"header": header(stamp_ns, frame_id), "poses": [pose(p[:3], p[3:7]) for p in poses]}


IDENTITY_QUAT = np.array([1.0, 0.0, 0.0, 0.0])  # (w, x, y, z): "no orientation asked for" on goals and paths


def path(stamp_ns: int, points: np.ndarray, frame_id: str = WORLD_FRAME) -> Msg:
    """A nav_msgs/Path through ``points`` (n, 3), identity orientations."""
    return {
        "header": header(stamp_ns, frame_id),
        "poses": [pose_stamped(stamp_ns, p, IDENTITY_QUAT, frame_id) for p in points],
    }


_NO_VALUES = np.zeros(0)
_NO_VALUES.flags.writeable = False


def joint_state(stamp_ns: int, names: Sequence[str], positions: np.ndarray, velocities: np.ndarray) -> Msg:
    return {
        "header": header(stamp_ns, ""),
        "name": tuple(names),
        "position": np.asarray(positions, dtype=np.float64),
        "velocity": np.asarray(velocities, dtype=np.float64),
        "effort": _NO_VALUES,
    }


def float64_array(values: np.ndarray, fields: Sequence[tuple[str, int]]) -> Msg:
    """Float64MultiArray whose layout dims name consecutive fields of ``values``.

    slim uses one dim per field (label, size, stride = size), read back by ``array_fields``;
    the dims are a table of contents, not nested array dimensions.
    """
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    layout = array_layout(tuple(fields))
    if layout["size"] != len(values):
        raise ValueError(f"fields {list(fields)} cover {layout['size']} values, got {len(values)}")
    return {"layout": layout["layout"], "data": values}


@cache
def array_layout(fields: tuple[tuple[str, int], ...]) -> dict[str, Any]:
    """One shared, read-only layout dict per field table."""
    dims = [{"label": label, "size": size, "stride": size} for label, size in fields]
    return {"layout": {"dim": dims, "data_offset": 0}, "size": sum(size for _, size in fields)}


def observation(stamp_ns: int, obs: np.ndarray, gripper: np.ndarray | None = None, cubes: np.ndarray | None = None) -> Msg:
    """The 42-D observation as a sensor_msgs/JointState, for its header: stamped with the time of
    the state, ``name`` = ``OBS.element_names``, ``position`` = the values, no velocity or effort;
    with the (5,) ``gripper`` state (what the safety monitor's twin needs and the observation
    lacks), its ``GRIPPER_STATE.element_names`` and values follow; with ``cubes`` (C, 13), after
    them every cube's ``CUBE_STATE`` (``cube_state_names``), so that a node can observe the state
    with any cube as its object (``slim_core.layout.showing_cube``)."""
    if gripper is None:
        if cubes is not None:
            raise ValueError("cube states follow the gripper state: send both")
        return joint_state(stamp_ns, OBS.element_names, obs, _NO_VALUES)
    if cubes is None:
        return joint_state(stamp_ns, OBS.element_names + GRIPPER_STATE.element_names, np.concatenate([obs, gripper]), _NO_VALUES)
    cubes = np.asarray(cubes, dtype=np.float64)
    names = OBS.element_names + GRIPPER_STATE.element_names + cube_state_names(len(cubes))
    return joint_state(stamp_ns, names, np.concatenate([obs, gripper, cubes.reshape(-1)]), _NO_VALUES)


@cache
def cube_state_names(n_cubes: int) -> tuple[str, ...]:
    """``cube0/object_pos[0]`` ... ``cube{C-1}/object_angvel[2]``: the observation message's names of every cube's state."""
    return tuple(f"cube{k}/{name}" for k in range(n_cubes) for name in CUBE_STATE.element_names)


# The arm command is a sensor_msgs/Joy (it needs a header: stamp and frame) in every bag and
# on the live graph: axes = the normalized arm delta (ACTION arm_pos, arm_rot), buttons = [gripper].


def action_to_command(action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(..., 7) actions -> (..., 6) arm axes as requested and (...,) gripper bits (> 0 closes).

    Not clipped: the world clips once, where the action enters it (``PandaWorld.step``)."""
    action = np.asarray(action, dtype=np.float64)
    return action[..., ARM], action[..., GRIPPER] > 0.0


def command_to_action(arm: np.ndarray, close_gripper: bool) -> np.ndarray:
    """(6,) arm delta + gripper bit -> the (7,) world action (gripper +1 closes, -1 opens)."""
    action = np.empty(ACTION.dim)
    action[ARM] = arm
    action[GRIPPER] = 1.0 if close_gripper else -1.0
    return action


def arm_command(stamp_ns: int, action: np.ndarray, frame_id: str = WORLD_FRAME) -> Msg:
    """sensor_msgs/Joy arm command of a (7,) action: axes = arm delta (6, float32), buttons = [gripper]."""
    arm, close = action_to_command(action)
    return {"header": header(stamp_ns, frame_id), "axes": arm.astype(np.float32), "buttons": [int(close)]}


def transmitted_action(action: np.ndarray) -> np.ndarray:
    """The (7,) action a receiver parses from ``arm_command(..., action)``: the arm rounded to float32, the gripper +-1."""
    arm, close = action_to_command(action)
    return command_to_action(arm.astype(np.float32), bool(close))


def skill(z: np.ndarray) -> Msg:
    return float64_array(z, (("z", len(z)),))  # len(z) is the skill dimension (6)


def rewards(components: Mapping[str, float]) -> Msg:
    """Reward components, one single-value dim each (e.g. reach, safety, discovery)."""
    return float64_array(np.fromiter(components.values(), dtype=np.float64), tuple((k, 1) for k in components))


def safety(stamp_ns: int, constraints: Mapping[str, bool], unsafe: bool) -> Msg:
    """DiagnosticArray with one status: level ERROR when I(s)=1, one key per constraint."""
    flags = tuple((name, bool(value)) for name, value in constraints.items())
    return {"header": header(stamp_ns), "status": [safety_status(flags, bool(unsafe))]}


@cache
def safety_status(flags: tuple[tuple[str, bool], ...], unsafe: bool) -> Msg:
    """One shared, read-only status dict per combination."""
    fired = [name for name, value in flags if value]
    values = [{"key": UNSAFE_KEY, "value": str(unsafe).lower()}]
    values += [{"key": name, "value": str(value).lower()} for name, value in flags]
    status = {
        "level": ERROR if unsafe else OK,
        "name": SAFETY_STATUS_NAME,
        "message": ("unsafe: " + ", ".join(fired)) if unsafe else "safe",
        "hardware_id": "panda",
        "values": values,
    }
    return status


def node_status(stamp_ns: int, node: str, level: int, message: str, values: Mapping[str, str] | None = None) -> Msg:
    """DiagnosticArray with one status named after the node (for /diagnostics on the live graph)."""
    status = {
        "level": level,
        "name": node,
        "message": message,
        "hardware_id": "slim",
        "values": [{"key": k, "value": str(v)} for k, v in (values or {}).items()],
    }
    return {"header": header(stamp_ns, ""), "status": [status]}


def clock(stamp_ns: int) -> Msg:
    return {"clock": stamp(stamp_ns)}


# --- readers: any object with ROS attributes -> arrays ---------------------------------------


def array_fields(msg: Any) -> dict[str, np.ndarray]:
    """The named fields of a Float64MultiArray written by ``float64_array``."""
    data = np.asarray(msg.data, dtype=np.float64)
    fields, start = {}, int(msg.layout.data_offset)
    for dim in msg.layout.dim:
        fields[dim.label] = data[start : start + int(dim.size)]
        start += int(dim.size)
    if start != len(data):
        raise ValueError(f"layout dims cover {start} values but the array holds {len(data)}")
    return fields


def pose_to_array(pose_msg: Any) -> np.ndarray:
    """(7,) position + (w, x, y, z) quaternion of a geometry_msgs/Pose."""
    p, q = pose_msg.position, pose_msg.orientation
    pose = np.array([p.x, p.y, p.z, q.w, q.x, q.y, q.z])
    if not np.all(np.isfinite(pose)):
        raise ValueError(f"pose contains NaN or Inf: {pose.tolist()}")
    return pose


def point_to_array(point_msg: Any) -> np.ndarray:
    return np.array([point_msg.x, point_msg.y, point_msg.z])


def safety_from_diagnostics(msg: Any) -> tuple[bool, dict[str, bool]]:
    """(unsafe, {constraint: fired}) of a DiagnosticArray written by ``safety``."""
    for status in msg.status:
        if status.name == SAFETY_STATUS_NAME:
            flags = {pair.key: pair.value == "true" for pair in status.values}
            if UNSAFE_KEY not in flags:
                raise ValueError(f"the {SAFETY_STATUS_NAME!r} status has no {UNSAFE_KEY!r} key (keys: {', '.join(flags) or 'none'})")
            unsafe = flags.pop(UNSAFE_KEY)
            return unsafe, flags
    raise ValueError(f"no {SAFETY_STATUS_NAME!r} status in the DiagnosticArray")


class MessageView:
    """Attribute access to a message dict (``view.pose.position.x``), so readers written for
    decoded messages also take the dicts a live run produces."""

    __slots__ = ("_data",)

    def __init__(self, data: Mapping[str, Any]) -> None:
        self._data = data

    def __getattr__(self, name: str) -> Any:
        try:
            value = self._data[name]
        except KeyError:
            raise AttributeError(name) from None
        if isinstance(value, Mapping):
            return MessageView(value)
        if isinstance(value, list) and value and isinstance(value[0], Mapping):
            return [MessageView(item) for item in value]
        return value


# --- ROS side --------------------------------------------------------------------------------


def fill_ros_message(msg: Any, data: Mapping[str, Any]) -> Any:
    """Copy a ROS-shaped dict into an rclpy message instance (nested messages and sequences of
    messages included) and return it. Uses only the generated message classes, not rclpy."""
    field_types = msg.get_fields_and_field_types()
    for name, value in data.items():
        if isinstance(value, Mapping):
            fill_ros_message(getattr(msg, name), value)
        elif isinstance(value, list) and value and isinstance(value[0], Mapping):
            element_class = _message_class(field_types[name])
            setattr(msg, name, [fill_ros_message(element_class(), item) for item in value])
        elif isinstance(value, np.ndarray):
            setattr(msg, name, value.tolist())
        else:
            setattr(msg, name, value)
    return msg


def _message_class(field_type: str) -> type:
    """'sequence<geometry_msgs/Pose>' -> geometry_msgs.msg.Pose."""
    inner = field_type.removeprefix("sequence<").split(",")[0].rstrip(">")
    pkg, _, name = inner.partition("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)

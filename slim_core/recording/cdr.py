"""CDR (little-endian XCDR1, the encoding of ROS 2 bags) of the messages slim records.

* ``encode(msgtype, dict)``: one message, a plain dict of ``slim_core.recording.messages``,
  through rosbags' serializer (a JointState: about 10 us on a quiet machine, 37 us measured on
  a loaded 2-core one; fine for the topics written now and then);
* ``batch_*``: T messages of one fixed layout at once with numpy (0.24 us a JointState in a
  batch of 20,000 on that loaded machine),
  used by the world recorder, which writes the same types every control step.

Tests check the batch encoders byte for byte against ``encode``; rosbags, mcap_ros2 and Rerun
decode the bags.

CDR rules the batch layouts follow: a 4-byte encapsulation header (``00 01 00 00``: CDR, little
endian), then fields in order, each primitive aligned to its own size counted from the end of
the header; strings are a uint32 length (including the terminating NUL), the bytes and a NUL;
sequences are a uint32 count followed by the elements.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping
from functools import cache, lru_cache
from typing import Any

import numpy as np

_HEADER = b"\x00\x01\x00\x00"
_U32 = struct.Struct("<I")


@cache
def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def _message(msgtype: str, data: Mapping[str, Any]) -> Any:
    """The rosbags message object holding a message dict's values (nested types recursively)."""
    from rosbags.typesys.base import Nodetype

    store = _typestore()
    kwargs = {}
    for name, (nodetype, desc) in store.fielddefs[msgtype][1]:
        value = data[name]
        if nodetype == Nodetype.NAME:
            kwargs[name] = _message(desc, value)
        elif nodetype in (Nodetype.SEQUENCE, Nodetype.ARRAY):
            (inner_type, inner), _ = desc
            if inner_type == Nodetype.NAME:
                kwargs[name] = [_message(inner, v) for v in value]
            elif inner[0] == "string":
                kwargs[name] = list(value)
            else:
                kwargs[name] = np.asarray(value, dtype=inner[0])  # float64, float32 (Joy axes), int32 ...
        else:
            kwargs[name] = value
    return store.types[msgtype](**kwargs)


def encode(msgtype: str, msg: Mapping[str, Any]) -> bytes:
    """CDR bytes of ``msg`` (a dict from ``slim_core.recording.messages``) of type ``msgtype``."""
    if msgtype not in _typestore().fielddefs:
        raise ValueError(f"no CDR encoder for {msgtype}: not a ROS 2 Jazzy message type")
    return bytes(_typestore().serialize_cdr(_message(msgtype, msg), msgtype))


@lru_cache(maxsize=4096)
def _string_bytes(text: str) -> bytes:
    """uint32 length (with the NUL), UTF-8 bytes, NUL: names and labels repeat, so cache them."""
    data = text.encode()
    return _U32.pack(len(data) + 1) + data + b"\x00"


@lru_cache(maxsize=64)
def _strings_bytes(texts: tuple[str, ...]) -> bytes:
    """A string sequence starting 4-aligned (its padding depends only on that)."""
    out = bytearray(_U32.pack(len(texts)))
    for text in texts:
        out += b"\x00" * (-len(out) % 4)
        out += _string_bytes(text)
    return bytes(out)


def _hashable(block: Any) -> Any:
    """A message block (dicts, lists, scalars) as nested tuples, to key the layout caches (cheap: blocks are small)."""
    if isinstance(block, Mapping):
        return tuple((k, _hashable(v)) for k, v in block.items())
    if isinstance(block, (list, tuple)):
        return tuple(_hashable(v) for v in block)
    return block


# --- batches: many messages of one fixed-size layout at once -------------------------------
#
# A world recorder writes the same few message types every control step, and with a fixed
# frame id, joint names and field table each message has the same size and the same constant
# bytes; only numbers change. ``RowLayout`` describes such a message (constants and typed
# fields at CDR-aligned offsets) and encodes T messages with a handful of numpy assignments.
# Tests check every batch encoder byte for byte against ``encode``.


class RowLayout:
    """One fixed-size CDR message: constant byte runs and numeric fields, in order."""

    def __init__(self) -> None:
        self.size = len(_HEADER)
        self.constants: list[tuple[int, bytes]] = [(0, _HEADER)]
        self.names: list[str] = []
        self.formats: list[Any] = []
        self.offsets: list[int] = []

    def align(self, size: int) -> RowLayout:
        self.size += -(self.size - 4) % size
        return self

    def const(self, data: bytes) -> RowLayout:
        self.constants.append((self.size, data))
        self.size += len(data)
        return self

    def field(self, name: str, dtype: str, count: int | None = None) -> RowLayout:
        """A scalar field, or with ``count`` an array field (values (n, count), even for count 1)."""
        item = np.dtype(dtype)
        self.align(item.itemsize)
        self.names.append(name)
        self.formats.append(item if count is None else (item, (count,)))
        self.offsets.append(self.size)
        self.size += item.itemsize * (1 if count is None else count)
        return self

    def stamp(self) -> RowLayout:
        return self.field("sec", "<i4").field("nanosec", "<u4")

    def header(self, frame_id: str) -> RowLayout:
        return self.stamp().const(_string_bytes(frame_id))

    def sequence(self, name: str, dtype: str, count: int) -> RowLayout:
        if count < 1:  # an empty sequence has no element to align to: its padding differs
            raise ValueError(f"batch layouts need a non-empty {name!r} sequence; encode() handles empty ones")
        return self.align(4).const(_U32.pack(count)).field(name, dtype, count)

    def encode(self, n: int, **values: np.ndarray) -> np.ndarray:
        """(n, size) uint8: n messages with the given field values (arrays of length n)."""
        rows = np.zeros((n, self.size), dtype=np.uint8)
        for offset, data in self.constants:
            rows[:, offset : offset + len(data)] = np.frombuffer(data, dtype=np.uint8)
        view = rows.view(np.dtype({"names": self.names, "formats": self.formats, "offsets": self.offsets,
                                   "itemsize": self.size}))[:, 0]
        for name, value in values.items():
            view[name] = value
        return rows


def _stamps(stamps_ns: np.ndarray) -> dict[str, np.ndarray]:
    sec, nanosec = np.divmod(np.asarray(stamps_ns, dtype=np.int64), 1_000_000_000)
    return {"sec": sec, "nanosec": nanosec}


@lru_cache(maxsize=64)
def _pose_stamped_layout(frame_id: str) -> RowLayout:
    return RowLayout().header(frame_id).field("pose", "<f8", 7)


def batch_pose_stamped(stamps_ns: np.ndarray, positions: np.ndarray, quats_wxyz: np.ndarray, frame_id: str) -> np.ndarray:
    """PoseStamped messages (T, size) from positions (T, 3) and (w, x, y, z) quaternions (T, 4)."""
    quats_wxyz = np.asarray(quats_wxyz)
    pose = np.concatenate([positions, quats_wxyz[:, 1:], quats_wxyz[:, :1]], axis=1)  # ROS order x, y, z, w
    return _pose_stamped_layout(frame_id).encode(len(pose), pose=pose, **_stamps(stamps_ns))


@lru_cache(maxsize=16)
def _clock_layout() -> RowLayout:
    return RowLayout().stamp()


def batch_clock(stamps_ns: np.ndarray) -> np.ndarray:
    return _clock_layout().encode(len(stamps_ns), **_stamps(stamps_ns))


@lru_cache(maxsize=64)
def _joint_state_layout(names: tuple[str, ...], with_velocities: bool) -> RowLayout:
    layout = RowLayout().header("").align(4).const(_strings_bytes(names)).sequence("position", "<f8", len(names))
    empty = _U32.pack(0)  # an empty sequence: its count alone
    layout = layout.sequence("velocity", "<f8", len(names)) if with_velocities else layout.align(4).const(empty)
    return layout.align(4).const(empty)  # no efforts


def batch_joint_state(stamps_ns: np.ndarray, names: tuple[str, ...], positions: np.ndarray,
                      velocities: np.ndarray | None) -> np.ndarray:
    """JointState messages (T, size), no efforts (and no velocities when None), frame id ''."""
    values = {"position": positions} if velocities is None else {"position": positions, "velocity": velocities}
    return _joint_state_layout(tuple(names), velocities is not None).encode(len(positions), **values, **_stamps(stamps_ns))


# Layouts of the messages with constant blocks (array layouts, safety statuses), keyed on the
# blocks' values: built once from the rosbags-encoded bytes of an example message.
_ARRAY_LAYOUTS: dict[tuple, RowLayout] = {}
_DIAGNOSTIC_LAYOUTS: dict[tuple, RowLayout] = {}


def batch_float64_array(layout: Mapping[str, Any], values: np.ndarray) -> np.ndarray:
    """Float64MultiArray messages (T, size) sharing one ``layout`` (a messages.py layout dict)."""
    key = (_hashable(layout), values.shape[1])
    if key not in _ARRAY_LAYOUTS:
        # The layout opens the message and ends 4-aligned: its bytes are an empty array's, less the count.
        empty = encode("std_msgs/msg/Float64MultiArray", {"layout": layout, "data": []})
        _ARRAY_LAYOUTS[key] = RowLayout().const(empty[4:-4]).sequence("data", "<f8", values.shape[1])
    return _ARRAY_LAYOUTS[key].encode(len(values), data=values)


def batch_diagnostic_array(stamps_ns: np.ndarray, status: Mapping[str, Any], frame_id: str) -> np.ndarray:
    """DiagnosticArray messages (T, size) with one shared status (a messages.py status dict)."""
    key = (frame_id, _hashable(status))
    if key not in _DIAGNOSTIC_LAYOUTS:
        # After the header only the stamp varies; the status holds no 8-byte field, so its
        # bytes do not depend on where the header ends.
        layout = RowLayout().header(frame_id)
        example = encode("diagnostic_msgs/msg/DiagnosticArray",
                         {"header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": frame_id}, "status": [status]})
        _DIAGNOSTIC_LAYOUTS[key] = layout.const(example[layout.size:])
    return _DIAGNOSTIC_LAYOUTS[key].encode(len(stamps_ns), **_stamps(stamps_ns))


@lru_cache(maxsize=64)
def _joy_layout(frame_id: str, n_axes: int, n_buttons: int) -> RowLayout:
    return RowLayout().header(frame_id).sequence("axes", "<f4", n_axes).sequence("buttons", "<i4", n_buttons)


def batch_joy(stamps_ns: np.ndarray, axes: np.ndarray, buttons: np.ndarray, frame_id: str) -> np.ndarray:
    """Joy messages (T, size) from axes (T, A) (stored as float32) and buttons (T, B) (int32)."""
    axes, buttons = np.asarray(axes), np.asarray(buttons)
    layout = _joy_layout(frame_id, axes.shape[1], buttons.shape[1])
    return layout.encode(len(axes), axes=axes, buttons=buttons, **_stamps(stamps_ns))

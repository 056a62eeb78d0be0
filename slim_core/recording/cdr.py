"""Fast CDR (little-endian XCDR1, the encoding of ROS 2 bags) for the message types slim records.

Generic serializers build a message object per message and walk its definition, which costs
15-50 us a message in Python. Two kinds of encoders here:

* ``encode(msgtype, dict)``: hand-written encoders of the plain dicts of
  ``slim_core.recording.messages``, a few microseconds a message;
* ``batch_*``: T messages of one fixed layout at once with numpy (about 0.1 us a message),
  used by the world recorder, which writes the same types every control step.

Tests check the dict encoders byte for byte against rosbags' serializer and the batch encoders
against the dict encoders; mcap_ros2 and Rerun decode the bags.

CDR rules used here: a 4-byte encapsulation header (``00 01 00 00``: CDR, little endian), then
fields in order, each primitive aligned to its own size counted from the end of the header;
strings are a uint32 length (including the terminating NUL), the bytes and a NUL; sequences
are a uint32 count followed by the elements.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Mapping
from functools import lru_cache
from typing import Any

import numpy as np

_HEADER = b"\x00\x01\x00\x00"
_U32 = struct.Struct("<I")
_TIME = struct.Struct("<iI")
_F64X3 = struct.Struct("<3d")
_F64X7 = struct.Struct("<7d")


@lru_cache(maxsize=4096)
def _string_bytes(text: str) -> bytes:
    """uint32 length (with the NUL), UTF-8 bytes, NUL: names and labels repeat, so cache them."""
    data = text.encode()
    return _U32.pack(len(data) + 1) + data + b"\x00"


class CdrWriter:
    """Appends CDR-encoded fields to a buffer; ``bytes()`` gives the serialized message."""

    __slots__ = ("buf",)

    def __init__(self) -> None:
        self.buf = bytearray(_HEADER)

    def align(self, size: int) -> None:
        pad = -(len(self.buf) - 4) % size
        if pad:
            self.buf += b"\x00" * pad

    def u8(self, value: int) -> None:
        self.buf.append(value)

    def u32(self, value: int) -> None:
        self.align(4)
        self.buf += _U32.pack(value)

    def time(self, stamp: Mapping[str, int]) -> None:
        self.align(4)
        self.buf += _TIME.pack(stamp["sec"], stamp["nanosec"])

    def string(self, text: str) -> None:
        self.align(4)
        self.buf += _string_bytes(text)

    def strings(self, texts: list[str] | tuple[str, ...]) -> None:
        self.u32(len(texts))
        for text in texts:
            self.string(text)

    def packed_f64(self, packer: struct.Struct, *values: float) -> None:
        self.align(8)
        self.buf += packer.pack(*values)

    def header(self, header: Mapping[str, Any]) -> None:
        self.time(header["stamp"])
        self.string(header["frame_id"])

    def point(self, p: Mapping[str, float]) -> None:
        self.packed_f64(_F64X3, p["x"], p["y"], p["z"])

    def pose(self, pose: Mapping[str, Mapping[str, float]]) -> None:
        p, q = pose["position"], pose["orientation"]
        self.packed_f64(_F64X7, p["x"], p["y"], p["z"], q["x"], q["y"], q["z"], q["w"])

    def __bytes__(self) -> bytes:
        return bytes(self.buf)


# The hot types (one message each per control step) have straight-line encoders: the header
# opens every stamped message at offset 0, so offsets and padding follow from its length.


def _header_bytes(header: Mapping[str, Any]) -> bytes:
    stamp = header["stamp"]
    return _TIME.pack(stamp["sec"], stamp["nanosec"]) + _string_bytes(header["frame_id"])


@lru_cache(maxsize=64)
def _strings_bytes(texts: tuple[str, ...]) -> bytes:
    """A string sequence starting 4-aligned (its padding depends only on that)."""
    w = CdrWriter()
    w.strings(texts)
    return bytes(w.buf[4:])


_PADS = tuple(b"\x00" * n for n in range(8))


def _pad(offset: int, size: int) -> bytes:
    return _PADS[-offset % size]


def _f64_sequence_bytes(offset: int, values: np.ndarray) -> bytes:
    """uint32 count (4-aligned ``offset``), padding to 8 and the doubles, from payload ``offset``."""
    values = np.asarray(values, dtype=np.float64)  # native order: little endian on every platform slim runs on
    if not values.size:
        return _U32.pack(0)
    return _U32.pack(values.size) + _PADS[-(offset + 4) % 8] + values.tobytes()


def _joint_state(msg: Mapping[str, Any], w: CdrWriter) -> None:
    buf = w.buf
    buf += _header_bytes(msg["header"])
    buf += _pad(len(buf) - 4, 4)
    buf += _strings_bytes(tuple(msg["name"]))
    for field in ("position", "velocity", "effort"):
        buf += _pad(len(buf) - 4, 4)
        buf += _f64_sequence_bytes(len(buf) - 4, msg[field])


def _pose_stamped(msg: Mapping[str, Any], w: CdrWriter) -> None:
    buf = w.buf
    buf += _header_bytes(msg["header"])
    buf += _pad(len(buf) - 4, 8)
    p, q = msg["pose"]["position"], msg["pose"]["orientation"]
    buf += _F64X7.pack(p["x"], p["y"], p["z"], q["x"], q["y"], q["z"], q["w"])


def _pose_array(msg: Mapping[str, Any], w: CdrWriter) -> None:
    w.header(msg["header"])
    w.u32(len(msg["poses"]))
    for pose in msg["poses"]:
        w.pose(pose)


def _path(msg: Mapping[str, Any], w: CdrWriter) -> None:
    w.header(msg["header"])
    w.u32(len(msg["poses"]))
    for pose_stamped in msg["poses"]:
        _pose_stamped(pose_stamped, w)


# Blocks that messages.py builds once and shares (layouts, safety statuses) are registered
# with ``freeze``; their bytes are encoded once and reused. The registry holds a reference to
# each dict, so its id stays its own. Any other dict is encoded afresh every time, so callers
# may build and mutate their own. Blocks start 4-aligned: their bytes do not depend on where
# they sit in a message.
_FROZEN: dict[int, tuple[Mapping[str, Any], bytes]] = {}


def freeze(block: Mapping[str, Any], encoder: Callable[[Mapping[str, Any], CdrWriter], None]) -> Mapping[str, Any]:
    """Register a read-only block (with the encoder of its type) whose bytes may be reused."""
    w = CdrWriter()
    encoder(block, w)
    _FROZEN[id(block)] = (block, bytes(w.buf[4:]))
    return block


def _block(block: Mapping[str, Any], encoder: Callable[[Mapping[str, Any], CdrWriter], None]) -> bytes:
    cached = _FROZEN.get(id(block))
    if cached is not None and cached[0] is block:
        return cached[1]
    w = CdrWriter()
    encoder(block, w)
    return bytes(w.buf[4:])


def encode_layout(layout: Mapping[str, Any], w: CdrWriter) -> None:
    w.u32(len(layout["dim"]))
    for dim in layout["dim"]:
        w.string(dim["label"])
        w.u32(dim["size"])
        w.u32(dim["stride"])
    w.u32(layout["data_offset"])


def encode_status(status: Mapping[str, Any], w: CdrWriter) -> None:
    w.u8(status["level"])
    w.string(status["name"])
    w.string(status["message"])
    w.string(status["hardware_id"])
    w.u32(len(status["values"]))
    for pair in status["values"]:
        w.string(pair["key"])
        w.string(pair["value"])


def _float64_multi_array(msg: Mapping[str, Any], w: CdrWriter) -> None:
    layout = _block(msg["layout"], encode_layout)  # the layout opens the message: offset 0
    w.buf += layout
    w.buf += _f64_sequence_bytes(len(layout), msg["data"])


def _joy(msg: Mapping[str, Any], w: CdrWriter) -> None:
    w.header(msg["header"])
    axes = np.asarray(msg["axes"], dtype="<f4")
    buttons = np.asarray(msg["buttons"], dtype="<i4")
    w.u32(axes.size)  # 4-byte elements follow a uint32 count: no padding inside either sequence
    w.buf += axes.tobytes()
    w.u32(buttons.size)
    w.buf += buttons.tobytes()


def _diagnostic_array(msg: Mapping[str, Any], w: CdrWriter) -> None:
    w.header(msg["header"])
    w.u32(len(msg["status"]))
    for status in msg["status"]:
        w.align(4)
        w.buf += _block(status, encode_status)


def _clock(msg: Mapping[str, Any], w: CdrWriter) -> None:
    w.time(msg["clock"])


ENCODERS: dict[str, Callable[[Mapping[str, Any], CdrWriter], None]] = {
    "sensor_msgs/msg/JointState": _joint_state,
    "geometry_msgs/msg/PoseStamped": _pose_stamped,
    "geometry_msgs/msg/PoseArray": _pose_array,
    "nav_msgs/msg/Path": _path,
    "sensor_msgs/msg/Joy": _joy,
    "std_msgs/msg/Float64MultiArray": _float64_multi_array,
    "diagnostic_msgs/msg/DiagnosticArray": _diagnostic_array,
    "rosgraph_msgs/msg/Clock": _clock,
}


def encode(msgtype: str, msg: Mapping[str, Any]) -> bytes:
    """CDR bytes of ``msg`` (a dict from ``slim_core.recording.messages``) of type ``msgtype``."""
    try:
        encoder = ENCODERS[msgtype]
    except KeyError:
        raise ValueError(f"no CDR encoder for {msgtype}; slim encodes {', '.join(ENCODERS)}") from None
    writer = CdrWriter()
    encoder(msg, writer)
    return bytes(writer)


# --- batches: many messages of one fixed-size layout at once -------------------------------
#
# A world recorder writes the same few message types every control step, and with a fixed
# frame id, joint names and field table each message has the same size and the same constant
# bytes; only numbers change. ``RowLayout`` describes such a message (constants and typed
# fields at CDR-aligned offsets) and encodes T messages with a handful of numpy assignments.
# Tests check every batch encoder byte for byte against the dict encoders above.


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
def _joint_state_layout(names: tuple[str, ...]) -> RowLayout:
    n = len(names)
    return (RowLayout().header("").align(4).const(_strings_bytes(names))
            .sequence("position", "<f8", n).sequence("velocity", "<f8", n).align(4).const(_U32.pack(0)))


def batch_joint_state(stamps_ns: np.ndarray, names: tuple[str, ...], positions: np.ndarray, velocities: np.ndarray) -> np.ndarray:
    """JointState messages (T, size), no efforts, frame id ''."""
    return _joint_state_layout(tuple(names)).encode(len(positions), position=positions, velocity=velocities,
                                                    **_stamps(stamps_ns))


def batch_float64_array(layout: Mapping[str, Any], values: np.ndarray) -> np.ndarray:
    """Float64MultiArray messages (T, size) sharing ``layout`` (a frozen messages.py layout)."""
    rows = _array_layout(id(layout), _block(layout, encode_layout), values.shape[1])
    return rows.encode(len(values), data=values)


@lru_cache(maxsize=64)
def _array_layout(_layout_id: int, layout_bytes: bytes, count: int) -> RowLayout:
    # keyed on the frozen layout's id (held alive by the registry) and its bytes
    return RowLayout().const(layout_bytes).sequence("data", "<f8", count)


@lru_cache(maxsize=256)
def _diagnostic_layout(frame_id: str, _status_id: int, status_bytes: bytes) -> RowLayout:
    return RowLayout().header(frame_id).align(4).const(_U32.pack(1)).align(4).const(status_bytes)


def batch_diagnostic_array(stamps_ns: np.ndarray, status: Mapping[str, Any], frame_id: str) -> np.ndarray:
    """DiagnosticArray messages (T, size) with one shared status (a frozen messages.py status)."""
    return _diagnostic_layout(frame_id, id(status), _block(status, encode_status)).encode(len(stamps_ns), **_stamps(stamps_ns))


@lru_cache(maxsize=64)
def _joy_layout(frame_id: str, n_axes: int, n_buttons: int) -> RowLayout:
    return RowLayout().header(frame_id).sequence("axes", "<f4", n_axes).sequence("buttons", "<i4", n_buttons)


def batch_joy(stamps_ns: np.ndarray, axes: np.ndarray, buttons: np.ndarray, frame_id: str) -> np.ndarray:
    """Joy messages (T, size) from axes (T, A) (stored as float32) and buttons (T, B) (int32)."""
    axes, buttons = np.asarray(axes), np.asarray(buttons)
    layout = _joy_layout(frame_id, axes.shape[1], buttons.shape[1])
    return layout.encode(len(axes), axes=axes, buttons=buttons, **_stamps(stamps_ns))

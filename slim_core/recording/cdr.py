"""Fast CDR (little-endian XCDR1, the encoding of ROS 2 bags) for the message types slim records.

Generic serializers build a message object per message and walk its definition, which costs
15-50 us a message in Python; these hand-written encoders take the plain dicts of
``slim_core.recording.messages`` and cost a few microseconds, which keeps recording within a
few percent of a world rollout. Tests check every encoder byte for byte against rosbags'
serializer and decode the result with mcap_ros2.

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
_F64X4 = struct.Struct("<4d")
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

    def f64_sequence(self, values: np.ndarray) -> None:
        values = np.ascontiguousarray(values, dtype="<f8").reshape(-1)
        self.u32(len(values))
        if len(values):
            self.align(8)
            self.buf += values.tobytes()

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


def _joint_state(msg: Mapping[str, Any], w: CdrWriter) -> None:
    w.header(msg["header"])
    w.strings(msg["name"])
    w.f64_sequence(msg["position"])
    w.f64_sequence(msg["velocity"])
    w.f64_sequence(msg["effort"])


def _pose_stamped(msg: Mapping[str, Any], w: CdrWriter) -> None:
    w.header(msg["header"])
    w.pose(msg["pose"])


def _pose_array(msg: Mapping[str, Any], w: CdrWriter) -> None:
    w.header(msg["header"])
    w.u32(len(msg["poses"]))
    for pose in msg["poses"]:
        w.pose(pose)


def _point_stamped(msg: Mapping[str, Any], w: CdrWriter) -> None:
    w.header(msg["header"])
    w.point(msg["point"])


def _path(msg: Mapping[str, Any], w: CdrWriter) -> None:
    w.header(msg["header"])
    w.u32(len(msg["poses"]))
    for pose_stamped in msg["poses"]:
        _pose_stamped(pose_stamped, w)


# Encoded layouts by id(layout): messages.float64_array reuses one layout dict per field table,
# and the cache holds a reference to each dict so that its id stays its own.
_LAYOUTS: dict[int, tuple[Mapping[str, Any], bytes]] = {}


def _layout_bytes(layout: Mapping[str, Any]) -> bytes:
    cached = _LAYOUTS.get(id(layout))
    if cached is not None and cached[0] is layout:
        return cached[1]
    w = CdrWriter()
    w.u32(len(layout["dim"]))
    for dim in layout["dim"]:
        w.string(dim["label"])
        w.u32(dim["size"])
        w.u32(dim["stride"])
    w.u32(layout["data_offset"])
    encoded = bytes(w.buf[4:])
    if len(_LAYOUTS) > 256:  # layouts built per message by other callers: do not grow forever
        _LAYOUTS.clear()
    _LAYOUTS[id(layout)] = (layout, encoded)
    return encoded


def _float64_multi_array(msg: Mapping[str, Any], w: CdrWriter) -> None:
    w.buf += _layout_bytes(msg["layout"])  # the layout starts the message: offset 0, aligned
    w.f64_sequence(msg["data"])


def _diagnostic_array(msg: Mapping[str, Any], w: CdrWriter) -> None:
    w.header(msg["header"])
    w.u32(len(msg["status"]))
    for status in msg["status"]:
        w.u8(status["level"])
        w.string(status["name"])
        w.string(status["message"])
        w.string(status["hardware_id"])
        w.u32(len(status["values"]))
        for pair in status["values"]:
            w.string(pair["key"])
            w.string(pair["value"])


def _clock(msg: Mapping[str, Any], w: CdrWriter) -> None:
    w.time(msg["clock"])


ENCODERS: dict[str, Callable[[Mapping[str, Any], CdrWriter], None]] = {
    "sensor_msgs/msg/JointState": _joint_state,
    "geometry_msgs/msg/PoseStamped": _pose_stamped,
    "geometry_msgs/msg/PoseArray": _pose_array,
    "geometry_msgs/msg/PointStamped": _point_stamped,
    "nav_msgs/msg/Path": _path,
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

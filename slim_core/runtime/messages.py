"""Builders for the messages only the live graph has (ROS-shaped dicts, like
``slim_core.recording.messages``, and filled into rclpy messages the same way).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from slim_core.recording.messages import Msg, header
from slim_core.recording.topics import WORLD_FRAME
from slim_core.runtime.validation import action_command

OK, WARN, ERROR = 0, 1, 2  # diagnostic_msgs/DiagnosticStatus levels


def joy_command(stamp_ns: int, action: np.ndarray, frame_id: str = WORLD_FRAME) -> Msg:
    """sensor_msgs/Joy arm command of a (7,) action: axes = arm delta (6), buttons = [gripper]."""
    arm, close = action_command(action)
    return {"header": header(stamp_ns, frame_id), "axes": arm.astype(np.float32), "buttons": [int(close)]}


def node_status(stamp_ns: int, node: str, level: int, message: str, values: Mapping[str, str] | None = None) -> Msg:
    """DiagnosticArray with one status named after the node (for /diagnostics)."""
    status = {
        "level": level,
        "name": node,
        "message": message,
        "hardware_id": "slim",
        "values": [{"key": k, "value": str(v)} for k, v in (values or {}).items()],
    }
    return {"header": header(stamp_ns, ""), "status": [status]}

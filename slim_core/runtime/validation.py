"""Checks every subscriber runs before a message may act on the robot.

A rejected message raises ``InvalidMessage`` (a ValueError) whose text is the one-line reason
the node logs and publishes on its diagnostics. Accepted values come back as float64 arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slim_core.layout import OBS_DIM
from slim_core.recording.messages import ARM_DIM, command_action
SKILL_DIM = 6
# Joy axes are float32: 1.0 survives exactly, but values computed in float64 and rounded
# may land a few ulps above 1.
_RANGE_TOLERANCE = 1e-6
# Below this norm a skill vector has no direction to normalize to.
_MIN_SKILL_NORM = 1e-6


class InvalidMessage(ValueError):
    """A message that must be dropped; str(error) is the reason, one line."""


@dataclass(frozen=True)
class StampPolicy:
    """How old (or how far in the future) a stamped message may be."""

    max_age_s: float = 0.25
    """older than this (by the receiver's clock) is stale: 5 control periods at 20 Hz."""
    max_future_s: float = 0.05
    """stamps ahead of the receiver's clock by more than this are rejected (clock skew)."""

    def __post_init__(self) -> None:
        if self.max_age_s <= 0 or self.max_future_s < 0:
            raise ValueError("max_age_s must be > 0 and max_future_s >= 0")


def finite_vector(values, size: int, what: str) -> np.ndarray:
    """values as a (size,) float64 array; wrong length or NaN/Inf raise InvalidMessage."""
    vector = np.asarray(values, dtype=np.float64).reshape(-1)
    if vector.size != size:
        raise InvalidMessage(f"{what} has {vector.size} values, expected {size}")
    bad = np.flatnonzero(~np.isfinite(vector))
    if bad.size:
        raise InvalidMessage(f"{what} contains NaN/Inf at index {bad[:5].tolist()}")
    return vector


def check_stamp(stamp_ns: int, now_ns: int, policy: StampPolicy, what: str) -> None:
    if stamp_ns <= 0:
        raise InvalidMessage(f"{what} has no stamp (header.stamp is zero)")
    age_s = (now_ns - stamp_ns) * 1e-9
    if age_s > policy.max_age_s:
        raise InvalidMessage(f"{what} is stale: stamped {age_s * 1e3:.0f} ms ago (max {policy.max_age_s * 1e3:.0f} ms)")
    if -age_s > policy.max_future_s:
        raise InvalidMessage(f"{what} is stamped {-age_s * 1e3:.0f} ms in the future (max {policy.max_future_s * 1e3:.0f} ms)")


def check_frame(frame_id: str, allowed: tuple[str, ...], what: str) -> None:
    if frame_id not in allowed:
        raise InvalidMessage(f"{what} has unknown frame_id {frame_id!r}; expected one of {list(allowed)}")


def validate_arm_command(
    axes,
    buttons,
    *,
    stamp_ns: int,
    now_ns: int,
    frame_id: str,
    frames: tuple[str, ...],
    stamp_policy: StampPolicy,
) -> np.ndarray:
    """A sensor_msgs/Joy arm command -> the (7,) action it stands for.

    axes: 6 normalized delta-pose values in [-1, 1] (``ACTION`` arm_pos, arm_rot);
    buttons: [gripper], 1 closes and 0 opens. The action's gripper entry is +1 or -1.
    """
    arm = finite_vector(axes, ARM_DIM, "arm command axes")
    outside = np.flatnonzero(np.abs(arm) > 1.0 + _RANGE_TOLERANCE)
    if outside.size:
        i = int(outside[0])
        raise InvalidMessage(f"arm command axis {i} = {arm[i]:.4g} is outside [-1, 1]")
    buttons = np.asarray(buttons).reshape(-1)
    if buttons.size != 1 or int(buttons[0]) not in (0, 1):
        raise InvalidMessage(f"arm command buttons must be [gripper] with gripper 0 (open) or 1 (close), got {buttons.tolist()}")
    check_frame(frame_id, frames, "arm command")
    check_stamp(stamp_ns, now_ns, stamp_policy, "arm command")
    return command_action(np.clip(arm, -1.0, 1.0), bool(buttons[0]))


def validate_skill(values) -> np.ndarray:
    """A skill vector z -> (6,) unit vector; zero or non-finite vectors are rejected."""
    z = finite_vector(values, SKILL_DIM, "skill vector z")
    norm = float(np.linalg.norm(z))
    if norm < _MIN_SKILL_NORM:
        raise InvalidMessage(f"skill vector z cannot be normalized (norm {norm:.3g})")
    return z / norm


def validate_observation(values) -> np.ndarray:
    """A 42-D observation -> (42,) float64."""
    return finite_vector(values, OBS_DIM, "observation")

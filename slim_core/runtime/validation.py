"""Checks every subscriber runs before a message may act on the robot.

A rejected message raises ``InvalidMessage`` (a ValueError) whose text is the one-line reason
the node logs and publishes on its diagnostics. Accepted values come back as float64 arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slim_core.layout import ARM_DIM, CUBE_STATE, GRIPPER_STATE, OBS, OBS_DIM, SKILL_DIM
from slim_core.recording.messages import command_to_action, cube_state_names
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


class StampOrder:
    """Each accepted stamp must be later than the last one: replays and reordering are refused.
    With ``repeats`` a stamp may come again (several messages about the same state), never an older one."""

    def __init__(self, what: str, repeats: bool = False) -> None:
        self.what = what
        self.repeats = repeats
        self.last_ns: int | None = None

    def check(self, stamp_ns: int) -> None:
        if self.last_ns is not None and (stamp_ns < self.last_ns or (stamp_ns == self.last_ns and not self.repeats)):
            raise InvalidMessage(f"{self.what} is out of order or replayed: stamped {(self.last_ns - stamp_ns) * 1e-6:.1f} ms "
                                 "before (or at) the last one accepted")
        self.last_ns = stamp_ns


@dataclass(frozen=True)
class Publisher:
    """One publisher on a topic, as the ROS graph lists it."""

    namespace: str
    node: str
    gid: bytes = b""

    @property
    def name(self) -> str:
        return f"{self.namespace.rstrip('/')}/{self.node}"


class TrustedSource:
    """Accepts a topic's messages only from one node, in order and fresh.

    rclpy does not say which publisher sent a message, so the topic as a whole is judged:
    every publisher the graph lists must be the trusted node, exactly one, and the DDS match
    count must agree (a publisher matched before the graph has named it counts as a stranger).
    Each message's header stamp must then be fresh and later than the last one accepted (with
    ``repeats``, not earlier): a replayed or reordered message is refused. Node names can be forged
    by anyone on the DDS domain: on a real network, SROS2 (DDS-Security) is what authenticates
    publishers.
    """

    def __init__(self, topic: str, trusted: Publisher, policy: StampPolicy, repeats: bool = False) -> None:
        self.topic = topic
        self.trusted = trusted
        self.policy = policy
        self._gid: bytes | None = None
        self._source = StampOrder(f"message on {topic}", repeats)

    def admit(self, publishers: list[Publisher], matched: int, stamp_ns: int, now_ns: int) -> None:
        """Raises InvalidMessage unless this message, given the topic's publishers, may be acted on."""
        strangers = sorted({p.name for p in publishers if (p.namespace, p.node) != (self.trusted.namespace, self.trusted.node)})
        if strangers:
            raise InvalidMessage(f"{self.topic} has publishers other than {self.trusted.name}: {', '.join(strangers)}; "
                                 "every message on it is refused until they leave")
        if len(publishers) != 1 or matched != 1:
            raise InvalidMessage(f"{self.topic} has {matched} matched publisher(s) and the graph names {len(publishers)}: "
                                 f"cannot tell that the message comes from {self.trusted.name}")
        if publishers[0].gid != self._gid:  # the trusted node restarted: its stamps start over
            self._gid = publishers[0].gid
            self._source.last_ns = None
        check_stamp(stamp_ns, now_ns, self.policy, f"message on {self.topic}")
        self._source.check(stamp_ns)


class RateLimit:
    """At most one event per ``min_interval_s``."""

    def __init__(self, min_interval_s: float, what: str) -> None:
        if min_interval_s < 0:
            raise ValueError(f"min_interval_s must be >= 0, got {min_interval_s}")
        self.min_interval_s = min_interval_s
        self.what = what
        self._last_ns: int | None = None

    def check(self, now_ns: int) -> None:
        if self._last_ns is not None and (now_ns - self._last_ns) * 1e-9 < self.min_interval_s:
            raise InvalidMessage(f"{self.what} too soon after the last one (at most one per {self.min_interval_s:g} s)")
        self._last_ns = now_ns


def validate_reset_seed(seed: int) -> int | None:
    """A /slim/reset seed: >= 0 reseeds the world, -1 draws its next reset from its own stream (None)."""
    if int(seed) < -1:
        raise InvalidMessage(f"reset seed must be >= 0 (or -1: the world's next seed), got {seed}")
    return None if int(seed) == -1 else int(seed)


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
    return command_to_action(arm, bool(buttons[0]))  # within float32 rounding of [-1, 1]: the world clips


def validate_skill(values) -> np.ndarray:
    """A skill vector z -> (6,) unit vector; zero or non-finite vectors are rejected."""
    z = finite_vector(values, SKILL_DIM, "skill vector z")
    with np.errstate(over="ignore"):
        norm = float(np.linalg.norm(z))
    if norm < _MIN_SKILL_NORM:
        raise InvalidMessage(f"skill vector z cannot be normalized (norm {norm:.3g})")
    if not np.isfinite(norm):  # |z| overflows (values near 1e200): scale down first, exactly by a power of 2
        z = np.ldexp(z, -int(np.frexp(np.abs(z).max())[1]))
        norm = float(np.linalg.norm(z))
    return z / norm


def validate_observation(values) -> np.ndarray:
    """A 42-D observation -> (42,) float64."""
    return finite_vector(values, OBS_DIM, "observation")


def observation_values(names, values) -> np.ndarray:
    """An observation message's ``name`` and ``position`` (``messages.observation``) -> (42,) float64
    (``observation_parts``' observation alone)."""
    return observation_parts(names, values)[0]


_WITH_GRIPPER = OBS.element_names + GRIPPER_STATE.element_names


def observation_parts(names, values) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """An observation message's ``name`` and ``position`` -> the (42,) observation, the (5,)
    gripper state (``slim_core.layout.GRIPPER_STATE``) that panda_sim sends after it, and the
    (C, 13) states of a world's C cubes (``CUBE_STATE``) that it sends after that in a world of
    several; None for what the message does not carry (a plain-Python recording, another robot).

    The names must be slim's layout, in order, optionally followed by the gripper state's and then
    the cubes': values under other names are not this observation."""
    names = tuple(names)
    extra = len(names) - len(_WITH_GRIPPER)
    n_cubes = extra // CUBE_STATE.dim if extra > 0 and extra % CUBE_STATE.dim == 0 else 0
    expected = _WITH_GRIPPER + cube_state_names(n_cubes) if n_cubes or extra == 0 else OBS.element_names
    if names != expected:
        if len(names) != len(expected):
            raise InvalidMessage(f"observation names {len(names)} values, expected the {OBS_DIM} of slim's layout "
                                 f"(or {len(_WITH_GRIPPER)} with the gripper state, and {CUBE_STATE.dim} more per cube)")
        i = next(i for i, (a, b) in enumerate(zip(names, expected)) if a != b)
        raise InvalidMessage(f"observation value {i} is named {names[i][:40]!r}, expected {expected[i]!r} (slim's layout)")
    vector = np.asarray(values, dtype=np.float64).reshape(-1)
    if vector.size != len(names):
        raise InvalidMessage(f"observation has {vector.size} values, expected {len(names)} (one per name)")
    gripper = finite_vector(vector[OBS_DIM:len(_WITH_GRIPPER)], GRIPPER_STATE.dim, "gripper state") if len(names) > OBS_DIM else None
    cubes = finite_vector(vector[len(_WITH_GRIPPER):], n_cubes * CUBE_STATE.dim, "cube states").reshape(n_cubes, -1) if n_cubes else None
    return validate_observation(vector[:OBS_DIM]), gripper, cubes

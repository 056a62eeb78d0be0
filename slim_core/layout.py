"""Named layouts of the observation and action vectors: the single source of truth.

Rewards, safety, metrics, recording and the ROS nodes read fields by name through
``OBS`` and ``ACTION`` instead of hard-coding offsets.

Observation s in R^42 (the paper's content, in this order):

=============  ====  ==========================================================
field          size  meaning
=============  ====  ==========================================================
joint_pos      8     7 arm joint angles (rad) + gripper opening (m, finger sum)
joint_vel      8     7 arm joint velocities (rad/s) + gripper opening rate (m/s)
object_pos     3     cube centre, world frame (m)
object_quat    4     cube orientation, unit quaternion (w, x, y, z)
ee_pos         3     tool centre point (between the fingertips), world frame (m)
ee_quat        4     tool frame orientation (w, x, y, z)
object_linvel  3     cube linear velocity, world frame (m/s)
object_angvel  3     cube angular velocity, world frame (rad/s)
ee_linvel      3     tool centre point linear velocity, world frame (m/s)
ee_angvel      3     tool frame angular velocity, world frame (rad/s)
=============  ====  ==========================================================

Action a in R^7: ``arm_pos`` (3) and ``arm_rot`` (3, axis-angle) in [-1, 1], scaled by
the controller's maximum deltas per control step, and ``gripper`` (1): > 0 closes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np


@dataclass(frozen=True)
class VectorLayout:
    """Consecutive named fields of a flat vector."""

    fields: tuple[tuple[str, int], ...]
    slices: dict[str, slice] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        slices, start = {}, 0
        for name, size in self.fields:
            if name in slices:
                raise ValueError(f"duplicate field {name!r}")
            slices[name] = slice(start, start + size)
            start += size
        object.__setattr__(self, "slices", slices)

    @property
    def dim(self) -> int:
        return sum(size for _, size in self.fields)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self.fields)

    @cached_property
    def element_names(self) -> tuple[str, ...]:
        """One name per element, in vector order: ``field[i]`` (``joint_pos[0]`` ... ``ee_angvel[2]``)."""
        return tuple(f"{name}[{i}]" for name, size in self.fields for i in range(size))

    def __getitem__(self, name: str) -> slice:
        try:
            return self.slices[name]
        except KeyError:
            raise KeyError(f"unknown field {name!r}; fields are {', '.join(self.names)}") from None

    def get(self, vector: np.ndarray, name: str) -> np.ndarray:
        """The field ``name`` of ``vector`` (..., dim), as a view (..., size)."""
        return vector[..., self[name]]

    def indices(self, names: tuple[str, ...] | list[str]) -> np.ndarray:
        """Flat indices of the given fields, in the order given."""
        return np.concatenate([np.arange(self.dim)[self[n]] for n in names])


OBS = VectorLayout(
    (
        ("joint_pos", 8),
        ("joint_vel", 8),
        ("object_pos", 3),
        ("object_quat", 4),
        ("ee_pos", 3),
        ("ee_quat", 4),
        ("object_linvel", 3),
        ("object_angvel", 3),
        ("ee_linvel", 3),
        ("ee_angvel", 3),
    )
)
OBS_DIM = OBS.dim  # 42

GRIPPER_STATE = VectorLayout((("finger_pos", 2), ("finger_vel", 2), ("finger_setpoint", 1)))
"""What the observation does not carry of the gripper and the safety monitor's twin needs: each
finger's position and velocity (left, right; m and m/s, summing to the observed opening and its
rate) and the finger servos' set point (m per finger)."""

CUBE_STATE = VectorLayout((("object_pos", 3), ("object_quat", 4), ("object_linvel", 3), ("object_angvel", 3)))
"""The observation's fields that describe its cube (same names and units), for one cube: what
panda_sim sends of every cube of a world with several, so that a node can observe the state with
any of them as the object (``showing_cube``)."""


def showing_cube(obs: np.ndarray, cube_state: np.ndarray) -> np.ndarray:
    """A copy of the observation (..., 42) with another cube's (..., 13) ``CUBE_STATE`` as its
    object: what the world observes once that cube is the active one (``set_active_object``)."""
    obs = np.array(obs, dtype=np.float64)
    for name in CUBE_STATE.names:
        OBS.get(obs, name)[:] = CUBE_STATE.get(cube_state, name)
    return obs


ACTION = VectorLayout((("arm_pos", 3), ("arm_rot", 3), ("gripper", 1)))
ACTION_DIM = ACTION.dim  # 7
ARM = slice(ACTION["arm_pos"].start, ACTION["arm_rot"].stop)
"""The arm part of an action: the normalized delta pose (the axes of an arm command)."""
ARM_DIM = ARM.stop - ARM.start  # 6
GRIPPER = ACTION["gripper"].start
"""Index of the gripper command in an action (> 0 closes)."""
SKILL_DIM = 6
"""Dimension of a skill vector z (the paper's 6-D skill space)."""

assert OBS_DIM == 42 and ACTION_DIM == 7 and ARM_DIM == 6 and GRIPPER == 6

"""Orientation matching: turn the cube to a goal orientation, up to its symmetry.

A plain cube looks the same under the 24 rotations of the octahedral group (the signed
permutation matrices with determinant +1), so the distance between the cube's orientation R
and a goal G is the angle of the smallest rotation taking R onto any equivalent of G:
min_S angle(G^T R S). Success: within 20 degrees. Goals are drawn uniformly on SO(3), the
distribution the cubes start from before they settle. Up to symmetry no two orientations are
more than 62.8 degrees apart.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import permutations, product

import numpy as np

from slim_core.world.rotations import mat_to_quat, quat_to_mat, random_rotations

SUCCESS_ANGLE = np.deg2rad(20.0)
"""rad: the cube within 20 degrees of the goal (up to symmetry) counts as reached."""


def _cube_symmetries() -> np.ndarray:
    matrices = []
    for perm in permutations(range(3)):
        for signs in product((1.0, -1.0), repeat=3):
            m = np.zeros((3, 3))
            m[np.arange(3), perm] = signs
            if np.linalg.det(m) > 0:
                matrices.append(m)
    return np.array(matrices)


CUBE_SYMMETRIES = _cube_symmetries()
"""(24, 3, 3): the rotations that map the cube onto itself."""
assert len(CUBE_SYMMETRIES) == 24


def validate_goal_quaternions(goals: np.ndarray) -> np.ndarray:
    """``goals`` (..., 4) (w, x, y, z) normalized, if finite and not zero; ValueError otherwise."""
    goals = np.asarray(goals, dtype=np.float64)
    if goals.ndim == 0 or goals.shape[-1] != 4:
        raise ValueError(f"goal orientations must be quaternions (..., 4) (w, x, y, z), got shape {goals.shape}")
    norm = np.linalg.norm(goals, axis=-1, keepdims=True)
    if not np.isfinite(goals).all() or np.any(norm < 1e-9):
        raise ValueError("goal orientations must be finite, non-zero quaternions")
    return goals / norm


def _symmetry_traces(object_mats: np.ndarray, goal_mats: np.ndarray) -> np.ndarray:
    """(..., 24) trace(G^T R S) for every symmetry S: 1 + 2 cos(angle from R to G S^T)."""
    relative = np.swapaxes(goal_mats, -1, -2) @ object_mats  # G^T R
    return np.einsum("...ij,sji->...s", relative, CUBE_SYMMETRIES)  # sum_ij (G^T R)_ij S_ji


def orientation_distance(object_quats: np.ndarray, goal_quats: np.ndarray) -> np.ndarray:
    """(...,) angle (rad) from cube orientations (..., 4) to the nearest symmetric equivalent of the goals (..., 4)."""
    traces = _symmetry_traces(quat_to_mat(object_quats), quat_to_mat(goal_quats))
    cos = np.clip((traces.max(axis=-1) - 1.0) / 2.0, -1.0, 1.0)
    return np.arccos(cos)


def nearest_equivalent_goal(object_quats: np.ndarray, goal_quats: np.ndarray) -> np.ndarray:
    """(..., 4) the goal's symmetric equivalent nearest each cube orientation, G S^T with the S that
    ``orientation_distance`` finds, as the quaternion on the cube's side (q . q_cube >= 0): the goal
    a controller that compares quaternions should head for (q and -q are one rotation)."""
    goal_mats = quat_to_mat(goal_quats)
    best = _symmetry_traces(quat_to_mat(object_quats), goal_mats).argmax(axis=-1)
    goal = goal_mats @ np.swapaxes(CUBE_SYMMETRIES[best], -1, -2)
    quats = mat_to_quat(goal)
    side = np.sign(np.sum(quats * np.asarray(object_quats, dtype=np.float64), axis=-1, keepdims=True))
    return quats * np.where(side < 0, -1.0, 1.0)


def orientation_reached(object_quats: np.ndarray, goal_quats: np.ndarray, threshold: float = SUCCESS_ANGLE) -> np.ndarray:
    """(...,) bool: the cube is within ``threshold`` rad of the goal, up to symmetry."""
    return orientation_distance(object_quats, goal_quats) < threshold


@dataclass(frozen=True)
class OrientationGoals:
    """The goal distribution of orientation matching: uniform on SO(3)."""

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """(n, 4) goal quaternions (w, x, y, z)."""
        return random_rotations(rng, n)

"""Rotations in MuJoCo's quaternion convention, (w, x, y, z), on top of ``scipy.spatial.transform``."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions -> (..., 3, 3) rotation matrices."""
    q = np.asarray(q, dtype=np.float64)
    return Rotation.from_quat(q.reshape(-1, 4), scalar_first=True).as_matrix().reshape(q.shape[:-1] + (3, 3))


def mat_to_quat(m: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions, w >= 0."""
    m = np.asarray(m, dtype=np.float64)
    quats = Rotation.from_matrix(m.reshape(-1, 3, 3)).as_quat(canonical=True, scalar_first=True)
    return quats.reshape(m.shape[:-2] + (4,))


def random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 4) quaternions uniform on SO(3) (Haar measure), w >= 0."""
    return Rotation.random(n, rng=rng).as_quat(canonical=True, scalar_first=True)

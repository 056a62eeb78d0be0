"""The paper's per-transition rewards that the world can compute (Eqs. 4 and 6).

The discovery reward (Eq. 5) needs the learned representation phi and lives with the
learner (``slim_core.learning``).
"""

from __future__ import annotations

import numpy as np


def reach_reward(ee_pos: np.ndarray, target_pos: np.ndarray, eps: float = 0.01) -> np.ndarray:
    """r_reach = 1 / (||ee_pos - target_pos||^2 + eps)  (Eq. 4); shapes (..., 3) -> (...)."""
    return 1.0 / (np.sum((ee_pos - target_pos) ** 2, axis=-1) + eps)


def safety_reward(unsafe: np.ndarray) -> np.ndarray:
    """r_safety = -I(s)  (Eq. 6)."""
    return -np.asarray(unsafe, dtype=np.float64)

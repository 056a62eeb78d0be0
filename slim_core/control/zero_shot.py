"""Zero-shot goal reaching with phi: no training at all.

LSD/METRA's phi is trained so that a skill z moves phi(s) along z, so the skill that heads
for a goal is the direction from phi(s) to phi(s_goal): z = normalize(phi(s_goal) - phi(s)).
slim's phi takes the full 42-D observation (whichever fields it reads, ``skill_input``), so the
goal is made a full state: s_goal is the current observation with the cube moved to the goal
position (or turned to the goal orientation: to its symmetric equivalent nearest the cube's, as the
quaternion on the cube's side, since phi reads quaternions and the task counts any equivalent).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from slim_core.layout import OBS, OBS_DIM
from slim_core.learning.skills import SKILL_DIM
from slim_core.tasks.orientation import nearest_equivalent_goal

if TYPE_CHECKING:
    from slim_core.learning.policy import SkillPolicy

Phi = Callable[[np.ndarray], np.ndarray]
"""phi(obs (N, 42)) -> (N, 6), numpy in and out."""

GOAL_FIELDS = {"position": "object_pos", "orientation": "object_quat"}


class ZeroShotSelector:
    """z = normalize(phi(s_goal) - phi(s)); stateless, so any call order works."""

    def __init__(self, phi: Phi, task: str = "position") -> None:
        if task not in GOAL_FIELDS:
            raise ValueError(f"unknown task {task!r}; known: {', '.join(GOAL_FIELDS)}")
        self.phi = phi
        self.goal_field = GOAL_FIELDS[task]

    def reset(self, n_envs: int) -> None:
        pass

    def goal_states(self, obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """(N, 42): the observations with the cube's position (or orientation, its nearest equivalent)
        replaced by the goal."""
        goal_obs = np.array(obs, dtype=np.float64, copy=True)
        if self.goal_field == "object_quat":
            goal = nearest_equivalent_goal(OBS.get(goal_obs, "object_quat"), np.broadcast_to(goal, (len(goal_obs), 4)))
        OBS.get(goal_obs, self.goal_field)[:] = goal
        return goal_obs

    def select(self, obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        if obs.ndim != 2 or obs.shape[1] != OBS_DIM:
            raise ValueError(f"observations must be (N, {OBS_DIM}), got {obs.shape}")
        phi_goal, phi_now = np.split(self.phi(np.concatenate([self.goal_states(obs, goal), obs])), 2)  # one batched call
        direction = phi_goal - phi_now
        norm = np.linalg.norm(direction, axis=1, keepdims=True)
        # phi(s_goal) == phi(s): already there as far as phi can tell; any skill is as good.
        fallback = np.eye(SKILL_DIM)[0]
        return np.where(norm > 1e-12, direction / np.maximum(norm, 1e-12), fallback)


def policy_phi(policy: "SkillPolicy") -> Phi:
    """The skill file's phi (``SkillPolicy.phi``, numpy in and out); ValueError if the file has none."""
    if getattr(policy, "phi", None) is None:
        raise ValueError(
            f"the skills file ({policy.description}) has no phi, which the zero-shot controller needs; "
            "export the policy again from a training checkpoint of a discovery configuration (slim, lsd, ...)"
        )
    return policy.phi


def make_selector(arg: str | None, policy: "SkillPolicy", task: str) -> ZeroShotSelector:
    """``--controller zero_shot``: the selector over ``policy.phi`` (takes no argument)."""
    if arg:
        raise ValueError(f"the zero_shot controller takes no argument, got zero_shot:{arg}")
    return ZeroShotSelector(policy_phi(policy), task)

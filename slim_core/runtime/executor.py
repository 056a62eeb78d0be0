"""The skill executor's logic: the current skill z and the policy's action for an observation."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from slim_core.runtime.validation import validate_observation, validate_skill


class Policy(Protocol):
    description: str

    def act(self, obs: np.ndarray, z: np.ndarray, deterministic: bool = True) -> np.ndarray: ...


class SkillExecutor:
    """Turns observations into actions of the skill currently selected."""

    def __init__(self, policy: Policy, deterministic: bool = True) -> None:
        self.policy = policy
        self.deterministic = deterministic
        self.skill: np.ndarray | None = None

    def set_skill(self, values) -> np.ndarray | None:
        """Validate and select a skill; returns the unit vector used. Raises InvalidMessage.

        An empty z stops: no skill, no commands (the simulator and the monitor hold the arm).
        """
        self.skill = None if len(values) == 0 else validate_skill(values)
        return self.skill

    def act(self, values) -> np.ndarray | None:
        """(42,) observation -> (7,) action (the policy's: in [-1, 1]), or None while no skill is selected."""
        obs = validate_observation(values)
        if self.skill is None:
            return None
        return self.policy.act(obs[None], self.skill[None], deterministic=self.deterministic)[0]  # the world clips

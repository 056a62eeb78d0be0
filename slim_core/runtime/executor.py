"""The skill executor's logic: the current skill z and the policy's action for an observation.

Acting ahead (``prepare``): once the safety monitor has sent the command for an observation, the
executor predicts the next observation (``slim_core.runtime.ahead``) and computes the policy's
command there while the robot steps. When that observation arrives as predicted, under the same
skill, the command is sent without running the policy on the observation's arrival.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from slim_core.runtime.ahead import OneStepAhead, Prediction
from slim_core.runtime.validation import validate_observation, validate_skill


class Policy(Protocol):
    description: str

    def act(self, obs: np.ndarray, z: np.ndarray, deterministic: bool = True) -> np.ndarray: ...


class SkillExecutor:
    """Turns observations into actions of the skill currently selected."""

    def __init__(self, policy: Policy, deterministic: bool = True, ahead: OneStepAhead | None = None) -> None:
        self.policy = policy
        self.deterministic = deterministic
        self.skill: np.ndarray | None = None
        self.ahead = ahead if deterministic else None  # a sampled command cannot be computed in advance
        self._prepared: tuple[Prediction, np.ndarray, np.ndarray] | None = None  # (state, skill, its action)
        self._sent: tuple[np.ndarray, np.ndarray | None, np.ndarray] | None = None  # prepare's arguments, for a new skill
        self.acted_ahead = 0
        """commands that were computed before their observation arrived"""

    def set_skill(self, values) -> np.ndarray | None:
        """Validate and select a skill; returns the unit vector used. Raises InvalidMessage.

        An empty z stops: no skill, no commands (the simulator and the monitor hold the arm). A new skill
        after a command was sent: the prepared action is computed again, for the new skill.
        """
        self.skill = None if len(values) == 0 else validate_skill(values)
        if self._sent is not None:
            self.prepare(*self._sent)
        return self.skill

    def act(self, values, gripper: np.ndarray | None = None) -> np.ndarray | None:
        """(42,) observation (and the robot's (5,) gripper state) -> (7,) action (the policy's: in [-1, 1]),
        or None while no skill is selected."""
        obs = validate_observation(values)
        if self.skill is None:
            return None
        prepared = self._prepared
        if prepared is not None and np.array_equal(prepared[1], self.skill) and prepared[0].matches(obs, gripper):
            self.acted_ahead += 1
            return prepared[2].copy()
        return self.policy.act(obs[None], self.skill[None], deterministic=self.deterministic)[0]  # the world clips

    def prepare(self, obs: np.ndarray, gripper: np.ndarray | None, sent: np.ndarray) -> bool:
        """Once ``sent`` (7,) has gone to the robot for the (42,) ``obs`` with its (5,) ``gripper`` state:
        compute the action for the state it leads to (``OneStepAhead``), for ``act`` to send when that
        state is observed. True when one is ready (acting ahead on, a skill, a state to predict from)."""
        self._prepared, self._sent = None, (obs, gripper, sent)
        if self.ahead is None or self.skill is None:
            return False
        state = self.ahead.predict(obs, gripper, sent)
        if state is None:
            return False
        action = self.policy.act(state.obs[None], self.skill[None], deterministic=True)[0]
        self._prepared = (state, self.skill.copy(), action)
        return True

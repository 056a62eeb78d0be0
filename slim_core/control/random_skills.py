"""The no-goal baseline: ``--controller random_skills[:SEED]`` draws z uniformly on the sphere at
every selection, ignoring the goal, so any controller's Table I can be read against chance."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from slim_core.learning.skills import sample_skills

if TYPE_CHECKING:
    from slim_core.learning.policy import SkillPolicy


class RandomSkillSelector:
    def __init__(self, seed: int = 0) -> None:
        self.seed = seed
        self.rng = np.random.default_rng(seed)

    def reset(self, n_envs: int) -> None:
        self.rng = np.random.default_rng(self.seed)

    def select(self, obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
        return sample_skills(len(obs), self.rng)


def make_selector(arg: str | None, policy: "SkillPolicy", task: str) -> RandomSkillSelector:
    """``random_skills`` or ``random_skills:SEED``."""
    try:
        return RandomSkillSelector(int(arg) if arg else 0)
    except ValueError:
        raise ValueError(f"random_skills takes an integer seed, got random_skills:{arg}") from None

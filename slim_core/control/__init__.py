"""What picks the skill z: controllers over a frozen skill policy, and the waypoint planner.

Every controller is a ``SkillSelector``: the goal-conditioned rollout
(``slim_core.control.rollout``) calls ``select`` every K low-level steps (K = 25 by default,
as in the METRA/LSD downstream setups) and whenever the planner hands out a new goal.
``make_selector("NAME[:ARG]", policy, task)`` builds one from a command-line spec by calling
``make_selector(arg, policy, task)`` of the module ``slim_core.control.NAME``: ``zero_shot``
and the goal-blind baseline ``random_skills`` ship here; a module that defines the same function (e.g. ``hrl`` with ``hrl:PATH``) plugs
in without changes to the planner, the rollout or ``slim eval trajectories``.
"""

from __future__ import annotations

import importlib
import importlib.util
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from slim_core.learning.policy import SkillPolicy

DEFAULT_STEPS_PER_SELECTION = 25
TASKS = ("position", "orientation")


class SkillSelector(Protocol):
    """Chooses skills for N worlds from their observations and goals."""

    def reset(self, n_envs: int) -> None:
        """Start N new episodes (forget any per-episode state)."""

    def select(self, obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Unit skills z (N, 6) for observations (N, 42) and goals (N, 3) (position) or (N, 4) (orientation)."""


def make_selector(spec: str, policy: "SkillPolicy", task: str = "position") -> SkillSelector:
    """The controller named by ``spec`` (``NAME`` or ``NAME:ARG``) over ``policy``'s skills.

    ValueError with one line for an unknown name or a controller that cannot work with
    this policy (e.g. zero-shot over a skills file without phi).
    """
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; known: {', '.join(TASKS)}")
    name, _, arg = spec.partition(":")
    module_name = f"slim_core.control.{name}"
    if not name.isidentifier() or name in ("rollout", "planner") or importlib.util.find_spec(module_name) is None:
        raise ValueError(f"unknown controller {spec!r}; known: zero_shot, random_skills[:SEED] (and hrl:PATH where slim_core.control.hrl exists)")
    module = importlib.import_module(module_name)
    if not hasattr(module, "make_selector"):
        raise ValueError(f"unknown controller {spec!r}: {module_name} defines no make_selector")
    return module.make_selector(arg or None, policy, task)

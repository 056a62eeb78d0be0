"""The hrl_controller node's logic: a goal in, a skill z every K control steps out.

The selector is any ``slim_core.control.SkillSelector`` (the zero-shot one, or the trained
HRL policy), called as the goal-conditioned rollout calls it: every ``steps_per_selection``
observations and at once when the goal changes (on the latest observation: a goal handed over
after a step is answered without waiting for the next one). States:

  idle     no goal (at start, after a cancel): no skill, the arm holds
  active   pursuing the goal
  reached  the cube is at the goal (5 cm; 20 degrees up to symmetry for ``task`` orientation):
           no skill, the arm holds
  failed   the goal was not reached within ``goal_timeout_steps`` (0 = never times out)

In lockstep (``slim_core.runtime.lockstep``) the controller is the rollout's: ``turn`` answers
observation t with the goals the planner set after judging it, and ``stop_at_goal`` is off, as
the planner alone judges points (a stop at a goal the planner has not yet counted would leave
the world waiting for a command).
"""

from __future__ import annotations

import numpy as np

from slim_core.control import SkillSelector
from slim_core.layout import OBS
from slim_core.runtime.goals import Goal
from slim_core.runtime.planner_loop import ACTIVE, FAILED, IDLE, REACHED
from slim_core.runtime.validation import validate_observation
from slim_core.tasks.orientation import orientation_distance, orientation_reached
from slim_core.tasks.position import position_distance, position_reached

STOP = np.zeros(0)
"""The skill message that stops the executor (an empty z): the arm holds."""


class ControllerLoop:
    def __init__(self, selector: SkillSelector, steps_per_selection: int, goal_timeout_steps: int = 0,
                 task: str = "position", stop_at_goal: bool = True) -> None:
        if steps_per_selection < 1 or goal_timeout_steps < 0:
            raise ValueError("steps_per_selection must be >= 1 and goal_timeout_steps >= 0")
        if task not in ("position", "orientation"):
            raise ValueError(f"unknown task {task!r}; known: position, orientation")
        self.selector = selector
        self.selector.reset(1)
        self.steps_per_selection = steps_per_selection
        self.goal_timeout_steps = goal_timeout_steps
        self.task = task
        self.stop_at_goal = stop_at_goal
        self.goal: Goal | None = None
        self.state = IDLE
        self.distance: float | None = None
        self.skill: np.ndarray | None = None
        self.obs: np.ndarray | None = None
        """the latest observation (42,)."""
        self._steps_on_goal = 0
        self._since_selection = 0

    def set_goal(self, goal: Goal) -> np.ndarray | None:
        """Pursue ``goal``: with an observation at hand, choose at once (returns z, or STOP if it is
        already reached); otherwise at the next observation."""
        self.goal, self.state = goal, ACTIVE
        self._steps_on_goal, self._since_selection = 0, self.steps_per_selection
        if self.obs is None:
            return None
        if self._reached(self.obs) and self.stop_at_goal:
            self.state = REACHED
            return self._stop()
        return self._select(self.obs)

    def cancel(self) -> np.ndarray | None:
        """Drop the goal; returns STOP if a skill was running."""
        self.goal, self.state, self.distance = None, IDLE, None
        return self._stop()

    def observe(self, values) -> None:
        """Look at the current state again, without a step or a choice: a handover's state with the
        next cube as the object (real time: the planner names the cube just before its goal)."""
        self.obs = validate_observation(values)

    def step(self, values) -> np.ndarray | None:
        """One observation (42,) -> the skill message to publish now (z (6,) or STOP), or None."""
        obs = self.obs = validate_observation(values)
        if self.state != ACTIVE:
            return None
        if self._reached(obs) and self.stop_at_goal:
            self.state = REACHED
            return self._stop()
        if self.goal_timeout_steps and self._steps_on_goal >= self.goal_timeout_steps:
            self.state = FAILED
            return self._stop()
        self._steps_on_goal += 1
        if self._since_selection < self.steps_per_selection:
            self._since_selection += 1
            return None
        return self._select(obs)

    def turn(self, values, first: bool, goals: list[Goal]) -> list[np.ndarray]:
        """Lockstep: observation t (``first``: not answered before) and the goals the planner set
        after judging t -> the skill messages to publish now, in order. As in the rollout, a new goal
        is chosen for on observation t itself, with no step for the goal it replaces."""
        if goals:
            self.obs = validate_observation(values)
            skills = [self.set_goal(goal) for goal in goals]
        else:
            skills = [self.step(values)] if first else []
        return [skill for skill in skills if skill is not None]

    def _target(self) -> np.ndarray:
        return self.goal.orientation if self.task == "orientation" else self.goal.position

    def _reached(self, obs: np.ndarray) -> bool:
        """Whether the cube is at the goal; keeps the distance for the status."""
        if self.task == "orientation":
            cube = OBS.get(obs, "object_quat")
            self.distance = float(orientation_distance(cube, self.goal.orientation))
            return bool(orientation_reached(cube, self.goal.orientation))
        cube = OBS.get(obs, "object_pos")
        self.distance = float(position_distance(cube, self.goal.position))
        return bool(position_reached(cube, self.goal.position))

    def _select(self, obs: np.ndarray) -> np.ndarray:
        self._since_selection = 1
        self.skill = np.asarray(self.selector.select(obs[None], self._target()[None])[0], dtype=np.float64)
        return self.skill

    def _stop(self) -> np.ndarray | None:
        if self.skill is None:
            return None
        self.skill = None
        return STOP

    def status(self) -> dict[str, object]:
        status: dict[str, object] = {"state": self.state, "task": self.task, "distance": self.distance}
        if self.goal is not None:
            status["goal"] = self.goal.position.tolist()
        if self.skill is not None:
            status["skill"] = self.skill.tolist()
        return status

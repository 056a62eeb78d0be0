"""The goal-conditioned rollout: a frozen skill policy driven by a skill selector towards goals.

One function serves Table I (``slim eval trajectories``) and HRL evaluation: N worlds step
together; every ``steps_per_selection`` low-level steps, and whenever a world's goal changes,
the selector picks new skills z; the frozen policy acts on (s, z) in between. Goals come
from a ``GoalSource``: ``WaypointPlanner`` (a sequence of points, possibly for several cubes)
or ``FixedGoals`` (one goal per world, e.g. position or orientation matching). The world
must not reset during the rollout (``episode_steps`` >= ``max_steps``); a world whose episode
terminates anyway (a cube off the table with ``terminate_on_object_off_table``) stops being
recorded at that step. With ``safety_monitor`` every action passes through the ROS graph's
safety monitor (``slim_core.runtime.monitor``, one per world: forwarded, clamped or replaced
by a hold) before the world steps, as it does on its way to ``panda_sim``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from slim_core.control import DEFAULT_STEPS_PER_SELECTION, SkillSelector
from slim_core.layout import OBS

if TYPE_CHECKING:
    from slim_core.learning.policy import SkillPolicy
    from slim_core.world import PandaWorld


class GoalSource(Protocol):
    """What hands goals to the controller (``WaypointPlanner`` is one)."""

    @property
    def goals(self) -> np.ndarray:
        """(N, d) the current goal of every world."""

    @property
    def goal_index(self) -> np.ndarray:
        """(N,) int, which goal that is."""

    @property
    def active_object(self) -> np.ndarray:
        """(N,) int, the cube the goal is for."""

    @property
    def finished(self) -> np.ndarray:
        """(N,) bool, nothing left to pursue."""

    def update(self, object_positions: np.ndarray) -> np.ndarray:
        """Judge a step from every cube's position after it (N, C, 3); -> the next goals."""


class FixedGoals:
    """One goal per world for the whole rollout (position (N, 3) or orientation (N, 4))."""

    def __init__(self, goals: np.ndarray, active_object: int = 0) -> None:
        self._goals = np.asarray(goals, dtype=np.float64)
        n = len(self._goals)
        self.goal_index = np.zeros(n, dtype=np.int64)
        self.active_object = np.full(n, active_object, dtype=np.int64)
        self.finished = np.zeros(n, dtype=bool)

    @property
    def goals(self) -> np.ndarray:
        return self._goals

    def update(self, object_positions: np.ndarray) -> np.ndarray:
        return self._goals


@dataclass
class GoalRollout:
    """Per-step records of N worlds over T steps (the state each step led to)."""

    object_positions: np.ndarray
    """(N, T, C, 3) every cube's centre after each step."""
    object_quats: np.ndarray
    """(N, T, C, 4) every cube's orientation after each step."""
    start_positions: np.ndarray
    """(N, C, 3) every cube before the first step."""
    unsafe: np.ndarray
    """(N, T) bool, I(s') after each step."""
    goal_index: np.ndarray
    """(N, T) int, the goal pursued during each step."""
    active_object: np.ndarray
    """(N, T) int, the cube the policy saw during each step."""
    alive: np.ndarray
    """(N, T) bool, the step belongs to the run (its goals were not finished and the episode had not ended)."""
    skills: np.ndarray
    """(N, T, 6) the z the policy ran during each step."""
    monitor_decisions: np.ndarray
    """(N, T) str, the safety monitor's decision on each step's action (FORWARD, CLAMP, REPLACE;
    "" without a monitor)."""

    @property
    def active_positions(self) -> np.ndarray:
        """(N, T, 3) the pursued cube's centre after each step."""
        n, t = self.active_object.shape
        return self.object_positions[np.arange(n)[:, None], np.arange(t)[None, :], self.active_object]

    def steps(self, world: int) -> np.ndarray:
        """The recorded step indices of one world."""
        return np.flatnonzero(self.alive[world])

    def final_positions(self) -> np.ndarray:
        """(N, C, 3) every cube after the last recorded step of each world (the start if none)."""
        last = np.where(self.alive.any(axis=1), self.alive.shape[1] - 1 - np.argmax(self.alive[:, ::-1], axis=1), -1)
        rows = np.arange(len(last))
        return np.where((last >= 0)[:, None, None], self.object_positions[rows, np.maximum(last, 0)], self.start_positions)


def goal_conditioned_rollout(
    world: "PandaWorld",
    policy: "SkillPolicy",
    selector: SkillSelector,
    source: GoalSource,
    max_steps: int,
    steps_per_selection: int = DEFAULT_STEPS_PER_SELECTION,
    deterministic: bool = True,
    progress: bool = False,
    description: str = "goal rollout",
    safety_monitor: bool = False,
) -> GoalRollout:
    """Run ``world`` from its current state until every goal source is finished or ``max_steps``;
    ``safety_monitor``: each action goes through the graph's safety monitor first."""
    if max_steps < 1 or steps_per_selection < 1:
        raise ValueError("max_steps and steps_per_selection must be >= 1")
    if world.config.episode_steps < max_steps:
        raise ValueError(f"the world's episodes ({world.config.episode_steps} steps) must last the rollout ({max_steps} steps): no reset mid-run")
    from slim_core.learning.policy import one_torch_thread

    # Acting on one torch thread: a second one competing with MuJoCo's pool made each forward
    # pass ~20 ms instead of ~1 ms here (as in training, see slim_core.learning.runner).
    with one_torch_thread():
        return _rollout(world, policy, selector, source, max_steps, steps_per_selection, deterministic, progress, description, safety_monitor)


def _rollout(world, policy, selector, source, max_steps, steps_per_selection, deterministic, progress, description, safety_monitor) -> GoalRollout:
    from tqdm import tqdm

    from slim_core.runtime.monitor import SafetyMonitor

    n, n_cubes = world.n_envs, world.config.n_cubes
    world_start = world.object_poses()
    record = GoalRollout(
        object_positions=np.zeros((n, max_steps, n_cubes, 3)),
        object_quats=np.zeros((n, max_steps, n_cubes, 4)),
        start_positions=world_start[..., :3].copy(),
        unsafe=np.zeros((n, max_steps), dtype=bool),
        goal_index=np.zeros((n, max_steps), dtype=np.int64),
        active_object=np.zeros((n, max_steps), dtype=np.int64),
        alive=np.zeros((n, max_steps), dtype=bool),
        skills=np.zeros((n, max_steps, 6)),
        monitor_decisions=np.full((n, max_steps), "", dtype=object),
    )
    monitors = [SafetyMonitor.for_world(world.config) for _ in range(n)] if safety_monitor else []
    active = source.active_object.copy()
    world.set_active_object(active)
    obs = world.observe()
    observed = obs  # what the monitor judges: the state as the world reported it (see the handover below)
    selector.reset(n)
    z = np.zeros((n, 6))
    since_selection = np.full(n, steps_per_selection)  # choose for every world before the first step
    previous_goal = source.goal_index.copy()
    alive = ~source.finished
    last_step = -1
    for t in tqdm(range(max_steps), desc=description, disable=not progress, leave=False):
        if not alive.any():
            break
        last_step = t
        choose = (since_selection >= steps_per_selection) | (source.goal_index != previous_goal)
        if choose.any():
            z = np.where(choose[:, None], selector.select(obs, source.goals), z)
            since_selection[choose] = 0
        previous_goal = source.goal_index.copy()
        record.goal_index[:, t], record.active_object[:, t], record.alive[:, t] = source.goal_index, active, alive
        record.skills[:, t] = z
        actions = policy.act(obs, z, deterministic=deterministic)
        gripper = world.gripper_state() if monitors else None
        for i, monitor in enumerate(monitors):
            monitor.observe(observed[i], gripper[i])
            decision = monitor.decide(actions[i])
            # As the graph sends it: sensor_msgs/Joy axes are float32 (the policy's actions already are).
            actions[i], record.monitor_decisions[i, t] = decision.action.astype(np.float32), decision.kind
        result = world.step(actions)
        ended = result.terminated | result.truncated
        poses = world.object_poses()
        if ended.any():  # those worlds were reset: keep what the step led to, not the new episode
            previous = np.concatenate([record.object_positions[:, t - 1], record.object_quats[:, t - 1]], axis=-1) if t else world_start
            poses[ended] = previous[ended]
            poses[ended, active[ended]] = result.final_obs[ended][:, OBS["object_pos"].start : OBS["object_quat"].stop]
        record.object_positions[:, t], record.object_quats[:, t] = poses[..., :3], poses[..., 3:]
        record.unsafe[:, t] = result.unsafe
        source.update(poses[..., :3])
        obs = observed = result.obs
        if np.any(source.active_object != active):
            # A handover: the skill is chosen and acted on with the new cube as the observation's object;
            # the monitor judges the state as reported, the previous cube (just placed, at the gripper) in its twin.
            # So does the ROS graph: its simulator published state t before the planner switched cube on it.
            active = source.active_object.copy()
            world.set_active_object(active)
            obs = world.observe()
        since_selection += 1
        alive &= ~source.finished & ~ended
    keep = last_step + 1
    for name in ("object_positions", "object_quats", "unsafe", "goal_index", "active_object", "alive", "skills", "monitor_decisions"):
        setattr(record, name, getattr(record, name)[:, :keep])
    return record

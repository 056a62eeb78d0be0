"""Downstream tasks with the project's PPO learner: HRL over a frozen skill policy, and PPO from scratch.

HRL (the paper's): a high-level policy sees the state and the goal and picks a skill every K
low-level steps. Its action is a 6-D Gaussian sample normalized onto the unit sphere (z); the
frozen skill policy then acts for K steps with that z. PPO from scratch is the same task and
the same learner with the low-level 7-D action, one decision per control step.

Both are a ``TrainConfig`` with ``task`` set ('position' or 'orientation'), one critic on the
``task`` reward (``slim_core.rewards.task_reward``: progress toward the goal in units of the
success threshold per decision, plus ``success_bonus`` when reached, which ends the episode)
and ``GoalCollector`` as the trainer's collection. The goal the policies are conditioned on:

* position: the goal minus the cube's centre (3), so the policy sees where to move the cube;
* orientation: the goal quaternion (4), beside the cube's own quaternion in the state.

Episodes last ``episode_steps`` low-level steps (200: 8 decisions of K = 25), end early when the
goal is reached or a cube leaves the table. The safety indicator of the paper runs on every
low-level step; a decision counts as unsafe when any of its K steps was.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from slim_core.layout import OBS, SKILL_DIM
from slim_core.learning.algorithm import ActingPolicy
from slim_core.learning.checkpoint import load_checkpoint
from slim_core.learning.config import CriticSpec, TrainConfig
from slim_core.learning.networks import Actor, RunningNorm
from slim_core.learning.policy import SkillPolicy
from slim_core.learning.storage import Rollout
from slim_core.rewards import task_reward
from slim_core.tasks.orientation import SUCCESS_ANGLE, OrientationGoals, orientation_distance
from slim_core.tasks.position import SUCCESS_DISTANCE, PositionGoals, position_distance
from slim_core.world import PandaWorld, WorldConfig

GOAL_DIMS = {"position": 3, "orientation": 4}
THRESHOLDS = {"position": SUCCESS_DISTANCE, "orientation": SUCCESS_ANGLE}


def downstream_config(task: str, skills_path: str | Path | None, **overrides) -> TrainConfig:
    """The HRL configuration over ``skills_path`` (or PPO from scratch when None) for ``task``."""
    if task not in GOAL_DIMS:
        raise ValueError(f"unknown task {task!r}; choose position or orientation")
    hrl = skills_path is not None
    base = TrainConfig(
        name=f"{'hrl' if hrl else 'ppo'}_{task}",
        critics=(CriticSpec("task", ("task",)),),
        task=task,
        skills_path=str(skills_path) if hrl else "",
        condition_dim=GOAL_DIMS[task],
        gripper_action=not hrl,
        # HRL: 16 envs x 16 decisions (= 6,400 low-level steps) per iteration; from scratch: 64 x 64.
        n_envs=16 if hrl else 64,
        rollout_steps=16 if hrl else 64,
        init_log_std=0.0 if hrl else -0.5,
    )
    return dataclasses.replace(base, **overrides)


def goal_condition(task: str, obs: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """What the policies are conditioned on (see the module docstring), (N, 3) or (N, 4)."""
    return goals - OBS.get(obs, "object_pos") if task == "position" else goals


def goal_distance(task: str, obs: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """(N,) metres (position) or radians up to the cube's symmetry (orientation)."""
    if task == "position":
        return position_distance(OBS.get(obs, "object_pos"), goals)
    return orientation_distance(OBS.get(obs, "object_quat"), goals)


@dataclass
class TaskStep:
    """One decision of N worlds. ``obs``: after any reset; ``final_obs``: the state it led to."""

    obs: np.ndarray
    final_obs: np.ndarray
    final_condition: np.ndarray
    reward: np.ndarray
    reached: np.ndarray
    distance: np.ndarray
    unsafe_states: np.ndarray
    """(N,) int: how many of its low-level states broke one of the paper's five constraints (the safety rate counts states)"""
    states: np.ndarray
    """(N,) int: low-level states that belong to this decision's episode"""
    object_off_table: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray

    @property
    def unsafe(self) -> np.ndarray:
        """(N,) bool: some low-level state of this decision broke one of the paper's five constraints."""
        return self.unsafe_states > 0


class GoalTask:
    """N worlds, one goal each, stepped one decision at a time (K skill steps or one action)."""

    def __init__(self, config: TrainConfig, seed: int, threads: int, world_config: WorldConfig | None = None) -> None:
        if not config.task:
            raise ValueError("GoalTask needs a configuration with a task")
        self.config = config
        self.task = config.task
        self.skills = SkillPolicy.load(config.skills_path) if config.skills_path else None
        self.steps_per_decision = config.steps_per_selection if self.skills is not None else 1
        if config.episode_steps % self.steps_per_decision:
            raise ValueError(f"episode_steps {config.episode_steps} must be a multiple of steps_per_selection {self.steps_per_decision}")
        world_config = dataclasses.replace(world_config or WorldConfig(), episode_steps=config.episode_steps)
        self.world = PandaWorld(world_config, n_envs=config.n_envs, seed=seed, n_threads=threads)
        self.sampler = PositionGoals() if self.task == "position" else OrientationGoals()
        self.threshold = THRESHOLDS[self.task]
        self.rng = np.random.default_rng([seed, 7])
        self.obs = self.world.reset(seed)
        self.goals = self.sampler.sample(self.rng, config.n_envs)

    def condition(self) -> np.ndarray:
        return goal_condition(self.task, self.obs, self.goals)

    def restart(self, seed: int) -> None:
        self.rng = np.random.default_rng([seed, 7])
        self.obs = self.world.reset(seed)
        self.goals = self.sampler.sample(self.rng, self.config.n_envs)

    def step(self, action: np.ndarray) -> TaskStep:
        """``action``: (N, 6) raw high-level sample (HRL; normalized into z here) or (N, 7) low-level."""
        before = goal_distance(self.task, self.obs, self.goals)
        n = self.config.n_envs
        unsafe_states = np.zeros(n, dtype=np.int64)
        states = np.zeros(n, dtype=np.int64)
        off_table = np.zeros(n, dtype=bool)
        ended = np.zeros(n, dtype=bool)
        final_obs = self.obs.copy()
        obs = self.obs
        if self.skills is not None:
            z = action / np.maximum(np.linalg.norm(action, axis=1, keepdims=True), 1e-8)
        for _ in range(self.steps_per_decision):
            ended_before = ended.copy()  # ended at an earlier step: this one runs in the next episode
            low_level = self.skills.act(obs, z) if self.skills is not None else action
            result = self.world.step(low_level)
            live = ~ended  # steps after an early end belong to a new episode, not to this decision
            unsafe_states += result.unsafe & live
            states += live
            off_table |= result.object_off_table & live
            final_obs[live] = result.final_obs[live]
            ended |= result.terminated | result.truncated
            obs = result.obs
        after = goal_distance(self.task, final_obs, self.goals)
        reached = (after < self.threshold) & ~off_table
        terminated = reached | off_table
        truncated = ended & ~terminated
        reward = task_reward(before, after, reached, self.threshold, self.config.success_bonus)
        final_condition = goal_condition(self.task, final_obs, self.goals)
        # A reached goal ends the episode here (the world does not know goals): reset those worlds. So
        # are worlds whose episode ended before the decision's last step (a cube off the table): the
        # skill ran on into the next episode, which must start at rest, in step with the decisions.
        restart = np.flatnonzero((reached & ~ended) | ended_before)
        if restart.size:
            self.world.reset_envs(restart)
            obs = obs.copy()
            obs[restart] = self.world.observe()[restart]
        new_goal = terminated | ended
        if new_goal.any():
            self.goals = self.goals.copy()
            self.goals[new_goal] = self.sampler.sample(self.rng, int(new_goal.sum()))
        self.obs = obs
        return TaskStep(obs, final_obs, final_condition, reward, reached, after, unsafe_states, states, off_table, terminated, truncated)


class GoalCollector:
    """The trainer's collection for downstream tasks (``slim_core.learning.runner.Trainer(collector=...)``)."""

    def __init__(self, config: TrainConfig, seed: int, threads: int, world_config: WorldConfig | None, rng: np.random.Generator) -> None:
        self.task = GoalTask(config, seed, threads, world_config)
        self.world = self.task.world

    def collect(self, policy: ActingPolicy, rollout: Rollout) -> dict[str, float]:
        reached, finished, unsafe_states, states, final_distance = 0, 0, 0, 0, []
        for t in range(rollout.steps):
            obs = torch.from_numpy(self.task.obs).float()
            condition = torch.from_numpy(self.task.condition()).float()
            action, arm, close, log_prob = policy.act(obs, condition)
            step = self.task.step(action.double().numpy())
            rollout.insert(
                t,
                obs=obs,
                skills=condition,
                next_obs=torch.from_numpy(step.final_obs).float(),
                next_skills=torch.from_numpy(step.final_condition).float(),
                arm_actions=arm,
                gripper_actions=close,
                log_probs=log_prob,
                unsafe=torch.from_numpy(step.unsafe).float(),
                object_off_table=torch.from_numpy(step.object_off_table).float(),
                task_reward=torch.from_numpy(step.reward).float(),
                terminated=torch.from_numpy(step.terminated).float(),
                truncated=torch.from_numpy(step.truncated).float(),
            )
            done = step.terminated | step.truncated
            reached += int(step.reached.sum())
            finished += int(done.sum())
            unsafe_states += int(step.unsafe_states.sum())
            states += int(step.states.sum())
            final_distance += step.distance[done].tolist()
        stats = {
            "charts/episodes": float(finished),
            "charts/safety_rate": 1.0 - unsafe_states / max(1, states),
            "charts/low_level_steps_per_decision": float(self.task.steps_per_decision),
        }
        if finished:
            stats["charts/success_rate"] = reached / finished
            stats["charts/final_distance"] = float(np.mean(final_distance))
        return stats

    def env_steps(self, rollout: Rollout) -> int:
        """World control steps one rollout took: K per decision for HRL."""
        return rollout.steps * rollout.n_envs * self.task.steps_per_decision

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: dict, restart_seed: int) -> None:
        self.task.restart(restart_seed)


class HighLevelPolicy:
    """A trained HRL policy as a ``SkillSelector``: z = normalize(mean of pi(. | s, goal))."""

    def __init__(self, actor: Actor, obs_norm: RunningNorm, config: TrainConfig) -> None:
        self.actor, self.obs_norm, self.config = actor, obs_norm, config

    @classmethod
    def load(cls, path: str | Path) -> "HighLevelPolicy":
        state = load_checkpoint(path)
        state = state.get("policy", state)
        config = TrainConfig.from_json(state["config"])
        if not config.task or config.gripper_action:
            raise ValueError(f"{path} is not an HRL policy (train one with slim train-hrl)")
        actor = Actor(config.actor_hidden, config.init_log_std, config.condition_dim, gripper=False)
        actor.load_state_dict(state["actor"])
        obs_norm = RunningNorm(OBS.dim)
        obs_norm.load_state_dict(state["obs_norm"])
        return cls(actor, obs_norm, config)

    def reset(self, n_envs: int) -> None:
        """Stateless between decisions."""

    @torch.no_grad()
    def select(self, obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
        condition = goal_condition(self.config.task, np.asarray(obs), np.asarray(goal))
        arm, _ = self.actor.distribution(self.obs_norm(torch.as_tensor(obs, dtype=torch.float32)), torch.as_tensor(condition, dtype=torch.float32))
        z = arm.mean.double().numpy()
        return z / np.maximum(np.linalg.norm(z, axis=1, keepdims=True), 1e-8)


def make_selector(arg: str | None, policy: SkillPolicy, task: str) -> HighLevelPolicy:
    """``--controller hrl:PATH``: the HRL policy in PATH (it must be trained for ``task``)."""
    if not arg:
        raise ValueError("the hrl controller needs a policy: hrl:PATH")
    selector = HighLevelPolicy.load(arg)
    if selector.config.task != task:
        raise ValueError(f"{arg} was trained for {selector.config.task} matching, not {task}")
    return selector


def evaluate_downstream(
    path: str | Path, n_goals: int = 100, seeds: tuple[int, ...] = (0, 1), threads: int = 1, world_config: WorldConfig | None = None
) -> dict:
    """Success rate, final distance and safety rate of a trained downstream policy (HRL or PPO
    from scratch) over ``n_goals`` goals per seed: one episode per goal, deterministic actions."""
    state = load_checkpoint(path)
    config = TrainConfig.from_json(state.get("policy", state)["config"])
    if not config.task:
        raise ValueError(f"{path} is a skill policy, not a downstream one")
    if config.gripper_action:  # PPO from scratch: the low-level policy conditioned on the goal
        policy = SkillPolicy.load(path)
        decide = lambda task: policy.act(task.obs, task.condition())  # noqa: E731
    else:
        selector = HighLevelPolicy.load(path)
        decide = lambda task: selector.select(task.obs, task.goals)  # noqa: E731
    summary = evaluate_decisions(decide, config, n_goals, seeds, threads, world_config)
    return {"policy": str(path), "env_steps": int(state.get("env_steps", 0)), **summary}


def evaluate_decisions(decide, config: TrainConfig, n_goals: int, seeds: tuple[int, ...], threads: int = 1, world_config: WorldConfig | None = None) -> dict:
    """One episode per goal for ``n_goals`` goals per seed (evaluation seeds 10000 + s, never a
    training seed), ``decide(task) -> action`` at every decision. Per seed and mean/std:
    success rate, final distance (m or rad) and the safety rate of the low-level states."""
    per_seed = []
    for seed in seeds:
        task = GoalTask(dataclasses.replace(config, n_envs=n_goals), seed=10_000 + seed, threads=threads, world_config=world_config)
        done = np.zeros(n_goals, dtype=bool)
        reached = np.zeros(n_goals, dtype=bool)
        distance = np.zeros(n_goals)
        unsafe_states = states = 0
        for _ in range(config.episode_steps // task.steps_per_decision):
            step = task.step(decide(task))
            live = ~done
            unsafe_states += int(step.unsafe_states[live].sum())
            states += int(step.states[live].sum())
            reached |= step.reached & live
            distance = np.where(live, step.distance, distance)
            done |= step.terminated | step.truncated
        per_seed.append({"success_rate": float(reached.mean()), "final_distance": float(distance.mean()), "safety_rate": 1.0 - unsafe_states / max(1, states)})
    summary = {"task": config.task, "n_goals": n_goals, "seeds": list(seeds)}
    for key in per_seed[0]:
        values = [s[key] for s in per_seed]
        summary[key] = values
        summary[f"{key}_mean"] = float(np.mean(values))
        summary[f"{key}_std"] = float(np.std(values))
    return summary


def evaluate_zero_shot(skills_path: str | Path, task: str, n_goals: int = 100, seeds: tuple[int, ...] = (0, 1), threads: int = 1) -> dict:
    """The zero-shot selector (``slim_core.control.zero_shot``) on the same task and goals: no training."""
    from slim_core.control import make_selector

    policy = SkillPolicy.load(skills_path)
    selector = make_selector("zero_shot", policy, task)
    config = downstream_config(task, skills_path)
    summary = evaluate_decisions(lambda t: selector.select(t.obs, t.goals), config, n_goals, seeds, threads)
    return {"policy": f"zero_shot over {skills_path}", "env_steps": 0, **summary}

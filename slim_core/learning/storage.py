"""Rollout storage: preallocated (T, N, ...) tensors with named fields, filled step by step."""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch

from slim_core.layout import OBS_DIM
from slim_core.learning.networks import ARM_DIM
from slim_core.learning.skills import SKILL_DIM


@dataclass
class Rollout:
    """One iteration's transitions; every field is (T, N, ...).

    ``next_obs`` is the true successor s' of ``obs`` (the world's ``final_obs`` where an episode
    ended, so never the reset observation), and ``next_skills`` the skill paired with it for
    bootstrapping: the skill of the next step while the episode goes on, the same skill at an end.
    """

    obs: torch.Tensor  # (T, N, 42) raw observations s_t
    skills: torch.Tensor  # (T, N, C) the conditioning c_t: skill z_t (C = 6), or the goal of a downstream task
    next_obs: torch.Tensor  # (T, N, 42) s_{t+1}
    next_skills: torch.Tensor  # (T, N, C) the conditioning paired with s_{t+1}
    arm_actions: torch.Tensor  # (T, N, 6) unclipped Gaussian samples
    gripper_actions: torch.Tensor  # (T, N) 1 = close, 0 = open
    log_probs: torch.Tensor  # (T, N) log pi(a_t | s_t, z_t) at collection time
    unsafe: torch.Tensor  # (T, N) the paper's I(s_{t+1}) (five constraints) as 0/1
    object_off_table: torch.Tensor  # (T, N) 0/1: a cube left the table in this transition
    task_reward: torch.Tensor  # (T, N) downstream tasks' reward (slim_core.rewards.task_reward); 0 in skill discovery
    terminated: torch.Tensor  # (T, N) 0/1: the episode really ended (no bootstrap)
    truncated: torch.Tensor  # (T, N) 0/1: cut by the time limit (bootstrap from V(s_{t+1}))

    @classmethod
    def empty(cls, steps: int, n_envs: int, condition_dim: int = SKILL_DIM) -> "Rollout":
        shapes = {
            "obs": (OBS_DIM,), "next_obs": (OBS_DIM,), "skills": (condition_dim,), "next_skills": (condition_dim,),
            "arm_actions": (ARM_DIM,),
        }
        return cls(**{f.name: torch.zeros((steps, n_envs, *shapes.get(f.name, ()))) for f in fields(cls)})

    @property
    def steps(self) -> int:
        return self.obs.shape[0]

    @property
    def n_envs(self) -> int:
        return self.obs.shape[1]

    @property
    def training_unsafe(self) -> torch.Tensor:
        """I_train(s_{t+1}) as 0/1: the paper's five constraints, or the cube off the table."""
        return torch.maximum(self.unsafe, self.object_off_table)

    @property
    def dones(self) -> torch.Tensor:
        return torch.maximum(self.terminated, self.truncated)

    @property
    def successor_is_next_row(self) -> torch.Tensor:
        """(T, N) bool: the successor (next_obs, next_skills) at t is row t+1's own input (obs, skills),
        as within an episode and a skill segment."""
        same = torch.zeros(self.obs.shape[:2], dtype=torch.bool)
        same[:-1] = (self.next_obs[:-1] == self.obs[1:]).all(-1) & (self.next_skills[:-1] == self.skills[1:]).all(-1)
        return same

    def insert(self, t: int, **values: torch.Tensor) -> None:
        """Write step ``t`` of the named fields (each (N, ...))."""
        for name, value in values.items():
            getattr(self, name)[t] = value

    def flat(self, name: str) -> torch.Tensor:
        """Field ``name`` as (T * N, ...)."""
        value = getattr(self, name)
        return value.reshape(-1, *value.shape[2:])

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

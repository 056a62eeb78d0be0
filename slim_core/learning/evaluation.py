"""Skill evaluation (the paper's Section IV-A/B): roll out sampled skills, measure coverage and
safety with ``slim_core.metrics``, and draw the cube's trajectories, one colour per skill.

Each of the ``n_skills`` worlds holds one skill for the whole rollout (no composition). A world
whose episode terminates early (cube off the table) stops counting at that state: its later
positions and states belong to a reset world, not to the skill.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from slim_core import metrics
from slim_core.layout import OBS
from slim_core.learning.policy import SkillPolicy
from slim_core.learning.skills import sample_skills
from slim_core.world import PandaWorld, WorldConfig


@dataclass
class SkillRollout:
    skills: np.ndarray  # (K, 6)
    object_positions: np.ndarray  # (K, T + 1, 3), frozen after an early end
    ee_positions: np.ndarray  # (K, T + 1, 3) tool centre point, frozen likewise
    gripper_opening: np.ndarray  # (K, T + 1) finger opening (m), frozen likewise
    unsafe: np.ndarray  # (K, T) bool, I(s_t) of states t = 1..T
    alive: np.ndarray  # (K, T) bool, the state belongs to the skill's episode

    @property
    def coverage(self) -> int:
        return metrics.coverage(self.object_positions)

    @property
    def safety_ratio(self) -> float:
        return metrics.safety_ratio(self.unsafe[self.alive])

    def behaviour(self) -> dict:
        """What the skills did with the cube: lifts, grasps, displacement and its directions."""
        return {
            "lift_fraction": float(metrics.lifted(self.object_positions).mean()),
            "grasp_fraction": float(metrics.grasped(self.ee_positions, self.object_positions, self.gripper_opening).mean()),
            **metrics.displacement_directions(self.object_positions),
        }


def rollout_skills(
    policy: SkillPolicy,
    n_skills: int = 100,
    steps: int = 200,
    seed: int = 0,
    threads: int = 2,
    deterministic: bool = True,
) -> SkillRollout:
    """``n_skills`` skills from the prior the policy was trained on (its ``skill_kappa``), each
    rolled out for ``steps`` control steps."""
    if n_skills < 1 or steps < 1:
        raise ValueError("n_skills and steps must be >= 1")
    rng = np.random.default_rng(seed)
    skills = sample_skills(n_skills, rng, policy.config.skill_kappa)
    world = PandaWorld(WorldConfig(episode_steps=steps), n_envs=n_skills, seed=seed, n_threads=threads)
    obs = world.reset(seed)
    # Per step: cube position, tool position, finger opening (frozen once the episode ended).
    tracked = np.empty((n_skills, steps + 1, 7))
    tracked[:, 0] = _tracked(obs)
    unsafe = np.zeros((n_skills, steps), dtype=bool)
    alive = np.zeros((n_skills, steps), dtype=bool)
    running = np.ones(n_skills, dtype=bool)
    for t in range(steps):
        result = world.step(policy.act(obs, skills, deterministic=deterministic))
        alive[:, t] = running
        unsafe[:, t] = result.unsafe
        tracked[:, t + 1] = np.where(running[:, None], _tracked(result.final_obs), tracked[:, t])
        running &= ~(result.terminated | result.truncated)
        obs = result.obs
    world.close()
    return SkillRollout(skills, tracked[..., :3], tracked[..., 3:6], tracked[..., 6], unsafe, alive)


def _tracked(obs: np.ndarray) -> np.ndarray:
    """(N, 7): cube position, tool position and finger opening of observations (N, 42)."""
    return np.concatenate([OBS.get(obs, "object_pos"), OBS.get(obs, "ee_pos"), OBS.get(obs, "joint_pos")[:, 7:8]], axis=1)


def evaluate_skills(
    policy: SkillPolicy, n_skills: int = 100, steps: int = 200, seeds: tuple[int, ...] = (0, 1, 2, 3), threads: int = 2, progress: bool = True
) -> tuple[dict, SkillRollout]:
    """Coverage, safety ratio and the cube behaviour (lift and grasp fractions, displacement,
    direction spread) per seed with mean and std; also the first seed's rollout (for plots)."""
    from tqdm import tqdm

    coverages, safeties, behaviours, first = [], [], [], None
    for seed in tqdm(seeds, desc="eval seeds", disable=not progress):
        rollout = rollout_skills(policy, n_skills, steps, seed, threads)
        if first is None:
            first = rollout
        coverages.append(rollout.coverage)
        safeties.append(rollout.safety_ratio)
        behaviours.append(rollout.behaviour())
    per_seed = {key: [b[key] for b in behaviours] for key in behaviours[0]}
    summary = {
        "policy": policy.description,
        "n_skills": n_skills,
        "steps": steps,
        "seeds": list(seeds),
        "coverage": coverages,
        "coverage_mean": float(np.mean(coverages)),
        "coverage_std": float(np.std(coverages)),
        "coverage_cells": metrics.COVERAGE_BOX.n_cells,
        "safety_ratio": safeties,
        "safety_ratio_mean": float(np.mean(safeties)),
        "safety_ratio_std": float(np.std(safeties)),
    }
    for key, values in per_seed.items():
        if key == "direction_sectors":
            summary[key] = np.sum(values, axis=0).tolist()  # summed over seeds
            continue
        summary[key] = values
        summary[f"{key}_mean"] = float(np.mean(values))
        summary[f"{key}_std"] = float(np.std(values))
    return summary, first


def plot_skill_trajectories(rollout: SkillRollout, path: str | Path, title: str = "") -> Path:
    """The cube's path under each skill from above and from the side, over the coverage cells."""
    from slim_core.recording.plots import Segment, plot_trajectories

    stats = f"cube paths of {len(rollout.skills)} skills: coverage {rollout.coverage}/{metrics.COVERAGE_BOX.n_cells}, safety {rollout.safety_ratio:.3f}"
    segments = [Segment(k, cube) for k, cube in enumerate(rollout.object_positions)]
    return plot_trajectories(segments, Path(path), f"{title}\n{stats}" if title else stats)

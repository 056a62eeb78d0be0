"""Skill evaluation (the paper's Section IV-A/B): roll out sampled skills, measure coverage and
safety with ``slim_core.metrics``, and draw the cube's 3-D trajectories, one colour per skill.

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
    unsafe: np.ndarray  # (K, T) bool, I(s_t) of states t = 1..T
    alive: np.ndarray  # (K, T) bool, the state belongs to the skill's episode

    @property
    def coverage(self) -> int:
        return metrics.coverage(self.object_positions)

    @property
    def safety_ratio(self) -> float:
        return metrics.safety_ratio(self.unsafe[self.alive])


def rollout_skills(
    policy: SkillPolicy,
    n_skills: int = 100,
    steps: int = 200,
    seed: int = 0,
    threads: int = 2,
    deterministic: bool = True,
    kappa: float = 0.0,
) -> SkillRollout:
    """``n_skills`` skills from the prior, each rolled out for ``steps`` control steps."""
    if n_skills < 1 or steps < 1:
        raise ValueError("n_skills and steps must be >= 1")
    rng = np.random.default_rng(seed)
    skills = sample_skills(n_skills, rng, kappa)
    world = PandaWorld(WorldConfig(episode_steps=steps), n_envs=n_skills, seed=seed, n_threads=threads)
    obs = world.reset(seed)
    positions = np.empty((n_skills, steps + 1, 3))
    positions[:, 0] = OBS.get(obs, "object_pos")
    unsafe = np.zeros((n_skills, steps), dtype=bool)
    alive = np.zeros((n_skills, steps), dtype=bool)
    running = np.ones(n_skills, dtype=bool)
    for t in range(steps):
        result = world.step(policy.act(obs, skills, deterministic=deterministic))
        alive[:, t] = running
        unsafe[:, t] = result.unsafe
        positions[:, t + 1] = np.where(running[:, None], OBS.get(result.final_obs, "object_pos"), positions[:, t])
        running &= ~(result.terminated | result.truncated)
        obs = result.obs
    world.close()
    return SkillRollout(skills, positions, unsafe, alive)


def evaluate_skills(
    policy: SkillPolicy, n_skills: int = 100, steps: int = 200, seeds: tuple[int, ...] = (0, 1, 2, 3), threads: int = 2, progress: bool = True
) -> tuple[dict, SkillRollout]:
    """Coverage and safety ratio per seed with mean and std; also the first seed's rollout (for plots)."""
    from tqdm import tqdm

    coverages, safeties, first = [], [], None
    for seed in tqdm(seeds, desc="eval seeds", disable=not progress):
        rollout = rollout_skills(policy, n_skills, steps, seed, threads)
        if first is None:
            first = rollout
        coverages.append(rollout.coverage)
        safeties.append(rollout.safety_ratio)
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
    return summary, first


def plot_skill_trajectories(rollout: SkillRollout, path: str | Path, title: str = "") -> Path:
    """The paper's Fig. 3 view: cube trajectories in 3-D, one colour per skill, with the coverage box."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    colours = plt.get_cmap("hsv")(np.linspace(0, 1, len(rollout.skills), endpoint=False))
    for trajectory, colour in zip(rollout.object_positions, colours):
        ax.plot(*trajectory.T, color=colour, linewidth=1.0, alpha=0.8)
        ax.scatter(*trajectory[-1], color=colour, s=6)
    box = metrics.COVERAGE_BOX
    low = np.asarray(box.low)
    ax.set_xlim(low[0], low[0] + box.size)
    ax.set_ylim(low[1], low[1] + box.size)
    ax.set_zlim(low[2], low[2] + box.size)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    stats = f"cube trajectories of {len(rollout.skills)} skills: coverage {rollout.coverage}/{box.n_cells}, safety {rollout.safety_ratio:.3f}"
    ax.set_title(f"{title}\n{stats}" if title else stats, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path

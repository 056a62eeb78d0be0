"""The skill prior p(z) and skill composition (SASD's sequence of skills per episode).

Skills are unit vectors z in R^6 (the paper: "a 6-D von Mises-Fisher distribution as the fixed prior";
intuitively position and orientation displacement directions). The default concentration is 0, i.e.
the uniform distribution on the sphere S^5: skills spread over every direction, which is the
spirit of the paper's prior. A positive ``kappa`` concentrates them around ``mean``.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy import stats

from slim_core.layout import SKILL_DIM  # noqa: F401 - defined once, in the layout


def _unit_mean(mean: np.ndarray | None, dim: int) -> np.ndarray:
    if mean is None:
        mean = np.eye(dim)[0]
    mean = np.asarray(mean, dtype=np.float64)
    if mean.shape != (dim,) or not np.isfinite(mean).all() or np.linalg.norm(mean) == 0:
        raise ValueError(f"skill mean must be a non-zero finite vector of size {dim}, got {mean!r}")
    return mean / np.linalg.norm(mean)


def sample_skills(
    n: int,
    rng: np.random.Generator,
    kappa: float = 0.0,
    mean: np.ndarray | None = None,
    dim: int = SKILL_DIM,
) -> np.ndarray:
    """``n`` skills drawn from vMF(mean, kappa) on the unit sphere of R^dim, shape (n, dim).

    ``kappa == 0`` is the uniform distribution on the sphere (``mean`` is then ignored).
    """
    if n < 0:
        raise ValueError(f"number of skills must be >= 0, got {n}")
    if kappa < 0 or not math.isfinite(kappa):
        raise ValueError(f"vMF concentration kappa must be finite and >= 0, got {kappa}")
    if n == 0:
        return np.zeros((0, dim))
    if kappa == 0:
        samples = stats.uniform_direction(dim).rvs(n, random_state=rng)
    else:
        samples = stats.vonmises_fisher(_unit_mean(mean, dim), kappa).rvs(n, random_state=rng)
    return np.asarray(samples, dtype=np.float64).reshape(n, dim)


def skill_log_prob(z: np.ndarray, kappa: float = 0.0, mean: np.ndarray | None = None) -> np.ndarray:
    """log p(z) under the prior, shape (...,). For kappa = 0: -log |S^{d-1}| (d = 6: -log pi^3)."""
    z = np.asarray(z, dtype=np.float64)
    dim = z.shape[-1]
    if kappa == 0:
        # |S^{d-1}| = 2 pi^{d/2} / Gamma(d/2)
        log_area = math.log(2.0) + 0.5 * dim * math.log(math.pi) - math.lgamma(0.5 * dim)
        return np.full(z.shape[:-1], -log_area)
    return stats.vonmises_fisher(_unit_mean(mean, dim), kappa).logpdf(z)


class SkillSchedule:
    """Skill composition: every env holds a skill for ``segment_steps`` control steps, then draws
    the next one, so an episode of T steps executes a sequence z_1..z_n with n = ceil(T / segment_steps).

    The schedule keeps its own step counter per env (reset with ``on_episode_end``), so it does not
    depend on how the world numbers its steps.
    """

    def __init__(
        self,
        n_envs: int,
        segment_steps: int,
        rng: np.random.Generator,
        kappa: float = 0.0,
        mean: np.ndarray | None = None,
    ) -> None:
        if segment_steps < 1:
            raise ValueError(f"skill segment length must be >= 1 step, got {segment_steps}")
        self.segment_steps = segment_steps
        self.rng = rng
        self.kappa = kappa
        self.mean = mean
        self.skills = sample_skills(n_envs, rng, kappa, mean)  # (N, 6), the skill of the next action
        self.steps_in_segment = np.zeros(n_envs, dtype=np.int64)

    def advance(self, done: np.ndarray) -> np.ndarray:
        """Move one control step forward; ``done`` (N,) marks envs whose episode just ended.

        Returns the (N,) mask of envs that drew a new skill (segment end or episode end).
        """
        self.steps_in_segment += 1
        redraw = done | (self.steps_in_segment >= self.segment_steps)
        n_new = int(redraw.sum())
        if n_new:
            self.skills[redraw] = sample_skills(n_new, self.rng, self.kappa, self.mean)
            self.steps_in_segment[redraw] = 0
        return redraw

    def state_dict(self) -> dict:
        # Tensors, so that checkpoints load with torch.load(weights_only=True).
        return {
            "skills": torch.from_numpy(self.skills.copy()),
            "steps_in_segment": torch.from_numpy(self.steps_in_segment.copy()),
        }

    def load_state_dict(self, state: dict) -> None:
        self.skills = state["skills"].numpy().astype(np.float64)
        self.steps_in_segment = state["steps_in_segment"].numpy().astype(np.int64)

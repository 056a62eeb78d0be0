"""Returns and advantages: GAE per critic, batch normalization, weighted sum (Algorithm 1, lines 7-11)."""

from __future__ import annotations

from collections.abc import Sequence

import torch


def generalized_advantages(
    rewards: torch.Tensor,
    values: torch.Tensor,
    next_values: torch.Tensor,
    terminated: torch.Tensor,
    dones: torch.Tensor,
    gamma: float,
    lam: float,
    terminal_value: float = 0.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """GAE(gamma, lambda) over a (T, N) rollout that may cross episode boundaries.

    ``values[t] = V(s_t)``, ``next_values[t] = V(s_{t+1})`` with s_{t+1} the true successor (the
    final observation where an episode ended). A terminated episode is not bootstrapped from V: its
    successor is worth ``terminal_value`` (``slim_core.rewards.terminal_value``: 0 for most terms,
    the value of staying unsafe forever for safety); a truncated one is bootstrapped from V(s_{t+1}).
    Either way the recursion stops at the boundary, because row t+1 belongs to the next episode.
    Returns (advantages, returns = advantages + values).
    """
    advantages = torch.zeros_like(rewards)
    running = torch.zeros_like(rewards[0])
    for t in reversed(range(rewards.shape[0])):
        # delta_t = r_t + gamma * (V(s_{t+1}) if not terminated else terminal_value) - V(s_t)
        successor = (1.0 - terminated[t]) * next_values[t] + terminated[t] * terminal_value
        delta = rewards[t] + gamma * successor - values[t]
        # A_t = delta_t + gamma * lambda * A_{t+1} * [episode goes on]
        running = delta + gamma * lam * (1.0 - dones[t]) * running
        advantages[t] = running
    return advantages, advantages + values


def batch_normalize(x: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """nu(A): zero mean, unit (population) std over the whole batch."""
    return (x - x.mean()) / (x.std(unbiased=False) + eps)


def combine_advantages(advantages: Sequence[torch.Tensor], weights: Sequence[float], each: bool = True) -> torch.Tensor:
    """sum_i omega_i * nu(A_i): each critic's advantage normalized on its own, then weighted and summed
    (the paper's); with ``each`` False nu(sum_i omega_i * A_i), the sum normalized once."""
    if len(advantages) != len(weights):
        raise ValueError("one weight per advantage")
    if not each:
        return batch_normalize(sum(w * a for a, w in zip(advantages, weights)))
    return sum(w * batch_normalize(a) for a, w in zip(advantages, weights))

"""Every reward term of the paper, one short side-effect-free function each.

The world reports facts (the observation, the constraint flags, whether a cube left the
table); the learner, the Gymnasium wrapper and the recorders ask this module for reward
terms by name.

=============  ==========================================================  ==========
term           r_t                                                          paper
=============  ==========================================================  ==========
reach          1 / (||ee_pos - object_pos||^2 + eps) of s_{t+1}             Eq. 4
discovery      (phi(s_{t+1}) - phi(s_t))^T z_t                              Eq. 5 (LSD)
safety         -I_train(s_{t+1})                                            Eq. 6
diayn          log q(z | s_{t+1}) - log p(z)                                DIAYN
task           (d_t - d_{t+1}) / scale + bonus [d_{t+1} < threshold]        downstream
=============  ==========================================================  ==========

``task`` is the downstream tasks' reward (position or orientation matching, one high-level
step of K skill steps): dense progress toward the goal in units of the success threshold, plus
a bonus when the goal is reached (which ends the episode).

What counts as unsafe where: the paper's indicator I(s) is the five constraints of
``slim_core.safety`` (joint position, joint velocity, self-collision, end-effector velocity,
workspace); every metric (safety ratio, Table I's safety rate, the ROS monitor) uses exactly
those five. The *training* indicator I_train (``Rollout.training_unsafe``) adds one event: a cube leaving the table, which
also ends the episode. Ending it must not pay, so ``terminal_value`` gives every term the
value of what follows a termination: the cube lies still (no discovery, no reach) and, for
safety, the state is valued as if it stayed unsafe for the rest of time.
"""

from __future__ import annotations

from slim_core.layout import OBS

REWARD_TERMS = ("reach", "discovery", "safety", "diayn", "task")

REACH_EPS = 0.01
"""the paper's epsilon of Eq. 4 (the default; learners may set their own)."""


def reach_reward(obs, eps: float = REACH_EPS):
    """Eq. 4 on observations (..., 42), numpy or torch: 1 / (||ee_pos - object_pos||^2 + eps) -> (...)."""
    offset = OBS.get(obs, "ee_pos") - OBS.get(obs, "object_pos")
    return 1.0 / ((offset * offset).sum(axis=-1) + eps)


def safety_reward(unsafe):
    """Eq. 6: r_safety = -I(s), for 0/1 or bool arrays and tensors (float out)."""
    return -(unsafe * 1.0)


def discovery_reward(phi, obs, next_obs, z):
    """Eq. 5 on torch tensors: (phi(s') - phi(s))^T z, one forward pass for both states."""
    import torch

    return discovery_reward_from(*phi(torch.cat([obs, next_obs])).chunk(2), z)


def discovery_reward_from(phi_s, phi_next, z):
    """Eq. 5 from phi's values: (phi(s') - phi(s))^T z."""
    return ((phi_next - phi_s) * z).sum(-1)


def diayn_reward(log_q, log_p):
    """DIAYN: r = log q(z | s') - log p(z)."""
    return log_q - log_p


def task_reward(distance_before, distance_after, reached, threshold: float, bonus: float):
    """Downstream reward: progress (d_before - d_after) / threshold, plus ``bonus`` where reached."""
    return (distance_before - distance_after) / threshold + bonus * reached


def terminal_value(term: str, gamma: float) -> float:
    """The value, in the term's own units, of the state after a termination (cube off the table).

    safety: -1 every step from then on, -1 / (1 - gamma); the others: the cube lies still and
    the episode is over, 0 (task: a reached goal was paid by its bonus). So a critic never sees a
    termination as an escape: the safety return of knocking the cube off is the worst it can be,
    and reach/discovery lose their future.
    """
    if term not in REWARD_TERMS:
        raise ValueError(f"unknown reward term {term!r}; terms are {', '.join(REWARD_TERMS)}")
    return -1.0 / (1.0 - gamma) if term == "safety" else 0.0

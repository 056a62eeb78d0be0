"""The public face of a trained skill policy: ``SkillPolicy`` maps (observation, skill) to actions.

Used by the ROS skill executor and ``slim demo``. A policy file holds only what acting needs (the
actor, the observation normalizer, the config as JSON and a description) and the skill
representation phi where the configuration learns one (LSD discovery: the zero-shot goal
selector needs it), far smaller than a training checkpoint; ``SkillPolicy.load`` reads either.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from slim_core.layout import ACTION_DIM, OBS, OBS_DIM
from slim_core.learning.checkpoint import load_checkpoint, save_checkpoint
from slim_core.learning.config import TrainConfig, get_config
from slim_core.learning.networks import Actor, RunningNorm, StatePhi
from slim_core.learning.skills import SKILL_DIM

REPO_ROOT = Path(__file__).resolve().parents[2]


def default_policy_path() -> Path:
    """The shipped policy: policies/slim/policy.pt in the repository."""
    return REPO_ROOT / "policies" / "slim" / "policy.pt"


def _plain_copy(layer: torch.nn.Module) -> torch.nn.Module:
    """A spectrally normalized Linear as a plain Linear with its current normalized weight."""
    if not isinstance(layer, torch.nn.Linear):
        return layer
    plain = torch.nn.Linear(layer.in_features, layer.out_features)
    plain.weight.copy_(layer.weight)
    plain.bias.copy_(layer.bias)
    return plain


class SkillEmbedding:
    """phi of a skill policy as a numpy map: raw observations (N, 42) -> (N, 6), 1-Lipschitz."""

    def __init__(self, module: StatePhi) -> None:
        self.module = module
        # A snapshot for acting: W / sigma_max(W) baked into plain weights once (an exact SVD per layer
        # per call cost ~40 ms a call on 2 cores); build a new SkillEmbedding after phi trains on.
        with torch.no_grad():
            self._frozen = torch.nn.Sequential(*(_plain_copy(layer) for layer in module.net))

    def _forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self._frozen(obs[..., self.module.input_indices])

    @torch.no_grad()
    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim != 2 or obs.shape[1] != OBS_DIM:
            raise ValueError(f"phi expects observations (N, {OBS_DIM}), got {obs.shape}")
        return self._forward(torch.from_numpy(obs)).double().numpy()


class SkillPolicy:
    """pi(a | s, z) for acting: numpy in, numpy out, no gradients. ``phi`` is the policy's skill
    representation (a ``SkillEmbedding``), or None where the configuration learns none."""

    def __init__(self, actor: Actor, obs_norm: RunningNorm, config: TrainConfig, description: str, phi: StatePhi | None = None) -> None:
        self.actor = actor
        self.obs_norm = obs_norm
        self.config = config
        self.description = description
        self.phi = SkillEmbedding(phi) if phi is not None else None

    @classmethod
    def untrained(cls, seed: int = 0, config: str = "slim") -> "SkillPolicy":
        """A freshly initialized policy (what training starts from)."""
        cfg = get_config(config)
        with torch.random.fork_rng():
            torch.manual_seed(seed)
            actor = Actor(cfg.actor_hidden, cfg.init_log_std)
        return cls(actor, RunningNorm(OBS_DIM), cfg, f"untrained {cfg.name} policy (seed {seed})")

    @classmethod
    def load(cls, path: str | Path) -> "SkillPolicy":
        """Load a policy file or a training checkpoint (file, or run folder with checkpoint.pt)."""
        state = load_checkpoint(path)
        state = state.get("policy", state)
        config = TrainConfig.from_json(state["config"])
        actor = Actor(config.actor_hidden, config.init_log_std)
        actor.load_state_dict(state["actor"])
        obs_norm = RunningNorm(OBS_DIM)
        obs_norm.load_state_dict(state["obs_norm"])
        phi = None
        if "phi" in state:
            phi = StatePhi(torch.as_tensor(OBS.indices(list(config.skill_input))), config.phi_hidden)
            phi.load_state_dict(state["phi"])
        return cls(actor, obs_norm, config, state["description"], phi)

    def state_dict(self) -> dict:
        state = {
            "actor": self.actor.state_dict(),
            "obs_norm": self.obs_norm.state_dict(),
            "config": self.config.to_json(),
            "description": self.description,
        }
        if self.phi is not None:
            state["phi"] = self.phi.module.state_dict()
        return state

    def save(self, path: str | Path) -> Path:
        return save_checkpoint(self.state_dict(), path)

    @torch.no_grad()
    def act(self, obs: np.ndarray, z: np.ndarray, deterministic: bool = True) -> np.ndarray:
        """Actions (N, 7) for observations (N, 42) and skills (N, 6). Deterministic: the Gaussian
        mean (clipped) and the more likely gripper command; otherwise a sample."""
        obs, z = np.asarray(obs), np.asarray(z)
        if obs.ndim != 2 or obs.shape[1] != OBS_DIM or z.shape != (obs.shape[0], SKILL_DIM):
            raise ValueError(f"expected obs (N, {OBS_DIM}) and z (N, {SKILL_DIM}), got {obs.shape} and {z.shape}")
        obs_t = torch.as_tensor(obs, dtype=torch.float32)
        z_t = torch.as_tensor(z, dtype=torch.float32)
        arm_dist, gripper_dist = self.actor.distribution(self.obs_norm(obs_t), z_t)
        if deterministic:
            arm, close = arm_dist.mean, (gripper_dist.logits > 0).float()
        else:
            arm, close = arm_dist.sample(), gripper_dist.sample()
        actions = Actor.to_world(arm, close).double().numpy()
        assert actions.shape[1] == ACTION_DIM
        return actions

"""The public face of a trained skill policy: ``SkillPolicy`` maps (observation, skill) to actions.

Used by the ROS skill executor and ``slim demo``. A policy file holds only what acting needs (the
actor, the observation normalizer, the config as JSON and a description) and the skill
representation phi where the configuration learns one (LSD discovery: the zero-shot goal
selector needs it), far smaller than a training checkpoint; ``SkillPolicy.load`` reads either.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch

from slim_core.layout import ACTION_DIM, OBS, OBS_DIM
from slim_core.learning.checkpoint import load_checkpoint, save_checkpoint
from slim_core.learning.config import TrainConfig, get_config
from slim_core.learning.networks import Actor, RunningNorm, StatePhi
from slim_core.learning.skills import SKILL_DIM

REPO_ROOT = Path(__file__).resolve().parents[2]
# What a policy file may ask for: far above any policy slim trains, far below a layer that
# would take the machine's memory (4096 x 4096 float32 is 64 MB).
MAX_HIDDEN_LAYERS, MAX_HIDDEN_WIDTH = 8, 4096
MAX_DESCRIPTION_CHARS = 500


def printable(text: str, limit: int = MAX_DESCRIPTION_CHARS) -> str:
    """``text`` safe to print: control characters (terminal escapes, newlines) escaped, length capped."""
    escaped = "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in str(text))
    return escaped if len(escaped) <= limit else escaped[:limit] + f"... ({len(escaped) - limit} more characters)"


def _check_layers(name: str, hidden) -> tuple[int, ...]:
    hidden = tuple(hidden)
    if not (1 <= len(hidden) <= MAX_HIDDEN_LAYERS and all(isinstance(h, int) and 1 <= h <= MAX_HIDDEN_WIDTH for h in hidden)):
        raise ValueError(f"{name} {printable(repr(hidden), 80)} is outside 1..{MAX_HIDDEN_LAYERS} layers of 1..{MAX_HIDDEN_WIDTH} units")
    return hidden


@contextmanager
def one_torch_thread() -> Iterator[None]:
    """Run the block on one torch thread, then restore the count. Acting beside MuJoCo's thread pool
    wants one (a second thread competing with the pool made a forward pass ~20x slower), and phi's
    baked weights are then the same bits on every machine and thread setting (the spectral norm's
    eigvalsh sums in a thread-dependent order)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def default_policy_path() -> Path:
    """The shipped policy: policies/slim/policy.pt in the repository."""
    return REPO_ROOT / "policies" / "slim" / "policy.pt"


def _plain_copy(layer: torch.nn.Module) -> torch.nn.Module:
    """A spectrally normalized Linear as a plain Linear with its current normalized weight."""
    if not isinstance(layer, torch.nn.Linear):
        return layer
    plain = torch.nn.utils.skip_init(torch.nn.Linear, layer.in_features, layer.out_features)  # no RNG draw
    plain.weight.copy_(layer.weight)
    plain.bias.copy_(layer.bias)
    return plain


class SkillEmbedding:
    """phi of a skill policy as a numpy map: raw observations (N, 42) -> (N, 6), 1-Lipschitz."""

    def __init__(self, module: StatePhi) -> None:
        self.module = module
        # A snapshot for acting: W / sigma_max(W) baked into plain weights once (an exact spectral norm
        # per layer per call cost ~40 ms a call on 2 cores, with SVDs); build a new SkillEmbedding after phi trains on.
        with torch.no_grad(), one_torch_thread():
            self._frozen = torch.nn.Sequential(*(_plain_copy(layer) for layer in module.net))

    def _forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self._frozen(self.module.inputs(obs))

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
        """Load a policy file or a training checkpoint (file, or run folder with checkpoint.pt).

        A file that is not a sound policy (missing parts, a config asking for layers beyond
        ``MAX_HIDDEN_LAYERS`` x ``MAX_HIDDEN_WIDTH``, NaN or Inf weights) raises ValueError
        with a one-line reason; its description is made printable (``printable``)."""
        state = load_checkpoint(path)
        try:
            state = state.get("policy", state)
            config = TrainConfig.from_json(state["config"])
            actor = Actor(_check_layers("actor_hidden", config.actor_hidden), config.init_log_std, config.condition_dim, config.gripper_action)
            actor.load_state_dict(state["actor"])
            obs_norm = RunningNorm(OBS_DIM)
            obs_norm.load_state_dict(state["obs_norm"])
            phi = None
            if "phi" in state:
                _check_layers("phi_hidden", config.phi_hidden)
                phi = StatePhi.for_config(config)
                phi.load_state_dict(state["phi"])
            description = printable(state["description"])
        except KeyError as error:
            raise ValueError(f"policy file {path} lacks {printable(str(error), 80)}: not a slim policy") from None
        except (AttributeError, TypeError, ValueError, RuntimeError) as error:
            reason = (str(error).splitlines() or [type(error).__name__])[0]
            raise ValueError(f"policy file {path}: {printable(reason, 300)}") from None
        modules = {"actor": actor, "obs_norm": obs_norm, **({"phi": phi} if phi is not None else {})}
        bad = [f"{name}.{key}" for name, module in modules.items() for key, tensor in module.state_dict().items()
               if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all())]
        if bad:
            raise ValueError(f"policy file {path}: NaN or Inf in {', '.join(bad[:3])}: refusing to act with it")
        return cls(actor, obs_norm, config, description, phi)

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
        width = self.config.condition_dim  # the skill z (6), or a downstream goal for PPO from scratch
        if obs.ndim != 2 or obs.shape[1] != OBS_DIM or z.shape != (obs.shape[0], width):
            raise ValueError(f"expected obs (N, {OBS_DIM}) and z (N, {width}), got {obs.shape} and {z.shape}")
        if not self.config.gripper_action:
            raise ValueError(f"{self.description} chooses skills, it does not act on the arm (see slim_core.control.hrl)")
        obs_t = torch.as_tensor(obs, dtype=torch.float32)
        z_t = torch.as_tensor(z, dtype=torch.float32)
        if deterministic:
            arm, close = self.actor.mode(self.obs_norm(obs_t), z_t)
        else:
            arm_dist, gripper_dist = self.actor.distribution(self.obs_norm(obs_t), z_t)
            arm, close = arm_dist.sample(), gripper_dist.sample()
        actions = Actor.to_world(arm, close).double().numpy()
        assert actions.shape[1] == ACTION_DIM
        return actions

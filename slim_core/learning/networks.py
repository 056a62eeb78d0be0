"""Networks: the skill policy pi(a|s,z), one critic V_i(s,z) per reward, the LSD state
representation phi (1-Lipschitz), the DIAYN discriminator q(z|s), and a running normalizer.

Action distribution (the paper's hybrid): the 6 arm dimensions are a diagonal Gaussian (mean from
the network, state-independent learned log std; the world clips to [-1, 1]); the gripper is a
Bernoulli (1 = close), sent to the world as +1 (close) / -1 (open).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch
from torch import nn
from torch.nn.utils import parametrize

from slim_core.layout import ACTION, OBS, OBS_DIM
from slim_core.learning.skills import SKILL_DIM

if TYPE_CHECKING:
    from slim_core.learning.config import TrainConfig

from slim_core.layout import ARM_DIM  # noqa: E402 - defined once, in the layout


class SpectralNormalization(nn.Module):
    """Weight parametrization W -> W / sigma_max(W), with sigma_max computed exactly: the square root
    of the largest eigenvalue of the smaller Gram matrix (W W^T or W^T W).

    Why not torch's power-iteration ``spectral_norm``: trained on the LSD objective, which pushes
    every direction to stretch, its estimate lagged and a layer's true spectral norm reached
    1.07-1.09 (measured, 1 and 3 iterations): phi was not 1-Lipschitz. Why the Gram matrix: its
    symmetric eigenvalue solver, gradient included, costs about 0.65 of an SVD of the 256 x 256
    layer (7.3 vs 11.2 ms forward + backward, measured), and agrees with it to 1e-7.
    """

    def forward(self, weight: torch.Tensor) -> torch.Tensor:
        gram = weight @ weight.T if weight.shape[0] <= weight.shape[1] else weight.T @ weight
        return weight / torch.linalg.eigvalsh(gram)[-1].sqrt()


def mlp(sizes: list[int], lipschitz: bool = False) -> nn.Sequential:
    """Linear layers with ELU between them; with ``lipschitz`` every layer is spectrally normalized
    (ELU is 1-Lipschitz, so the whole map is). The ELU works in place on its layer's output, which
    nothing else keeps: its gradient then comes from the output (no second exp; 0.08 vs 0.36 ms
    per 1024 x 256 activation, measured)."""
    layers: list[nn.Module] = []
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:])):
        linear = nn.Linear(n_in, n_out)
        if lipschitz:
            parametrize.register_parametrization(linear, "weight", SpectralNormalization())
        layers.append(linear)
        if i < len(sizes) - 2:
            layers.append(nn.ELU(inplace=True))
    return nn.Sequential(*layers)


class RunningNorm(nn.Module):
    """Running mean / variance of a feature vector (parallel Welford update); normalizes by them."""

    def __init__(self, dim: int, clip: float = 10.0) -> None:
        super().__init__()
        self.clip = clip
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(1e-4, dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, self.mean.numel()).double()
        batch_mean, batch_var, n = x.mean(0), x.var(0, unbiased=False), x.shape[0]
        total = self.count + n
        delta = batch_mean - self.mean
        self.mean += delta * n / total
        self.var = (self.var * self.count + batch_var * n + delta.square() * self.count * n / total) / total
        self.count = total

    @property
    def std(self) -> torch.Tensor:
        return (self.var + 1e-8).sqrt().float()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return ((x - self.mean.float()) / self.std).clamp(-self.clip, self.clip)


class Actor(nn.Module):
    """pi(a | s, c): Gaussian arm (6) + Bernoulli gripper (1). Input: normalized s and the
    conditioning vector c: the skill z for skill learning, the goal for a downstream task.
    Without ``gripper`` the action is the 6-D Gaussian alone (the HRL policy's skill output)."""

    def __init__(self, hidden: tuple[int, ...], init_log_std: float, condition_dim: int = SKILL_DIM, gripper: bool = True) -> None:
        super().__init__()
        self.gripper = gripper
        self.body = mlp([OBS_DIM + condition_dim, *hidden, ARM_DIM + int(gripper)])
        self.log_std = nn.Parameter(torch.full((ARM_DIM,), float(init_log_std)))
        with torch.no_grad():  # small initial outputs: the first policy moves gently around zero
            self.body[-1].weight.mul_(0.01)
            self.body[-1].bias.zero_()

    def distribution(self, obs_n: torch.Tensor, z: torch.Tensor) -> tuple[torch.distributions.Normal, torch.distributions.Bernoulli | None]:
        out = self.body(torch.cat([obs_n, z], dim=-1))
        arm = torch.distributions.Normal(out[..., :ARM_DIM], self.log_std.exp().expand_as(out[..., :ARM_DIM]))
        gripper = torch.distributions.Bernoulli(logits=out[..., ARM_DIM]) if self.gripper else None
        return arm, gripper

    def mode(self, obs_n: torch.Tensor, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The most likely action, the same as ``distribution``'s (the Gaussian mean, the gripper's
        more likely command: 1 closes) without building the distributions, whose argument checks
        cost more than the network on one observation (the skill executor acts every control step)."""
        out = self.body(torch.cat([obs_n, z], dim=-1))
        return out[..., :ARM_DIM], (out[..., ARM_DIM] > 0).float() if self.gripper else None

    @staticmethod
    def log_prob(arm: torch.distributions.Normal, gripper: torch.distributions.Bernoulli | None, arm_action: torch.Tensor, close: torch.Tensor) -> torch.Tensor:
        log_prob = arm.log_prob(arm_action).sum(-1)
        return log_prob if gripper is None else log_prob + gripper.log_prob(close)

    @staticmethod
    def entropy(arm: torch.distributions.Normal, gripper: torch.distributions.Bernoulli | None) -> torch.Tensor:
        entropy = arm.entropy().sum(-1)
        return entropy if gripper is None else entropy + gripper.entropy()

    @staticmethod
    def to_world(arm_action: torch.Tensor, close: torch.Tensor) -> torch.Tensor:
        """World action (..., 7): clipped arm delta pose and gripper +1 (close) / -1 (open)."""
        return torch.cat([arm_action.clamp(-1.0, 1.0), (2.0 * close - 1.0).unsqueeze(-1)], dim=-1)


class Critic(nn.Module):
    """V_i(s, c) for one reward, at that reward's own scale (c: the skill z or the goal).

    The network predicts the return standardized by this critic's own running return statistics
    (``return_norm``), and ``value`` maps it back: targets of very different scales (reach returns
    in the hundreds, safety in [-100, 0], discovery ~ 0.1) are all learnt at a comfortable
    network scale while each critic still regresses its own reward's returns.
    """

    def __init__(self, hidden: tuple[int, ...], condition_dim: int = SKILL_DIM) -> None:
        super().__init__()
        self.body = mlp([OBS_DIM + condition_dim, *hidden, 1])
        self.return_norm = RunningNorm(1, clip=math.inf)

    def normalized_value(self, obs_n: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return self.body(torch.cat([obs_n, z], dim=-1)).squeeze(-1)

    def value(self, obs_n: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Value in reward units, (...,)."""
        return self.normalized_value(obs_n, z) * self.return_norm.std + self.return_norm.mean.float()


class StatePhi(nn.Module):
    """phi: R^k -> R^6, 1-Lipschitz (spectral normalization on every layer), on raw (unnormalized)
    observation fields so that ||phi(s) - phi(s')|| <= ||D (s - s')|| holds in the state's own
    units, D = diag(input_scale) (all ones: the plain state metric)."""

    def __init__(self, input_indices: torch.Tensor, hidden: tuple[int, ...], input_scale: torch.Tensor | None = None) -> None:
        super().__init__()
        self.register_buffer("input_indices", input_indices.long())
        scale = torch.ones(len(input_indices)) if input_scale is None else torch.as_tensor(input_scale, dtype=torch.float32)
        # Not persistent: the scale is the configuration's (``lift_weight``), rebuilt from it on load.
        self.register_buffer("input_scale", scale, persistent=False)
        self.net = mlp([len(input_indices), *hidden, SKILL_DIM], lipschitz=True)

    @classmethod
    def for_config(cls, config: "TrainConfig") -> "StatePhi":
        """phi over ``config.skill_input``, the cube's height weighted by ``config.lift_weight``."""
        indices = OBS.indices(list(config.skill_input))
        height = OBS.indices(["object_pos"])[2]
        scale = torch.where(torch.as_tensor(indices) == height, config.lift_weight, 1.0)
        return cls(torch.as_tensor(indices), config.phi_hidden, scale)

    def inputs(self, obs: torch.Tensor) -> torch.Tensor:
        """The scaled fields phi reads, (..., k)."""
        return obs[..., self.input_indices] * self.input_scale

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(self.inputs(obs))


def log_vmf_normalizer(kappa: torch.Tensor, dim: int = SKILL_DIM) -> torch.Tensor:
    """log C_d(kappa) = (d/2 - 1) log kappa - (d/2) log 2 pi - log I_{d/2-1}(kappa), for d = 6.

    I_2(k) = I_0(k) - (2/k) I_1(k); with the exponentially scaled Bessels, log I_2 = k + log(i0e - 2 i1e / k).
    (Valid for kappa >~ 0.5; callers keep kappa >= 1.)
    """
    if dim != 6:
        raise ValueError("log_vmf_normalizer is written for 6-D skills")
    log_i2 = kappa + torch.log(torch.special.i0e(kappa) - 2.0 * torch.special.i1e(kappa) / kappa)
    return 2.0 * torch.log(kappa) - 3.0 * math.log(2.0 * math.pi) - log_i2


class VmfDiscriminator(nn.Module):
    """DIAYN's q(z | s) for continuous skills on the sphere: a vMF whose mean direction mu(s) is
    a normalized network output and whose concentration kappa is one learned scalar in [1, 200].
    log q(z|s) = log C_6(kappa) + kappa mu(s)^T z."""

    def __init__(self, input_indices: torch.Tensor, hidden: tuple[int, ...]) -> None:
        super().__init__()
        self.register_buffer("input_indices", input_indices.long())
        self.net = mlp([len(input_indices), *hidden, SKILL_DIM])
        self.raw_kappa = nn.Parameter(torch.tensor(-3.0))  # kappa starts near 10

    @property
    def kappa(self) -> torch.Tensor:
        return 1.0 + 199.0 * torch.sigmoid(self.raw_kappa)

    def log_q(self, obs_n: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """log q(z | s) from the normalized observation (the policy's normalizer), (...,)."""
        mu = nn.functional.normalize(self.net(obs_n[..., self.input_indices]), dim=-1)
        return log_vmf_normalizer(self.kappa) + self.kappa * (mu * z).sum(-1)

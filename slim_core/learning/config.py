"""Every hyperparameter of skill learning in one typed dataclass, and the paper's variants as
small named overrides of it.

Reward terms (one short function each, in ``slim_core.rewards``):

- ``reach``     r = 1 / (||ee_pos - object_pos||^2 + reach_eps)     (Eq. 4)
- ``discovery`` r = (phi(s') - phi(s))^T z                         (Eq. 5, LSD)
- ``safety``    r = -I_train(s'): the five constraints or a cube off the table (Eq. 6)
- ``diayn``     r = log q(z | s') - log p(z)                       (DIAYN, vMF discriminator)

A critic regresses the return of its own reward: the sum of its ``rewards`` terms, each divided
by its running standard deviation when ``normalize_rewards`` is set (only ``slim_nr`` does).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass

from slim_core.layout import OBS, SKILL_DIM
from slim_core.rewards import REACH_EPS, REWARD_TERMS


@dataclass(frozen=True)
class CriticSpec:
    """One critic V_i(s, z) and the reward it learns the value of."""

    name: str
    rewards: tuple[str, ...]
    normalize_rewards: bool = False  # divide each term by its running std before summing

    def __post_init__(self) -> None:
        unknown = [r for r in self.rewards if r not in REWARD_TERMS]
        if not self.rewards or unknown:
            raise ValueError(f"critic {self.name!r}: rewards must be a non-empty subset of {REWARD_TERMS}")


SLIM_CRITICS = (CriticSpec("reach", ("reach",)), CriticSpec("discovery", ("discovery",)), CriticSpec("safety", ("safety",)))


@dataclass(frozen=True)
class TrainConfig:
    """Hyperparameters of one training run (a named variant is a small override of the defaults)."""

    name: str = "slim"
    """name of the variant, recorded in checkpoints and logs"""

    # --- the multi-critic scheme (what the paper's variants change) ---
    critics: tuple[CriticSpec, ...] = SLIM_CRITICS
    """one fully separate critic network per entry; advantages are batch-normalized then summed"""
    advantage_weights: tuple[float, ...] = ()
    """omega_i per critic; empty = all 1 (the paper)"""
    scaled_reward_sum: bool = False
    """slim_nr's weighting with separate critics: every critic's reward terms scaled to unit running
    std (as ``normalize_rewards``) and the weighted sum of the raw advantages normalized once, instead
    of each advantage normalized on its own (the paper's). An ablation between slim and slim_nr"""
    safety_lagrangian: bool = False
    """SASD: weight the safety advantage by a Lagrange multiplier adapted to keep cost <= cost_limit"""
    cost_limit: float = 0.05
    """SASD: allowed share of unsafe steps"""
    lagrange_lr: float = 0.05
    """SASD: dual ascent step on the multiplier"""

    # --- collection ---
    n_envs: int = 64
    """parallel worlds"""
    rollout_steps: int = 64
    """control steps per env per iteration (batch = n_envs * rollout_steps)"""
    skill_kappa: float = 0.0
    """vMF concentration of the skill prior; 0 = uniform on the sphere"""
    skill_segment_steps: int = 100
    """skill composition: a new skill every this many steps (2 skills per 200-step episode)"""
    overlap_update: bool = True
    """update on the last rollout while the next one is collected, on a second thread: the next
    rollout is then collected by the policy before that update (one iteration of policy lag; PPO's
    ratio is taken against the policy that collected, as always). Fills the core that sequential
    collection and update leave idle at ``--threads 1``; False: collect, then update"""
    held_start_prob: float = 0.0
    """share of training episodes that start with the cube between the closed fingers (the
    training worlds' ``WorldConfig.held_start_prob``, a grasp curriculum); evaluation always
    starts from the ready pose"""

    # --- what the policy is conditioned on and what it outputs ---
    condition_dim: int = SKILL_DIM
    """size of the conditioning input: the skill z (6) for skill learning, the goal for a downstream task"""
    gripper_action: bool = True
    """the action has a Bernoulli gripper part (low level); False: a 6-D Gaussian only (the HRL policy's skill)"""

    # --- downstream tasks (HRL and PPO from scratch; empty task = skill discovery) ---
    task: str = ""
    """'position' or 'orientation' matching; '' for skill discovery"""
    skills_path: str = ""
    """HRL: the frozen skill policy file the high-level policy drives ('' = PPO from scratch)"""
    steps_per_selection: int = 25
    """HRL: low-level steps each chosen skill runs (K)"""
    episode_steps: int = 200
    """downstream episode length in low-level steps (HRL: episode_steps / K high-level steps)"""
    success_bonus: float = 10.0
    """task reward bonus when the goal is reached (the episode then ends)"""

    # --- where a new run starts ---
    init_from: str = ""
    """a skill policy file (or run) whose actor, observation normalizer and phi a new run starts
    from (``slim train --init-from``; critics and optimizers start fresh); '' = from scratch"""

    # --- rewards ---
    reach_eps: float = REACH_EPS
    """epsilon of Eq. 4: caps r_reach at 1 / eps; smaller values reward enclosing the cube more sharply"""

    # --- phi (LSD) and the DIAYN discriminator ---
    skill_input: tuple[str, ...] = OBS.names
    """observation fields phi / the discriminator see (the full state, as the paper's LSD baseline)"""
    lift_weight: float = 1.0
    """phi sees the cube's height (object_pos z) multiplied by this: LSD's 1-Lipschitz metric then
    counts a lift as this many times a push of the same length; 1 = the plain state metric"""
    phi_hidden: tuple[int, ...] = (256, 256)
    phi_lr: float = 1e-3
    """phi / discriminator step size: 1e-4 left phi near its initialization for the first hundreds
    of iterations (discovery reward ~1e-4), with only a few steps per PPO iteration"""
    phi_epochs: int = 2
    """passes over the batch for phi / the discriminator each iteration"""
    phi_minibatches: int = 4

    # --- PPO ---
    actor_hidden: tuple[int, ...] = (256, 256)
    critic_hidden: tuple[int, ...] = (256, 256)
    """each critic's hidden layers. 128 x 128 (with ``phi_hidden``) halves the update's time but
    learnt the shipped recipe 2-5 coverage cells worse on each of 3 seeds: README, *Smaller critics and phi*"""
    init_log_std: float = -0.5
    """initial log std of the Gaussian arm action"""
    gamma: float = 0.99
    gae_lambda: float = 0.95
    learning_rate: float = 3e-4
    epochs: int = 5
    minibatches: int = 4
    clip_coef: float = 0.2
    entropy_coef: float = 0.0
    value_coef: float = 1.0
    max_grad_norm: float = 1.0
    """clipped per network, so one critic's gradient never rescales another's"""

    def __post_init__(self) -> None:
        if not self.critics:
            raise ValueError("a configuration needs at least one critic")
        if len({c.name for c in self.critics}) != len(self.critics):
            raise ValueError("critic names must be unique")
        if self.advantage_weights and len(self.advantage_weights) != len(self.critics):
            raise ValueError("advantage_weights needs one weight per critic")
        unknown = [f for f in self.skill_input if f not in OBS.names]
        if unknown:
            raise ValueError(f"unknown observation fields in skill_input: {unknown}")
        if {"discovery", "diayn"} <= set(self.reward_terms):
            raise ValueError("one skill reward per configuration: discovery (LSD) or diayn")
        if self.safety_lagrangian and "safety" not in self.critic_names:
            raise ValueError("safety_lagrangian needs a critic named 'safety'")
        if self.task not in ("", "position", "orientation"):
            raise ValueError(f"task must be '', 'position' or 'orientation', got {self.task!r}")
        if ("task" in self.reward_terms) != bool(self.task):
            raise ValueError("a downstream task needs the 'task' reward term and vice versa")
        if self.reward_terms != ("task",) and (self.condition_dim != SKILL_DIM or not self.gripper_action) and not self.task:
            raise ValueError("skill discovery conditions on z (condition_dim 6) and has a gripper action")
        if self.steps_per_selection < 1 or self.episode_steps < 1 or self.condition_dim < 1:
            raise ValueError("steps_per_selection, episode_steps and condition_dim must be >= 1")
        if self.reach_eps <= 0:
            raise ValueError("reach_eps must be positive")
        if not 0.0 <= self.held_start_prob <= 1.0:
            raise ValueError(f"held_start_prob must be in [0, 1], got {self.held_start_prob!r}")
        if self.lift_weight <= 0 or (self.lift_weight != 1.0 and "object_pos" not in self.skill_input):
            raise ValueError("lift_weight must be positive, and weighs the cube's height only where skill_input has object_pos")
        counts = ("n_envs", "rollout_steps", "skill_segment_steps", "epochs", "minibatches", "phi_epochs", "phi_minibatches")
        too_small = [name for name in counts if getattr(self, name) < 1]
        if too_small:
            raise ValueError(f"{', '.join(too_small)} must be >= 1")
        if not 0.0 < self.gamma < 1.0:  # a terminated episode's successor is valued r / (1 - gamma)
            raise ValueError(f"gamma must be in (0, 1), got {self.gamma!r}")
        if not 0.0 <= self.gae_lambda <= 1.0:
            raise ValueError(f"gae_lambda must be in [0, 1], got {self.gae_lambda!r}")
        positive = ("learning_rate", "phi_lr", "clip_coef", "max_grad_norm")
        not_positive = [name for name in positive if not getattr(self, name) > 0]
        if not_positive:
            raise ValueError(f"{', '.join(not_positive)} must be positive")
        if not 0.0 <= self.skill_kappa < math.inf:
            raise ValueError(f"skill_kappa must be finite and >= 0, got {self.skill_kappa!r}")
        if self.safety_lagrangian and self.scaled_reward_sum:
            raise ValueError("safety_lagrangian weights a normalized safety advantage: not with scaled_reward_sum")
        if self.safety_lagrangian and self.advantage_weights and self.weights[self.critic_names.index("safety")] != 1.0:
            raise ValueError("with safety_lagrangian the safety advantage's weight is the Lagrange multiplier: leave its advantage_weights entry 1")
        batch = self.n_envs * self.rollout_steps
        if batch % self.minibatches or batch % self.phi_minibatches:
            raise ValueError(f"batch {batch} must split evenly into minibatches")

    @property
    def critic_names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.critics)

    @property
    def reward_terms(self) -> tuple[str, ...]:
        """Every reward term some critic uses, in REWARD_TERMS order."""
        used = {r for c in self.critics for r in c.rewards}
        return tuple(r for r in REWARD_TERMS if r in used)

    @property
    def weights(self) -> tuple[float, ...]:
        return self.advantage_weights or (1.0,) * len(self.critics)

    def scales_rewards(self, spec: CriticSpec) -> bool:
        """Whether this critic's reward terms are divided by their running std before it sums them."""
        return spec.normalize_rewards or self.scaled_reward_sum

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> "TrainConfig":
        values = json.loads(text)
        values.setdefault("overlap_update", False)  # written before the field existed: trained sequentially
        values["critics"] = tuple(
            CriticSpec(c["name"], tuple(c["rewards"]), c["normalize_rewards"]) for c in values["critics"]
        )
        for key, value in values.items():
            if isinstance(value, list):
                values[key] = tuple(value)
        return cls(**values)


_ALL = ("reach", "discovery", "safety")

CONFIGS: dict[str, TrainConfig] = {
    # SLIM: three critics, one per reward (the paper's method).
    "slim": TrainConfig(name="slim"),
    # One critic on the plain sum of the three rewards.
    "slim_ur": TrainConfig(name="slim_ur", critics=(CriticSpec("sum", _ALL),)),
    # One critic on the sum of the rewards, each first scaled to unit running std.
    "slim_nr": TrainConfig(name="slim_nr", critics=(CriticSpec("normalized_sum", _ALL, normalize_rewards=True),)),
    # Two critics each: one reward left out.
    "slim_no_r": TrainConfig(name="slim_no_r", critics=SLIM_CRITICS[1:]),
    "slim_no_d": TrainConfig(name="slim_no_d", critics=(SLIM_CRITICS[0], SLIM_CRITICS[2])),
    "slim_no_s": TrainConfig(name="slim_no_s", critics=SLIM_CRITICS[:2]),
    # Baselines.
    "lsd": TrainConfig(name="lsd", critics=(CriticSpec("discovery", ("discovery",)),)),
    "diayn": TrainConfig(name="diayn", critics=(CriticSpec("diayn", ("diayn",)),)),
    # SASD as we reconstruct it: LSD's reward regularized by a safety critic whose advantage weight
    # is a Lagrange multiplier (constrained RL), not SLIM's fixed omega = 1.
    "sasd": TrainConfig(name="sasd", critics=SLIM_CRITICS[1:], safety_lagrangian=True),
}


def parse_overrides(assignments: list[str]) -> dict:
    """``["lr=1e-4", "skill_input=object_pos,object_quat"]`` -> typed field overrides.

    Values are read as JSON where they parse (numbers, booleans, lists), else as text; a field
    that holds a tuple takes a JSON list or a comma-separated list. ``critics`` is set by the
    named configuration, not here.
    """
    types = {f.name: f.type for f in dataclasses.fields(TrainConfig)}
    overrides: dict = {}
    for assignment in assignments:
        key, sep, text = assignment.partition("=")
        key = key.strip()
        if not sep or key not in types:
            raise ValueError(f"--set {assignment!r}: expected FIELD=VALUE with FIELD one of {', '.join(sorted(types))}")
        if key == "critics":
            raise ValueError("--set critics=...: critics come from --config (a named configuration)")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        if str(types[key]).startswith("tuple"):
            value = tuple(value) if isinstance(value, list) else tuple(v.strip() for v in str(value).split(",") if v.strip())
            element = next((t for t in (int, float) if t.__name__ in str(types[key])), None)
            if element is not None:
                try:
                    value = tuple(element(v) for v in value)
                except ValueError:
                    raise ValueError(f"--set {assignment!r}: {key} takes a list of {element.__name__}s") from None
        elif types[key] == "float" and isinstance(value, (int, float)) and not isinstance(value, bool):
            value = float(value)
        elif types[key] in ("int", "float", "bool") and type(value).__name__ != types[key]:
            raise ValueError(f"--set {assignment!r}: {key} takes a {types[key]}")
        overrides[key] = value
    return overrides


def get_config(name: str, **overrides) -> TrainConfig:
    """The named configuration, with any field overridden (e.g. ``n_envs=8``)."""
    if name not in CONFIGS:
        raise ValueError(f"unknown configuration {name!r}; choose from {', '.join(CONFIGS)}")
    return dataclasses.replace(CONFIGS[name], **overrides)

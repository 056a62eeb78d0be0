"""Multi-critic PPO for skill discovery (the paper's Algorithm 1).

One iteration, in the paper's order (``update``):

1. (the runner) sample skill sequences and collect a rollout with pi(a | s, z);
2. update phi on the rollout to maximize sum (phi(s') - phi(s))^T z  (or the DIAYN discriminator);
3. compute each reward term, then for every critic i: its reward, values, GAE advantages A_i
   and returns (each at its own reward's scale);
4. batch-normalize every A_i and sum them with weights omega_i (= 1);
5. clipped-surrogate PPO on the combined advantage; every critic regresses its own returns.
"""

from __future__ import annotations

import copy
from collections.abc import Callable

import torch
from torch import nn

from slim_core.layout import OBS, OBS_DIM
from slim_core.learning.advantages import combine_advantages, generalized_advantages
from slim_core.learning.config import TrainConfig
from slim_core.learning.networks import Actor, Critic, RunningNorm, StatePhi, VmfDiscriminator
from slim_core.learning.skills import skill_log_prob
from slim_core.learning.storage import Rollout
from slim_core.rewards import diayn_reward, discovery_reward, discovery_reward_from, reach_reward, safety_reward, terminal_value


def on_rows_and_successors(
    f: Callable[..., torch.Tensor], rows: tuple[torch.Tensor, ...], successors: tuple[torch.Tensor, ...], successor_is_next_row: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """f on every row's input and on every successor's, (T, N, ...) each, evaluating f once per
    distinct input: a successor that is the next row's own input reuses that row's value, so f runs
    on every row plus the successors that differ (the last row, episode ends, skill changes)."""
    current = f(*rows)
    successor = torch.empty_like(current)
    successor[:-1] = current[1:]
    other = ~successor_is_next_row
    successor[other] = f(*(x[other] for x in successors))
    return current, successor


def explained_variance(prediction: torch.Tensor, target: torch.Tensor) -> float:
    var = target.var()
    return float("nan") if var == 0 else float(1.0 - (target - prediction).var() / var)


class ActingPolicy:
    """pi(a | s, c) as collection samples it: the actor on normalized observations, drawing from its
    own generator. The update draws its minibatches from torch's global one, so a collection thread
    and an update thread running side by side (``TrainConfig.overlap_update``) never share a random
    stream and a run stays reproducible."""

    def __init__(self, actor: Actor, obs_norm: RunningNorm, generator: torch.Generator) -> None:
        self.actor = actor
        self.obs_norm = obs_norm
        self.generator = generator

    @torch.no_grad()
    def act(self, obs: torch.Tensor, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Sample a ~ pi(.|s, c). Returns (world action (N, 7), arm sample (N, 6), close (N,), log prob (N,));
        without a gripper action the "world action" is the raw 6-D sample (HRL: normalized into z by the task)."""
        arm_dist, gripper_dist = self.actor.distribution(self.obs_norm(obs), z)
        arm = torch.normal(arm_dist.loc, arm_dist.scale, generator=self.generator)
        if gripper_dist is None:
            return arm, arm, torch.zeros(arm.shape[:-1]), Actor.log_prob(arm_dist, None, arm, None)
        close = torch.bernoulli(gripper_dist.probs, generator=self.generator)
        return Actor.to_world(arm, close), arm, close, Actor.log_prob(arm_dist, gripper_dist, arm, close)


class MultiCriticPPO:
    """The learner: policy, one critic per configured reward, phi / discriminator, optimizers."""

    def __init__(self, config: TrainConfig) -> None:
        self.config = config
        skill_input = torch.as_tensor(OBS.indices(list(config.skill_input)))
        self.obs_norm = RunningNorm(OBS_DIM)
        self.actor = Actor(config.actor_hidden, config.init_log_std, config.condition_dim, config.gripper_action)
        self.critics = nn.ModuleDict({spec.name: Critic(config.critic_hidden, config.condition_dim) for spec in config.critics})
        terms = config.reward_terms
        self.phi = StatePhi.for_config(config) if "discovery" in terms else None
        self.discriminator = VmfDiscriminator(skill_input, config.phi_hidden) if "diayn" in terms else None
        # Running std of each term that some critic sums after normalization (slim_nr, scaled_reward_sum).
        self.reward_scales = nn.ModuleDict(
            {term: RunningNorm(1, clip=torch.inf) for spec in config.critics if config.scales_rewards(spec) for term in spec.rewards}
        )
        # fused: Adam's arithmetic in one kernel per parameter, a third of foreach's time on CPU (measured).
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=config.learning_rate, fused=True)
        # One Adam over disjoint networks: each parameter's step depends only on its own critic's loss.
        self.critic_optimizer = torch.optim.Adam(self.critics.parameters(), lr=config.learning_rate, fused=True)
        skill_model = self.phi if self.phi is not None else self.discriminator
        self.skill_optimizer = torch.optim.Adam(skill_model.parameters(), lr=config.phi_lr, fused=True) if skill_model is not None else None
        self.lagrange_multiplier = torch.tensor(0.0)  # SASD only
        # Seeded from the global stream, which the trainer seeds: the same seed, the same samples.
        sampling = torch.Generator().manual_seed(int(torch.randint(0, 2**62, ())))
        self.acting = ActingPolicy(self.actor, self.obs_norm, sampling)  # the live networks

    # --- acting -----------------------------------------------------------------------------------

    def act(self, obs: torch.Tensor, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``ActingPolicy.act`` with the current networks."""
        return self.acting.act(obs, z)

    def acting_snapshot(self) -> ActingPolicy:
        """The current policy, frozen: a copy of actor and normalizer that a collection thread can act
        with while ``update`` changes the originals (same sampling generator)."""
        return ActingPolicy(copy.deepcopy(self.actor), copy.deepcopy(self.obs_norm), self.acting.generator)

    # --- one iteration ----------------------------------------------------------------------------

    def update(self, rollout: Rollout) -> dict[str, float]:
        """Algorithm 1 after collection. Returns scalars for logging (``rewards/``, ``losses/``, ...)."""
        stats = self.update_skill_model(rollout)
        rewards = self.reward_terms(rollout)
        advantages, returns, critic_stats = self.critic_targets(rollout, rewards)
        combined = self.combined_advantage(advantages, rollout)
        stats |= critic_stats | self.ppo_update(rollout, combined, returns)
        # After the update, so that it normalizes as collection did; overlapped, the collecting
        # snapshot's normalizer is one update older (the policy lag of ``overlap_update``).
        self.obs_norm.update(rollout.obs)
        stats |= {f"rewards/{term}": float(r.mean()) for term, r in rewards.items()}
        stats["charts/safety_rate"] = float(1.0 - rollout.unsafe.mean())
        stats["charts/object_off_table_rate"] = float(rollout.object_off_table.mean())
        return stats

    def update_skill_model(self, rollout: Rollout) -> dict[str, float]:
        """Line 4: phi ascends mean (phi(s') - phi(s))^T z (LSD, Eq. 2); the DIAYN discriminator
        ascends mean log q(z | s')."""
        if self.skill_optimizer is None:
            return {}
        obs, next_obs, z = rollout.flat("obs"), rollout.flat("next_obs"), rollout.flat("skills")
        next_obs_n = self.obs_norm(next_obs) if self.discriminator is not None else None  # phi reads raw states
        objectives = []
        for _ in range(self.config.phi_epochs):
            for idx in torch.randperm(obs.shape[0]).chunk(self.config.phi_minibatches):
                if self.phi is not None:
                    objective = discovery_reward(self.phi, obs[idx], next_obs[idx], z[idx]).mean()
                else:
                    objective = self.discriminator.log_q(next_obs_n[idx], z[idx]).mean()
                self.skill_optimizer.zero_grad()
                (-objective).backward()
                self.skill_optimizer.step()
                objectives.append(objective.item())
        return {"losses/skill_objective": sum(objectives) / len(objectives)}  # over the minibatches, as losses/policy

    @torch.no_grad()
    def reward_terms(self, rollout: Rollout) -> dict[str, torch.Tensor]:
        """Every reward term the configured critics need, each (T, N)."""
        terms: dict[str, torch.Tensor] = {}
        for term in self.config.reward_terms:
            if term == "reach":
                terms[term] = reach_reward(rollout.next_obs, self.config.reach_eps)
            elif term == "safety":
                terms[term] = safety_reward(rollout.training_unsafe)
            elif term == "task":
                terms[term] = rollout.task_reward
            elif term == "discovery":
                phi_s, phi_next = on_rows_and_successors(self.phi, (rollout.obs,), (rollout.next_obs,), rollout.successor_is_next_row)
                terms[term] = discovery_reward_from(phi_s, phi_next, rollout.skills)
            elif term == "diayn":
                log_p = torch.as_tensor(skill_log_prob(rollout.skills.numpy(), self.config.skill_kappa)).float()
                log_q = self.discriminator.log_q(self.obs_norm(rollout.next_obs), rollout.skills)
                terms[term] = diayn_reward(log_q, log_p)
        return terms

    @torch.no_grad()
    def critic_rewards(self, rewards: dict[str, torch.Tensor]) -> dict[str, tuple[torch.Tensor, float]]:
        """Each critic's reward, the sum of its terms (each scaled to unit running std for slim_nr and
        ``scaled_reward_sum``), and the value of a terminated episode's successor in the same units."""
        for term, scale in self.reward_scales.items():
            scale.update(rewards[term])
        out = {}
        for spec in self.config.critics:
            scales = [float(self.reward_scales[t].std) if self.config.scales_rewards(spec) else 1.0 for t in spec.rewards]
            reward = torch.stack([rewards[t] / scale for t, scale in zip(spec.rewards, scales)]).sum(0)
            terminal = sum(terminal_value(t, self.config.gamma) / scale for t, scale in zip(spec.rewards, scales))
            out[spec.name] = (reward, terminal)
        return out

    @torch.no_grad()
    def critic_targets(
        self, rollout: Rollout, rewards: dict[str, torch.Tensor]
    ) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor], dict[str, float]]:
        """Lines 5-8: per critic, V_i(s, z), V_i(s', z'), GAE advantages and returns (T, N)."""
        obs_n, next_obs_n, same = self.obs_norm(rollout.obs), self.obs_norm(rollout.next_obs), rollout.successor_is_next_row
        advantages, returns, stats = {}, {}, {}
        for name, (reward, terminal) in self.critic_rewards(rewards).items():
            values, next_values = on_rows_and_successors(
                self.critics[name].value, (obs_n, rollout.skills), (next_obs_n, rollout.next_skills), same
            )
            advantages[name], returns[name] = generalized_advantages(
                reward, values, next_values, rollout.terminated, rollout.dones, self.config.gamma, self.config.gae_lambda, terminal
            )
            stats[f"values/{name}_explained_variance"] = explained_variance(values, returns[name])
            stats[f"values/{name}_return_mean"] = float(returns[name].mean())
        return advantages, returns, stats

    def combined_advantage(self, advantages: dict[str, torch.Tensor], rollout: Rollout) -> torch.Tensor:
        """Lines 9-11: sum_i omega_i nu(A_i) (``scaled_reward_sum``: nu(sum_i omega_i A_i)). SASD instead
        weights the safety advantage by its Lagrange multiplier lambda (dual ascent on mean cost -
        cost_limit) and divides by 1 + lambda."""
        weights = dict(zip(self.config.critic_names, self.config.weights))
        if self.config.safety_lagrangian:
            cost = float(rollout.training_unsafe.mean())
            self.lagrange_multiplier = (self.lagrange_multiplier + self.config.lagrange_lr * (cost - self.config.cost_limit)).clamp(min=0.0)
            weights["safety"] = float(self.lagrange_multiplier)
        combined = combine_advantages(list(advantages.values()), [weights[name] for name in advantages],
                                      each=not self.config.scaled_reward_sum)
        if self.config.safety_lagrangian:
            combined = combined / (1.0 + float(self.lagrange_multiplier))
        return combined

    def ppo_update(self, rollout: Rollout, advantage: torch.Tensor, returns: dict[str, torch.Tensor]) -> dict[str, float]:
        """Line 12: clipped-surrogate PPO on the combined advantage; each critic regresses its own
        returns (standardized by its own return statistics)."""
        cfg = self.config
        obs_n, z = self.obs_norm(rollout.flat("obs")), rollout.flat("skills")
        arm, close, old_log_prob = rollout.flat("arm_actions"), rollout.flat("gripper_actions"), rollout.flat("log_probs")
        advantage = advantage.reshape(-1)
        targets = {}
        for name, ret in returns.items():
            self.critics[name].return_norm.update(ret.reshape(-1, 1))
            norm = self.critics[name].return_norm
            targets[name] = (ret.reshape(-1) - norm.mean.float()) / norm.std
        sums: dict[str, float] = {}
        n_minibatches = 0
        for _ in range(cfg.epochs):
            for idx in torch.randperm(advantage.shape[0]).chunk(cfg.minibatches):
                mb_obs_n, mb_z = obs_n[idx], z[idx]  # gathered once for the actor and every critic
                arm_dist, gripper_dist = self.actor.distribution(mb_obs_n, mb_z)
                log_ratio = Actor.log_prob(arm_dist, gripper_dist, arm[idx], close[idx]) - old_log_prob[idx]
                ratio = log_ratio.exp()
                # Clipped surrogate: maximize min(ratio * A, clip(ratio) * A).
                surrogate = torch.minimum(ratio * advantage[idx], ratio.clamp(1 - cfg.clip_coef, 1 + cfg.clip_coef) * advantage[idx])
                policy_loss = -surrogate.mean()
                entropy = Actor.entropy(arm_dist, gripper_dist).mean()
                value_losses = {
                    name: 0.5 * (critic.normalized_value(mb_obs_n, mb_z) - targets[name][idx]).square().mean()
                    for name, critic in self.critics.items()
                }
                loss = policy_loss - cfg.entropy_coef * entropy + cfg.value_coef * sum(value_losses.values())
                self.actor_optimizer.zero_grad()
                self.critic_optimizer.zero_grad()
                loss.backward()
                for network in (self.actor, *self.critics.values()):
                    nn.utils.clip_grad_norm_(network.parameters(), cfg.max_grad_norm)
                self.actor_optimizer.step()
                self.critic_optimizer.step()
                with torch.no_grad():
                    step_stats = {
                        "losses/policy": policy_loss.item(),
                        "losses/entropy": entropy.item(),
                        "losses/approx_kl": ((ratio - 1) - log_ratio).mean().item(),
                        "losses/clip_fraction": ((ratio - 1).abs() > cfg.clip_coef).float().mean().item(),
                    } | {f"losses/value_{name}": v.item() for name, v in value_losses.items()}
                for key, value in step_stats.items():
                    sums[key] = sums.get(key, 0.0) + value
                n_minibatches += 1
        stats = {key: value / n_minibatches for key, value in sums.items()}
        stats["losses/action_std"] = self.actor.log_std.exp().mean().item()
        if cfg.safety_lagrangian:
            stats["losses/lagrange_multiplier"] = float(self.lagrange_multiplier)
        return stats

    # --- checkpoints ------------------------------------------------------------------------------

    def modules(self) -> dict[str, nn.Module]:
        named = {"obs_norm": self.obs_norm, "actor": self.actor, "critics": self.critics, "reward_scales": self.reward_scales}
        if self.phi is not None:
            named["phi"] = self.phi
        if self.discriminator is not None:
            named["discriminator"] = self.discriminator
        return named

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        named = {"actor": self.actor_optimizer, "critics": self.critic_optimizer}
        if self.skill_optimizer is not None:
            named["skill_model"] = self.skill_optimizer
        return named

    def state_dict(self) -> dict:
        return {
            "modules": {name: m.state_dict() for name, m in self.modules().items()},
            "optimizers": {name: o.state_dict() for name, o in self.optimizers().items()},
            "lagrange_multiplier": self.lagrange_multiplier.clone(),
            "sampling_rng": self.acting.generator.get_state(),
        }

    def load_state_dict(self, state: dict) -> None:
        for name, module in self.modules().items():
            module.load_state_dict(state["modules"][name])
        for name, optimizer in self.optimizers().items():
            optimizer.load_state_dict(state["optimizers"][name])
        self.lagrange_multiplier = state["lagrange_multiplier"].clone()
        if "sampling_rng" in state:  # checkpoints before 2026-12-18 sampled from the global stream
            self.acting.generator.set_state(state["sampling_rng"])

"""The training loop: collect, update, log, checkpoint; with a progress bar and resume.

Threads: the world steps its envs on MuJoCo's C thread pool (``world_threads`` threads, GIL
released; ``threads`` unless given) and torch runs the networks on ``threads`` threads. Acting on 64
observations runs on ONE torch thread (measured on 2 cores, a second torch thread competing with
MuJoCo's pool made one 64 x 256 x 256 forward pass 30x slower: 26 ms vs 0.8 ms). Sequentially
(``overlap_update=False``) collection and update alternate. With ``TrainConfig.overlap_update`` (the
default) the update of rollout k runs on a second Python thread while rollout k+1 is collected by a
frozen copy of the policy before that update. MuJoCo's pool shares the cores with the update thread
well, where a second torch thread does not (measured on 2 cores: the world on both and the update
on one torch thread trained 6-18 % faster than one core each, idle or beside one or two busy
processes; README, Learning *Speed*).

Resume: a checkpoint holds the learner (networks, normalizers, optimizers), the skill schedule,
counters and every random state. The MuJoCo states of the envs are not stored: a resumed run
restarts all episodes, reseeded from (seed, iteration), so it continues the same learning run
but not bit-for-bit the same trajectories as an uninterrupted one.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from slim_core.learning.algorithm import ActingPolicy, MultiCriticPPO
from slim_core.learning.checkpoint import load_checkpoint, save_checkpoint
from slim_core.learning.config import TrainConfig
from slim_core.learning.logger import RunLogger
from slim_core.learning.policy import SkillPolicy
from slim_core.learning.skills import SkillSchedule
from slim_core.learning.storage import Rollout
from slim_core.rewards import reach_reward
from slim_core.world import PandaWorld, WorldConfig


@dataclass
class Budget:
    """When to stop: whichever limit comes first (None = no limit)."""

    env_steps: int | None = None
    minutes: float | None = None

    def __post_init__(self) -> None:
        if self.env_steps is None and self.minutes is None:
            raise ValueError("give a step budget, a wall-time budget, or both")
        if (self.env_steps is not None and self.env_steps <= 0) or (self.minutes is not None and self.minutes <= 0):
            raise ValueError("budgets must be positive")


def _progress_bar(budget: Budget, env_steps: int, name: str, disable: bool) -> tqdm:
    """Percentage and ETA of the budget: env steps when a step budget is given, else seconds."""
    if budget.env_steps is not None:
        return tqdm(total=budget.env_steps, initial=min(env_steps, budget.env_steps), unit="step", unit_scale=True, disable=disable, desc=name)
    return tqdm(total=round(60 * budget.minutes), unit="s", disable=disable, desc=f"{name} (time budget)",
                bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} s [{elapsed}<{remaining}{postfix}]")


class SkillCollector:
    """Algorithm 1, lines 2-3: sampled skill sequences (composition) rolled out in ``PandaWorld``.

    The trainer's collection for skill discovery; ``slim_core.control.hrl.GoalCollector`` is the
    downstream tasks' one. Both fill a ``Rollout`` and keep their own episode state.
    """

    def __init__(self, config: TrainConfig, seed: int, threads: int, world_config: WorldConfig | None, rng: np.random.Generator) -> None:
        self.config = config
        world_config = replace(world_config or WorldConfig(), held_start_prob=config.held_start_prob)
        self.world = PandaWorld(world_config, n_envs=config.n_envs, seed=seed, n_threads=threads)
        self.schedule = SkillSchedule(config.n_envs, config.skill_segment_steps, rng, config.skill_kappa)
        self.obs = torch.from_numpy(self.world.reset(seed)).float()
        self.episode_reach = np.zeros(config.n_envs)  # running sums of the current episodes

    def collect(self, policy: ActingPolicy, rollout: Rollout) -> dict[str, float]:
        finished_reach: list[np.ndarray] = []
        for t in range(rollout.steps):
            z = torch.from_numpy(self.schedule.skills).float()
            action, arm, close, log_prob = policy.act(self.obs, z)
            result = self.world.step(action.double().numpy())
            done = result.terminated | result.truncated
            self.schedule.advance(done)
            # The skill paired with s_{t+1} for bootstrapping: the next one if the episode goes on.
            next_z = torch.where(torch.from_numpy(done)[:, None], z, torch.from_numpy(self.schedule.skills).float())
            rollout.insert(
                t,
                obs=self.obs,
                skills=z,
                next_obs=torch.from_numpy(result.final_obs).float(),
                next_skills=next_z,
                arm_actions=arm,
                gripper_actions=close,
                log_probs=log_prob,
                unsafe=torch.from_numpy(result.unsafe).float(),
                object_off_table=torch.from_numpy(result.object_off_table).float(),
                terminated=torch.from_numpy(result.terminated).float(),
                truncated=torch.from_numpy(result.truncated).float(),
            )
            self.episode_reach += reach_reward(result.final_obs, self.config.reach_eps)
            if done.any():
                finished_reach.append(self.episode_reach[done].copy())
                self.episode_reach[done] = 0.0
            self.obs = torch.from_numpy(result.obs).float()
        stats = {"charts/episodes": float(sum(len(f) for f in finished_reach))}
        if finished_reach:
            stats["charts/episode_reach_return"] = float(np.concatenate(finished_reach).mean())
        stats["charts/terminated_rate"] = float(rollout.terminated.sum() / max(1.0, float(rollout.dones.sum())))
        return stats

    def env_steps(self, rollout: Rollout) -> int:
        """World control steps one rollout took."""
        return rollout.steps * rollout.n_envs

    def state_dict(self) -> dict:
        return {"schedule": self.schedule.state_dict()}

    def load_state_dict(self, state: dict, restart_seed: int) -> None:
        """Restore the skill schedule; every episode restarts from a reset reseeded by ``restart_seed``."""
        self.schedule.load_state_dict(state["schedule"])
        self.obs = torch.from_numpy(self.world.reset(seed=restart_seed)).float()
        self.schedule.steps_in_segment[:] = 0
        self.episode_reach[:] = 0.0


class _UpdateThread(threading.Thread):
    """``algorithm.update(rollout)`` on its own thread; ``result`` re-raises what it raised."""

    def __init__(self, algorithm: MultiCriticPPO, rollout: Rollout) -> None:
        super().__init__(name="slim-update", daemon=True)
        self.algorithm, self.rollout = algorithm, rollout
        self.seconds = 0.0
        self._stats: dict[str, float] | None = None
        self._error: BaseException | None = None

    def run(self) -> None:
        start = time.perf_counter()
        try:
            self._stats = self.algorithm.update(self.rollout)
        except BaseException as error:  # handed to the training thread by result()
            self._error = error
        self.seconds = time.perf_counter() - start

    @property
    def succeeded(self) -> bool:
        return self._stats is not None

    def result(self) -> dict[str, float]:
        if self._error is not None:
            raise self._error
        return self._stats


class Trainer:
    def __init__(
        self,
        config: TrainConfig,
        out_dir: str | Path,
        seed: int = 0,
        threads: int = 2,
        world_config: WorldConfig | None = None,
        checkpoint_every: int = 50,
        collector: type = SkillCollector,
        world_threads: int | None = None,
    ) -> None:
        torch.manual_seed(seed)
        self.threads = threads
        self.config = config
        self.seed = seed
        self.out_dir = Path(out_dir)
        self.checkpoint_every = checkpoint_every
        self.algorithm = MultiCriticPPO(config)
        self.rng = np.random.default_rng(seed)
        self.collector = collector(config, seed, world_threads or threads, world_config, self.rng)
        self.rollout = Rollout.empty(config.rollout_steps, config.n_envs, config.condition_dim)
        # overlap_update: a second buffer, and the rollout collected but not yet learnt from with its
        # collection scalars (lost at the session's end: a resume restarts the episodes anyway).
        self._spare_rollout = Rollout.empty(config.rollout_steps, config.n_envs, config.condition_dim) if config.overlap_update else None
        self._pending: tuple[Rollout, dict[str, float]] | None = None
        self.iteration = 0
        self.env_steps = 0
        self.wall_seconds = 0.0  # training time summed over every session of this run
        self.logger: RunLogger | None = None

    @property
    def world(self) -> PandaWorld:
        return self.collector.world

    # --- collection -------------------------------------------------------------------------------

    def collect(self) -> dict[str, float]:
        """Fill the rollout with T steps of every env (acting on one torch thread: see the module docstring)."""
        torch.set_num_threads(1)
        return self.collector.collect(self.algorithm.acting, self.rollout)

    def train_iteration(self) -> dict[str, float]:
        """Collect and update once: one after the other, or (``overlap_update``) this iteration's
        update beside the next iteration's collection. Counts the env steps learnt from."""
        start = time.perf_counter()
        stats, collect_s, update_s = self._overlapped_iteration() if self.config.overlap_update else self._sequential_iteration()
        done = time.perf_counter()
        batch = self._count_learnt()
        self.wall_seconds += done - start
        stats |= {
            "perf/steps_per_s": batch / (done - start),
            "perf/collect_s": collect_s,
            "perf/update_s": update_s,
            "perf/wall_minutes": self.wall_seconds / 60.0,
            "charts/iteration": float(self.iteration),
        }
        return stats

    def _count_learnt(self) -> int:
        """Count the rollout just learnt from (``self.rollout``); returns its env steps."""
        batch = self.collector.env_steps(self.rollout)
        self.iteration += 1
        self.env_steps += batch
        return batch

    def _sequential_iteration(self) -> tuple[dict[str, float], float, float]:
        start = time.perf_counter()
        stats = self.collect()
        collected = time.perf_counter()
        torch.set_num_threads(self.threads)
        stats |= self.algorithm.update(self.rollout)
        return stats, collected - start, time.perf_counter() - collected

    def _overlapped_iteration(self) -> tuple[dict[str, float], float, float]:
        """Update on the pending rollout (collected one iteration ago) while the next one is
        collected by the policy as it was before this update. The first iteration of a session
        collects its rollout first."""
        torch.set_num_threads(self.threads)  # process-wide: set once, before the update thread starts
        if self._pending is None:
            self._pending = (self.rollout, self.collector.collect(self.algorithm.acting, self.rollout))
        rollout, stats = self._pending
        spare = self._spare_rollout
        before_update = self.algorithm.acting_snapshot()  # taken before the update thread can change a weight
        update = _UpdateThread(self.algorithm, rollout)
        update.start()
        try:
            start = time.perf_counter()
            next_stats = self.collector.collect(before_update, spare)
            collect_s = time.perf_counter() - start
        except BaseException:  # Ctrl-C reaches this thread only: the update runs to its end,
            update.join()  # and the checkpoint saved next has learnt from its rollout
            if update.succeeded:
                self._count_learnt()
            raise
        update.join()
        self._pending, self._spare_rollout, self.rollout = (spare, next_stats), rollout, spare
        return stats | update.result(), collect_s, update.seconds

    # --- the loop ---------------------------------------------------------------------------------

    def train(self, budget: Budget, progress: bool = True) -> dict[str, float]:
        """Train until the budget is spent (the step budget counts the whole run, resumed
        sessions included; the wall-time budget counts this session). Returns the last scalars."""
        self.logger = self.logger or RunLogger(self.out_dir, keep_through=self.env_steps)
        session_start = time.perf_counter()
        stats: dict[str, float] = {}
        bar = _progress_bar(budget, self.env_steps, self.config.name, disable=not progress)
        try:
            while True:
                elapsed = time.perf_counter() - session_start
                if budget.env_steps is not None and self.env_steps >= budget.env_steps:
                    break
                if budget.minutes is not None and elapsed >= 60.0 * budget.minutes:
                    break
                stats = self.train_iteration()
                self.logger.log(self.env_steps, stats)
                # The bar counts whichever budget binds: env steps, or seconds of a time budget.
                bar.update(self.env_steps - bar.n if budget.env_steps is not None else round(time.perf_counter() - session_start) - bar.n)
                bar.set_postfix_str(self._summary(stats))
                if self.iteration % self.checkpoint_every == 0:
                    self.save()
        finally:
            bar.close()
            self.save()
            self.logger.close()
            self.logger = None
        return stats

    def _summary(self, stats: dict[str, float]) -> str:
        parts = [f"{self.env_steps / 1e6:.2f}M steps", f"{stats['perf/steps_per_s']:.0f} st/s"]
        parts += [f"{key.split('/')[1]} {value:.3g}" for key, value in stats.items() if key.startswith("rewards/")]
        parts.append(f"safe {stats['charts/safety_rate']:.3f}")
        return ", ".join(parts)

    def warm_start(self, policy: SkillPolicy) -> None:
        """Start this new run from a trained policy: its actor and observation normalizer, and its
        phi where both learn one on the same observation fields (the height weight is this run's
        ``lift_weight``). Critics, optimizers and counters stay fresh."""
        if self.iteration:
            raise ValueError("warm_start starts a new run; this one has trained already")
        try:
            self.algorithm.actor.load_state_dict(policy.actor.state_dict())
        except RuntimeError:
            raise ValueError(f"{policy.description}: its actor does not fit this configuration's (actor_hidden, condition_dim, gripper_action)") from None
        self.algorithm.obs_norm.load_state_dict(policy.obs_norm.state_dict())
        if self.algorithm.phi is not None and policy.phi is not None and tuple(policy.config.skill_input) == tuple(self.config.skill_input):
            if tuple(policy.config.phi_hidden) != tuple(self.config.phi_hidden):
                sizes = ",".join(map(str, policy.config.phi_hidden))
                raise ValueError(f"{policy.description}: its phi has hidden layers ({sizes}), this configuration's "
                                 f"{tuple(self.config.phi_hidden)}: add --set phi_hidden={sizes}")
            self.algorithm.phi.load_state_dict(policy.phi.module.state_dict())

    # --- checkpoints ------------------------------------------------------------------------------

    def policy(self) -> SkillPolicy:
        description = f"{self.config.name} policy, {self.env_steps} env steps ({self.wall_seconds / 60:.1f} min), seed {self.seed}"
        return SkillPolicy(self.algorithm.actor, self.algorithm.obs_norm, self.config, description, self.algorithm.phi)

    def state_dict(self) -> dict:
        return {
            "config": self.config.to_json(),
            "seed": self.seed,
            "iteration": self.iteration,
            "env_steps": self.env_steps,
            "wall_seconds": self.wall_seconds,
            "learner": self.algorithm.state_dict(),
            **self.collector.state_dict(),
            "numpy_rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "policy": self.policy().state_dict(),
        }

    def save(self) -> Path:
        return save_checkpoint(self.state_dict(), self.out_dir / "checkpoint.pt")

    def load_state_dict(self, state: dict) -> None:
        if TrainConfig.from_json(state["config"]) != self.config:
            raise ValueError("checkpoint was written by a different configuration")
        self.seed = int(state["seed"])
        self.iteration = int(state["iteration"])
        self.env_steps = int(state["env_steps"])
        self.wall_seconds = float(state["wall_seconds"])
        self.algorithm.load_state_dict(state["learner"])
        self.rng.bit_generator.state = state["numpy_rng"]
        torch.set_rng_state(state["torch_rng"])
        # Episodes restart (see the module docstring), reseeded so a resume is reproducible.
        self.collector.load_state_dict(state, restart_seed=self.seed * 1_000_003 + self.iteration)
        self._pending = None

    @classmethod
    def resume(
        cls, run_dir: str | Path, threads: int = 2, world_config: WorldConfig | None = None, checkpoint_every: int = 50,
        collector: type = SkillCollector, world_threads: int | None = None,
    ) -> "Trainer":
        state = load_checkpoint(Path(run_dir) / "checkpoint.pt")
        trainer = cls(TrainConfig.from_json(state["config"]), run_dir, int(state["seed"]), threads, world_config, checkpoint_every, collector, world_threads)
        trainer.load_state_dict(state)
        return trainer

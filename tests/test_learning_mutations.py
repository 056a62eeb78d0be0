"""Guards against the quiet bugs of an RL loop, each a mutation that once slipped through:
the bootstrap observation and skill at episode ends, the direction of phi's objective, the
observation normalizer's update, and truncation excluding termination."""

from __future__ import annotations

import numpy as np
import torch

from slim_core.layout import OBS
from slim_core.learning.advantages import generalized_advantages
from slim_core.learning.algorithm import MultiCriticPPO
from slim_core.learning.config import get_config
from slim_core.learning.runner import Trainer
from slim_core.learning.storage import Rollout
from slim_core.rewards import discovery_reward
from slim_core.world import PandaWorld, WorldConfig
from slim_core.world import model as panda

TINY = dict(n_envs=4, rollout_steps=8, minibatches=2, phi_minibatches=2, epochs=1)


def _trainer_recording_final_obs(tmp_path, **overrides):
    """A tiny trainer whose world also keeps every step's final_obs (the world itself is real)."""
    trainer = Trainer(get_config("slim", **TINY, **overrides), tmp_path, seed=0, threads=1, world_config=WorldConfig(episode_steps=3))
    finals: list[np.ndarray] = []
    step = trainer.world.step

    def recording_step(actions):
        result = step(actions)
        finals.append(result.final_obs.copy())
        return result

    trainer.world.step = recording_step
    return trainer, finals


def test_next_obs_is_the_final_observation_not_the_reset_one(tmp_path):
    trainer, finals = _trainer_recording_final_obs(tmp_path)
    trainer.collect()
    r = trainer.rollout
    torch.testing.assert_close(r.next_obs, torch.from_numpy(np.stack(finals)).float())
    done = r.dones[:-1].bool()
    assert done.any()
    # Where an episode ended, the next row's obs is the reset state, which next_obs must not be;
    # elsewhere they are the same state.
    assert not torch.allclose(r.next_obs[:-1][done], r.obs[1:][done])
    torch.testing.assert_close(r.next_obs[:-1][~done], r.obs[1:][~done])


def test_next_skill_is_the_following_segments_skill_except_at_episode_ends(tmp_path):
    trainer, _ = _trainer_recording_final_obs(tmp_path, skill_segment_steps=2)
    trainer.collect()
    r = trainer.rollout
    done = r.dones[:-1].bool()
    torch.testing.assert_close(r.next_skills[:-1][~done], r.skills[1:][~done])
    torch.testing.assert_close(r.next_skills[:-1][done], r.skills[:-1][done])
    # Segment switches inside an episode happen (steps 2 of 3), so the first check has teeth.
    switched = (r.skills[1:] != r.skills[:-1]).any(-1) & ~done
    assert switched.any()


def test_phi_ascends_the_lsd_objective():
    config = get_config("slim", n_envs=8, rollout_steps=32, minibatches=2, phi_minibatches=2, phi_epochs=4)
    algo = MultiCriticPPO(config)
    g = torch.Generator().manual_seed(0)
    r = Rollout.empty(32, 8)
    r.obs.copy_(torch.randn(r.obs.shape, generator=g))
    z = torch.nn.functional.normalize(torch.randn(r.skills.shape, generator=g), dim=-1)
    r.skills.copy_(z)
    # The cube moves along the first three skill coordinates: displacement that phi can align with z.
    r.next_obs.copy_(r.obs)
    r.next_obs[..., OBS["object_pos"]] += 0.05 * z[..., :3]
    with torch.no_grad():
        before = float(discovery_reward(algo.phi, r.obs, r.next_obs, r.skills).mean())
    algo.update_skill_model(r)
    with torch.no_grad():
        after = float(discovery_reward(algo.phi, r.obs, r.next_obs, r.skills).mean())
    assert after > before + 1e-3, (before, after)


def test_the_update_feeds_the_observation_normalizer():
    algo = MultiCriticPPO(get_config("slim", **TINY))
    g = torch.Generator().manual_seed(1)
    r = Rollout.empty(8, 4)
    r.obs.copy_(3.0 + 2.0 * torch.randn(r.obs.shape, generator=g))
    r.next_obs.copy_(r.obs)
    r.skills.copy_(torch.nn.functional.normalize(torch.randn(r.skills.shape, generator=g), dim=-1))
    r.next_skills.copy_(r.skills)
    algo.update(r)
    flat = r.obs.reshape(-1, r.obs.shape[-1]).double()
    torch.testing.assert_close(algo.obs_norm.mean, flat.mean(0), atol=1e-3, rtol=0)
    torch.testing.assert_close(algo.obs_norm.var, flat.var(0, unbiased=False), atol=1e-2, rtol=1e-3)


def test_a_cube_falling_off_at_the_time_limit_terminates_and_is_not_truncated():
    world = PandaWorld(WorldConfig(episode_steps=1), n_envs=2, seed=0, n_threads=1)
    world.reset(0)
    poses = world.object_poses()
    # World 0: the cube beyond the table's +x edge, in the air; world 1 untouched.
    poses[0, 0, :3] = (panda.TABLE_CENTER_XY[0] + panda.TABLE_HALF[0] + 0.2, 0.0, panda.TABLE_TOP + 0.1)
    world.set_object_poses(np.array([0]), poses[:1])
    result = world.step(np.zeros((2, 7)))
    assert result.object_off_table.tolist() == [True, False]
    assert result.terminated.tolist() == [True, False]
    assert result.truncated.tolist() == [False, True]


def test_metrics_csv_has_a_column_for_every_key_ever_logged(tmp_path):
    import csv

    from slim_core.learning.logger import RunLogger

    logger = RunLogger(tmp_path)
    logger.log(10, {"rewards/reach": 1.0})
    logger.log(20, {"rewards/reach": 2.0, "charts/episode_reach_return": 7.0})  # appears late
    logger.log(30, {"charts/episode_reach_return": 8.0})
    logger.close()
    with open(tmp_path / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["env_steps"] for r in rows] == ["10", "20", "30"]
    assert [r["charts/episode_reach_return"] for r in rows] == ["", "7.0", "8.0"]
    assert [r["rewards/reach"] for r in rows] == ["1.0", "2.0", ""]
    resumed = RunLogger(tmp_path, keep_through=30)  # a resumed run appends under the same header
    resumed.log(40, {"rewards/reach": 4.0})
    resumed.close()
    with open(tmp_path / "metrics.csv", newline="") as f:
        assert [r["rewards/reach"] for r in csv.DictReader(f)] == ["1.0", "2.0", "", "4.0"]
    # Killed after logging step 40 with its last checkpoint at 20: the resume trains 30 and 40
    # again, and their first rows go, so env_steps never runs backwards.
    after_kill = RunLogger(tmp_path, keep_through=20)
    after_kill.log(30, {"rewards/reach": 3.5})
    after_kill.close()
    with open(tmp_path / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["env_steps"] for r in rows] == ["10", "20", "30"] and rows[-1]["rewards/reach"] == "3.5"
    assert list(rows[0]) == ["env_steps", "rewards/reach", "charts/episode_reach_return"]  # the header stays


def test_critic_targets_value_every_successor_it_reuses_exactly(tmp_path):
    """critic_targets evaluates V(s', z') only where the successor is not the next row's input;
    its targets must equal those of evaluating V on every successor (episode ends and skill
    switches both occur in this rollout)."""
    trainer, _ = _trainer_recording_final_obs(tmp_path, skill_segment_steps=2)
    trainer.collect()
    r, algo = trainer.rollout, trainer.algorithm
    rewards = algo.reward_terms(r)
    advantages, returns, _ = algo.critic_targets(r, rewards)
    obs_n, next_obs_n = algo.obs_norm(r.obs), algo.obs_norm(r.next_obs)
    assert r.dones[:-1].any() and ((r.skills[1:] != r.skills[:-1]).any(-1) & ~r.dones[:-1].bool()).any()
    for name, (reward, terminal) in algo.critic_rewards(rewards).items():
        critic = algo.critics[name]
        with torch.no_grad():
            expected, _ = generalized_advantages(reward, critic.value(obs_n, r.skills), critic.value(next_obs_n, r.next_skills),
                                                 r.terminated, r.dones, algo.config.gamma, algo.config.gae_lambda, terminal)
        torch.testing.assert_close(advantages[name], expected)

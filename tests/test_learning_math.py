"""The learner's maths against hand-worked numbers: GAE, advantage normalization and sum,
critic independence, phi's Lipschitz bound, the vMF prior and the DIAYN vMF head."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch
from scipy import special, stats

from slim_core.layout import OBS, OBS_DIM
from slim_core.learning.advantages import batch_normalize, combine_advantages, generalized_advantages
from slim_core.learning.algorithm import MultiCriticPPO
from slim_core.rewards import discovery_reward, terminal_value
from slim_core.learning.config import get_config
from slim_core.learning.networks import StatePhi, log_vmf_normalizer
from slim_core.learning.skills import SkillSchedule, sample_skills, skill_log_prob
from slim_core.learning.storage import Rollout


def test_gae_hand_computed_with_termination_truncation_and_rollout_end():
    gamma, lam = 0.5, 0.5  # gamma * lam = 0.25
    # env 0: steps 0-1 one episode cut by the time limit at t=1 (truncated, V(final_obs) = 10),
    #        steps 2-3 a second episode that terminates at t=3 (its bootstrap value 4 must be ignored).
    # env 1: one episode running past the rollout end: bootstrapped from V(s_4) = 2 at t=3.
    rewards = torch.tensor([[1.0, 0.0], [2.0, 0.0], [3.0, 0.0], [4.0, 1.0]])
    values = torch.tensor([[0.5, 0.0], [1.0, 0.0], [1.5, 0.0], [2.0, 0.0]])
    next_values = torch.tensor([[1.0, 0.0], [10.0, 0.0], [2.0, 0.0], [4.0, 2.0]])
    terminated = torch.tensor([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [1.0, 0.0]])
    dones = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [1.0, 0.0]])
    adv, ret = generalized_advantages(rewards, values, next_values, terminated, dones, gamma, lam)
    # env 0, t=3: delta = 4 + 0.5 * 0 * 4 - 2 = 2 (terminated: no bootstrap);    A = 2
    #        t=2: delta = 3 + 0.5 * 2 - 1.5 = 2.5;                               A = 2.5 + 0.25 * 2 = 3
    #        t=1: delta = 2 + 0.5 * 10 - 1 = 6 (truncated: bootstrap V(final));  A = 6 (recursion stops)
    #        t=0: delta = 1 + 0.5 * 1 - 0.5 = 1;                                 A = 1 + 0.25 * 6 = 2.5
    # env 1, t=3: delta = 1 + 0.5 * 2 - 0 = 2; then A = 0.25 * A_next: 0.5, 0.125, 0.03125
    expected_adv = torch.tensor([[2.5, 0.03125], [6.0, 0.125], [3.0, 0.5], [2.0, 2.0]])
    torch.testing.assert_close(adv, expected_adv)
    # returns = A + V: 3, 7, 4.5, 4 for env 0
    torch.testing.assert_close(ret, expected_adv + values)
    torch.testing.assert_close(ret[:, 0], torch.tensor([3.0, 7.0, 4.5, 4.0]))


def test_a_terminated_step_bootstraps_from_the_terms_terminal_value():
    gamma, lam = 0.5, 0.5
    # One env, two steps: t=0 goes on, t=1 terminates (cube off the table) with V(final) = 3 ignored.
    rewards = torch.tensor([[0.0], [-1.0]])
    values = torch.tensor([[-1.0], [-2.0]])
    next_values = torch.tensor([[-2.0], [3.0]])
    terminated = dones = torch.tensor([[0.0], [1.0]])
    # safety's terminal value: -1 / (1 - 0.5) = -2 (unsafe forever).
    # t=1: delta = -1 + 0.5 * (-2) - (-2) = 0;           A = 0
    # t=0: delta = 0 + 0.5 * (-2) - (-1) = 0;            A = 0 + 0.25 * 0 = 0
    adv, ret = generalized_advantages(rewards, values, next_values, terminated, dones, gamma, lam, terminal_value("safety", gamma))
    torch.testing.assert_close(adv, torch.zeros(2, 1))
    torch.testing.assert_close(ret, torch.tensor([[-1.0], [-2.0]]))
    assert terminal_value("safety", 0.99) == pytest.approx(-100.0)
    assert terminal_value("reach", 0.99) == terminal_value("discovery", 0.99) == 0.0


def test_knocking_the_cube_off_never_raises_a_critics_return():
    """Two hand-made episodes from the same state under the slim learner's own targets: one stays
    safe for its 4 steps, one knocks the cube off at step 2 (unsafe, terminated). With V = 0 and
    lambda = 1 the returns are the discounted reward sums, so the comparison is exact."""
    algo = MultiCriticPPO(get_config("slim", n_envs=2, rollout_steps=4, minibatches=2, phi_minibatches=2, gae_lambda=1.0))
    r = Rollout.empty(4, 2)
    r.skills[:] = torch.nn.functional.normalize(torch.ones(6), dim=0)
    r.next_skills[:] = r.skills
    r.object_off_table[1, 1] = 1.0
    r.terminated[1, 1] = 1.0
    r.truncated[3, 0] = 1.0  # env 0's episode reaches its time limit at t=3
    r.truncated[3, 1] = 1.0  # env 1 is a new episode from t=2
    for critic in algo.critics.values():  # V == 0 everywhere
        torch.nn.init.zeros_(critic.body[-1].weight)
        torch.nn.init.zeros_(critic.body[-1].bias)
    rewards = {"reach": torch.zeros(4, 2), "discovery": torch.zeros(4, 2), "safety": -r.training_unsafe}
    _, returns, _ = algo.critic_targets(r, rewards)
    # safe episode: 0; knocked off at t=1: -1 + gamma * (-1 / (1 - gamma)) = -1 / (1 - gamma) = -100 at t=1.
    assert float(returns["safety"][0, 0]) == pytest.approx(0.0)
    assert float(returns["safety"][1, 1]) == pytest.approx(-100.0, rel=1e-5)
    assert float(returns["safety"][0, 1]) == pytest.approx(0.99 * -100.0, rel=1e-5)
    for name in ("reach", "discovery"):
        assert float(returns[name][0, 1]) <= float(returns[name][0, 0])


def test_batch_normalization_and_sum_of_advantages():
    a = torch.tensor([1.0, 2.0, 3.0, 4.0])
    b = torch.tensor([10.0, 10.0, 10.0, 30.0])
    # a: mean 2.5, population std sqrt((2.25 + 0.25 + 0.25 + 2.25) / 4) = sqrt(1.25) = 1.1180
    torch.testing.assert_close(batch_normalize(a), torch.tensor([-1.5, -0.5, 0.5, 1.5]) / math.sqrt(1.25))
    # b: mean 15, std sqrt((25 * 3 + 225) / 4) = sqrt(75) = 8.6603 -> (-5, -5, -5, 15) / 8.6603
    nb = torch.tensor([-5.0, -5.0, -5.0, 15.0]) / math.sqrt(75.0)
    torch.testing.assert_close(batch_normalize(b), nb)
    combined = combine_advantages([a, b], [1.0, 1.0])
    # -1.3416 - 0.5774 = -1.9190, -0.4472 - 0.5774 = -1.0246, 0.4472 - 0.5774 = -0.1302, 1.3416 + 1.7321 = 3.0737
    torch.testing.assert_close(combined, torch.tensor([-1.9190, -1.0246, -0.1302, 3.0737]), atol=1e-4, rtol=0)
    # The point of normalizing: a reward's scale does not decide its weight.
    torch.testing.assert_close(combine_advantages([a, 1000.0 * b], [1.0, 1.0]), combined)
    torch.testing.assert_close(combine_advantages([a, b], [1.0, 0.0]), batch_normalize(a))
    # Normalized once (scaled_reward_sum): a + b = (11, 12, 13, 34), mean 17.5, std sqrt((42.25 + 30.25 + 20.25 + 272.25) / 4) = 9.5525
    torch.testing.assert_close(combine_advantages([a, b], [1.0, 1.0], each=False),
                               torch.tensor([-6.5, -5.5, -4.5, 16.5]) / 9.5525, atol=1e-4, rtol=0)
    assert not torch.allclose(combine_advantages([a, 1000.0 * b], [1.0, 1.0], each=False), combine_advantages([a, b], [1.0, 1.0], each=False))


def _random_rollout(steps: int = 8, n_envs: int = 4, seed: int = 0) -> Rollout:
    g = torch.Generator().manual_seed(seed)
    r = Rollout.empty(steps, n_envs)
    r.obs.copy_(torch.randn(r.obs.shape, generator=g))
    r.next_obs.copy_(r.obs + 0.1 * torch.randn(r.obs.shape, generator=g))
    z = torch.nn.functional.normalize(torch.randn(r.skills.shape, generator=g), dim=-1)
    r.skills.copy_(z)
    r.next_skills.copy_(z)
    r.arm_actions.copy_(torch.randn(r.arm_actions.shape, generator=g))
    r.gripper_actions.copy_(torch.randint(0, 2, r.gripper_actions.shape, generator=g).float())
    r.unsafe.copy_(torch.rand(r.unsafe.shape, generator=g) < 0.2)
    r.truncated[-1] = 1.0
    return r


def test_slim_combined_advantage_is_sum_of_normalized_critic_advantages():
    algo = MultiCriticPPO(get_config("slim", n_envs=4, rollout_steps=8, minibatches=2, phi_minibatches=2))
    rollout = _random_rollout()
    advantages = {name: torch.randn(8, 4) * scale for name, scale in zip(algo.config.critic_names, (100.0, 0.01, 1.0))}
    expected = sum(batch_normalize(a) for a in advantages.values())
    torch.testing.assert_close(algo.combined_advantage(advantages, rollout), expected)


def test_scaled_reward_sum_scales_every_critics_reward_and_normalizes_the_advantages_sum_once():
    """slim_nr's weighting with three critics: each reward term divided by its running std before its
    critic sees it, the raw advantages summed, the sum normalized."""
    small = dict(n_envs=4, rollout_steps=8, minibatches=2, phi_minibatches=2)
    config = get_config("slim", **small, scaled_reward_sum=True)
    algo = MultiCriticPPO(config)
    g = torch.Generator().manual_seed(1)
    rewards = {"reach": 100.0 + 50.0 * torch.randn(8, 4, generator=g), "discovery": 0.01 * torch.randn(8, 4, generator=g),
               "safety": -(torch.rand(8, 4, generator=g) < 0.2).float()}
    scaled = algo.critic_rewards(rewards)
    for name, reward in rewards.items():
        std = float(algo.reward_scales[name].std)
        torch.testing.assert_close(scaled[name][0], reward / std)
        assert 0.95 < float(reward.std(unbiased=False)) / std < 1.05, name  # one batch in: about the batch's std
    for name, (reward, _) in MultiCriticPPO(get_config("slim", **small)).critic_rewards(rewards).items():
        torch.testing.assert_close(reward, rewards[name])  # the paper's SLIM: rewards as they are
    advantages = {name: torch.randn(8, 4, generator=g) * scale for name, scale in zip(config.critic_names, (100.0, 0.01, 1.0))}
    torch.testing.assert_close(algo.combined_advantage(advantages, _random_rollout()), batch_normalize(sum(advantages.values())))
    with pytest.raises(ValueError, match="scaled_reward_sum"):
        get_config("sasd", scaled_reward_sum=True)


def test_a_critic_update_does_not_depend_on_another_rewards_returns():
    torch.manual_seed(0)
    algo = MultiCriticPPO(get_config("slim", n_envs=4, rollout_steps=8, minibatches=2, phi_minibatches=2))
    rollout = _random_rollout()
    advantage = torch.randn(8, 4)
    returns = {name: torch.randn(8, 4) for name in algo.config.critic_names}
    other = copy.deepcopy(algo)
    changed = dict(returns, safety=returns["safety"] * 1000.0 + 50.0)  # a wildly different safety reward
    torch.manual_seed(1)
    algo.ppo_update(rollout, advantage, returns)
    torch.manual_seed(1)  # same minibatch order
    other.ppo_update(rollout, advantage, changed)
    for name in ("reach", "discovery"):
        for p, q in zip(algo.critics[name].parameters(), other.critics[name].parameters()):
            torch.testing.assert_close(p, q, rtol=0, atol=0)
    for p, q in zip(algo.actor.parameters(), other.actor.parameters()):
        torch.testing.assert_close(p, q, rtol=0, atol=0)
    assert not torch.equal(algo.critics["safety"].return_norm.mean, other.critics["safety"].return_norm.mean)
    assert any(not torch.equal(p, q) for p, q in zip(algo.critics["safety"].parameters(), other.critics["safety"].parameters()))


def _max_lipschitz_ratio(phi: StatePhi, n: int = 4000, seed: int = 0) -> float:
    g = torch.Generator().manual_seed(seed)
    s = torch.randn(n, OBS_DIM, generator=g) * torch.rand(n, 1, generator=g) * 3
    s2 = s + torch.randn(n, OBS_DIM, generator=g) * (1e-3 + torch.rand(n, 1, generator=g).pow(3))  # near and far pairs
    with torch.no_grad():
        ratio = (phi(s) - phi(s2)).norm(dim=-1) / (s - s2).norm(dim=-1)
    return float(ratio.max())


def test_phi_is_one_lipschitz_before_and_after_training():
    torch.manual_seed(0)
    phi = StatePhi(torch.arange(OBS_DIM), (64, 64))
    assert _max_lipschitz_ratio(phi) <= 1.0 + 1e-4
    # Train it to stretch displacements along z (the LSD objective, Eq. 2), 10x faster than the configs.
    optimizer = torch.optim.Adam(phi.parameters(), lr=10 * get_config("slim").phi_lr)
    g = torch.Generator().manual_seed(1)
    for _ in range(200):
        s = torch.randn(256, OBS_DIM, generator=g)
        z = torch.nn.functional.normalize(torch.randn(256, 6, generator=g), dim=-1)
        s2 = s.clone()
        s2[:, :6] += 0.3 * z  # the skill moves the state 0.3 along z: the best phi gains 0.3 per step
        loss = -discovery_reward(phi, s, s2, z).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert 0.1 < -loss.item() <= 0.3 + 1e-3  # it learnt to stretch, up to the Lipschitz bound
    assert _max_lipschitz_ratio(phi, seed=2) <= 1.0 + 1e-4
    # Every layer's exact spectral norm is 1.
    layers = [m for m in phi.net if isinstance(m, torch.nn.Linear)]
    assert len(layers) == 3
    for layer in layers:
        torch.testing.assert_close(torch.linalg.matrix_norm(layer.weight.detach(), ord=2), torch.tensor(1.0))


def test_phi_reads_only_the_configured_fields():
    phi = StatePhi(torch.as_tensor(OBS.indices(["object_pos"])), (16,))
    s = torch.randn(5, OBS_DIM)
    moved = s.clone()
    moved[:, OBS["joint_pos"]] += 1.0
    torch.testing.assert_close(phi(s), phi(moved))


def test_lift_weight_scales_only_the_cubes_height_in_phis_metric():
    cfg = get_config("slim", skill_input=("object_pos", "object_quat"), lift_weight=3.0)
    phi = StatePhi.for_config(cfg)
    torch.testing.assert_close(phi.input_scale, torch.tensor([1.0, 1.0, 3.0, 1.0, 1.0, 1.0, 1.0]))
    s = torch.randn(64, OBS_DIM)
    lifted, pushed = s.clone(), s.clone()
    lifted[:, OBS["object_pos"].start + 2] += 0.01
    pushed[:, OBS["object_pos"].start] += 0.01
    # 1-Lipschitz in the weighted metric: a 1 cm lift may move phi up to 3 cm, a 1 cm push up to 1 cm.
    with torch.no_grad():
        assert float((phi(lifted) - phi(s)).norm(dim=-1).max()) <= 0.03 + 1e-6
        assert float((phi(pushed) - phi(s)).norm(dim=-1).max()) <= 0.01 + 1e-6
    torch.testing.assert_close(phi.inputs(lifted) - phi.inputs(s), torch.tensor([0, 0, 0.03, 0, 0, 0, 0]).expand(64, 7), atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match="lift_weight"):
        get_config("slim", lift_weight=2.0, skill_input=("ee_pos",))
    with pytest.raises(ValueError, match="lift_weight"):
        get_config("slim", lift_weight=0.0)


def test_vmf_samples_unit_norm_mean_direction_and_concentration():
    rng = np.random.default_rng(0)
    uniform = sample_skills(20000, rng)
    np.testing.assert_allclose(np.linalg.norm(uniform, axis=1), 1.0, atol=1e-12)
    # uniform on S^5: each mean component ~ N(0, 1/(6 n)), std 0.0029
    assert np.abs(uniform.mean(0)).max() < 0.015
    mu = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 1.0]) / math.sqrt(2)
    lengths = []
    for kappa in (2.0, 20.0, 200.0):
        z = sample_skills(20000, rng, kappa, mu)
        np.testing.assert_allclose(np.linalg.norm(z, axis=1), 1.0, atol=1e-12)
        mean = z.mean(0)
        assert mean @ mu / np.linalg.norm(mean) > 0.99
        # mean resultant length of vMF_6: A_6(kappa) = I_3(kappa) / I_2(kappa)
        expected = special.ive(3, kappa) / special.ive(2, kappa)
        assert abs(np.linalg.norm(mean) - expected) < 0.01
        lengths.append(np.linalg.norm(mean))
    assert lengths[0] < lengths[1] < lengths[2]
    with pytest.raises(ValueError):
        sample_skills(3, rng, kappa=-1.0)


def test_prior_log_density_and_the_diayn_vmf_normalizer_match_scipy():
    # uniform on S^5: |S^5| = 2 pi^3 / Gamma(3) = pi^3 = 31.006, log density -3.4342
    np.testing.assert_allclose(skill_log_prob(np.eye(6)[:2]), [-3 * math.log(math.pi)] * 2)
    z = sample_skills(10, np.random.default_rng(1))
    mu = np.eye(6)[1]
    for kappa in (1.0, 10.0, 150.0):
        ours = log_vmf_normalizer(torch.tensor(kappa, dtype=torch.float64)).item() + kappa * z @ mu
        np.testing.assert_allclose(ours, stats.vonmises_fisher(mu, kappa).logpdf(z), rtol=1e-6)


def test_skill_schedule_redraws_at_segment_ends_and_episode_ends():
    schedule = SkillSchedule(n_envs=2, segment_steps=3, rng=np.random.default_rng(0))
    first = schedule.skills.copy()
    no = np.array([False, False])
    assert not schedule.advance(no).any() and not schedule.advance(no).any()  # steps 1, 2 of the segment
    np.testing.assert_array_equal(schedule.skills, first)
    assert schedule.advance(no).all()  # third step: both segments end
    second = schedule.skills.copy()
    assert not np.allclose(second, first)
    redrawn = schedule.advance(np.array([True, False]))  # env 0's episode ends early
    np.testing.assert_array_equal(redrawn, [True, False])
    np.testing.assert_array_equal(schedule.skills[1], second[1])
    np.testing.assert_array_equal(schedule.steps_in_segment, [0, 1])


def test_running_norm_merges_batches_like_one_population():
    from slim_core.learning.networks import RunningNorm

    norm = RunningNorm(2)
    norm.update(torch.tensor([[1.0, 10.0], [3.0, 10.0]]))
    norm.update(torch.tensor([[5.0, 40.0], [7.0, 40.0], [9.0, 40.0], [11.0, 40.0]]))
    # column 0: 1, 3, ..., 11 -> mean 6, population var (25 + 9 + 1 + 1 + 9 + 25) / 6 = 70 / 6
    # column 1: 10, 10, 40, 40, 40, 40 -> mean 30, var (400 * 2 + 100 * 4) / 6 = 200
    # (up to the 1e-4 pseudo-count of the initial mean 0 / var 1 prior)
    torch.testing.assert_close(norm.mean, torch.tensor([6.0, 30.0], dtype=torch.float64), atol=0, rtol=1e-4)
    torch.testing.assert_close(norm.var, torch.tensor([70.0 / 6.0, 200.0], dtype=torch.float64), atol=0, rtol=1e-4)
    torch.testing.assert_close(norm(torch.tensor([[6.0, 30.0]])), torch.zeros(1, 2), atol=1e-4, rtol=0)

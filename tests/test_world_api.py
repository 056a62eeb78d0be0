"""Determinism, layout, Gymnasium conformance and bad input."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from slim_core.layout import ACTION, GRIPPER_STATE, OBS
from slim_core.world import PandaWorld, WorldConfig
from slim_core.world.gym_envs import PandaEnv, PandaVectorEnv


def _rollout(seed: int, threads: int, steps: int = 30) -> np.ndarray:
    world = PandaWorld(WorldConfig(episode_steps=20), n_envs=3, seed=seed, n_threads=threads)
    actions = np.random.default_rng(7).uniform(-1, 1, (steps, 3, 7))
    return np.stack([world.step(a).obs for a in actions])


def test_same_seed_same_actions_give_bitwise_same_states_any_thread_count():
    a, b, c = _rollout(11, 1), _rollout(11, 1), _rollout(11, 2)
    assert a.tobytes() == b.tobytes() == c.tobytes()
    assert not np.array_equal(a, _rollout(12, 1))


def test_observation_layout_matches_the_world_state():
    world = PandaWorld(n_envs=2, seed=0, n_threads=1)
    obs = world.step(np.tile([0.5, 0, 0, 0, 0, 0, 1.0], (2, 1))).obs
    assert obs.shape == (2, 42) and OBS.dim == 42 and ACTION.dim == 7
    q = world.joint_positions()
    assert np.array_equal(OBS.get(obs, "joint_pos")[:, :7], q[:, :7])
    assert np.allclose(OBS.get(obs, "joint_pos")[:, 7], q[:, 7:].sum(axis=1))
    assert np.array_equal(OBS.get(obs, "object_pos"), world.object_poses()[:, 0, :3])
    assert np.allclose(np.linalg.norm(OBS.get(obs, "ee_quat"), axis=1), 1.0)
    assert np.allclose(OBS.get(obs, "ee_pos"), world._site_xpos[:, world._tcp])
    assert OBS.get(obs, "ee_linvel")[0, 0] > 0.05  # moving along +x


def test_the_gripper_state_is_what_the_observation_sums_and_a_twin_set_from_it_has_the_same_fingers():
    world = PandaWorld(n_envs=2, seed=0, n_threads=1)
    world.step(np.array([[0, 0, -0.5, 0, 0, 0, 1.0], [0.5, 0, 0, 0, 0, 0, -1.0]]))
    obs, gripper = world.observe(), world.gripper_state()
    assert gripper.shape == (2, GRIPPER_STATE.dim)
    assert np.array_equal(GRIPPER_STATE.get(gripper, "finger_pos").sum(axis=1), OBS.get(obs, "joint_pos")[:, 7])
    assert np.array_equal(GRIPPER_STATE.get(gripper, "finger_vel").sum(axis=1), OBS.get(obs, "joint_vel")[:, 7])
    assert gripper[0, 4] < gripper[1, 4]  # closing: the servos' set point ramps down; opening: it stays open
    twin = PandaWorld(n_envs=2, seed=5, n_threads=1)
    twin.set_observed_state(np.arange(2), obs, gripper[:, 4], gripper[:, :2], gripper[:, 2:4])
    assert np.array_equal(twin.gripper_state(), gripper)
    with pytest.raises(ValueError, match="finger_vel must be"):
        twin.set_observed_state(np.arange(2), obs, gripper[:, 4], gripper[:, :2], gripper[:, 2:4] + 0.01)


def test_episodes_truncate_at_the_time_limit_and_autoreset():
    world = PandaWorld(WorldConfig(episode_steps=5), n_envs=2, seed=0, n_threads=1)
    for step in range(1, 6):
        result = world.step(np.tile([1.0, 0, 0, 0, 0, 0, -1], (2, 1)))
    assert step == 5 and result.truncated.all() and not result.terminated.any()
    assert not np.array_equal(result.final_obs, result.obs)  # obs is the new episode's first
    assert np.allclose(OBS.get(result.obs, "ee_pos")[:, 0], 0.3069, atol=1e-3)
    assert world.step(np.zeros((2, 7))).episode_step.tolist() == [1, 1]


def test_gymnasium_env_checker_passes():
    env = PandaEnv()
    check_env(env, skip_render_check=True)


def test_vector_env_follows_same_step_autoreset():
    env = PandaVectorEnv(3, WorldConfig(episode_steps=3), n_threads=1)
    assert env.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    obs, _ = env.reset(seed=0)
    assert obs.shape == (3, 42) and env.action_space.shape == (3, 7)
    for _ in range(3):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert truncated.all() and info["_final_obs"].all() and info["final_obs"].shape == (3, 42)
    assert reward.shape == (3,) and np.all(reward > 0)


def test_bad_actions_raise_and_leave_the_world_untouched():
    world = PandaWorld(n_envs=2, seed=0, n_threads=1)
    before = world.observe()
    for bad, message in (
        (np.full((2, 7), np.nan), "NaN"),
        (np.array([[0, 0, 0, 0, 0, 0, np.inf]] * 2), "Inf"),
        (np.zeros((2, 6)), "shape"),
        (np.zeros(7), "shape"),
    ):
        with pytest.raises(ValueError, match=message):
            world.step(bad)
    assert np.array_equal(world.observe(), before)


def test_out_of_range_actions_are_clipped():
    a, b = PandaWorld(n_envs=1, seed=0, n_threads=1), PandaWorld(n_envs=1, seed=0, n_threads=1)
    big = a.step(np.array([[5.0, -9, 3, 0, 0, 2, 7]])).obs
    unit = b.step(np.array([[1.0, -1, 1, 0, 0, 1, 1]])).obs
    assert np.array_equal(big, unit)


def test_single_env_refuses_to_step_past_the_end_of_an_episode():
    env = PandaEnv(WorldConfig(episode_steps=2))
    with pytest.raises(gym.error.ResetNeeded, match="reset"):
        env.step(np.zeros(7))
    first, _ = env.reset(seed=3)
    env.step(np.zeros(7))
    last, _, terminated, truncated, info = env.step(np.zeros(7))
    assert truncated and not terminated and info["episode_step"] == 2
    with pytest.raises(gym.error.ResetNeeded, match="after an episode"):
        env.step(np.zeros(7))
    again, _ = env.reset(seed=3)
    assert np.array_equal(again, first)  # same seed, same start; the new episode begins at step 1
    assert env.step(np.zeros(7))[4]["episode_step"] == 1

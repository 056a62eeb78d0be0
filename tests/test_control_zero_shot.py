"""The zero-shot selector on hand-made linear phi, the controller lookup, and the goal-conditioned rollout."""

from __future__ import annotations

import dataclasses
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from slim_core.control import make_selector
from slim_core.control.planner import WaypointPlanner
from slim_core.control.rollout import FixedGoals, goal_conditioned_rollout
from slim_core.control.zero_shot import ZeroShotSelector
from slim_core.layout import OBS
from slim_core.learning.networks import StatePhi
from slim_core.learning.policy import SkillPolicy, one_torch_thread
from slim_core.learning.skills import sample_skills
from slim_core.world import PandaWorld, WorldConfig


def _linear_phi(matrix: np.ndarray):
    return lambda obs: obs @ matrix.T


def _obs(n: int, rng: np.random.Generator) -> np.ndarray:
    obs = rng.normal(size=(n, 42))
    OBS.get(obs, "object_pos")[:] = [0.5, 0.0, 0.025]
    return obs


def test_zero_shot_picks_the_skill_that_points_towards_the_goal():
    rng = np.random.default_rng(0)
    # phi reads the cube position into its first three dimensions (and the tool position into the
    # last three, which cancels: s_goal differs from s only in the cube).
    matrix = np.zeros((6, 42))
    matrix[:3, OBS["object_pos"]] = np.eye(3)
    matrix[3:, OBS["ee_pos"]] = np.eye(3)
    selector = ZeroShotSelector(_linear_phi(matrix))
    obs = _obs(3, rng)
    goals = np.array([[0.6, 0.0, 0.025], [0.5, -0.1, 0.025], [0.53, 0.04, 0.025]])
    z = selector.select(obs, goals)
    assert z[0] == pytest.approx([1, 0, 0, 0, 0, 0]) and z[1] == pytest.approx([0, -1, 0, 0, 0, 0])
    assert z[2] == pytest.approx([0.6, 0.8, 0, 0, 0, 0])  # (3, 4) cm: the 3-4-5 direction
    # Against any other unit skill, it is the one along which phi moves most towards the goal.
    rotation, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    selector = ZeroShotSelector(_linear_phi(rotation @ matrix))
    z = selector.select(obs, goals)
    candidates = sample_skills(500, rng)
    gain = (selector.phi(selector.goal_states(obs, goals)) - selector.phi(obs)) @ candidates.T
    chosen = np.einsum("ij,ij->i", selector.phi(selector.goal_states(obs, goals)) - selector.phi(obs), z)
    assert np.all(chosen[:, None] >= gain - 1e-12) and np.allclose(np.linalg.norm(z, axis=1), 1.0)


def test_orientation_goals_turn_the_cube_to_the_nearest_equivalent_and_reached_goals_give_a_unit_skill():
    selector = ZeroShotSelector(_linear_phi(np.eye(6, 42, k=OBS["object_quat"].start)), task="orientation")
    obs = _obs(1, np.random.default_rng(1))
    OBS.get(obs, "object_quat")[:] = [1.0, 0.0, 0.0, 0.0]
    goal = np.array([[np.cos(np.pi / 3), 0.0, 0.0, np.sin(np.pi / 3)]])  # 120 degrees about z: its equivalent 30
    turned = OBS.get(selector.goal_states(obs, goal), "object_quat")
    assert turned[0] == pytest.approx([np.cos(np.pi / 12), 0.0, 0.0, np.sin(np.pi / 12)])  # 30 degrees about z
    assert OBS.get(selector.goal_states(obs, goal), "object_pos").tolist() == OBS.get(obs, "object_pos").tolist()
    # The goal's sign and its symmetric equivalents choose the same skill.
    flipped = (Rotation.from_quat(goal[0], scalar_first=True) * Rotation.from_rotvec([np.pi / 2, 0, 0])).as_quat(scalar_first=True)
    equivalents = np.array([-goal[0], [np.cos(np.pi / 12), 0.0, 0.0, np.sin(np.pi / 12)], flipped])
    for equivalent in equivalents:
        assert selector.select(obs, equivalent[None]) == pytest.approx(selector.select(obs, goal))
    at_goal = selector.select(obs, OBS.get(obs, "object_quat"))
    assert np.linalg.norm(at_goal) == pytest.approx(1.0)


def _policy_with_phi() -> SkillPolicy:
    untrained = SkillPolicy.untrained(seed=0)
    cfg = untrained.config
    torch.manual_seed(0)
    phi = StatePhi.for_config(cfg)
    return SkillPolicy(untrained.actor, untrained.obs_norm, cfg, "untrained policy with phi", phi)


def test_make_selector_finds_zero_shot_and_refuses_what_cannot_work():
    policy = _policy_with_phi()
    assert isinstance(make_selector("zero_shot", policy), ZeroShotSelector)
    with pytest.raises(ValueError, match="has no phi, which the zero-shot controller needs"):
        make_selector("zero_shot", SkillPolicy.untrained())
    with pytest.raises(ValueError, match="unknown controller 'mpc'"):
        make_selector("mpc", policy)
    with pytest.raises(ValueError, match="unknown controller 'rollout'"):
        make_selector("rollout", policy)
    with pytest.raises(ValueError, match="takes no argument"):
        make_selector("zero_shot:3", policy)
    baseline = make_selector("random_skills:7", SkillPolicy.untrained())  # needs no phi
    z = baseline.select(np.zeros((4, 42)), np.zeros((4, 3)))
    assert np.allclose(np.linalg.norm(z, axis=1), 1.0) and not np.allclose(z[0], z[1])
    with pytest.raises(ValueError, match="integer seed"):
        make_selector("random_skills:x", policy)
    with pytest.raises(ValueError, match="unknown task"):
        make_selector("zero_shot", policy, task="stacking")


class _CountingSelector:
    """Records when it is asked; always answers the first axis."""

    def __init__(self) -> None:
        self.calls: list[np.ndarray] = []

    def reset(self, n_envs: int) -> None:
        self.calls.clear()

    def select(self, obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
        self.calls.append(np.array(goal))
        return np.tile(np.eye(6)[0], (len(obs), 1))


def test_rollout_selects_every_k_steps_and_on_each_new_goal():
    policy = SkillPolicy.untrained(seed=0)
    world = PandaWorld(WorldConfig(episode_steps=1000), n_envs=2, seed=0)
    selector = _CountingSelector()
    rollout = goal_conditioned_rollout(world, policy, selector, FixedGoals(np.array([[0.5, 0.0, 0.1]] * 2)), max_steps=30, steps_per_selection=10)
    assert len(selector.calls) == 3  # before steps 0, 10 and 20 (the rollout ends after step 29)
    assert rollout.alive.shape == (2, 30) and rollout.alive.all() and (rollout.goal_index == 0).all()
    # The first point is where the cube starts: reached after step 1, so the goal changes and z is chosen again.
    start = world.object_poses()[:, 0, :3]
    far = start + [0.0, 0.1, 0.0]
    planner = WaypointPlanner([np.array([s, f]) for s, f in zip(start, far)])
    rollout = goal_conditioned_rollout(world, policy, selector, planner, max_steps=12, steps_per_selection=10)
    assert rollout.goal_index[:, :2].tolist() == [[0, 1], [0, 1]]
    assert len(selector.calls) == 3  # first goal, second goal after step 1, K = 10 steps later
    assert np.allclose(selector.calls[1], far)


class _DownPolicy:
    """Drives the tool straight down, into the table: unsafe within a few steps."""

    def act(self, obs: np.ndarray, z: np.ndarray, deterministic: bool = True) -> np.ndarray:
        actions = np.zeros((len(obs), 7))
        actions[:, 2] = -1.0
        return actions


def test_rollout_through_the_safety_monitor_gets_the_graphs_decisions():
    def run(safety_monitor: bool):
        world = PandaWorld(WorldConfig(episode_steps=1000, terminate_on_object_off_table=False), n_envs=1, seed=0, n_threads=1)
        return goal_conditioned_rollout(world, _DownPolicy(), _CountingSelector(), FixedGoals(np.array([[0.5, 0.0, 0.1]])),
                                        max_steps=15, safety_monitor=safety_monitor)

    raw, monitored = run(False), run(True)
    assert raw.unsafe.any() and set(raw.monitor_decisions[0]) == {""}
    # The monitor forwards the first commands, then clamps or holds before the table: never unsafe.
    decisions = list(monitored.monitor_decisions[0])
    assert decisions[0] == "forward" and {"clamp", "replace"} & set(decisions)
    assert not monitored.unsafe.any()


def test_rollout_refuses_a_world_that_would_reset_mid_run():
    world = PandaWorld(WorldConfig(episode_steps=20), n_envs=1, seed=0)
    with pytest.raises(ValueError, match="must last the rollout"):
        goal_conditioned_rollout(world, SkillPolicy.untrained(), _CountingSelector(), FixedGoals(np.zeros((1, 3))), max_steps=50)


def test_the_policy_phi_snapshot_equals_the_spectrally_normalized_module():
    policy = _policy_with_phi()
    obs = np.random.default_rng(2).normal(size=(5, 42))
    with torch.no_grad(), one_torch_thread():  # float bits depend on the thread count (eigvalsh, GEMM blocking)
        expected = policy.phi.module(torch.as_tensor(obs, dtype=torch.float32)).double().numpy()
        np.testing.assert_array_equal(policy.phi(obs), expected)


def test_a_loaded_policy_rebuilds_phis_lift_weight_from_its_config(tmp_path):
    untrained = SkillPolicy.untrained(seed=0)
    cfg = dataclasses.replace(untrained.config, skill_input=("object_pos",), lift_weight=3.0)
    torch.manual_seed(0)
    policy = SkillPolicy(untrained.actor, untrained.obs_norm, cfg, "policy with a lift-weighted phi", StatePhi.for_config(cfg))
    policy.save(tmp_path / "policy.pt")
    loaded = SkillPolicy.load(tmp_path / "policy.pt")
    obs = np.random.default_rng(3).normal(size=(5, 42))
    np.testing.assert_array_equal(loaded.phi(obs), policy.phi(obs))
    assert loaded.phi.module.input_scale.tolist() == [1.0, 1.0, 3.0]

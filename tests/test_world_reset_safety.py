"""Reset distribution and the safety indicator."""

import mujoco
import numpy as np
import pytest

from slim_core.layout import OBS
from slim_core.safety import CONSTRAINTS, SafetyChecker, SafetyConfig, SelfCollisionChecker, indicator
from slim_core.world import PandaWorld, WorldConfig, sample_cube_poses
from slim_core.world import model as panda
from slim_core.world.rotations import quat_to_mat


def test_cube_positions_fill_the_square_and_orientations_spread_over_so3():
    rng = np.random.default_rng(0)
    poses = np.concatenate([sample_cube_poses(rng, 1, (0.5, 0.0), 0.24) for _ in range(3000)])
    xy = poses[:, :2]
    assert np.all(np.abs(xy - [0.5, 0.0]) <= 0.12)
    assert xy.min(axis=0) == pytest.approx([0.38, -0.12], abs=0.01)  # the whole square is used
    assert xy.max(axis=0) == pytest.approx([0.62, 0.12], abs=0.01)
    # Haar-uniform rotations: every column of R is uniform on the sphere, so each entry
    # has mean 0 and variance 1/3; the quaternion is uniform on the 3-sphere, so E[w^2] = 1/4.
    rot = quat_to_mat(poses[:, 3:])
    assert np.abs(rot.mean(axis=0)).max() < 0.05
    assert np.abs((rot**2).mean(axis=0) - 1 / 3).max() < 0.03
    assert (poses[:, 3] ** 2).mean() == pytest.approx(0.25, abs=0.02)
    # lifted just clear of the table
    lowest = poses[:, 2] - panda.CUBE_HALF * np.abs(rot[:, 2, :]).sum(axis=1)
    assert np.all((lowest > 0) & (lowest < 0.002))


def test_several_cubes_never_start_interpenetrating():
    rng = np.random.default_rng(1)
    for _ in range(300):
        poses = sample_cube_poses(rng, 3, (0.5, 0.0), 0.24)
        gaps = np.linalg.norm(poses[:, None, :2] - poses[None, :, :2], axis=-1)[np.triu_indices(3, 1)]
        assert gaps.min() > 2 * np.sqrt(3) * panda.CUBE_HALF


def test_world_reset_starts_from_fixed_pose_with_cubes_settling_in_the_square():
    world = PandaWorld(WorldConfig(n_cubes=3), n_envs=4, seed=5, n_threads=1)
    obs = world.reset()
    assert np.allclose(OBS.get(obs, "joint_pos")[:, :7], panda.READY_POSE)
    cubes = world.object_poses()
    # Each cube was dropped on a corner and has already tipped onto a face (its centre moves
    # by up to about half a diagonal): the episode starts with every cube at rest.
    assert np.all(np.abs(cubes[..., :2] - [0.5, 0.0]) <= 0.12 + 0.04)
    assert np.allclose(cubes[..., 2], panda.CUBE_HALF, atol=2e-3)
    assert np.abs(OBS.get(obs, "object_linvel")).max() < 1e-2
    for _ in range(20):
        result = world.step(np.zeros((4, 7)))
    assert np.abs(world.object_poses() - cubes).max() < 1e-3  # nothing moves until the robot does
    assert not result.object_off_table.any()


@pytest.fixture(scope="module")
def start_obs():
    world = PandaWorld(n_envs=1, seed=0, n_threads=1)
    return world.observe(), world


def test_no_constraint_fires_in_the_start_state(start_obs):
    obs, world = start_obs
    fired = SafetyChecker().evaluate(obs, world.self_collisions())
    assert set(fired) == set(CONSTRAINTS)
    assert not any(v.any() for v in fired.values())
    assert not indicator(fired).any()


def _violating_states(obs: np.ndarray) -> dict[str, np.ndarray]:
    cfg = SafetyConfig()
    states = {}
    s = obs.copy()
    OBS.get(s, "joint_pos")[0, 3] = panda.JOINT_UPPER[3] - cfg.joint_margin / 2
    states["joint_position"] = s
    s = obs.copy()
    OBS.get(s, "joint_vel")[0, 5] = -panda.JOINT_VEL_MAX[5]
    states["joint_velocity"] = s
    s = obs.copy()
    OBS.get(s, "ee_linvel")[0] = [0.8, 0.8, 0.0]  # 1.13 m/s > 1.0
    states["ee_velocity"] = s
    s = obs.copy()
    OBS.get(s, "ee_pos")[0, 2] = -0.01  # below the table top
    states["workspace"] = s
    return states


def test_each_constraint_fires_alone_on_a_state_built_to_violate_it(start_obs):
    obs, _ = start_obs
    checker = SafetyChecker()
    for name, state in _violating_states(obs).items():
        fired = checker.evaluate(state, np.array([False]))
        assert fired[name][0], name
        assert [k for k, v in fired.items() if v[0]] == [name]
        assert indicator(fired)[0]
    fired = checker.evaluate(obs, np.array([True]))
    assert [k for k, v in fired.items() if v[0]] == ["self_collision"]


def test_self_collision_is_detected_in_the_world_and_from_joint_angles(start_obs):
    obs, world = start_obs
    checker = SelfCollisionChecker(world.model)
    folded = np.append(panda.READY_POSE, 0.08)
    folded[[1, 3, 5]] = [1.2, -3.0, 3.7]
    assert checker(np.stack([OBS.get(obs, "joint_pos")[0], folded])).tolist() == [False, True]
    world._qpos[0, world._arm_qpos] = folded[:7]
    world._batch.forward([0])
    assert world.self_collisions()[0]
    world.reset()


def test_bad_safety_config_is_rejected():
    with pytest.raises(ValueError, match="workspace"):
        SafetyConfig(workspace_low=(1, 0, 0), workspace_high=(0, 1, 1))


def test_clearance_is_the_smallest_distance_between_robot_geoms_that_may_collide(start_obs):
    _, world = start_obs
    checker = SelfCollisionChecker(world.model)
    m, d = world.model, mujoco.MjData(world.model)
    poses = np.append(panda.READY_POSE, 0.04) + np.random.default_rng(0).normal(0, 0.6, (20, 8)) * np.r_[[1] * 7, 0]
    up_to = 0.05
    clearances = checker.clearance(poses, up_to)
    assert np.sum(clearances < up_to) >= 3  # some poses bring links within reach of each other
    for q, clearance in zip(poses, clearances):
        d.qpos[checker._arm_qpos], d.qpos[checker._finger_qpos] = q[:7], q[7] / 2
        mujoco.mj_kinematics(m, d)
        every_pair = min(mujoco.mj_geomDistance(m, d, int(a), int(b), up_to, None) for a, b in checker.pairs())
        assert clearance == pytest.approx(every_pair, abs=1e-12)

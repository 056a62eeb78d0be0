"""Operational space control and grasping in the real MuJoCo world."""

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from slim_core.layout import OBS
from slim_core.world import PandaWorld, WorldConfig
from slim_core.world import model as panda
from slim_core.world.rotations import quat_to_mat


@pytest.fixture()
def world():
    return PandaWorld(WorldConfig(), n_envs=1, seed=3, n_threads=1)


def _hold(world, action, steps):
    for _ in range(steps):
        result = world.step(np.asarray(action, dtype=float)[None])
    return result


def test_held_x_delta_moves_tool_along_x(world):
    start = OBS.get(world.observe(), "ee_pos")[0].copy()
    result = _hold(world, [1, 0, 0, 0, 0, 0, -1], 8)
    moved = OBS.get(result.obs, "ee_pos")[0] - start
    commanded = 8 * world.config.max_delta_pos  # 0.24 m
    assert moved[0] == pytest.approx(commanded, rel=0.2)
    assert np.linalg.norm(moved[1:]) < 0.1 * moved[0]  # small off-axis drift


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_held_position_delta_moves_the_tool_by_that_delta_each_step(world, axis):
    action = np.zeros(7)
    action[axis], action[6] = -1.0, -1.0  # 3 cm per step toward the base / right / table
    positions = [OBS.get(_hold(world, action, 1).obs, "ee_pos")[0] for _ in range(6)]
    per_step = np.linalg.norm(np.diff(positions, axis=0), axis=1)[2:]  # after 2 steps of acceleration
    assert per_step == pytest.approx(world.config.max_delta_pos, rel=0.03)  # was 34.6 mm: +15 %


def test_held_rotation_delta_turns_the_tool_by_that_angle_each_step(world):
    rotations = [Rotation.from_quat(OBS.get(_hold(world, [0, 0, 0, 0, 0, 1, -1], 1).obs, "ee_quat")[0], scalar_first=True) for _ in range(6)]
    per_step = [(b * a.inv()).magnitude() for a, b in zip(rotations[2:], rotations[3:])]
    assert per_step == pytest.approx([world.config.max_delta_rot] * 3, rel=0.03)


def test_rotation_delta_rotates_tool_about_world_z(world):
    r0 = quat_to_mat(OBS.get(world.observe(), "ee_quat")[0])
    result = _hold(world, [0, 0, 0, 0, 0, 1, -1], 4)
    r1 = quat_to_mat(OBS.get(result.obs, "ee_quat")[0])
    delta = r1 @ r0.T
    angle = np.arccos(np.clip((np.trace(delta) - 1) / 2, -1, 1))
    axis = np.array([delta[2, 1] - delta[1, 2], delta[0, 2] - delta[2, 0], delta[1, 0] - delta[0, 1]]) / (2 * np.sin(angle))
    assert angle == pytest.approx(4 * world.config.max_delta_rot, rel=0.25)
    assert axis @ np.array([0, 0, 1]) > 0.98


def test_zero_action_holds_pose_for_seconds(world):
    start = OBS.get(world.observe(), "ee_pos")[0].copy()
    result = _hold(world, np.zeros(7), 100)  # 5 s at 20 Hz
    assert np.linalg.norm(OBS.get(result.obs, "ee_pos")[0] - start) < 2e-3
    assert np.linalg.norm(OBS.get(result.obs, "ee_linvel")[0]) < 1e-2


def _go(world, obs, target, grip, steps):
    """Scripted tool motion: a proportional step toward ``target`` each control step, gripper ``grip``."""
    for _ in range(steps):
        a = np.zeros(7)
        a[:3] = np.clip((target - OBS.get(obs, "ee_pos")[0]) / world.config.max_delta_pos, -1, 1)
        a[6] = grip
        obs = world.step(a[None]).obs
    return obs


def _close_on_cube(world):
    """Place the cube under the tool, reach down around it and close (12 steps). -> (obs, cube start)."""
    world.set_object_poses([0], np.array([[[0.52, -0.04, 0.025, 1, 0, 0, 0]]]))
    obs = world.observe()
    cube = OBS.get(obs, "object_pos")[0].copy()
    obs = _go(world, obs, cube + [0, 0, 0.12], -1, 25)
    obs = _go(world, obs, cube, -1, 25)
    return _go(world, obs, cube, 1, 12), cube


def test_scripted_reach_close_lift_lifts_cube(world):
    obs, cube = _close_on_cube(world)
    assert OBS.get(obs, "joint_pos")[0, 7] == pytest.approx(0.05, abs=0.006)  # fingers stopped by the cube
    obs = _go(world, obs, cube + [0, 0, 0.25], 1, 40)
    assert OBS.get(obs, "object_pos")[0, 2] - cube[2] >= 0.10


def test_grasp_force_is_the_servo_stiffness_times_the_finger_opening(world):
    obs, cube = _close_on_cube(world)
    _go(world, obs, cube, 1, 8)  # the set-point ramps 0.04 m -> 0 at 0.05 m/s: 0.8 s = 16 steps in all
    qpos, qvel, ctrl = world.physics_state()
    data = mujoco.MjData(world.model)
    data.qpos[:], data.qvel[:], data.ctrl[:] = qpos[0], qvel[0], ctrl[0]
    mujoco.mj_forward(world.model, data)
    fingers = [world.model.joint(j).qposadr[0] for j in panda.FINGER_JOINTS]
    servos = [world.model.actuator(f"{j}_servo").id for j in panda.FINGER_JOINTS]
    opening, force = data.qpos[fingers], data.actuator_force[servos]
    assert np.all(ctrl[0, servos] == 0.0)  # set-point: closed
    # Position servo at rest: F = kp (0 - q) - kv qdot = -1500 N/m x q; the pads sink ~2 mm into
    # the 5 cm cube, so q ~ 0.023 m and F ~ -34 N per finger, inside the 70 N force range.
    assert force == pytest.approx(-panda.FINGER_KP * opening, abs=0.5)
    assert np.all((30.0 < -force) & (-force < panda.FINGER_KP * panda.CUBE_HALF)) and panda.FINGER_KP * panda.CUBE_HALF < panda.FINGER_FORCE


def test_osc_decouples_the_task_and_keeps_posture_in_the_null_space():
    from slim_core.world.osc import OscGains, osc_torques

    rng = np.random.default_rng(0)
    a = rng.normal(size=(4, 7, 7))
    mass = a @ a.transpose(0, 2, 1) + 7 * np.eye(7)  # symmetric positive definite
    jac = rng.normal(size=(4, 6, 7))
    gains = OscGains(position=100.0, orientation=50.0, posture=10.0, singularity_damping=0.0)
    zeros6, q = np.zeros((4, 6)), rng.normal(size=(4, 7))
    error = rng.normal(size=(4, 6))
    task_acc = lambda tau: np.einsum("nij,nj->ni", jac @ np.linalg.inv(mass), tau)  # noqa: E731  xdd = J M^-1 tau at rest

    # Posture alone (no pose error): the tool does not accelerate.
    tau = osc_torques(jac, mass, q, np.zeros((4, 7)), zeros6, zeros6, posture=q + 0.3, damping=np.full(7, 0.5), gains=gains)
    assert np.abs(tau).max() > 0.1 and np.abs(task_acc(tau)).max() < 1e-9
    # Pose error alone (posture met): unit-mass task dynamics, xdd = Kp e.
    tau = osc_torques(jac, mass, q, np.zeros((4, 7)), error, zeros6, posture=q, damping=np.full(7, 0.5), gains=gains)
    assert np.allclose(task_acc(tau), error * [100, 100, 100, 50, 50, 50])


def test_osc_torques_equal_the_textbook_formula_with_the_projector_formed():
    """The controller computes J^T F - J^T Jbar^T tau_p with one solve (osc.py); here every matrix of
    the module docstring's formula is formed explicitly, world by world."""
    from slim_core.world.osc import OscGains, osc_torques

    rng = np.random.default_rng(1)
    n = 5
    a = rng.normal(size=(n, 7, 7))
    mass = a @ a.transpose(0, 2, 1) + 7 * np.eye(7)
    jac, q, qdot = rng.normal(size=(n, 6, 7)), rng.normal(size=(n, 7)), rng.normal(size=(n, 7))
    error, twist_ref, posture, damping = rng.normal(size=(n, 6)), rng.normal(size=(n, 6)), rng.normal(size=7), rng.uniform(0, 1, 7)
    gains = OscGains(position=120.0, orientation=60.0, posture=8.0, singularity_damping=1e-3)
    kp = np.array([120.0] * 3 + [60.0] * 3)
    kd = 2 * np.sqrt(kp)
    tau = osc_torques(jac, mass, q, qdot, error, twist_ref, posture, damping, gains)
    for i in range(n):
        j, m = jac[i], mass[i]
        m_inv = np.linalg.inv(m)
        lam = np.linalg.inv(j @ m_inv @ j.T + 1e-3 * np.eye(6))
        force = lam @ (kp * error[i] + kd * (twist_ref[i] - j @ qdot[i]))
        jbar = m_inv @ j.T @ lam
        tau_posture = m @ (8.0 * (posture - q[i]) - 2 * np.sqrt(8.0) * qdot[i])
        expected = j.T @ force + (np.eye(7) - j.T @ jbar.T) @ tau_posture + damping * qdot[i]
        np.testing.assert_allclose(tau[i], expected, rtol=1e-9, atol=1e-9)


def test_orientation_error_is_half_the_summed_cross_products_of_the_frames_axes():
    from slim_core.world.osc import orientation_error
    from slim_core.world.rotations import random_rotations

    rng = np.random.default_rng(2)
    goal, current = (quat_to_mat(random_rotations(rng, 6)) for _ in range(2))
    expected = 0.5 * sum(np.cross(current[:, :, i], goal[:, :, i]) for i in range(3))
    np.testing.assert_allclose(orientation_error(goal, current), expected, atol=1e-14)
    # Small rotations: sin(angle) * axis, the rotation vector taking current to goal.
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    turn = quat_to_mat(np.concatenate([[np.cos(0.01)], np.sin(0.01) * axis])[None])  # 0.02 rad about axis
    np.testing.assert_allclose(orientation_error(turn @ current[:1], current[:1])[0], np.sin(0.02) * axis, atol=1e-12)


def test_held_starts_put_the_cube_between_closed_fingers_and_a_rise_lifts_it():
    world = PandaWorld(WorldConfig(held_start_prob=1.0), n_envs=8, seed=5, n_threads=1)
    obs = world.observe()
    cube = OBS.get(obs, "object_pos").copy()
    assert np.abs(OBS.get(obs, "ee_pos") - cube).max() < 1e-3  # tool centre at the cube's centre
    assert np.allclose(cube[:, 2], panda.CUBE_HALF, atol=2e-3)  # the cube still rests on the table
    assert np.all(OBS.get(obs, "joint_pos")[:, 7] < 2 * panda.CUBE_HALF + 0.002)  # fingers on its faces
    assert not np.any(list(world.safety.evaluate(obs, world.self_collisions()).values()))
    # A face looks along the fingers: the cube's yaw is a multiple of 90 degrees from the hand's.
    rot = quat_to_mat(OBS.get(obs, "object_quat"))
    assert np.all(np.abs(rot[:, 2, :]).max(axis=1) > 0.999)  # resting on a face
    finger_axis = world._xaxis[:, world._finger_jnt[0]]
    assert np.all(np.abs(np.einsum("ni,nij->nj", finger_axis, rot)).max(axis=1) > 0.999)
    up = np.zeros((8, 7))
    up[:, 2], up[:, 6] = 0.5, 1.0  # rise with the gripper closed
    for _ in range(20):
        obs = world.step(up).obs
    assert np.all(OBS.get(obs, "object_pos")[:, 2] - cube[:, 2] > 0.2)


def test_held_start_share_follows_its_probability_and_zero_keeps_the_paper_resets():
    share = WorldConfig(held_start_prob=0.5)
    world = PandaWorld(share, n_envs=64, seed=1, n_threads=1)
    held = np.linalg.norm(OBS.get(world.observe(), "ee_pos") - OBS.get(world.observe(), "object_pos"), axis=1) < 1e-3
    assert 16 <= held.sum() <= 48
    paper = PandaWorld(WorldConfig(), n_envs=4, seed=2, n_threads=1).observe()
    assert np.array_equal(PandaWorld(WorldConfig(held_start_prob=0.0), n_envs=4, seed=2, n_threads=1).observe(), paper)
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="held_start_prob"):
            WorldConfig(held_start_prob=bad)

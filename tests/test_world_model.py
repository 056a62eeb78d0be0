"""The compiled Panda against the published specification."""

import mujoco
import numpy as np
import pytest

from slim_core.world import model as panda


@pytest.fixture(scope="module")
def scene():
    m = panda.build_model(panda.SceneSpec(n_cubes=1))
    return m, mujoco.MjData(m)


def test_forward_kinematics_matches_dh_table(scene):
    m, d = scene
    tcp = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, panda.TCP_SITE)
    rng = np.random.default_rng(1)
    for _ in range(25):
        q = rng.uniform(panda.JOINT_LOWER, panda.JOINT_UPPER)
        d.qpos[:7] = q
        mujoco.mj_kinematics(m, d)
        reference = panda.dh_forward_kinematics(q)
        assert np.linalg.norm(d.site_xpos[tcp] - reference[:3, 3]) < 1e-3
        assert np.abs(d.site_xmat[tcp].reshape(3, 3) - reference[:3, :3]).max() < 1e-6


def test_ready_pose_tool_points_down_in_front_of_base(scene):
    # Known from the DH table: the ready pose puts the flange at x = 0.088 + 0.0825*... ;
    # the tool centre point sits ~0.307 m in front of the base, ~0.487 m up, z axis down.
    pose = panda.dh_forward_kinematics(panda.READY_POSE)
    assert pose[:3, 3] == pytest.approx([0.3069, 0.0, 0.4869], abs=1e-3)
    assert pose[:3, 2] == pytest.approx([0.0, 0.0, -1.0], abs=1e-9)


def test_limits_masses_and_actuators_follow_the_specification(scene):
    m, _ = scene
    for i, name in enumerate(panda.ARM_JOINTS):
        j = m.joint(name)
        assert j.range == pytest.approx([panda.JOINT_LOWER[i], panda.JOINT_UPPER[i]])
        assert m.actuator(f"{name}_motor").ctrlrange == pytest.approx([-panda.JOINT_TORQUE_MAX[i], panda.JOINT_TORQUE_MAX[i]])
    for i, mass in enumerate(panda.LINK_MASSES, start=1):
        assert m.body(f"panda_link{i}").mass[0] == pytest.approx(mass, rel=1e-4)
    hand = sum(m.body(b).mass[0] for b in ("panda_hand", "panda_leftfinger", "panda_rightfinger"))
    assert hand == pytest.approx(panda.HAND_MASS, rel=1e-3)
    assert m.geom("cube0_geom").size == pytest.approx([0.025] * 3)
    # only primitive collision geometry
    primitives = {int(t) for t in (mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_SPHERE)}
    assert {int(t) for t in m.geom_type} <= primitives


def test_no_self_contact_in_ready_pose_and_contact_when_folded(scene):
    m, d = scene
    robot = {m.body(b).id for b in panda.ROBOT_BODIES}

    def self_contacts(q):
        d.qpos[:7] = q
        mujoco.mj_fwdPosition(m, d)
        return [c for c in d.contact[: d.ncon] if m.geom_bodyid[c.geom[0]] in robot and m.geom_bodyid[c.geom[1]] in robot]

    assert self_contacts(panda.READY_POSE) == []
    folded = panda.READY_POSE.copy()
    folded[[1, 3, 5]] = [1.2, -3.0, 3.7]  # shoulder forward, elbow shut, wrist up: hand into the base
    assert len(self_contacts(folded)) > 0


def test_bad_scene_spec_is_rejected():
    with pytest.raises(ValueError, match="n_cubes"):
        panda.SceneSpec(n_cubes=0)
    with pytest.raises(ValueError, match="physics_dt"):
        panda.SceneSpec(physics_dt=0.5)

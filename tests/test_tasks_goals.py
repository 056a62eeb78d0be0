"""Position and orientation matching: goal sampling, success rules, the cube's symmetry, bad goals."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from slim_core.tasks.orientation import (CUBE_SYMMETRIES, OrientationGoals, nearest_equivalent_goal, orientation_distance,
                                         orientation_reached)
from slim_core.tasks.position import RESTING_Z, PositionGoals, position_reached, validate_goal_positions


def _axis_angle_quat(axis, degrees: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    half = np.deg2rad(degrees) / 2
    return np.concatenate([[np.cos(half)], np.sin(half) * axis])


def test_position_goals_cover_the_square_and_lift_to_15_cm():
    goals = PositionGoals().sample(np.random.default_rng(0), 4000)
    validate_goal_positions(goals)  # every sampled goal is a valid goal
    assert goals[:, 0].min() == pytest.approx(0.35, abs=0.005) and goals[:, 0].max() == pytest.approx(0.65, abs=0.005)
    assert goals[:, 1].min() == pytest.approx(-0.15, abs=0.005) and goals[:, 1].max() == pytest.approx(0.15, abs=0.005)
    on_table = np.isclose(goals[:, 2], RESTING_Z)
    assert 0.45 < on_table.mean() < 0.55  # table_fraction = 0.5
    lift = goals[~on_table, 2] - RESTING_Z
    assert lift.min() > 0 and lift.max() == pytest.approx(0.15, abs=0.002)


def test_position_success_is_strictly_within_5_cm():
    goal = np.array([0.5, 0.0, RESTING_Z])
    cubes = goal + np.array([[0.049, 0, 0], [0.03, 0.04, 0.0], [0.0, 0.0, 0.0501]])  # 4.9, 5.0 (3-4-5), 5.01 cm
    assert position_reached(cubes, goal).tolist() == [True, False, False]


@pytest.mark.parametrize(
    ("goal", "message"),
    [
        ([0.5, 0.0, np.nan], "not finite"),
        ([0.5, np.inf, 0.1], "not finite"),
        ([0.5, 0.0, 0.0], "below the table top"),
        ([0.9, 0.0, 0.1], "outside the reachable area"),
        ([0.5, -0.3, 0.1], "outside the reachable area"),
        ([0.5, 0.0, 0.6], "outside the reachable area"),
    ],
)
def test_bad_goal_positions_are_refused_with_one_line(goal, message):
    with pytest.raises(ValueError, match=message) as error:
        validate_goal_positions(np.array([[0.5, 0.0, RESTING_Z], goal]))
    assert "goal 1" in str(error.value) and "\n" not in str(error.value)


def test_the_cube_has_24_rotational_symmetries():
    assert len({tuple(m.ravel()) for m in CUBE_SYMMETRIES}) == 24
    assert np.allclose(np.linalg.det(CUBE_SYMMETRIES), 1.0)
    assert np.allclose(CUBE_SYMMETRIES @ CUBE_SYMMETRIES.transpose(0, 2, 1), np.eye(3))


def test_a_goal_turned_90_degrees_about_a_face_axis_is_already_reached():
    identity = np.array([1.0, 0, 0, 0])
    for axis in np.eye(3):
        for degrees in (90, 180, -90):
            assert orientation_distance(identity, _axis_angle_quat(axis, degrees)) == pytest.approx(0.0, abs=1e-7)
    # 120 degrees about a body diagonal maps the cube onto itself too.
    assert orientation_distance(identity, _axis_angle_quat([1, 1, 1], 120)) == pytest.approx(0.0, abs=1e-7)


def test_orientation_distance_is_the_angle_to_the_nearest_equivalent():
    identity = np.array([1.0, 0, 0, 0])
    # 30 degrees about z: the nearest equivalents are 0 and 90 degrees, 30 away.
    assert np.rad2deg(orientation_distance(identity, _axis_angle_quat([0, 0, 1], 30))) == pytest.approx(30.0)
    # 70 degrees about z is 20 from 90: the threshold is strict.
    assert np.rad2deg(orientation_distance(identity, _axis_angle_quat([0, 0, 1], 70))) == pytest.approx(20.0)
    assert orientation_reached(identity, _axis_angle_quat([0, 0, 1], 71)) and not orientation_reached(identity, _axis_angle_quat([0, 0, 1], 45))
    # 45 degrees about z after a 90 degree flip about x: still 45 away from the nearest equivalent.
    flipped = Rotation.from_matrix(CUBE_SYMMETRIES[5]).as_quat(scalar_first=True)
    q = _axis_angle_quat([0, 0, 1], 45)
    assert np.rad2deg(orientation_distance(flipped, q)) == pytest.approx(45.0)


def test_the_nearest_equivalent_goal_is_the_goal_up_to_symmetry_on_the_cubes_side():
    rng = np.random.default_rng(3)
    cubes, goals = OrientationGoals().sample(rng, 200), OrientationGoals().sample(rng, 200)
    nearest = nearest_equivalent_goal(cubes, goals)
    assert np.allclose(np.linalg.norm(nearest, axis=1), 1.0) and np.all(np.sum(nearest * cubes, axis=1) >= 0)
    # The same goal up to symmetry, and its plain angle to the cube is the distance up to symmetry.
    assert np.allclose(orientation_distance(nearest, goals), 0.0, atol=1e-6)
    plain_angle = 2 * np.arccos(np.clip(np.abs(np.sum(nearest * cubes, axis=1)), 0, 1))
    assert np.allclose(plain_angle, orientation_distance(cubes, goals), atol=1e-6)
    # Any equivalent of the goal, either sign, gives the same answer.
    turned = Rotation.from_quat(goals, scalar_first=True) * Rotation.from_matrix(CUBE_SYMMETRIES[rng.integers(24, size=200)])
    for equivalent in (turned.as_quat(scalar_first=True), -goals):
        assert np.allclose(nearest_equivalent_goal(cubes, equivalent), nearest, atol=1e-9)


def test_orientation_goals_are_uniform_on_so3_and_no_goal_is_more_than_62_8_degrees_away():
    goals = OrientationGoals().sample(np.random.default_rng(1), 3000)
    assert np.allclose(np.linalg.norm(goals, axis=1), 1.0)
    distance = np.rad2deg(orientation_distance(np.array([1.0, 0, 0, 0]), goals))
    assert distance.max() < 62.81
    # Share within 20 degrees of a fixed orientation, up to symmetry: 24 caps of SO(3)'s measure,
    # 24 * (a - sin a) / pi for a = 20 deg = 24 * 0.01408 / pi = 0.1076 (no overlap below 31 deg).
    a = np.deg2rad(20)
    assert (distance < 20).mean() == pytest.approx(24 * (a - np.sin(a)) / np.pi, abs=0.02)

"""The six Table I trajectories (data file), the Line/Pyramid slots, and the metrics on hand-made paths."""

from __future__ import annotations

import numpy as np
import pytest

from slim_core import metrics
from slim_core.tasks.arrangements import get_arrangement
from slim_core.tasks.position import RESTING_Z
from slim_core.tasks.trajectories import MAX_POINTS, get_trajectory, trajectory_names, validate_points
from slim_core.world.model import CUBE_HALF

# The start square's corners plus the 2.5 cm a cube can tip sideways while it settles (measured 2.5).
START_CORNERS = np.array([[0.355, -0.145, 0.025], [0.645, 0.145, 0.025], [0.355, 0.145, 0.025], [0.645, -0.145, 0.025]])


def test_six_trajectories_of_five_points_reachable_from_every_start_and_one_lifts_10_cm():
    names = trajectory_names()
    assert len(names) == 6 and len(set(names)) == 6
    for name in names:
        trajectory = get_trajectory(name)
        assert trajectory.offsets.shape == (5, 3)
        trajectory.in_world(START_CORNERS)  # raises if any point leaves the reachable area
    assert max(get_trajectory(n).offsets[:, 2].max() for n in names) >= 0.10
    for name in names:  # no point for free at the start; every next point needs the cube to move
        offsets = get_trajectory(name).offsets
        assert np.linalg.norm(offsets[0]) >= 0.06 and np.linalg.norm(np.diff(offsets, axis=0), axis=1).min() >= 0.04
    # The start frame: x, y offset the start centre, z is the height above resting.
    points = get_trajectory("lift").in_world(np.array([0.5, 0.0, 0.0249]))
    assert points[1].tolist() == pytest.approx([0.5, 0.0, RESTING_Z + 0.12])


def test_bad_trajectories_are_refused():
    with pytest.raises(ValueError, match="unknown trajectory 'spiral'; known: straight"):
        get_trajectory("spiral")
    with pytest.raises(ValueError, match="has no points"):
        validate_points(np.zeros((0, 3)))
    with pytest.raises(ValueError, match=f"more than the cap of {MAX_POINTS}"):
        validate_points(np.zeros((MAX_POINTS + 1, 3)))
    with pytest.raises(ValueError, match="not finite"):
        validate_points([[0.5, 0.0, np.nan]])
    with pytest.raises(ValueError, match=r"shape \(P, 3\)"):
        validate_points([[0.5, 0.0]])


def test_line_and_pyramid_slots():
    line = get_arrangement("line").slots
    assert np.allclose(line[:, [0, 2]], [0.5, RESTING_Z]) and np.allclose(np.diff(line[:, 1]), 0.07)
    pyramid = get_arrangement("pyramid").slots
    assert pyramid[1, 1] - pyramid[0, 1] == pytest.approx(2 * CUBE_HALF + 0.01)  # 1 cm gap
    assert pyramid[2].tolist() == pytest.approx([0.5, 0.0, RESTING_Z + 2 * CUBE_HALF])  # on top, centred over the gap
    with pytest.raises(ValueError, match="unknown arrangement 'tower'"):
        get_arrangement("tower")


def test_max_distance_and_points_success_on_a_hand_made_path():
    waypoints = np.array([[0.5, 0.0, 0.025], [0.6, 0.0, 0.025], [0.6, 0.1, 0.025]])
    # Point 0 pursued for 2 steps (closest 0.03: reached), point 1 for 2 steps (closest 0.06: missed),
    # point 2 for 1 step (0.04: reached).
    positions = np.array([[0.46, 0.0, 0.025], [0.47, 0.0, 0.025], [0.52, 0.0, 0.025], [0.54, 0.0, 0.025], [0.6, 0.06, 0.025]])
    index = np.array([0, 0, 1, 1, 2])
    unsafe = np.array([False, True, False, False, False])
    m = metrics.trajectory_following_metrics(positions, index, waypoints, unsafe)
    assert m["points_success"] == 2 and m["overall_success"] == 0
    assert m["max_distance"] == pytest.approx(0.06)  # the largest closest approach: point 1's
    assert m["safety_rate"] == pytest.approx(0.8)
    # A run that stopped before point 2: its distance counts from where the cube was left (0.54, 0):
    # sqrt(0.06^2 + 0.1^2) = 0.1166.
    m = metrics.trajectory_following_metrics(positions[:4], index[:4], waypoints, unsafe[:4])
    assert m["max_distance"] == pytest.approx(np.hypot(0.06, 0.1))
    assert m["points_success"] == 1


def test_arrangement_metrics_and_the_table_row():
    slots = get_arrangement("line").slots
    final = slots + np.array([[0.01, 0, 0], [0.0, 0.049, 0], [0.0, 0.0, 0.08]])  # placed, placed, 8 cm off
    m = metrics.arrangement_metrics(final, slots, np.zeros(10, dtype=bool))
    assert (m["points_success"], m["overall_success"], m["max_distance"], m["safety_rate"]) == pytest.approx((2, 0, 0.08, 1.0))
    row = metrics.table_row(
        [
            {"overall_success": 1.0, "max_distance": 0.04, "points_success": 5.0, "safety_rate": 1.0},
            {"overall_success": 0.0, "max_distance": 0.10, "points_success": 3.0, "safety_rate": 0.99},
        ]
    )
    # 1 of 2 runs: 50 %; max distance 0.07 +- 0.03; points 4 +- 1; safety (100 + 99) / 2 = 99.5 %.
    assert row["overall_success"] == 50.0 and row["runs"] == 2
    assert (row["max_distance_m_mean"], row["max_distance_m_std"]) == pytest.approx((0.07, 0.03))
    assert (row["points_success_mean"], row["points_success_std"]) == pytest.approx((4.0, 1.0))
    assert row["safety_rate"] == pytest.approx(99.5)

"""The waypoint planner (ordering, budgets, stop on miss, progress, bad input) and arrangement planning (assignment, order, clearance)."""

from __future__ import annotations

import numpy as np
import pytest

from slim_core.control.planner import PlannerConfig, WaypointPlanner, plan_arrangement
from slim_core.tasks.arrangements import get_arrangement
from slim_core.tasks.position import RESTING_Z

Z = RESTING_Z
POINTS = np.array([[0.5, 0.0, Z], [0.6, 0.0, Z], [0.6, 0.1, Z]])


def test_points_are_handed_out_in_order_and_count_within_5_cm():
    planner = WaypointPlanner(POINTS, PlannerConfig(steps_per_point=10))
    assert planner.goals.tolist() == [POINTS[0].tolist()]
    # The cube sits on point 2 while point 0 is the goal: no credit for point 2, it is not current.
    planner.update(POINTS[2][None])
    assert planner.index.tolist() == [0] and not planner.reached.any()
    planner.update((POINTS[0] + [0.049, 0, 0])[None])  # 4.9 cm: reached, point 1 becomes the goal
    assert planner.index.tolist() == [1] and planner.goals[0].tolist() == POINTS[1].tolist()
    planner.update((POINTS[1] + [0.0, 0.05, 0])[None])  # exactly 5 cm: not within
    assert planner.index.tolist() == [1]
    planner.update(POINTS[1][None])
    planner.update(POINTS[2][None])
    assert planner.finished.tolist() == [True] and planner.reached.all()
    progress = planner.progress()
    assert progress == {"state": "done", "current_index": 2, "points": 3, "points_reached": 3, "missed_points": [], "max_distance_so_far": pytest.approx(0.049)}


def test_a_point_not_reached_within_its_budget_is_missed_and_the_run_moves_on_or_stops():
    far = (POINTS[0] + [0.0, 0.2, 0.0])[None]
    moving_on = WaypointPlanner(POINTS, PlannerConfig(steps_per_point=3))
    stopping = WaypointPlanner(POINTS, PlannerConfig(steps_per_point=3, stop_on_miss=True))
    for planner in (moving_on, stopping):
        planner.update(far)
        planner.update(far)
        assert planner.index.tolist() == [0]  # two steps on point 0: still within its budget
        planner.update(far)  # the third step ends its budget
    assert moving_on.index.tolist() == [1] and moving_on.missed[0].tolist() == [True, False, False] and not moving_on.finished[0]
    assert stopping.finished.tolist() == [True] and stopping.progress()["state"] == "stopped"
    assert stopping.progress()["missed_points"] == [0] and stopping.progress()["max_distance_so_far"] == pytest.approx(0.2)


def test_worlds_run_independently_with_their_own_point_counts_and_cubes():
    planner = WaypointPlanner([POINTS, POINTS[:1]], object_of_point=[np.array([0, 0, 1]), np.array([2])])
    assert planner.n_points.tolist() == [3, 1] and planner.active_object.tolist() == [0, 2]
    cubes = np.zeros((2, 3, 3)) + [0.5, 0.2, Z]
    cubes[0, 0] = POINTS[0]  # world 0's cube 0 reaches its first point; world 1's cube 2 is elsewhere
    planner.update(cubes)
    assert planner.index.tolist() == [1, 0]
    cubes[0, 0] = POINTS[1]
    planner.update(cubes)
    assert planner.active_object.tolist() == [1, 2]  # point 2 of world 0 is for cube 1


@pytest.mark.parametrize(
    ("waypoints", "message"),
    [
        ([], "no waypoints"),
        ([np.zeros((0, 3))], "has no points"),
        ([np.tile(POINTS[:1], (101, 1))], "more than the cap of 100"),
        ([np.array([[0.5, np.nan, Z]])], "not finite"),
        ([np.array([[0.5, 0.0, -0.1]])], "below the table top"),
        ([np.array([[1.2, 0.0, Z]])], "outside the reachable area"),
    ],
)
def test_bad_waypoints_are_refused_before_anything_runs(waypoints, message):
    with pytest.raises(ValueError, match=message):
        WaypointPlanner(waypoints)


def test_bad_positions_and_budgets_are_refused():
    with pytest.raises(ValueError, match="must be finite"):
        WaypointPlanner(POINTS).update(np.array([[np.nan, 0.0, Z]]))
    with pytest.raises(ValueError, match="steps_per_point must be >= 1"):
        PlannerConfig(steps_per_point=0)


def test_cubes_go_to_the_nearest_slots_bottom_up():
    slots = get_arrangement("pyramid").slots
    # Cube 0 starts 10 cm from the top slot's footprint, cube 1 beside slot 0, cube 2 beside slot 1.
    starts = np.array([[0.6, 0.0, Z], [0.45, -0.1, Z], [0.45, 0.1, Z]])
    plan = plan_arrangement(starts, get_arrangement("pyramid"))
    assert plan.slot_order.tolist() == [0, 1, 2]  # the top slot last
    assert plan.cube_of_slot.tolist() == [1, 2, 0]
    assert [p[-1].tolist() for p in plan.paths] == slots.tolist()  # every path ends on its slot
    top = plan.paths[2]
    assert top[:-1, 2].max() >= slots[2, 2] + 0.05  # carried above the base before being lowered
    assert plan.object_of_point.tolist() == [1] * 5 + [2] * 5 + [0] * 5


@pytest.mark.parametrize("name", ["line", "pyramid"])
def test_paths_keep_clear_of_the_cubes_already_placed(name):
    arrangement = get_arrangement(name)
    clearance = 0.08
    rng = np.random.default_rng(3)
    for _ in range(300):
        starts = np.column_stack([rng.uniform(0.38, 0.62, 3), rng.uniform(-0.12, 0.12, 3), np.full(3, Z)])
        plan = plan_arrangement(starts, arrangement, clearance)
        for k, (slot, path) in enumerate(zip(plan.slot_order, plan.paths)):
            assert len(path) >= 5
            start = starts[plan.cube_of_slot[slot]]
            placed = arrangement.slots[plan.slot_order[:k]]
            polyline = np.concatenate([start[None], path])
            for obstacle in placed:
                if np.linalg.norm(obstacle[:2] - start[:2]) < clearance:
                    continue  # starts beside a placed cube: leaves it directly
                for a, b in zip(polyline[:-2], polyline[1:-1]):  # every leg but the one into the slot
                    t = np.clip(np.dot(obstacle - a, b - a) / max(np.dot(b - a, b - a), 1e-12), 0, 1)
                    assert np.linalg.norm(a + t * (b - a) - obstacle) >= clearance - 1e-9

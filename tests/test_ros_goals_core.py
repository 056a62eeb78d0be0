"""The goal layer's node logic without ROS: input checks, the planner loop, the controller loop."""

from __future__ import annotations

import os

import numpy as np
import pytest

from slim_core.control.planner import PlannerConfig
from slim_core.layout import OBS, OBS_DIM
from slim_core.runtime.controller_loop import STOP, ControllerLoop
from slim_core.runtime.goals import Goal, GoalRules, validate_arrangement, validate_goal, validate_path
from slim_core.runtime.planner_loop import ACTIVE, FAILED, IDLE, REACHED, PlannerLoop
from slim_core.runtime.validation import InvalidMessage

RULES = GoalRules()
NOW = 10**18
IDENTITY = [1.0, 0.0, 0.0, 0.0]
POINTS = np.array([[0.50, 0.00, 0.025], [0.55, 0.00, 0.025], [0.60, 0.00, 0.025]])


def path(points, frames=None, frame_id="world", stamp_ns=0):
    quats = np.tile(IDENTITY, (len(points), 1))
    return validate_path(points, quats, frames or [""] * len(points), frame_id=frame_id, stamp_ns=stamp_ns, now_ns=NOW, rules=RULES)


def test_a_good_path_and_the_empty_path_pass():
    positions, quats = path(POINTS)
    assert positions.shape == (3, 3) and quats.shape == (3, 4)
    assert path(np.zeros((0, 3)))[0].shape == (0, 3)  # the cancel message
    assert path(POINTS, stamp_ns=NOW - 1_000_000_000)[0].shape == (3, 3)  # 1 s old: fine for a goal


@pytest.mark.parametrize("points, kwargs, reason", [
    ([[0.5, np.nan, 0.025]], {}, "not finite"),
    ([[0.5, np.inf, 0.025]], {}, "not finite"),
    ([[0.5, 0.0, -0.1]], {}, "below the table"),
    ([[2.0, 0.0, 0.025]], {}, "outside the reachable area"),
    ([[0.5, 0.0, 0.025]], {"frame_id": "map"}, "unknown frame_id 'map'"),
    ([[0.5, 0.0, 0.025]], {"frames": ["base"]}, "path point 0 has frame_id 'base'"),
    ([[0.5, 0.0, 0.025]] * 101, {}, "101 points, at most 100"),
    ([[0.5, 0.0, 0.025]], {"stamp_ns": NOW - 3_000_000_000}, "stale: stamped 3000 ms ago"),
    ([[0.5, 0.0, 0.025]], {"stamp_ns": NOW + 1_000_000_000}, "in the future"),
])
def test_bad_paths_are_rejected_with_the_reason(points, kwargs, reason):
    with pytest.raises(InvalidMessage, match=reason):
        path(np.array(points), **kwargs)


def test_goal_and_arrangement_checks():
    goal = validate_goal([0.5, 0.0, 0.1], [2.0, 0.0, 0.0, 0.0], frame_id="world", stamp_ns=0, now_ns=NOW, rules=RULES)
    np.testing.assert_allclose(goal.orientation, IDENTITY)  # normalized
    with pytest.raises(InvalidMessage, match="goal orientation"):
        validate_goal([0.5, 0.0, 0.1], [0.0, 0.0, 0.0, 0.0], frame_id="world", stamp_ns=0, now_ns=NOW, rules=RULES)
    with pytest.raises(InvalidMessage, match="arrangement has 2 poses, the world has 3 cubes"):
        validate_arrangement(POINTS[:2], n_cubes=3, frame_id="world", stamp_ns=0, now_ns=NOW, rules=RULES)


def test_planner_loop_follows_preempts_cancels_and_times_out():
    loop = PlannerLoop(PlannerConfig(steps_per_point=3))
    assert loop.state == IDLE and loop.goal is None
    loop.follow(POINTS)
    assert loop.state == ACTIVE and loop.status()["plan"] == 1
    np.testing.assert_array_equal(loop.goal, POINTS[0])
    loop.step(POINTS[0][None] + [0.04, 0, 0])  # 4 cm: reached
    np.testing.assert_array_equal(loop.goal, POINTS[1])
    assert loop.status()["pursued"] == 0 and loop.status()["points_reached"] == 1
    far = np.array([[0.3, 0.2, 0.025]])
    for _ in range(3):  # three steps without reaching point 1: missed
        loop.step(far)
    status = loop.status()
    assert status["missed_points"] == [1] and status["current_index"] == 2
    # closest approach to point 1 was |(0.55, 0) - (0.3, 0.2)| = sqrt(0.0625 + 0.04) = 0.3202 m
    assert status["max_distance_so_far"] == pytest.approx(np.sqrt(0.1025))
    loop.follow(POINTS[::-1])  # preemption: the new plan starts at its first point
    assert loop.status()["plan"] == 2 and loop.status()["missed_points"] == []
    np.testing.assert_array_equal(loop.goal, POINTS[2])
    loop.cancel()
    assert loop.state == IDLE and loop.goal is None


def test_planner_loop_ends_reached_or_failed():
    loop = PlannerLoop(PlannerConfig(steps_per_point=1))
    loop.follow(POINTS[:2])
    loop.step(POINTS[0][None])
    loop.step(POINTS[1][None])
    assert loop.state == REACHED and loop.goal is None and loop.status()["pursued"] == 1  # the last judged step
    loop.step(POINTS[1][None])
    assert loop.status()["pursued"] is None  # after the end nothing is judged
    loop.follow(POINTS[:1])
    loop.step(np.array([[0.3, 0.2, 0.025]]))
    assert loop.state == FAILED and "missed points [0]" in loop.status()["reason"]


def test_planner_loop_refuses_cube_poses_that_miss_the_plans_cubes():
    loop = PlannerLoop(PlannerConfig(steps_per_point=5))
    with pytest.raises(ValueError, match="0 cube poses, expected at least 1"):
        loop.step(np.zeros((0, 3)))  # idle too: a world always has a cube
    two = np.array([[0.4, 0.0, 0.025], [0.6, 0.0, 0.025]])
    loop.arrange(np.array([[0.5, 0.1, 0.025], [0.5, 0.1, 0.075]]), two)
    before = loop.status()
    for bad in (two[:1], np.zeros((2, 2)), np.zeros(3)):
        with pytest.raises(ValueError, match="cube poses, expected at least 2"):
            loop.step(bad)
    assert loop.status() == before  # nothing judged
    loop.step(two)
    assert loop.status()["pursued"] == 0


def test_a_users_cube_choice_sets_the_next_paths_cube_and_is_refused_during_a_plan():
    loop = PlannerLoop(PlannerConfig(steps_per_point=5))
    loop.choose_cube(2, n_cubes=3)
    loop.follow(POINTS[:1])
    assert loop.planner.object_of_point[0, 0] == 2  # the path is for the chosen cube
    with pytest.raises(ValueError, match="plan 1 moves cube 2 now"):
        loop.choose_cube(0, n_cubes=3)
    loop.choose_cube(2, n_cubes=3)  # the plan's own cube: nothing to refuse
    loop.cancel()
    for bad in (3, -1):
        with pytest.raises(ValueError, match=f"no cube {bad} in a world of 3 cubes"):
            loop.choose_cube(bad, n_cubes=3)
    assert loop.active_cube == 2


def test_planner_loop_fails_a_running_plan_when_the_episode_changes():
    loop = PlannerLoop(PlannerConfig(steps_per_point=5))
    loop.world_episode(3)  # the first number heard (the simulator's current one) is no reset
    loop.follow(POINTS)
    loop.world_episode(3)  # heard again (a late joiner's copy): no change
    assert loop.state == ACTIVE
    loop.step(POINTS[0][None])
    loop.world_episode(4)
    assert loop.state == FAILED and loop.goal is None
    assert loop.status()["reason"] == "the world was reset during the plan (episode 4)"
    assert loop.status()["points_reached"] == 1  # what was done before the reset stands
    loop.world_episode(5)  # no plan running: nothing to fail
    assert loop.state == FAILED and "episode 4" in loop.status()["reason"]
    loop.follow(POINTS)  # a new plan on the new world runs
    assert loop.state == ACTIVE


class ConstantSelector:
    """Returns z = e_k on its k-th call: the test sees when it was asked."""

    def __init__(self) -> None:
        self.calls = 0

    def reset(self, n_envs: int) -> None:
        self.calls = 0

    def select(self, obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
        self.calls += 1
        return np.eye(6)[[self.calls % 6]]


def observation(cube) -> np.ndarray:
    obs = np.zeros(OBS_DIM)
    OBS.get(obs, "object_pos")[:] = cube
    OBS.get(obs, "object_quat")[:] = IDENTITY
    return obs


def test_controller_selects_every_k_steps_and_on_a_new_goal_then_holds_when_reached():
    selector = ConstantSelector()
    loop = ControllerLoop(selector, steps_per_selection=3)
    far = observation([0.3, 0.2, 0.025])
    assert loop.step(far) is None and loop.state == IDLE  # no goal: nothing
    np.testing.assert_array_equal(loop.set_goal(Goal(POINTS[0], np.array(IDENTITY))), np.eye(6)[1])  # at once, on the latest obs
    published = [loop.step(far) for _ in range(7)]
    # then every 3rd observation: steps 2 and 5 choose (calls 2, 3 -> e_2, e_3); the others publish nothing
    assert [p is not None for p in published] == [False, False, True, False, False, True, False]
    np.testing.assert_array_equal(published[5], np.eye(6)[3])
    assert loop.set_goal(Goal(POINTS[1], np.array(IDENTITY))) is not None and selector.calls == 4  # a new goal chooses at once
    assert loop.step(observation(POINTS[1] + [0.0, 0.049, 0.0])) is STOP  # 4.9 cm: reached, stop the skill
    assert loop.state == REACHED and loop.status()["distance"] == pytest.approx(0.049)
    assert loop.step(far) is None  # reached stays reached until a new goal


def test_controller_times_out_and_cancel_stops_a_running_skill():
    loop = ControllerLoop(ConstantSelector(), steps_per_selection=25, goal_timeout_steps=2)
    far = observation([0.3, 0.2, 0.025])
    assert loop.set_goal(Goal(POINTS[0], np.array(IDENTITY))) is None  # no observation yet: choose at the first
    assert loop.step(far) is not None and loop.step(far) is None
    assert loop.step(far) is STOP and loop.state == FAILED
    loop.set_goal(Goal(POINTS[0], np.array(IDENTITY)))
    loop.step(far)
    assert loop.cancel() is STOP and loop.state == IDLE
    assert loop.cancel() is None  # nothing running: nothing to stop


def test_an_empty_skill_stops_the_executor():
    from slim_core.learning.policy import SkillPolicy
    from slim_core.runtime.executor import SkillExecutor

    executor = SkillExecutor(SkillPolicy.untrained(seed=0))
    executor.set_skill([1, 0, 0, 0, 0, 0])
    assert executor.act(observation(POINTS[0])).shape == (7,)
    assert executor.set_skill([]) is None
    assert executor.act(observation(POINTS[0])) is None  # no skill: no command, the arm holds


def test_send_builds_each_message_and_refuses_bad_input_in_one_line():
    from slim_core.recording import topics as rec
    from slim_core.runtime.sending import outgoing

    straight = outgoing("waypoints", ["1"])  # row 1 of Table I, placed at the cube's position
    assert straight.topic == rec.WAYPOINTS and straight.needs_cube and straight.msgtype == "nav_msgs/msg/Path"
    from slim_core.tasks.trajectories import get_trajectory, trajectory_names

    start = np.array([0.5, 0.0, 0.025])
    poses = straight.build(5, start)["poses"]
    expected = get_trajectory(trajectory_names()[0]).in_world(start)
    assert [[p["pose"]["position"][k] for k in "xyz"] for p in poses] == expected.tolist()
    assert len(outgoing("waypoints", ["0.5,0,0.025;0.55,0,0.025"]).build(5, None)["poses"]) == 2
    assert outgoing("cancel", []).build(5, None)["poses"] == []
    assert outgoing("reset", ["7"]).build(5, None) == {"data": 7}
    assert outgoing("reset", ["-1"]).build(5, None) == {"data": -1}  # what the simulator takes as "its next seed"
    assert len(outgoing("arrange", ["pyramid"]).build(5, None)["poses"]) == 3
    for command, values, reason in [("waypoints", ["9"], "row 9 does not exist"), ("waypoints", ["0.5,0"], "three numbers"),
                                    ("goal", ["0.5", "0", "-1"], "below the table"), ("arrange", ["tower"], "line|pyramid"),
                                    ("reset", ["x"], "SEED"), ("reset", ["-5"], "-1: the world's next seed"), ("jump", [], "unknown command")]:
        with pytest.raises(ValueError, match=reason):
            outgoing(command, values)


def test_rerun_view_draws_waypoints_with_reach_spheres_cancel_stop_and_the_planner_state(tmp_path):
    import rerun as rr

    from slim_core.recording.rerun_view import RerunLogger, finish_recording, open_recording
    from slim_core.world.model import SceneSpec, build_model

    rrd = tmp_path / "view.rrd"
    rec = open_recording(rrd)
    logger = RerunLogger(rec, build_model(SceneSpec()))
    logger.set_time(1)
    logger.log_waypoints(POINTS)
    logger.log_planner_state(ACTIVE, "active: following 3 waypoints")
    logger.log_skill(np.zeros(0))
    logger.log_waypoints(np.zeros((0, 3)))
    logger.log_planner_state(IDLE, "idle: cancelled")
    finish_recording(rec)
    entities = set(rr.chunk.RrdReader(rrd).store().schema().entity_paths())
    assert {"/world/waypoints/reach", "/world/waypoints/points", "/planner/state", "/events"} <= entities


def test_the_simulator_starts_where_a_plain_world_of_the_same_seed_starts():
    from slim_core.runtime.sim_loop import SimLoop
    from slim_core.world import PandaWorld, WorldConfig

    plain = PandaWorld(WorldConfig(), n_envs=1, seed=3)
    loop = SimLoop(PandaWorld(WorldConfig(), n_envs=1, seed=3))
    np.testing.assert_array_equal(OBS.get(loop.obs, "object_pos"), plain.object_poses()[0, 0, :3])


def test_at_a_handover_the_planner_reports_the_cube_judged_and_the_next_steps_apart():
    loop = PlannerLoop(PlannerConfig(steps_per_point=5))
    cubes = np.array([[0.45, 0.1, 0.025], [0.5, -0.1, 0.025]])
    loop.arrange(np.array([[0.6, 0.0, 0.025], [0.6, 0.0, 0.075]]), cubes)
    first = loop.active_cube
    while loop.active_cube == first and loop.state == ACTIVE:  # carry the first cube along its path
        moved = cubes.copy()
        moved[first] = loop.goal
        loop.step(moved)
    status = loop.status()
    assert status["active_cube"] != first and status["pursued_cube"] == first  # its last point was judged on it
    loop.step(moved)
    assert loop.status()["pursued_cube"] == loop.status()["active_cube"] != first


def test_arrangement_metrics_of_a_plan_find_each_cubes_slot_as_its_last_point():
    from slim_core.recording.analyze import RunArrays, arrangement_metrics_of_plan

    waypoints = np.array([[0.45, 0.0, 0.025], [0.5, 0.0, 0.025], [0.55, 0.0, 0.025], [0.6, 0.0, 0.025]])
    run = RunArrays(np.zeros((4, 3)), np.array([False, False, False, True]), {}, waypoints=waypoints,
                    waypoint_index=np.array([0, 1, 2, 3]), active_object=np.array([1, 1, 0, 0]),
                    final_cubes=np.array([[0.6, 0.1, 0.025], [0.5, 0.03, 0.025], [0.3, 0.2, 0.025]]))
    result = arrangement_metrics_of_plan(run)
    # cube 1's slot is point 1: 3 cm away (placed); cube 0's is point 3: 10 cm away; cube 2 took no part
    assert result["points_success"] == 1.0 and result["overall_success"] == 0.0
    assert result["max_distance"] == pytest.approx(0.1) and result["safety_rate"] == 0.75


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() != 0, reason="named network namespaces need root")
def test_the_named_namespace_holds_only_loopback_and_is_refused_otherwise():
    import subprocess

    from slim_core.runtime.netns import ensure_named_namespace

    name = f"slim-test-{os.getpid()}"
    try:
        path = ensure_named_namespace(name)
        assert path.exists() and ensure_named_namespace(name) == path  # a second terminal joins the same one
        listed = subprocess.run(["ip", "-n", name, "-o", "link", "show"], capture_output=True, text=True, check=True).stdout
        assert [line.split(":")[1].strip() for line in listed.splitlines()] == ["lo"] and "UP" in listed
        # A veth pair with both ends inside (connected only to itself, left down) stands for any
        # non-loopback interface: refused.
        subprocess.run(["ip", "-n", name, "link", "add", "v0", "type", "veth", "peer", "name", "v1"], check=True)
        with pytest.raises(RuntimeError, match=r"has interfaces \['lo', 'v0', 'v1'\]"):
            ensure_named_namespace(name)
    finally:
        subprocess.run(["ip", "netns", "delete", name], capture_output=True)
    for bad in ("", "a/b", ".hidden"):
        with pytest.raises(RuntimeError, match="invalid network namespace name"):
            ensure_named_namespace(bad)

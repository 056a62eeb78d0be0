"""The lockstep protocol's bookkeeping without ROS: turns in the upstream's order, the controller's turn."""

from __future__ import annotations

import numpy as np
import pytest

from slim_core.runtime.controller_loop import ControllerLoop
from slim_core.runtime.goals import Goal
from slim_core.runtime.lockstep import Turns, observation_showing
from slim_core.layout import OBS
from test_ros_goals_core import IDENTITY, POINTS, ConstantSelector, observation


def test_a_turn_waits_for_its_observation_and_hands_out_the_message_its_verdict_carries():
    turns = Turns()
    turns.verdict(10, 1, "z1", "active")  # the verdict overtook its observation
    assert list(turns.take()) == []
    turns.observe(10, observation(POINTS[0]))
    [turn] = turns.take()
    assert (turn.stamp, turn.first, turn.message, turn.verdict) == (10, True, "z1", "active")
    np.testing.assert_array_equal(turn.observation, observation(POINTS[0]))


def test_a_second_verdict_on_the_same_state_hands_out_its_new_message_without_a_new_step():
    turns = Turns()
    turns.observe(10, observation(POINTS[0]))
    turns.verdict(10, 0)
    assert [t.first for t in turns.take()] == [True]
    turns.observe(10, observation(POINTS[1]))  # the state republished (or anything at or before it): ignored
    turns.verdict(10, 1, "goal")  # a plan started while the world waits
    [turn] = turns.take()
    assert not turn.first and turn.message == "goal"
    np.testing.assert_array_equal(turn.observation, observation(POINTS[0]))


def test_a_repeated_verdict_is_a_turn_again_with_nothing_new_so_the_node_answers_again():
    """The planner repeats its verdict while the world waits on a state (a message on the way was
    lost): each node downstream takes the turn again and sends the same answer again."""
    turns = Turns()
    for stamp in (10, 20):
        turns.observe(stamp, observation(POINTS[0]))
    turns.verdict(10, 1, "a")
    turns.verdict(10, 1, "a")  # repeated
    turns.verdict(20, 1, "a")
    turns.verdict(20, 1, "a")
    assert [(t.stamp, t.first, t.message) for t in turns.take()] == [(10, True, "a"), (10, False, None), (20, True, None), (20, False, None)]
    turns.verdict(10, 1, "a")  # a late repeat about an older state: taken at the current one, nothing new
    assert [(t.stamp, t.first, t.message) for t in turns.take()] == [(20, False, None)]


def test_after_a_lost_verdict_or_joining_late_the_latest_message_counts():
    turns = Turns()
    for stamp in (10, 20, 30):
        turns.observe(stamp, observation(POINTS[0]))
    turns.verdict(10, 4, "d")  # joined late: four goals were sent before it heard the planner
    turns.verdict(30, 6, "f")  # the verdict on 20 (counting "e") was lost
    assert [(t.stamp, t.first, t.message) for t in turns.take()] == [(10, True, "d"), (30, True, "f")]
    turns.observe(20, observation(POINTS[1]))  # older than the current state: ignored
    turns.verdict(30, 6, "f")
    assert [(t.stamp, t.first, t.message) for t in turns.take()] == [(30, False, None)]


def test_the_lockstep_controller_chooses_for_a_new_goal_on_the_observation_itself_and_does_not_stop_at_it():
    selector = ConstantSelector()
    loop = ControllerLoop(selector, steps_per_selection=3, stop_at_goal=False)
    far, at_first = observation([0.3, 0.2, 0.025]), observation(POINTS[0])
    assert loop.turn(far, True, []) == [] and selector.calls == 0  # idle: nothing
    [z] = loop.turn(far, False, [Goal(POINTS[0], np.array(IDENTITY))])  # the plan starts on the waiting state
    np.testing.assert_array_equal(z, np.eye(6)[1])
    assert [len(loop.turn(far, True, [])) for _ in range(3)] == [0, 0, 1]  # then every K = 3 observations
    assert loop.turn(at_first, True, []) == [] and loop.state == "active"  # at the goal: the planner judges, no stop
    # The planner moved on after judging this state: one choice for the new goal, none for the old one.
    [z] = loop.turn(at_first, True, [Goal(POINTS[1], np.array(IDENTITY))])
    assert selector.calls == 3 and np.array_equal(z, np.eye(6)[3]) and loop.goal.position.tolist() == POINTS[1].tolist()


def test_a_turn_observes_its_state_with_the_cube_the_verdict_names():
    obs = observation(POINTS[0])
    cubes = np.arange(2 * 13, dtype=float).reshape(2, 13)  # two cubes' CUBE_STATE
    shown = observation_showing((obs, cubes), 1)
    np.testing.assert_array_equal(OBS.get(shown, "object_pos"), [13.0, 14.0, 15.0])
    np.testing.assert_array_equal(OBS.get(shown, "object_angvel"), [23.0, 24.0, 25.0])
    np.testing.assert_array_equal(OBS.get(shown, "ee_pos"), OBS.get(obs, "ee_pos"))  # the rest as observed
    np.testing.assert_array_equal(obs, observation(POINTS[0]))  # a copy: the stored observation is unchanged
    assert observation_showing((obs, None), 1) is obs  # one cube: the observation as sent
    assert observation_showing((obs, cubes), None) is obs  # no cube named (no planner upstream)
    with pytest.raises(ValueError, match="names cube 2, the observation has 2"):
        observation_showing((obs, cubes), 2)

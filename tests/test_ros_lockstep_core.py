"""The lockstep protocol's bookkeeping without ROS: turns in the upstream's order, the controller's turn."""

from __future__ import annotations

import numpy as np
import pytest

from slim_core.runtime.controller_loop import ControllerLoop
from slim_core.runtime.goals import Goal
from slim_core.runtime.lockstep import Turns, observation_showing
from slim_core.layout import OBS
from test_ros_goals_core import IDENTITY, POINTS, ConstantSelector, observation


def test_a_turn_waits_for_its_observation_and_every_message_its_verdict_counts():
    turns = Turns()
    turns.verdict(10, 1, "active")  # the verdict overtook both its observation and its message
    assert list(turns.take()) == []
    turns.observe(10, observation(POINTS[0]))
    assert list(turns.take()) == []
    turns.message("z1")
    [turn] = turns.take()
    assert (turn.stamp, turn.first, turn.messages, turn.verdict) == (10, True, ["z1"], "active")
    np.testing.assert_array_equal(turn.observation, observation(POINTS[0]))


def test_a_second_verdict_on_the_same_state_hands_out_messages_without_a_new_step():
    turns = Turns()
    turns.observe(10, observation(POINTS[0]))
    turns.verdict(10, 0)
    assert [t.first for t in turns.take()] == [True]
    turns.observe(10, observation(POINTS[1]))  # the state republished (or anything at or before it): ignored
    turns.message("goal")
    turns.verdict(10, 1)  # a plan started while the world waits
    [turn] = turns.take()
    assert not turn.first and turn.messages == ["goal"]
    np.testing.assert_array_equal(turn.observation, observation(POINTS[0]))


def test_turns_come_in_the_upstreams_order_and_extra_messages_wait_for_a_count():
    turns = Turns()
    for stamp in (10, 20, 30):
        turns.observe(stamp, observation(POINTS[0]))
    turns.message("a")
    turns.message("b")  # e.g. a user's message on the same topic: handed out at the next verdict
    turns.verdict(20, 1)
    turns.verdict(30, 1)
    assert [(t.stamp, t.messages) for t in turns.take()] == [(20, ["a"]), (30, [])]
    turns.observe(20, observation(POINTS[1]))  # older than the current state: ignored
    turns.verdict(30, 2)
    assert [(t.stamp, t.first, t.messages) for t in turns.take()] == [(30, False, ["b"])]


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

"""The ROS runtime's logic without ROS: validation, the monitor's decision, pacing, the sim loop."""

from __future__ import annotations

import numpy as np
import pytest

from slim_core.layout import ACTION, CUBE_STATE, OBS, showing_cube
from slim_core.recording import topics as rec
from slim_core.recording import messages
from slim_core.recording.messages import action_to_command
from slim_core.runtime import netns
from slim_core.runtime.graph import node_command, ros_value
from slim_core.runtime.monitor import FORWARD, REPLACE, CommandWatchdog, SafetyMonitor, hold_action
from slim_core.runtime.sim_loop import RealTimePacer, SimLoop
from slim_core.runtime.topics import GRAPH, graph_table
from slim_core.runtime.validation import (
    InvalidMessage,
    StampPolicy,
    observation_parts,
    observation_values,
    validate_arm_command,
    validate_observation,
    validate_skill,
)
from slim_core.world.model import ARM_JOINTS, FINGER_JOINTS
from slim_core.world.world import PandaWorld, WorldConfig

NOW = 1_000_000_000_000  # ns
POLICY = StampPolicy(max_age_s=0.25, max_future_s=0.05)


def command(axes=(0.0,) * 6, buttons=(0,), stamp_ns=NOW, frame_id="world"):
    return validate_arm_command(axes, buttons, stamp_ns=stamp_ns, now_ns=NOW, frame_id=frame_id,
                                frames=("world",), stamp_policy=POLICY)


# ---------------------------------------------------------------- validation
def test_valid_command_becomes_the_world_action():
    action = command(axes=(0.5, -1.0, 0.0, 0.0, 0.25, 1.0), buttons=(1,))
    np.testing.assert_array_equal(action, [0.5, -1.0, 0.0, 0.0, 0.25, 1.0, 1.0])  # gripper bit 1 -> +1 (close)
    assert command(buttons=(0,))[ACTION["gripper"]][0] == -1.0
    arm, close = action_to_command(action)
    assert close and np.array_equal(arm, action[:6])


@pytest.mark.parametrize(
    ("kwargs", "reason"),
    [
        ({"axes": (np.nan, 0, 0, 0, 0, 0)}, "NaN/Inf at index [0]"),
        ({"axes": (0, 0, 0, 0, np.inf, 0)}, "NaN/Inf at index [4]"),
        ({"axes": (0.0,) * 7}, "has 7 values, expected 6"),
        ({"axes": (0, 0, 1.5, 0, 0, 0)}, "axis 2 = 1.5 is outside [-1, 1]"),
        ({"buttons": (2,)}, "gripper 0 (open) or 1 (close)"),
        ({"buttons": ()}, "gripper 0 (open) or 1 (close)"),
        ({"frame_id": "panda_hand"}, "unknown frame_id 'panda_hand'"),
        ({"frame_id": ""}, "unknown frame_id ''"),
        ({"stamp_ns": NOW - 300_000_000}, "stale: stamped 300 ms ago (max 250 ms)"),
        ({"stamp_ns": NOW + 100_000_000}, "100 ms in the future"),
        ({"stamp_ns": 0}, "no stamp"),
    ],
)
def test_bad_commands_are_rejected_with_the_reason(kwargs, reason):
    with pytest.raises(InvalidMessage, match=reason.replace("[", r"\[").replace("]", r"\]").replace("(", r"\(").replace(")", r"\)")):
        command(**kwargs)


def test_float32_rounding_of_one_is_accepted():
    # 1.0 computed in float64, sent as float32 and read back: within the tolerance, accepted as it
    # is (the world clips, once, where the action enters it).
    assert command(axes=(np.float32(1.0000001), 0, 0, 0, 0, 0))[0] == pytest.approx(1.0, abs=1e-6)


def test_skill_is_normalized_and_degenerate_skills_rejected():
    np.testing.assert_allclose(validate_skill([3.0, 4.0, 0, 0, 0, 0]), [0.6, 0.8, 0, 0, 0, 0])  # |(3,4)| = 5
    with pytest.raises(InvalidMessage, match="cannot be normalized"):
        validate_skill([0.0] * 6)
    with pytest.raises(InvalidMessage, match="has 5 values, expected 6"):
        validate_skill([1.0] * 5)
    with pytest.raises(InvalidMessage, match="NaN/Inf"):
        validate_skill([np.nan, 1, 0, 0, 0, 0])
    with pytest.raises(InvalidMessage, match="has 41 values, expected 42"):
        validate_observation(np.zeros(41))


def test_an_observation_message_is_read_by_its_names():
    msg = messages.observation(NOW, np.arange(42.0))
    np.testing.assert_array_equal(observation_values(msg["name"], msg["position"]), np.arange(42.0))
    swapped = list(OBS.element_names)
    swapped[26], swapped[27] = swapped[27], swapped[26]  # ee_quat's w and x
    with pytest.raises(InvalidMessage, match=r"value 26 is named 'ee_quat\[1\]', expected 'ee_quat\[0\]'"):
        observation_values(swapped, msg["position"])
    with pytest.raises(InvalidMessage, match="names 9 values, expected the 42 of slim's layout"):
        observation_values(ARM_JOINTS + FINGER_JOINTS, np.zeros(9))  # a /joint_states message is not an observation
    assert observation_parts(msg["name"], msg["position"])[1] is None


def test_a_world_of_several_cubes_observes_any_of_them_from_the_cube_states_it_sends():
    """Every cube's state in the observation message: a node builds the observation the world would
    report with another active cube, exactly (the lockstep handover)."""
    world = PandaWorld(WorldConfig(n_cubes=3), n_envs=2, seed=3)
    world.reset()
    poses = world.object_poses()
    poses[:, 1, :3] += [0.0, 0.0, 0.2]  # cube 1 dropped from 20 cm: it falls, so velocities are compared too
    world.set_object_poses(np.arange(2), poses)
    for _ in range(4):
        world.step(np.zeros((2, 7)))
    obs, states = world.observe(), world.object_states()
    assert np.abs(states[:, 1, CUBE_STATE["object_linvel"]]).max() > 0.1
    msg = messages.observation(NOW, obs[0], world.gripper_state()[0], states[0])
    assert msg["name"][47] == "cube0/object_pos[0]" and msg["name"][-1] == "cube2/object_angvel[2]"
    sent, gripper, cubes = observation_parts(msg["name"], msg["position"])
    np.testing.assert_array_equal(sent, obs[0])
    np.testing.assert_array_equal(cubes, states[0])
    for k in range(3):
        world.set_active_object(k)
        np.testing.assert_array_equal(showing_cube(obs, states[:, k]), world.observe())
    with pytest.raises(InvalidMessage, match="and 13 more per cube"):
        observation_parts(msg["name"][:-1], msg["position"][:-1])
    renamed = list(msg["name"])
    renamed[60] = "cube9/object_pos[0]"
    with pytest.raises(InvalidMessage, match=r"value 60 is named 'cube9/object_pos\[0\]', expected 'cube1/object_pos\[0\]'"):
        observation_parts(renamed, msg["position"])
    with pytest.raises(ValueError, match="follow the gripper state"):
        messages.observation(NOW, obs[0], None, states[0])


def test_panda_sims_observation_carries_the_gripper_state_after_its_42_values():
    msg = messages.observation(NOW, np.arange(42.0), np.arange(42.0, 47.0))
    assert msg["name"][42:] == ("finger_pos[0]", "finger_pos[1]", "finger_vel[0]", "finger_vel[1]", "finger_setpoint[0]")
    np.testing.assert_array_equal(observation_values(msg["name"], msg["position"]), np.arange(42.0))
    np.testing.assert_array_equal(observation_parts(msg["name"], msg["position"])[1], np.arange(42.0, 47.0))
    renamed = list(msg["name"])
    renamed[46] = "finger_force[0]"
    with pytest.raises(InvalidMessage, match=r"value 46 is named 'finger_force\[0\]', expected 'finger_setpoint\[0\]'"):
        observation_values(renamed, msg["position"])
    with pytest.raises(InvalidMessage, match="46 values, expected 47"):
        observation_parts(msg["name"], msg["position"][:46])
    with pytest.raises(InvalidMessage, match="gripper state contains NaN/Inf"):
        observation_parts(msg["name"], np.r_[msg["position"][:46], np.nan])


# ---------------------------------------------------------------- the monitor
# (its adversarial tests are in test_safety_monitor.py)
@pytest.fixture(scope="module")
def world():
    world = PandaWorld(WorldConfig(), n_envs=1, seed=0)
    yield world
    world.close()


@pytest.fixture()
def monitor(world):
    monitor = SafetyMonitor.for_world(world.config)
    monitor.observe(world.reset(seed=0)[0])
    return monitor


def test_ready_pose_is_safe_and_small_commands_pass(monitor):
    assert not any(monitor.current.values())
    decision = monitor.decide(np.array([0.5, 0.0, -0.5, 0.0, 0.0, 0.5, 1.0]))
    assert decision.kind == FORWARD and decision.scale == 1.0 and decision.fired == ()


def test_without_a_safe_fraction_the_command_is_replaced_by_a_hold(world):
    monitor = SafetyMonitor.for_world(world.config, clamp_levels=2)  # only 1.0 and 0.0
    monitor.observe(world.reset(seed=0)[0])
    decision = monitor.decide(np.array([1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]))
    assert decision.kind == REPLACE and decision.scale == 0.0
    np.testing.assert_array_equal(decision.action, hold_action(close_gripper=True))


def test_an_unsafe_state_is_reported_as_the_training_indicator_sees_it(world, monitor):
    obs = world.reset(seed=0)[0].copy()
    OBS.get(obs, "joint_vel")[0] = 5.0  # above 0.9 * 2.175 rad/s
    current = monitor.observe(obs)
    expected = world.safety.evaluate(obs[None], np.array([False]))
    assert current == {name: bool(v[0]) for name, v in expected.items()}
    assert current["joint_velocity"] and not current["workspace"]


def test_watchdog_expires_after_the_timeout():
    dog = CommandWatchdog(timeout_s=0.25)
    assert dog.expired(0) and dog.silence_s(0) is None  # nothing received yet: hold
    dog.feed(1_000_000_000)
    assert not dog.expired(1_200_000_000)
    assert dog.expired(1_300_000_000) and dog.silence_s(1_300_000_000) == pytest.approx(0.3)
    with pytest.raises(ValueError):
        CommandWatchdog(0.0)


# ---------------------------------------------------------------- pacing and the sim loop
def test_pacer_keeps_the_grid_and_catches_up_after_a_stall():
    pacer = RealTimePacer(period_s=0.05, max_lag_s=0.5)
    assert pacer.due(10.0)
    pacer.stepped(10.0)
    assert not pacer.due(10.02) and not pacer.behind(10.02)
    assert pacer.due(10.0495)  # a timer 0.5 ms early still takes the step
    pacer.stepped(10.05)
    # A 150 ms stall: steps 2, 3 and 4 were due at 10.10, 10.15, 10.20 -> three steps owed at 10.20.
    owed = 0
    while pacer.behind(10.20):
        pacer.stepped(10.20)
        owed += 1
    assert owed == 3
    # A lag beyond max_lag_s is given up instead of raced through: one step, then the grid again.
    assert pacer.behind(20.0) and pacer.restarts == 1
    pacer.stepped(20.0)
    assert not pacer.behind(20.01) and not pacer.due(20.01)


def test_pacer_takes_one_step_per_tick_whatever_the_timers_phase():
    """Ticks 4 ms before the grid's points (a schedule restarted when a late command came in): each
    tick takes one step, and an answer never takes the next one early. With a 1 ms allowance the ticks
    did nothing and the steps came in pairs 5 ms apart, 95 ms between the pairs."""
    period = 0.05
    pacer = RealTimePacer(period_s=period, max_lag_s=0.5)
    pacer.stepped(0.0)
    steps = []
    for k in range(1, 41):
        tick = k * period - 0.004
        if pacer.due(tick):
            pacer.stepped(tick)
            steps.append(tick)
        assert not pacer.behind(tick + 0.002)  # the answer to that step's observation comes 2 ms later
    assert len(steps) == 40 and np.allclose(np.diff(steps), period)
    # After a stall that is given up, the steps stay on the grid's phase, not the moment the lag was noticed.
    late = 40 * period + 0.7 + 0.013
    assert pacer.behind(late) and pacer.restarts == 1
    pacer.stepped(late)
    assert not pacer.due(late + period - 0.013 - 0.026) and pacer.due(late + period - 0.013 - 0.004)


def test_sim_loop_applies_each_command_once_then_holds(world):
    loop = SimLoop(world)
    start = OBS.get(loop.obs, "ee_pos").copy()
    loop.published(0.0)
    assert loop.submit(np.array([1.0, 0, 0, 0, 0, 0, 1.0]), 0.002)  # answers the observation
    assert not loop.submit(np.array([1.0, 0, 0, 0, 0, 0, 1.0]), 0.003)  # a second answer: not counted twice
    loop.step(0.05)
    moved = OBS.get(loop.obs, "ee_pos") - start
    assert moved[0] > 0.005
    loop.published(0.05)
    loop.step(0.10)  # nothing arrived: hold, the gripper stays closing, one missed command
    assert loop.stats.missed == 1
    assert loop.stats.latencies == [pytest.approx(0.002)]
    summary = loop.stats.summary(20.0)
    assert summary["steps"] == 2 and summary["sim_realtime_factor"] == pytest.approx(2 * 0.05 / 0.05)
    # A command computed for an older observation is applied if nothing newer comes, but it does not answer this one.
    loop.published(0.10)
    assert not loop.submit(np.array([-1.0, 0, 0, 0, 0, 0, 1.0]), 0.101, for_latest=False)
    assert loop.stats.awaiting_since == 0.10 and len(loop.stats.latencies) == 1
    before = OBS.get(loop.obs, "ee_pos")[0]
    loop.step(0.15)
    assert OBS.get(loop.obs, "ee_pos")[0] < before and loop.stats.missed == 1


def test_sim_loop_counts_every_reset_its_own_and_commanded():
    loop = SimLoop(PandaWorld(WorldConfig(episode_steps=2), n_envs=1, seed=0, n_threads=1))
    opening = lambda: OBS.get(loop.obs, "joint_pos")[-1]  # noqa: E731 (finger sum, m)
    assert loop.episode == 0
    loop.submit(np.array([0.0, 0, 0, 0, 0, 0, 1.0]), 0.0)  # close the gripper
    loop.step(0.0)
    loop.step(0.05)  # a hold (still closing), then the time limit: the world reset itself inside the step
    assert loop.episode == 1
    fresh = opening()
    loop.step(0.10)  # a hold in the new episode keeps the gripper open, as the episode began
    assert opening() == pytest.approx(fresh, abs=1e-3)
    before_reset = loop.sim_time_ns
    loop.reset(seed=3)
    assert loop.episode == 2
    # The simulated clock runs on, and a reset takes a control period of it: the new episode's
    # first state never shares a stamp with the last state before the reset.
    assert loop.clock_ticks == 4 and loop.sim_time_ns == before_reset + 50_000_000


# ---------------------------------------------------------------- plumbing
@pytest.mark.ros
def test_this_suite_runs_confined():
    # scripts/test.sh runs pytest through scripts/netns-run; the namespace holds only lo.
    assert netns.interfaces() == ["lo"] and netns.loopback_is_up()
    assert netns.is_confined()


@pytest.mark.ros
def test_commands_a_test_starts_stay_in_the_suites_own_namespace():
    # `slim ros run` / `send` / `follow` started by a test find the process confined already and
    # neither create nor enter the named namespace `slim`: two suites running at once each keep
    # their graphs in their own private namespace (scripts/netns-run), never one shared graph.
    named = lambda: sorted(p.name for p in netns.NAMED_NAMESPACES.iterdir()) if netns.NAMED_NAMESPACES.exists() else []  # noqa: E731
    before = named()
    netns.reexec_confined(namespace=netns.DEFAULT_NAMESPACE)  # returns: nothing to re-run
    assert named() == before


def test_confinement_problems_name_what_is_missing(monkeypatch):
    monkeypatch.delenv("ROS_DOMAIN_ID", raising=False)
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    problems = netns.confinement_problems()
    assert "ROS_AUTOMATIC_DISCOVERY_RANGE is not LOCALHOST" in problems and "ROS_DOMAIN_ID is not set" in problems
    monkeypatch.delenv(netns.ALLOW_NETWORK_ENV, raising=False)
    with pytest.raises(RuntimeError, match="refusing to start ROS 2"):
        netns.require_confinement()


def test_parameter_overrides_use_ros_syntax():
    assert ros_value(True) == "true" and ros_value("") == "''"
    assert ros_value([1.0, 0, 0]) == "[1.0,0.0,0.0]"  # ROS arrays are one type
    cmd = node_command("panda_sim", overrides={"real_time_factor": 0.0})
    assert cmd[1:3] == ["-m", "slim_ros.panda_sim"] and cmd[-2:] == ["-p", "real_time_factor:=0.0"]
    with pytest.raises(ValueError, match="unknown node"):
        node_command("teleop")


def test_every_graph_topic_has_one_publisher_side_and_is_in_the_table():
    table = graph_table()
    for link in GRAPH:
        assert f"`{link.topic.name}`" in table and link.publishers and link.subscribers


def test_graph_topics_are_the_recording_tables_entries():
    # One definition per topic: the graph links the very entries of slim_core.recording.topics,
    # so a ROS bag and a plain-Python bag give /slim/arm_command (and every other topic) one type.
    defined = {**rec.TOPICS, **rec.RUNTIME_TOPICS}
    for link in GRAPH:
        assert link.topic is defined[link.topic.name], link.topic.name
    assert rec.TOPICS[rec.ARM_COMMAND].msgtype == "sensor_msgs/msg/Joy"


def test_readme_topic_table_is_the_graph_table():
    from slim_core.runtime.graph import REPO_ROOT

    readme = (REPO_ROOT / "README.md").read_text()
    assert graph_table() in readme, "README's ROS 2 runtime table is stale: paste slim_core.runtime.topics.graph_table()"




def test_the_executor_acts_ahead_with_the_command_the_policy_gives_the_observed_state():
    """Prepared from the sent command while the robot steps, the action for the next observation is the
    one the policy computes on that observation; another state or another skill is computed afresh."""
    from slim_core.learning.policy import SkillPolicy, default_policy_path
    from slim_core.runtime.ahead import OneStepAhead
    from slim_core.runtime.executor import SkillExecutor

    policy = SkillPolicy.load(default_policy_path())
    config = WorldConfig(episode_steps=1000)
    ahead = SkillExecutor(policy, ahead=OneStepAhead.for_world(config))
    plain = SkillExecutor(policy)
    world = PandaWorld(config, n_envs=1, seed=4)
    for executor in (ahead, plain):
        executor.set_skill([0.3, -0.5, 0.1, 0.2, 0.0, 0.4])
    for step in range(12):
        obs, gripper = world.observe()[0], world.gripper_state()[0]
        action = ahead.act(obs, gripper)
        np.testing.assert_array_equal(action, plain.act(obs))
        assert ahead.acted_ahead == step  # every step after the first was ready when its observation came
        world.step(action[None])
        assert ahead.prepare(obs, gripper, action)
    # A new skill after the command went out: prepared again for it.
    ahead.set_skill([1.0, 0, 0, 0, 0, 0])
    plain.set_skill([1.0, 0, 0, 0, 0, 0])
    obs, gripper = world.observe()[0], world.gripper_state()[0]
    np.testing.assert_array_equal(ahead.act(obs, gripper), plain.act(obs))
    assert ahead.acted_ahead == 12
    # Another state than the predicted one, or no gripper state: computed on arrival.
    other = PandaWorld(config, n_envs=1, seed=9)
    np.testing.assert_array_equal(ahead.act(other.observe()[0], other.gripper_state()[0]), plain.act(other.observe()[0]))
    ahead.prepare(obs, gripper, np.zeros(7))
    ahead.act(obs)
    assert ahead.acted_ahead == 12
    # A sampling executor never acts ahead.
    assert not SkillExecutor(policy, deterministic=False, ahead=OneStepAhead.for_world(config)).prepare(obs, gripper, np.zeros(7))

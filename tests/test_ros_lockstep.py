"""Deterministic lockstep with real rclpy: panda_sim waits for the answer to its state, and a
five-point Path sent through `slim ros send` (by `slim ros follow`) is followed step for step as
`slim eval trajectories --safety-monitor` follows it on the same seed and policy; so is an
arrangement of three cubes, across the handovers from one cube to the next. A graph that loses
the first message one of its nodes should answer heals and follows the same states."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from std_msgs.msg import Int64

from slim_core.recording import topics as rec
from slim_core.recording.analyze import plan_arrays_from_bag
from slim_core.recording.bag import BagReader
from slim_core.runtime.graph import REPO_ROOT
from slim_core.runtime.sim_loop import SIM_CLOCK_START_NS
from slim_ros.plumbing import stamp_ns
from ros_support import start_graph

POLICY = REPO_ROOT / "policies" / "slim_pose" / "policy.pt"  # trained skills with phi: the cube moves, points are reached
STEPS_PER_POINT = 10
SEED = 0


def _rollout(name: str = "straight"):
    from slim_core.control import make_selector
    from slim_core.control.table1 import Table1Config, evaluate_arrangement_rows, evaluate_trajectory_rows
    from slim_core.learning.policy import SkillPolicy
    from slim_core.tasks.arrangements import ARRANGEMENT_NAMES
    from slim_core.tasks.trajectories import get_trajectory

    policy = SkillPolicy.load(POLICY)  # phi baked on one thread whatever torch's count (SkillEmbedding)
    selector = make_selector("zero_shot", policy, task="position")
    arrangement = name in ARRANGEMENT_NAMES
    config = Table1Config(runs=1, steps_per_point=STEPS_PER_POINT, safety_monitor=True, seed=SEED, threads=1,
                          trajectories=() if arrangement else (name,), arrangements=(name,) if arrangement else ())
    if arrangement:
        [row] = evaluate_arrangement_rows(policy, selector, config, (name,), progress=False)
    else:
        [row] = evaluate_trajectory_rows(policy, selector, config, [get_trajectory(name)], progress=False)
    return row


def _follow(name: str, tmp_path):
    """`slim ros follow NAME` in lockstep, recorded: its JSON line and the bag."""
    bag = tmp_path / "bag"
    followed = subprocess.run(
        [sys.executable, "-m", "slim_core.cli", "ros", "follow", name, "--json", "--policy", str(POLICY), "--seed", str(SEED),
         "--steps-per-point", str(STEPS_PER_POINT), "--record", str(bag), "--log-dir", str(tmp_path / "logs")],
        capture_output=True, text=True, timeout=300,
    )
    assert followed.returncode == 0, followed.stderr[-3000:]
    return json.loads(followed.stdout.strip().splitlines()[-1]), bag


def test_a_lockstep_simulator_waits_for_the_command_stamped_with_its_state_and_republishes_it():
    graph = start_graph({"panda_sim": {"lockstep": True, "publish_clock": True, "command_source": "probe"}})
    try:
        probe = graph.probe
        publisher = probe.pub_command
        # The probe joined after the first state: the republished one reaches it; no step without an answer.
        graph.spin_until(lambda: len(probe.observations) >= 2, 5, "the waiting state, republished")
        assert {stamp_ns(o.header.stamp) for o in probe.observations} == {SIM_CLOCK_START_NS}
        graph.spin_until(lambda: publisher.get_subscription_count() >= 1, 5, "the simulator on /slim/arm_command")

        def command(stamp: int):
            msg = probe.joy([0.0] * 6, buttons=(0,))
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
            return msg

        publisher.publish(command(SIM_CLOCK_START_NS + 1))  # not the answer to the state it waits in
        graph.spin_until(lambda: any("not the answer to the current state" in s for s in probe.statuses("panda_sim")), 5, "the refusal")
        publisher.publish(command(SIM_CLOCK_START_NS))
        graph.spin_until(lambda: stamp_ns(probe.observations[-1].header.stamp) > SIM_CLOCK_START_NS, 5, "one step")
        assert stamp_ns(probe.observations[-1].header.stamp) == SIM_CLOCK_START_NS + 50_000_000
        # The same answer again (a node repeats it while the world waits): no second step, and no refusal.
        report = graph.nodes["panda_sim"].report
        refusals = len(probe.statuses("panda_sim")), report.suppressed  # (a repeated report is counted, not sent)
        publisher.publish(command(SIM_CLOCK_START_NS))
        stepped = len(probe.observations)
        graph.spin_until(lambda: len(probe.observations) > stepped, 5, "the state it waits on, republished")
        assert {stamp_ns(o.header.stamp) for o in probe.observations[stepped - 1:]} == {SIM_CLOCK_START_NS + 50_000_000}
        assert (len(probe.statuses("panda_sim")), report.suppressed) == refusals
        # A reset takes a control period: its state has a stamp of its own, and is answered like any other
        # (it used to share the last state's stamp, which the lockstep nodes took as answered already).
        graph.spin_until(lambda: probe.pub_reset.get_subscription_count() >= 1, 5, "the simulator on /slim/reset")
        probe.pub_reset.publish(Int64(data=4))
        reset_ns = SIM_CLOCK_START_NS + 100_000_000
        graph.spin_until(lambda: stamp_ns(probe.observations[-1].header.stamp) == reset_ns, 5, "the reset's state")
        publisher.publish(command(reset_ns - 50_000_000))  # the answer to the state before the reset
        graph.spin_until(lambda: any("before its reset" in s for s in probe.statuses("panda_sim")), 5, "the late answer refused")
        publisher.publish(command(reset_ns))
        graph.spin_until(lambda: stamp_ns(probe.observations[-1].header.stamp) == reset_ns + 50_000_000, 5, "a step in the new episode")
    finally:
        graph.shutdown()


def test_slim_ros_follow_in_lockstep_is_slim_eval_trajectories_with_the_monitor(tmp_path):
    graph, bag = _follow("straight", tmp_path)
    row = _rollout()
    steps = row.rollout.steps(0)
    run = plan_arrays_from_bag(BagReader(bag), plan=1)

    # The same states, step for step: the cube's path, the point pursued, the waypoints.
    assert graph["steps"] == len(steps) == len(run.object_positions)
    np.testing.assert_array_equal(run.waypoints, row.waypoints[0])
    np.testing.assert_array_equal(run.waypoint_index, row.rollout.goal_index[0, steps])
    np.testing.assert_allclose(run.object_positions, row.rollout.active_positions[0, steps], rtol=0, atol=1e-9)
    assert row.runs[0]["points_success"] >= 1  # the budget reaches a point: the goal switch is part of the comparison
    for key in ("overall_success", "max_distance", "points_success"):
        assert graph[f"trajectory/{key}"] == row.runs[0][key], key
    # Safety: the monitor's verdict on each step's state is the rollout's I(s') after the step, except
    # the last step (no command answers the final state: it takes the verdict before).
    np.testing.assert_array_equal(run.unsafe[:-1], row.rollout.unsafe[0, steps][:-1])
    # The monitor decided every command as in the rollout, and on no other (nothing stepped before or after the plan).
    values = [{v.key: v.value for v in s.values} for _, msg in BagReader(bag).decoded(rec.SAFETY) for s in msg.status
              if s.name == "safety_monitor/decision"]
    assert [v["decision"] for v in values] == list(row.rollout.monitor_decisions[0, steps])
    # Most commands came as the monitor had predicted while the world stepped: judged before they arrived
    # (the first, each new skill and each one after a clamp are judged on arrival).
    assert sum(v["judged_ahead"] == "true" for v in values) >= 0.75 * len(values)


def test_an_arrangement_in_lockstep_hands_over_between_cubes_as_the_plain_rollout(tmp_path):
    """At a handover the planner switches cube on judging state t, which panda_sim sent showing the
    previous cube: the controller and the executor answer t with the new cube as the object (from
    the cubes' states in the observation message), as the plain rollout observes again."""
    graph, bag = _follow("line", tmp_path)
    row = _rollout("line")
    steps = row.rollout.steps(0)
    run = plan_arrays_from_bag(BagReader(bag), plan=1)
    handovers = np.flatnonzero(np.diff(row.rollout.active_object[0, steps])) + 1
    assert len(handovers) >= 1, "the budget must reach the second cube"
    assert graph["steps"] == len(steps) == len(run.object_positions)
    np.testing.assert_array_equal(run.waypoints, row.waypoints[0])
    np.testing.assert_array_equal(run.active_object, row.rollout.active_object[0, steps])
    np.testing.assert_array_equal(run.waypoint_index, row.rollout.goal_index[0, steps])
    np.testing.assert_allclose(run.object_positions, row.rollout.active_positions[0, steps], rtol=0, atol=1e-9)
    np.testing.assert_allclose(run.final_cubes, row.rollout.object_positions[0, steps[-1]], rtol=0, atol=1e-9)
    for key in ("overall_success", "max_distance", "points_success"):
        assert graph[f"arrangement/{key}"] == row.runs[0][key], key
    values = [{v.key: v.value for v in s.values} for _, msg in BagReader(bag).decoded(rec.SAFETY) for s in msg.status
              if s.name == "safety_monitor/decision"]
    assert [v["decision"] for v in values] == list(row.rollout.monitor_decisions[0, steps])


LATE_STEPS = 30  # states judged in each run of the healing test


def _follow_in_process(late: str | None) -> dict[int, np.ndarray]:
    """A lockstep graph in this process follows a one-point Path with POLICY; ``late`` (a node name)
    is created only once the message it should have answered first is out: that message is lost.
    Returns the cube's position at each of the first LATE_STEPS states the planner judged, by stamp."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseArray
    from nav_msgs.msg import Path

    from slim_core.layout import OBS
    from slim_core.recording import messages as m
    from slim_ros.plumbing import qos, to_msg
    from ros_support import add_node

    lockstep, policy = {"lockstep": True, "use_sim_time": True}, {"policy_path": str(POLICY)}
    params = {
        "panda_sim": {"real_time_factor": 0.0, "seed": SEED, "episode_steps": 0, "lockstep": True, "publish_clock": True},
        "waypoint_planner": {"waypoint_timeout_s": 10.0, "use_sim_time": True},
        "hrl_controller": {**policy, **lockstep},
        "skill_executor": {**policy, **lockstep},
        "safety_monitor": {**policy, **lockstep},
    }
    graph = start_graph({name: p for name, p in params.items() if name != late})
    try:
        probe = graph.probe
        cubes, judged, plans, skills_out = {}, [], [], []
        probe.create_subscription(PoseArray, rec.OBJECT_POSES, lambda msg: cubes.setdefault(
            stamp_ns(msg.header.stamp), m.pose_to_array(msg.poses[0])[:3]), qos(rec.OBJECT_POSES))

        def on_planner(msg):
            values = {v.key: v.value for v in msg.status[0].values}
            plans.append(values.get("plan"))
            if values.get("pursued", "None") != "None" and stamp_ns(msg.header.stamp) not in judged:
                judged.append(stamp_ns(msg.header.stamp))  # a repeated verdict is the same step

        probe.create_subscription(DiagnosticArray, rec.PLANNER_STATUS, on_planner, qos(rec.PLANNER_STATUS))
        probe.create_subscription(DiagnosticArray, rec.CONTROLLER_STATUS, lambda msg: skills_out.append(
            int(next(v.value for v in msg.status[0].values if v.key == "skills_published"))), qos(rec.CONTROLLER_STATUS))
        waypoints = probe.create_publisher(Path, rec.WAYPOINTS, qos(rec.WAYPOINTS))
        graph.spin_until(lambda: waypoints.get_subscription_count() >= 1 and cubes, 10, "the planner and a first state")
        start = OBS.get(graph.nodes["panda_sim"].loop.obs, "object_pos")
        waypoints.publish(to_msg(Path, m.path(0, np.array([start + [0.1, 0.05, 0.0]]))))
        missed = {  # the first message each node answers, once it is out
            "hrl_controller": lambda: "1" in plans,  # the plan's start (its verdict carries the goal)
            "skill_executor": lambda: any(skills_out),  # the controller's verdict with the first skill
            "safety_monitor": lambda: probe.requests,  # the executor's first request
        }
        if late is not None:
            graph.spin_until(missed[late], 20, f"the message {late} should have answered")
            add_node(graph, late, params[late])
        graph.spin_until(lambda: len(judged) >= LATE_STEPS, 60, f"{LATE_STEPS} states judged")
        return {stamp: cubes[stamp] for stamp in judged[:LATE_STEPS]}
    finally:
        graph.shutdown()


@pytest.fixture(scope="module")
def followed_by_all():
    return _follow_in_process(late=None)


@pytest.mark.parametrize("late", ["hrl_controller", "skill_executor", "safety_monitor"])
def test_a_lockstep_graph_heals_a_lost_message_and_follows_the_same_states(followed_by_all, late):
    """The goal, verdict or request a node should have answered first is lost (the node was not
    there yet): the simulator republishes the state it waits on, the planner repeats its verdict,
    each node answers a repeated verdict or request again, and the graph goes on from that state as
    if nothing had been lost (before, it waited for ever: a lockstep follow once stalled so)."""
    healed = _follow_in_process(late)
    assert list(healed) == list(followed_by_all)
    for stamp, position in followed_by_all.items():
        np.testing.assert_array_equal(healed[stamp], position)
    first, last = (followed_by_all[s] for s in (min(followed_by_all), max(followed_by_all)))
    assert np.linalg.norm(last - first) > 0.005  # the skills moved the cube: a comparison of something


def test_a_lockstep_monitor_answers_a_repeated_request_with_the_same_command_judged_once():
    from sensor_msgs.msg import JointState

    from slim_core.recording import messages as m
    from slim_core.world.world import PandaWorld, WorldConfig
    from slim_ros.plumbing import to_msg

    graph = start_graph({"safety_monitor": {"lockstep": True, "observation_source": "probe", "judge_ahead": False}})
    try:
        probe, monitor = graph.probe, graph.nodes["safety_monitor"]
        world = PandaWorld(WorldConfig(), n_envs=1, seed=0)
        obs = world.reset()[0]
        graph.spin_until(lambda: probe.pub_request.get_subscription_count() >= 1
                         and probe.pub_observation.get_subscription_count() >= 1, 10, "the monitor")
        stamp = probe.stamp_ago_ns(0.0)
        probe.pub_observation.publish(to_msg(JointState, m.observation(stamp, obs, world.gripper_state()[0])))
        graph.spin_until(lambda: monitor.observed_ns == stamp, 5, "the observation")
        request = probe.joy([0.4, -0.2, 0.1, 0, 0, 0.05])
        request.header.stamp.sec, request.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        probe.pub_request.publish(request)
        graph.spin_until(lambda: len(probe.commands) == 1, 5, "the command")
        probe.pub_request.publish(request)  # the world still waits on the state: the command may have been lost
        graph.spin_until(lambda: len(probe.commands) == 2, 5, "the command again")
        assert probe.commands[1] == probe.commands[0] and stamp_ns(probe.commands[1].header.stamp) == stamp
        decisions = [s for msg in probe.safety for s in msg.status if s.name == "safety_monitor/decision"]
        assert len(decisions) == 1  # judged once
        assert not probe.statuses("safety_monitor")  # no "out of order or replayed" refusal
    finally:
        graph.shutdown()


def test_a_goal_sent_to_a_lockstep_controller_is_refused_with_the_reason():
    """In lockstep the controller takes goals from the planner's verdicts only: `slim ros send goal`
    finds no controller on /slim/goal and says why (a lockstep controller once counted a user's goal
    as the planner's, and the counts went wrong)."""
    from slim_core.runtime.graph import node_environment

    graph = start_graph({"hrl_controller": {"lockstep": True, "use_sim_time": True, "policy_path": str(POLICY)}})
    try:
        sent = subprocess.run([sys.executable, "-m", "slim_core.cli", "ros", "send", "goal", "0.5", "0.0", "0.025"],
                              env=node_environment(), capture_output=True, text=True, timeout=60)
        assert sent.returncode != 0
        assert "hrl_controller subscribed to /slim/goal (a lockstep graph takes them from waypoint_planner's plans only)" in sent.stderr
    finally:
        graph.shutdown()


@pytest.mark.parametrize("node, listens, first, last", [
    ("hrl_controller", "/slim/skill", ("/slim/observation",), "/slim/planner_status"),
    ("skill_executor", "/slim/arm_command_request", ("/slim/observation",), "/slim/controller_status"),
    ("safety_monitor", "/slim/arm_command", ("/slim/observation",), "/slim/arm_command_request"),
])
def test_a_lockstep_node_is_ready_only_once_what_it_answers_and_who_hears_it_are_matched(capfd, node, listens, first, last):
    """A state or verdict sent before a subscription matches is lost, and a lockstep graph then
    waits a republish interval for it (before verdicts were repeated: for ever): each lockstep node
    says ready only once its inputs have publishers and its output a subscriber (a lockstep follow
    once stalled at its first state: hrl_controller had said ready on its output alone)."""
    import time

    import rclpy

    from slim_core.runtime.topics import LINKS
    from slim_ros.plumbing import qos
    from slim_ros.recorder import message_class
    from ros_support import create_node, private_rclpy

    kind = lambda topic: message_class(LINKS[topic].topic.msgtype)  # noqa: E731
    with private_rclpy() as (context, executor, nodes):
        subject = create_node(context, node, {"lockstep": True, "policy_path": str(POLICY)})
        peer = rclpy.create_node("lockstep_peer", context=context)
        nodes += [peer, subject]
        executor.add_node(subject)

        def ready_within(seconds: float) -> bool:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                executor.spin_once(timeout_sec=0.05)
            return f"{node} ready" in capfd.readouterr().err

        peer.create_subscription(kind(listens), listens, lambda msg: None, qos(listens))
        assert not ready_within(1.5)  # nobody publishes its inputs yet
        for topic in first:
            peer.create_publisher(kind(topic), topic, qos(topic))
        assert not ready_within(1.0)  # one input still unheard
        peer.create_publisher(kind(last), last, qos(last))
        assert ready_within(3.0)

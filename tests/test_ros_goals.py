"""The goal layer on real rclpy: waypoint_planner + hrl_controller over sim and executor.

One graph (real time, 20 Hz) runs the scenario in order: every input topic matches a
ROS-default-QoS publisher (what `ros2 topic pub` makes); a Path sent through `slim ros send`
starts a plan, the planner hands out its first goal and the controller picks skills; bad input
of every kind is refused on /diagnostics while the plan runs on undisturbed; a new Path
preempts; a waypoint times out; an empty Path cancels and stops the skill.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseStamped
from nav_msgs.msg import Path
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, Int64

from slim_core.layout import OBS
from slim_core.recording import messages as m
from slim_core.recording import topics as rec
from slim_core.runtime.graph import node_environment
from slim_ros.plumbing import qos, to_msg
from ros_support import policy_with_phi, start_graph

pytestmark = pytest.mark.ros

ROS_DEFAULT_QOS = QoSProfile(depth=10)  # reliable, volatile, keep last 10: `ros2 topic pub`'s publisher
TIMEOUT_S = 0.5  # per waypoint, simulated: 10 control steps


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    folder = tmp_path_factory.mktemp("goals")
    policy = policy_with_phi(folder / "policy.pt")
    graph = start_graph({
        "panda_sim": {"real_time_factor": 1.0, "seed": 1, "episode_steps": 100_000},
        "skill_executor": {"policy_path": policy},
        "safety_monitor": {"policy_path": policy},
        "hrl_controller": {"policy_path": policy, "steps_per_selection": 5},
        "waypoint_planner": {"waypoint_timeout_s": TIMEOUT_S},
        "recorder": {"output_dir": str(folder / "bag")},
    })
    graph.bag = folder / "bag"
    probe = graph.probe
    graph.status, graph.skills, graph.goals = [], [], []
    probe.create_subscription(DiagnosticArray, rec.PLANNER_STATUS, graph.status.append, qos(rec.PLANNER_STATUS))
    probe.create_subscription(Float64MultiArray, rec.SKILL, graph.skills.append, qos(rec.SKILL))
    probe.create_subscription(PoseStamped, rec.GOAL, graph.goals.append, qos(rec.GOAL))
    graph.pub = {name: probe.create_publisher(kind, name, ROS_DEFAULT_QOS)
                 for name, kind in ((rec.WAYPOINTS, Path), (rec.GOAL, PoseStamped), (rec.ARRANGEMENT, PoseArray),
                                    (rec.ACTIVE_CUBE, Int64), (rec.RESET, Int64), (rec.SKILL, Float64MultiArray))}
    graph.spin_until(lambda: graph.status, 20, "a first planner status")
    yield graph
    graph.shutdown()


def planner(graph) -> dict[str, str]:
    """The values of the planner's latest status."""
    return {v.key: v.value for v in graph.status[-1].status[0].values}


def cube(graph) -> np.ndarray:
    return OBS.get(graph.nodes["panda_sim"].loop.obs, "object_pos").copy()


def path_msg(points, stamp_ns=0, frame_id="world") -> Path:
    return to_msg(Path, m.path(stamp_ns, np.asarray(points, dtype=np.float64), frame_id))


def test_every_input_topic_matches_a_ros_default_qos_publisher(graph):
    # Besides the recorder: waypoints: planner + controller; goal: controller + this test's probe; skill:
    # executor, monitor (judging ahead) + the probe; active cube: sim + planner + controller (real time); reset: sim
    # (the planner hears resets on /slim/episode)
    expected = {rec.WAYPOINTS: 3, rec.GOAL: 3, rec.ARRANGEMENT: 2, rec.ACTIVE_CUBE: 4, rec.RESET: 2, rec.SKILL: 4}
    graph.spin_until(lambda: all(graph.pub[t].get_subscription_count() >= n for t, n in expected.items()), 10,
                     "every node's subscription to match")
    assert {t: graph.pub[t].get_subscription_count() for t in expected} == expected


def test_a_path_from_slim_ros_send_starts_a_plan_and_the_controller_picks_skills(graph):
    start = cube(graph)
    points = ";".join(",".join(f"{v:.4f}" for v in start + [0.02 * k, 0.0, 0.0]) for k in range(1, 6))
    sender = subprocess.Popen([sys.executable, "-m", "slim_core.cli", "ros", "send", "waypoints", points],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=node_environment())
    graph.spin_until(lambda: sender.poll() is not None, 30, "slim ros send to finish")
    assert sender.returncode == 0, sender.stderr.read()
    assert "sent waypoints on /slim/waypoints (5 poses)" in sender.stdout.read()
    graph.spin_until(lambda: planner(graph)["plan"] == "1", 5, "the planner to start plan 1")
    chosen = lambda: [s.data for s in graph.skills if len(s.data)]  # noqa: E731 (an empty z stops when the plan ends)
    graph.spin_until(lambda: len(chosen()) >= 2, 5, "the controller's skills")
    assert all(len(z) == 6 and np.isclose(np.linalg.norm(z), 1.0) for z in chosen())
    graph.spin_until(lambda: planner(graph)["state"] in ("reached", "failed"), 10, "plan 1 to end (each point: reached or 10 steps)")
    graph.plan_1 = planner(graph)  # the planner's own numbers; the bag's analysis must give them exactly


def test_bad_input_is_refused_on_diagnostics_and_the_plan_runs_on(graph):
    far = [[0.3, 0.2, 0.025], [0.7, -0.2, 0.025]] * 30  # 60 points, 0.5 s each: runs through this test
    graph.pub[rec.WAYPOINTS].publish(path_msg(far))
    graph.spin_until(lambda: planner(graph)["plan"] == "2", 5, "plan 2")
    now = graph.probe.get_clock().now().nanoseconds
    stale = path_msg(far, stamp_ns=now - 10 * 10**9)
    nan = path_msg([[0.5, np.nan, 0.025]])
    below = path_msg([[0.5, 0.0, -0.2]])
    frame = path_msg(far, frame_id="map")
    many = path_msg([[0.5, 0.0, 0.025]] * 101)
    slots = to_msg(PoseArray, m.pose_array(0, np.array([[0.5, 0.0, 0.025, 1, 0, 0, 0]] * 2)))
    no_cubes = to_msg(PoseArray, m.pose_array(0, np.zeros((0, 7))))  # a stranger's empty cube poses
    cases = [(graph.pub[rec.WAYPOINTS], msg) for msg in (stale, nan, below, frame, many)] + [(graph.pub[rec.ARRANGEMENT], slots)]
    cases.append((graph.probe.create_publisher(PoseArray, rec.OBJECT_POSES, qos(rec.OBJECT_POSES)), no_cubes))
    cases.append((graph.pub[rec.ACTIVE_CUBE], Int64(data=1)))  # a one-cube world
    for publisher, msg in cases:
        publisher.publish(msg)
    reasons = ["stale", "NaN or Inf", "below the table top", "unknown frame_id 'map'", "101 points, at most 100",
               "arrangement has 2 poses, the world has 1 cubes", "dropped cube poses: 0 cube poses, expected at least 1",
               "refused active cube 1: no cube 1 in a world of 1 cubes"]
    graph.spin_until(lambda: len(graph.probe.statuses("waypoint_planner")) >= len(reasons), 5, "eight rejections")
    messages = graph.probe.statuses("waypoint_planner")  # topics are not ordered with each other
    assert all(sum(reason in message for message in messages) == 1 for reason in reasons), messages
    graph.spin_for(0.1)
    assert planner(graph)["plan"] == "2" and planner(graph)["state"] == "active"
    graph.pub[rec.GOAL].publish(to_msg(PoseStamped, m.pose_stamped(0, [0.5, 0.0, np.inf], m.IDENTITY_QUAT)))
    graph.spin_until(lambda: any("NaN or Inf" in s for s in graph.probe.statuses("hrl_controller")), 5, "the controller's rejection")
    goal = graph.nodes["hrl_controller"].loop.goal.position  # still the plan's, never the rejected one
    assert any(np.array_equal(goal, point) for point in far)


def test_a_waypoint_times_out_and_an_empty_path_cancels_and_stops_the_skill(graph):
    graph.pub[rec.WAYPOINTS].publish(path_msg([[0.3, 0.2, 0.025]]))  # out of reach in 10 steps
    graph.spin_until(lambda: planner(graph)["plan"] == "3", 5, "plan 3")
    graph.spin_until(lambda: planner(graph)["state"] == "failed", 5, "the timeout")
    assert planner(graph)["missed_points"] == "[0]"
    graph.pub[rec.WAYPOINTS].publish(path_msg([[0.7, -0.2, 0.025]] * 3))
    graph.spin_until(lambda: planner(graph)["plan"] == "4", 5, "plan 4")
    graph.spin_until(lambda: graph.nodes["hrl_controller"].loop.skill is not None, 5, "the controller's skill on plan 4")
    graph.skills.clear()
    graph.pub[rec.WAYPOINTS].publish(path_msg(np.zeros((0, 3))))
    graph.spin_until(lambda: planner(graph)["state"] == "idle", 5, "the cancel")
    graph.spin_until(lambda: any(len(s.data) == 0 for s in graph.skills), 5, "the empty z that stops the executor")
    # A goal the planner sent just before the cancel may still land; its end-of-plan status cancels it again.
    stopped = lambda: graph.nodes["hrl_controller"].loop.state == "idle" and graph.nodes["skill_executor"].executor_core.skill is None  # noqa: E731
    graph.spin_until(stopped, 5, "controller idle and executor without a skill")
    graph.spin_for(0.5)
    assert stopped()


def test_the_bag_alone_gives_the_planners_own_numbers(graph):
    from slim_core.recording.analyze import plan_arrays_from_bag, run_metrics
    from slim_core.recording.bag import BagReader

    graph.remove("recorder")  # closes the bag
    bag = BagReader(graph.bag)
    for topic in (rec.PLAN, rec.PLANNER_STATUS, rec.CONTROLLER_STATUS, rec.GOAL, rec.WAYPOINTS, rec.ACTIVE_CUBE):
        assert bag.counts().get(topic, 0) > 0, topic
    online = graph.plan_1
    result = run_metrics(plan_arrays_from_bag(bag, plan=1))
    assert result["trajectory/points_success"] == int(online["points_reached"])
    assert result["trajectory/max_distance"] == float(online["max_distance_so_far"])  # exactly: the same floats
    assert result["trajectory/overall_success"] == float(online["state"] == "reached")
    assert 0.0 <= result["trajectory/safety_rate"] <= 1.0


def test_in_a_plan_a_point_reached_while_a_skill_runs_hands_over_without_stopping_the_skill(graph):
    """While a plan runs the planner alone judges its points: the next point's skill follows a reached one
    with no empty z between (the controller's own stop there held the arm a step or more, in real time)."""
    plan = int(planner(graph)["plan"]) + 1
    start = cube(graph)
    far = start + [0.0, 0.15, 0.0]  # out of reach in 10 steps: a skill runs, then the point times out
    graph.pub[rec.WAYPOINTS].publish(path_msg([far, start, far]))  # the middle point: where the cube is
    graph.spin_until(lambda: planner(graph)["plan"] == str(plan), 5, f"plan {plan}")
    graph.spin_until(lambda: graph.nodes["hrl_controller"].loop.skill is not None, 5, "a skill for the first point")
    graph.skills.clear()
    graph.spin_until(lambda: planner(graph)["state"] in ("reached", "failed"), 10, f"plan {plan} to end")
    graph.spin_until(lambda: graph.skills and len(graph.skills[-1].data) == 0, 5, "the empty z at the plan's end")
    assert int(planner(graph)["points_reached"]) >= 1  # the middle point
    lengths = [len(s.data) for s in graph.skills]
    assert 0 not in lengths[: max(i for i, n in enumerate(lengths) if n) + 1], lengths


def test_in_real_time_the_controller_chooses_a_handovers_first_skill_for_the_cube_named(tmp_path):
    """The planner sends /slim/active_cube just before a handover's goal, while the latest observation
    still shows the previous cube: the controller looks at it again with the cube named."""
    from slim_core.control import make_selector
    from slim_core.layout import CUBE_STATE, showing_cube
    from slim_core.learning.policy import SkillPolicy
    from slim_core.runtime.graph import REPO_ROOT
    from slim_core.world.world import PandaWorld, WorldConfig

    policy = REPO_ROOT / "policies" / "slim_pose" / "policy.pt"  # phi on the cube's pose: the cube decides z
    graph = start_graph({"hrl_controller": {"policy_path": str(policy)}})
    try:
        world = PandaWorld(WorldConfig(n_cubes=3), n_envs=1, seed=2)
        obs, cubes = world.reset()[0], world.object_states()[0]
        assert np.linalg.norm(cubes[2, CUBE_STATE["object_pos"]] - OBS.get(obs, "object_pos")) > 0.05
        probe, controller = graph.probe, graph.nodes["hrl_controller"]
        skills = []
        probe.create_subscription(Float64MultiArray, rec.SKILL, skills.append, qos(rec.SKILL))
        pub_cube = probe.create_publisher(Int64, rec.ACTIVE_CUBE, qos(rec.ACTIVE_CUBE))
        pub_goal = probe.create_publisher(PoseStamped, rec.GOAL, qos(rec.GOAL))
        graph.spin_until(lambda: pub_goal.get_subscription_count() and pub_cube.get_subscription_count(), 10, "the controller")
        stamp = probe.stamp_ago_ns(0.0)
        probe.pub_observation.publish(to_msg(JointState, m.observation(stamp, obs, world.gripper_state()[0], cubes)))
        graph.spin_until(lambda: controller.loop.obs is not None, 5, "the observation")
        pub_cube.publish(Int64(data=2))
        graph.spin_until(lambda: controller.heard_cube == 2, 5, "the cube named")
        goal = [0.6, 0.1, 0.025]
        pub_goal.publish(to_msg(PoseStamped, m.pose_stamped(probe.stamp_ago_ns(0.0), goal, m.IDENTITY_QUAT)))
        graph.spin_until(lambda: skills, 5, "the goal's first skill")
        selector = make_selector("zero_shot", SkillPolicy.load(policy), task="position")
        expected = selector.select(showing_cube(obs, cubes[2])[None], np.array([goal]))[0]
        previous_cube = selector.select(obs[None], np.array([goal]))[0]
        np.testing.assert_allclose(skills[-1].data, expected, rtol=0, atol=1e-6)
        assert np.linalg.norm(expected - previous_cube) > 0.1  # the two cubes ask for different skills
        # A cube the world lacks is refused, and the state is still observed (with the cube named before).
        pub_cube.publish(Int64(data=5))
        graph.spin_until(lambda: any("names cube 5, the observation has 3" in s for s in probe.statuses("hrl_controller")), 5, "the refusal")
        assert controller.heard_cube == 2
        np.testing.assert_array_equal(controller.loop.obs, showing_cube(obs, cubes[2]))
    finally:
        graph.shutdown()

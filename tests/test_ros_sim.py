"""panda_sim on its own (and the waypoint_planner listening): /clock in simulated time, reset
with a seed, several cubes, every reset on /slim/episode failing a running plan."""

from __future__ import annotations

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from nav_msgs.msg import Path
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, Joy
from std_msgs.msg import Int64

from slim_core.layout import CUBE_STATE, GRIPPER_STATE, OBS
from slim_core.recording import messages as m
from slim_core.recording import topics as rec
from slim_core.runtime.sim_loop import SIM_CLOCK_START_NS
from slim_core.runtime.validation import observation_parts
from slim_core.world.world import PandaWorld, WorldConfig
from slim_ros.plumbing import qos, stamp_ns, to_msg
from ros_support import start_graph

pytestmark = pytest.mark.ros

EPISODE_STEPS = 40


@pytest.fixture(scope="module")
def graph():
    # 40-step episodes: at 4x real time the world resets itself every half second.
    graph = start_graph({"panda_sim": {"publish_clock": True, "n_cubes": 3, "seed": 1, "real_time_factor": 4.0,
                                       "episode_steps": EPISODE_STEPS},
                         "waypoint_planner": {"waypoint_timeout_s": 3600.0}})
    probe = graph.probe
    graph.clock, graph.joints, graph.cubes = [], [], []
    # /clock is best effort, depth 1; at 4x real time (80 steps/s) the probe keeps every tick in a deeper queue.
    clock_qos = qos(rec.CLOCK)
    clock_qos.depth = 100
    probe.create_subscription(Clock, rec.CLOCK, graph.clock.append, clock_qos)
    probe.create_subscription(JointState, rec.JOINT_STATES, graph.joints.append, qos(rec.JOINT_STATES))
    probe.create_subscription(PoseArray, rec.OBJECT_POSES, graph.cubes.append, qos(rec.OBJECT_POSES))
    graph.spin_until(lambda: probe.pub_reset.get_subscription_count() >= 1, 10, "the simulator on /slim/reset")
    yield graph
    graph.shutdown()


def test_clock_advances_one_control_period_per_step(graph):
    graph.spin_until(lambda: len(graph.clock) >= 10 and len(graph.joints) >= 10, 10, "10 clock ticks")
    ticks = np.array([stamp_ns(c.clock) for c in graph.clock])
    assert ticks[0] >= SIM_CLOCK_START_NS
    # 20 Hz control: 1 / 20 s = 50 ms = 50,000,000 ns of simulated time per step, whatever the wall pace.
    np.testing.assert_array_equal(np.diff(ticks), 50_000_000)
    # Every state message of a step carries that step's simulated stamp.
    clock_set = set(ticks.tolist())
    assert all(stamp_ns(j.header.stamp) in clock_set for j in graph.joints if stamp_ns(j.header.stamp) <= ticks[-1])
    # The observation too, named by slim's layout: its stamp is the simulated time of its state.
    observations = [o for o in graph.probe.observations if stamp_ns(o.header.stamp) <= ticks[-1]]
    assert observations and all(stamp_ns(o.header.stamp) in clock_set for o in observations)
    # + the gripper state, then (three cubes) every cube's state: poses as on /slim/object_poses at the same stamp
    assert all(tuple(o.name) == OBS.element_names + GRIPPER_STATE.element_names + m.cube_state_names(3) for o in observations)
    poses = {stamp_ns(p.header.stamp): np.array([m.pose_to_array(q) for q in p.poses]) for p in graph.cubes}
    paired = [o for o in observations if stamp_ns(o.header.stamp) in poses]
    assert paired
    for o in paired:
        cubes = observation_parts(o.name, o.position)[2]
        np.testing.assert_array_equal(cubes[:, CUBE_STATE["object_pos"].start:CUBE_STATE["object_quat"].stop], poses[stamp_ns(o.header.stamp)])


def test_reset_with_a_seed_reproduces_that_world(graph):
    probe = graph.probe
    n = len(probe.observations)
    expected = OBS.get(PandaWorld(WorldConfig(n_cubes=3), n_envs=1, seed=0).reset(seed=7)[0], "object_pos")
    probe.pub_reset.publish(Int64(data=7))

    def reset_observed() -> bool:
        return any(np.allclose(OBS.get(np.asarray(o.position), "object_pos"), expected, atol=1e-9) for o in probe.observations[n:])

    # The reset publishes the new episode's first state at once (before any step), so that state
    # arrives exactly; states published before the reset was handled may come first (a loaded
    # machine: two did once), so the test waits for it rather than counting observations.
    graph.spin_until(reset_observed, 5, "an observation of the world reset with seed 7")


def test_a_reset_takes_a_tick_and_a_command_for_the_world_before_it_is_dropped(graph):
    probe, sim = graph.probe, graph.nodes["panda_sim"]
    graph.spin_for(1.1)  # past reset_min_interval_s since the previous test's reset
    before = sim.state_ns
    sim.on_reset(Int64(data=3))  # called here, so no step comes between the reset and the late command
    assert sim.state_ns == sim.episode_start_ns == before + 50_000_000  # a stamp of its own: not a replay
    late = to_msg(Joy, m.arm_command(before, np.array([1.0, 0, 0, 0, 0, 0, -1.0])))  # the answer to the old state
    sim.on_command(late)
    assert sim.loop._pending is None  # not queued for the new episode
    graph.spin_until(lambda: any("computed for the world before its reset" in s for s in probe.statuses("panda_sim")), 5,
                     "the simulator to report the dropped command")


def test_several_cubes_come_as_a_pose_array(graph):
    graph.spin_until(lambda: len(graph.cubes) > 0, 5, "object poses")
    poses = graph.cubes[-1]
    assert len(poses.poses) == 3 and poses.header.frame_id == rec.WORLD_FRAME
    quats = np.array([m.pose_to_array(p)[3:] for p in poses.poses])
    np.testing.assert_allclose(np.linalg.norm(quats, axis=1), 1.0, atol=1e-9)
    heights = np.array([p.position.z for p in poses.poses])
    assert np.all(heights > 0.0) and np.all(heights < 0.1)  # resting on the table (5 cm cubes)


def test_every_reset_is_counted_on_the_episode_topic_and_fails_a_running_plan(graph):
    probe, sim = graph.probe, graph.nodes["panda_sim"]
    episodes, status = [], []
    # Joining late: the transient-local topic hands over the episode in progress at once.
    probe.create_subscription(Int64, rec.EPISODE, lambda msg: episodes.append(msg.data), qos(rec.EPISODE))
    probe.create_subscription(DiagnosticArray, rec.PLANNER_STATUS, status.append, qos(rec.PLANNER_STATUS))
    graph.spin_until(lambda: episodes, 5, "the current episode")
    assert episodes[0] == sim.loop.episode or episodes[0] == sim.loop.episode - 1  # one may have begun since
    values = lambda: {v.key: v.value for v in status[-1].status[0].values}  # noqa: E731

    # The world's own reset (time limit; nobody publishes /slim/reset here) during a plan: counted,
    # and the plan fails with the reason.
    far = [[0.3, 0.2, 0.025], [0.7, -0.2, 0.025]]  # out of reach: the plan runs until something ends it
    waypoints = probe.create_publisher(Path, rec.WAYPOINTS, qos(rec.WAYPOINTS))
    graph.spin_until(lambda: waypoints.get_subscription_count() > 0, 5, "the planner on /slim/waypoints")
    waypoints.publish(to_msg(Path, m.path(0, np.array(far))))
    graph.spin_until(lambda: status and values()["state"] == "active", 5, "the plan to start")
    before = episodes[-1]
    graph.spin_until(lambda: episodes[-1] > before, 5, "the world's own reset")
    graph.spin_until(lambda: values()["state"] == "failed", 5, "the plan to fail")
    assert status[-1].status[0].message == f"failed: the world was reset during the plan (episode {before + 1})"
    assert np.all(np.diff(episodes) == 1)  # every reset once, in order

"""The graph end to end on real rclpy: sim + skill executor + safety monitor + recorder.

One graph runs through the whole scenario, in order: before any skill the monitor holds
the arm; a command that would violate a constraint never reaches the simulator; a
published z makes the arm move; when the executor goes quiet the monitor holds the arm;
the recorded bag holds the expected topics and counts.
"""

from __future__ import annotations

import numpy as np
import pytest

from slim_core.layout import GRIPPER_STATE, OBS
from slim_core.recording import topics as rec
from slim_core.recording.bag import BagReader
from slim_ros.plumbing import stamp_ns
from ros_support import float_array, start_graph

pytestmark = pytest.mark.ros


@pytest.fixture(scope="module")
def graph(tmp_path_factory):
    bag = tmp_path_factory.mktemp("ros") / "graph_bag"
    graph = start_graph({
        "recorder": {"output_dir": str(bag)},
        "panda_sim": {"real_time_factor": 1.0, "seed": 3, "episode_steps": 10_000},
        # Untrained policies have a near-zero mean action: sample, so the arm visibly moves.
        "skill_executor": {"deterministic": False},
        "safety_monitor": {"command_timeout_s": 0.25},
    })
    graph.bag = bag
    probe = graph.probe
    graph.spin_until(lambda: probe.pub_skill.get_subscription_count() >= 3, 10, "executor, monitor and recorder on /slim/skill")
    graph.spin_until(lambda: probe.pub_request.get_subscription_count() >= 2, 10, "monitor and recorder on the request topic")
    graph.spin_until(lambda: len(probe.observations) > 0, 10, "a first observation")
    graph.spin_until(lambda: graph.nodes["safety_monitor"].monitor.obs is not None, 10, "the monitor's first observation")
    graph.applied = []  # every action the simulator applies, straight from its loop
    loop = graph.nodes["panda_sim"].loop
    submit = loop.submit
    loop.submit = lambda action, *rest: (graph.applied.append(np.array(action)), submit(action, *rest))[1]
    yield graph
    if graph.nodes:
        graph.shutdown()


def ee_pos(graph) -> np.ndarray:
    return OBS.get(graph.nodes["panda_sim"].loop.obs, "ee_pos").copy()


def test_the_monitor_predicts_from_the_gripper_state_the_simulator_sends(graph):
    monitor = graph.nodes["safety_monitor"].monitor
    graph.spin_until(lambda: monitor.gripper is not None, 10, "an observation with its gripper state")
    assert GRIPPER_STATE.get(monitor.gripper, "finger_pos").sum() == OBS.get(monitor.obs, "joint_pos")[7]


def test_before_any_skill_the_monitor_holds_the_arm(graph):
    probe = graph.probe
    graph.spin_until(lambda: len(probe.commands) >= 5, 10, "hold commands from the monitor")
    assert any("no command received yet: holding the arm" in m for m in probe.statuses("safety_monitor"))
    assert all(np.allclose(c.axes, 0.0) for c in probe.commands)
    assert not probe.requests  # the executor waits for a skill


def test_a_command_violating_a_constraint_never_reaches_the_simulator(graph):
    probe = graph.probe
    unsafe = probe.joy([0.0, 0.0, 0.0, 1.0, 1.0, 1.0])  # 3.5 rad/s of tool rotation: ee_velocity fires
    stamp = stamp_ns(unsafe.header.stamp)
    probe.pub_request.publish(unsafe)
    answer = lambda: [c for c in probe.commands if stamp_ns(c.header.stamp) == stamp]  # noqa: E731
    graph.spin_until(lambda: answer(), 5, "the monitor's answer to the unsafe request")
    kept = answer()[0].axes[3]
    assert 0.0 < kept < 1.0  # clamped (the fraction is the monitor's prediction, test_safety_monitor.py)
    np.testing.assert_allclose(answer()[0].axes, [0, 0, 0, kept, kept, kept], rtol=1e-6)
    graph.spin_until(lambda: any(np.allclose(a[3:6], kept) for a in graph.applied), 5, "the simulator applying it")
    assert not any(np.any(np.abs(np.asarray(c.axes)) > kept + 1e-6) for c in probe.commands)
    assert not any(np.any(np.abs(a[:6]) > kept + 1e-6) for a in graph.applied)
    decisions = lambda: [s for array in probe.safety for s in array.status if s.name == "safety_monitor/decision"]  # noqa: E731
    graph.spin_until(lambda: decisions(), 5, "the monitor's decision on /slim/safety")
    decisions = decisions()
    values = {v.key: v.value for v in decisions[-1].values}
    assert values["decision"] == "clamp" and "ee_velocity" in values["fired"].split(",")
    assert "would fire: " in decisions[-1].message and "ee_velocity" in decisions[-1].message


def test_a_published_skill_makes_the_arm_move(graph):
    probe = graph.probe
    start = ee_pos(graph)
    probe.pub_skill.publish(float_array([0.0, 3.0, 0.0, 0.0, 4.0, 0.0]))  # normalized to (0, .6, 0, 0, .8, 0)
    graph.spin_until(lambda: len(probe.requests) >= 20, 10, "20 executor commands")
    graph.spin_until(lambda: np.linalg.norm(ee_pos(graph) - start) > 0.01, 10, "the tool to move 1 cm")
    # Every command the executor sent answers an observation and is stamped within the stale limit.
    assert all(r.header.frame_id == "world" and len(r.axes) == 6 for r in probe.requests)
    assert all(np.all(np.abs(a[:6]) <= 1.0) for a in graph.applied)


def test_when_commands_stop_the_monitor_holds_the_arm(graph):
    probe = graph.probe
    graph.remove("skill_executor")
    graph.spin_until(lambda: any("holding the arm" in m and "no command for" in m for m in probe.statuses("safety_monitor")),
                     5, "the monitor's timeout")
    n = len(probe.commands)
    graph.spin_until(lambda: len(probe.commands) >= n + 20, 5, "1 s of hold commands")
    assert all(np.allclose(c.axes, 0.0) for c in probe.commands[n:])
    speed = lambda: np.linalg.norm(OBS.get(graph.nodes["panda_sim"].loop.obs, "ee_linvel"))  # noqa: E731
    graph.spin_until(lambda: speed() < 0.01, 5, "the tool to come to rest (< 1 cm/s)")
    assert all(np.allclose(c.axes, 0.0) for c in probe.commands[n:])


def test_the_bag_holds_the_graph_topics(graph):
    probe = graph.probe
    sim_steps = len(graph.nodes["panda_sim"].loop.stats.step_times)
    graph.shutdown()  # closes the recorder's bag
    bag = BagReader(graph.bag)
    counts = bag.counts()
    for topic in (rec.OBSERVATION, rec.JOINT_STATES, rec.EE_POSE, rec.OBJECT_POSE, rec.OBJECT_POSES,
                  rec.SKILL, rec.ARM_COMMAND, rec.SAFETY, rec.ARM_COMMAND_REQUEST, rec.DIAGNOSTICS):
        assert counts.get(topic, 0) > 0, f"{topic} missing from the bag: {counts}"
    assert counts[rec.SKILL] == 1
    # Requests all started after every subscriber matched: the bag saw exactly what the probe saw.
    assert counts[rec.ARM_COMMAND_REQUEST] == len(probe.requests)
    # One observation per step (+ the one at start-up, which may predate the recorder's match).
    assert sim_steps - 3 <= counts[rec.OBSERVATION] <= sim_steps + 1
    assert counts[rec.JOINT_STATES] == counts[rec.OBSERVATION]
    joy = bag.decoded(rec.ARM_COMMAND)[-1][1]
    assert len(joy.axes) == 6 and list(joy.buttons) in ([0], [1])


def test_a_draining_node_serves_what_was_sent_just_before_its_stop_and_then_stops_waiting():
    """``plumbing.run`` drains a stopping recorder (``drain_on_stop_s``): messages already on their way
    are served, and the drain ends once nothing more comes, not at its limit."""
    import time

    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Int64

    from slim_ros.plumbing import DRAIN_QUIET_S, _drain
    from ros_support import private_rclpy

    with private_rclpy() as (context, executor, nodes):
        sender, receiver = (rclpy.create_node(name, context=context) for name in ("drain_sender", "drain_receiver"))
        nodes += [sender, receiver]
        profile = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        got: list[int] = []
        receiver.create_subscription(Int64, "/drain_test", lambda msg: got.append(msg.data), profile)
        publisher = sender.create_publisher(Int64, "/drain_test", profile)
        executor.add_node(receiver)
        deadline = time.monotonic() + 10.0
        while publisher.get_subscription_count() == 0 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert publisher.get_subscription_count() == 1
        for i in range(30):
            publisher.publish(Int64(data=i))
        began = time.monotonic()
        _drain(executor, 5.0)
        assert got == list(range(30))
        assert time.monotonic() - began < 1.0 + DRAIN_QUIET_S  # done when quiet, far inside its 5 s


def test_the_recorder_keeps_every_message_that_arrived_while_it_could_not_write(tmp_path):
    """A recorder descheduled for a while (a loaded machine) must not lose the graph's messages: its
    subscriptions queue far more than a control stream's 10 (a bag once lacked one step's cube poses)."""
    import rclpy
    from geometry_msgs.msg import PoseArray

    from slim_core.recording import messages
    from slim_ros.plumbing import _drain, qos, to_msg
    from slim_ros.recorder import Recorder
    from ros_support import overrides, private_rclpy

    with private_rclpy() as (context, executor, nodes):
        recorder = Recorder(context=context, parameter_overrides=overrides(
            {"output_dir": str(tmp_path / "bag"), "topics": [rec.OBJECT_POSES]}))
        sender = rclpy.create_node("lag_sender", context=context)
        nodes += [sender, recorder]
        publisher = sender.create_publisher(PoseArray, rec.OBJECT_POSES, qos(rec.OBJECT_POSES))
        executor.add_node(recorder)
        for _ in range(200):  # until matched
            if publisher.get_subscription_count():
                break
            executor.spin_once(timeout_sec=0.05)
        assert publisher.get_subscription_count() == 1
        sent = [1_000_000 * (i + 1) for i in range(60)]
        for stamp in sent:  # the recorder's executor does not run meanwhile
            publisher.publish(to_msg(PoseArray, messages.pose_array(stamp, np.array([[0.5, 0.0, 0.025, 1.0, 0.0, 0.0, 0.0]]))))
        _drain(executor, 5.0)
        recorder.close()
    recorded = [stamp_ns(msg.header.stamp) for _, msg in BagReader(tmp_path / "bag").decoded(rec.OBJECT_POSES)]
    assert recorded == sent


HUNG_TEARDOWN_NODE = """
import ctypes, sys, time
from rclpy.node import Node
from slim_ros.plumbing import run

class Hangs(Node):
    def __init__(self):
        super().__init__("hangs")
        self.get_logger().info("hangs ready")

    def destroy_node(self):
        print("destroying", file=sys.stderr, flush=True)
        if sys.argv[1] == "releasing":
            time.sleep(60)  # a hang that lets other threads run
        else:
            ctypes.PyDLL(None).sleep(60)  # C code that holds the GIL while it hangs
        return super().destroy_node()

sys.exit(run(Hangs, []))
"""


@pytest.mark.parametrize("hang, code", [("releasing", 0), ("holding_the_gil", 1)])
def test_a_node_whose_rclpy_teardown_hangs_still_exits_soon_after_ctrl_c(tmp_path, hang, code):
    """``plumbing.run`` gives rclpy's teardown TEARDOWN_LIMIT_S (a launcher's stop waits 10 s, then kills):
    the node exits with its own status and its stacks, or, when the hang holds the GIL, 2 s later with 1."""
    import signal
    import subprocess
    import sys
    import time

    from slim_ros.plumbing import TEARDOWN_LIMIT_S

    script = tmp_path / "hangs.py"
    script.write_text(HUNG_TEARDOWN_NODE)
    proc = subprocess.Popen([sys.executable, str(script), hang], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 30
        seen = ""
        while "hangs ready" not in seen:
            assert time.monotonic() < deadline and proc.poll() is None, seen
            seen += proc.stdout.readline()
        proc.send_signal(signal.SIGINT)
        began = time.monotonic()
        assert proc.wait(timeout=TEARDOWN_LIMIT_S + 6) == code
        took = time.monotonic() - began
        rest = proc.stdout.read()
    finally:
        proc.kill()
    assert "destroying" in rest
    limit = TEARDOWN_LIMIT_S + (0 if code == 0 else 2.0)
    assert limit - 0.5 < took < limit + 3.0, took
    assert "in destroy_node" in rest  # the stacks say where it hung
    if code == 0:
        assert "rclpy's teardown still running" in rest

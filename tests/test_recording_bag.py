"""Bags: CDR encoding byte for byte against rosbags, round trips through rosbags and mcap_ros2,
crash safety under SIGKILL, and one-line errors for bad input."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.writer import Writer
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from slim_core.layout import OBS
from slim_core.recording import cdr, messages
from slim_core.recording import topics as T
from slim_core.recording.bag import BagError, BagReader, BagWriter

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8)) + ("panda_finger_joint1", "panda_finger_joint2")


def assert_decoded_equals(decoded, data) -> None:
    """A rosbags-decoded message holds exactly the values of one of our message dicts."""
    for name, value in data.items():
        field = getattr(decoded, name)
        if isinstance(value, dict):
            assert_decoded_equals(field, value)
        elif isinstance(value, list) and value and isinstance(value[0], dict):
            assert len(field) == len(value), name
            for item, expected in zip(field, value):
                assert_decoded_equals(item, expected)
        elif isinstance(value, (list, tuple, np.ndarray)):
            assert np.array_equal(np.asarray(field), np.asarray(value, dtype=np.asarray(field).dtype)), name
        else:
            assert field == value, name


def sample_messages(stamp_ns: int = 1_234_567_890_123) -> dict[str, dict]:
    rng = np.random.default_rng(3)
    obs = rng.normal(size=42)
    return {
        T.JOINT_STATES: messages.joint_state(stamp_ns, JOINTS, rng.normal(size=9), rng.normal(size=9)),
        T.EE_POSE: messages.pose_stamped(stamp_ns, [0.4, -0.1, 0.3], [0.5, 0.5, -0.5, 0.5]),
        T.OBJECT_POSE: messages.pose_stamped(stamp_ns, [0.5, 0.0, 0.025], [1.0, 0.0, 0.0, 0.0]),
        T.OBJECT_POSES: messages.pose_array(stamp_ns, rng.normal(size=(3, 7))),
        T.OBSERVATION: messages.observation(stamp_ns, obs),
        T.SKILL: messages.skill(np.array([1.0, 0, 0, 0, 0, 0])),
        T.ARM_COMMAND: messages.arm_command(stamp_ns, rng.uniform(-1.5, 1.5, 7)),  # clipped to [-1, 1]
        T.SAFETY: messages.safety(stamp_ns, {"joint_position": False, "workspace": True}, True),
        T.REWARDS: messages.rewards({"reach": 12.5, "safety": -1.0}),
        T.GOAL: messages.pose_stamped(stamp_ns, [0.6, 0.1, 0.1], messages.IDENTITY_QUAT),
        T.WAYPOINTS: messages.path(stamp_ns, rng.normal(size=(5, 3))),
        T.CLOCK: messages.clock(stamp_ns),
    }


@pytest.mark.parametrize("name", list(T.TOPICS))
def test_encoded_messages_decode_to_the_same_values(name: str) -> None:
    msgtype = T.TOPICS[name].msgtype
    message = sample_messages()[name]
    data = cdr.encode(msgtype, message)
    assert data[:4] == b"\x00\x01\x00\x00"  # CDR, little endian
    assert_decoded_equals(TYPESTORE.deserialize_cdr(data, msgtype), message)


def test_unknown_message_type_is_named() -> None:
    with pytest.raises(ValueError, match="no CDR encoder for slim_msgs/msg/Nothing"):
        cdr.encode("slim_msgs/msg/Nothing", {})


def test_arm_command_is_the_joy_the_runtime_sends() -> None:
    # axes = the arm delta as requested, as float32 (the world clips, once, where it enters);
    # buttons = [1] because the gripper entry 0.2 > 0
    joy = messages.arm_command(7, np.array([0.5, -2.0, 0.1, 0.0, 0.25, 1.5, 0.2]))
    assert joy["axes"].dtype == np.float32 and joy["axes"].tolist() == [0.5, -2.0, np.float32(0.1), 0.0, 0.25, 1.5]
    assert joy["buttons"] == [1] and joy["header"] == {"stamp": {"sec": 0, "nanosec": 7}, "frame_id": "world"}
    assert messages.arm_command(7, np.zeros(7))["buttons"] == [0]  # gripper 0 is not > 0: open
    # and back: gripper bit 0 -> -1 (open)
    np.testing.assert_array_equal(messages.command_to_action(np.array([0.5] * 6), False), [0.5] * 6 + [-1.0])


def write_sample_bag(path: Path, steps: int = 50) -> None:
    with BagWriter(path) as bag:
        for step in range(steps):
            stamp = step * 50_000_000  # 20 Hz sim time
            for name, message in sample_messages(stamp).items():
                bag.write(name, message, stamp)


def test_bag_reads_back_with_rosbags_and_mcap_ros2(tmp_path: Path) -> None:
    bag_path = tmp_path / "run"
    write_sample_bag(bag_path, steps=50)
    n_topics = len(T.TOPICS)

    with Reader(bag_path) as reader:  # rosbag2 folder reader: metadata.yaml + .mcap
        assert reader.message_count == 50 * n_topics
        assert {c.topic: c.msgtype for c in reader.connections} == {n: t.msgtype for n, t in T.TOPICS.items()}
        assert reader.duration == 49 * 50_000_000 + 1  # rosbags counts the end inclusively
        qos = {c.topic: c.ext.offered_qos_profiles[0] for c in reader.connections}
        assert qos[T.CLOCK].reliability.name == "BEST_EFFORT" and qos[T.JOINT_STATES].depth == 10

    with (bag_path / "run_0.mcap").open("rb") as stream:  # mcap_ros2 decodes with the embedded schemas
        decoded = list(make_reader(stream, decoder_factories=[DecoderFactory()]).iter_decoded_messages())
    assert len(decoded) == 50 * n_topics
    pose = next(ros_msg for _, channel, _, ros_msg in decoded if channel.topic == T.EE_POSE)
    # slim (w, x, y, z) = (0.5, 0.5, -0.5, 0.5) is ROS (x, y, z, w) = (0.5, -0.5, 0.5, 0.5)
    assert (pose.pose.orientation.x, pose.pose.orientation.y, pose.pose.orientation.w) == (0.5, -0.5, 0.5)

    metadata = yaml.safe_load((bag_path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert metadata["version"] == 9 and metadata["message_count"] == 50 * n_topics
    assert metadata["custom_data"]["complete"] == "true"


def test_our_reader_round_trips_values(tmp_path: Path) -> None:
    write_sample_bag(tmp_path / "run", steps=3)
    bag = BagReader(tmp_path / "run")
    sent = sample_messages(2 * 50_000_000)
    stamp, obs_msg = bag.decoded(T.OBSERVATION)[2]
    assert stamp == 100_000_000
    assert messages.stamp_to_ns(obs_msg.header.stamp) == stamp  # the observation carries its own stamp
    assert tuple(obs_msg.name) == OBS.element_names
    np.testing.assert_array_equal(obs_msg.position, sent[T.OBSERVATION]["position"])
    unsafe, constraints = messages.safety_from_diagnostics(bag.decoded(T.SAFETY)[0][1])
    assert unsafe and constraints == {"joint_position": False, "workspace": True}
    assert messages.array_fields(bag.decoded(T.REWARDS)[0][1])["reach"][0] == 12.5
    np.testing.assert_array_equal(messages.pose_to_array(bag.decoded(T.EE_POSE)[0][1].pose), [0.4, -0.1, 0.3, 0.5, 0.5, -0.5, 0.5])


def test_write_raw_stores_bytes_from_ros_unchanged(tmp_path: Path) -> None:
    joy = TYPESTORE.types["sensor_msgs/msg/Joy"]
    header = TYPESTORE.types["std_msgs/msg/Header"](stamp=TYPESTORE.types["builtin_interfaces/msg/Time"](sec=3, nanosec=7), frame_id="")
    data = bytes(TYPESTORE.serialize_cdr(joy(header=header, axes=np.array([0.5] * 6, dtype=np.float32), buttons=np.array([1], dtype=np.int32)), "sensor_msgs/msg/Joy"))
    with BagWriter(tmp_path / "raw") as bag:
        bag.write_raw(T.ARM_COMMAND, "sensor_msgs/msg/Joy", data, 3_000_000_007)  # as rclpy hands it over
        with pytest.raises(ValueError, match="recorded as sensor_msgs/msg/Joy"):
            bag.write_raw(T.ARM_COMMAND, "std_msgs/msg/Float64MultiArray", b"", 0)
        with pytest.raises(ValueError, match="unknown topic"):
            bag.write("/not/a/topic", messages.clock(0), 0)  # not in the table and no type given
        with pytest.raises(ValueError, match="missing schema for std_msgs/msg/String"):
            bag.write_raw("/chatter", "std_msgs/msg/String", b"", 0)
    reader = BagReader(tmp_path / "raw")
    (message,) = list(reader.messages())
    assert message.data == data and message.decode().buttons.tolist() == [1]
    reader.require([T.ARM_COMMAND])  # the table's type: plain-Python and ROS bags agree


# Bags from before the arm command became a Joy, and before the observation carried a stamp (a
# JointState), held a Float64MultiArray there.
OLD_TOPICS = [(T.ARM_COMMAND, (("action", 7),), "sensor_msgs/msg/Joy"), (T.OBSERVATION, OBS.fields, "sensor_msgs/msg/JointState")]


@pytest.mark.parametrize(("topic", "fields", "expected"), OLD_TOPICS, ids=[t[0] for t in OLD_TOPICS])
def test_reader_refuses_a_topic_of_another_type(tmp_path: Path, topic, fields, expected) -> None:
    old = cdr.encode("std_msgs/msg/Float64MultiArray", messages.float64_array(np.zeros(sum(n for _, n in fields)), fields))
    with BagWriter(tmp_path / "old") as bag:
        bag.write_raw(topic, "std_msgs/msg/Float64MultiArray", old, 1)
    with pytest.raises(BagError, match=f"has type std_msgs/msg/Float64MultiArray, slim expects {expected}"):
        BagReader(tmp_path / "old").require([topic])


CRASH_WRITER = """
import sys, time
from slim_core.recording import messages, topics
from slim_core.recording.bag import BagWriter
bag = BagWriter(sys.argv[1], flush_period_s=0.25)
print("started", flush=True)
while True:  # write wall-clock-stamped messages at ~1 kHz until killed
    now = time.time_ns()
    bag.write(topics.CLOCK, messages.clock(now), now)
    time.sleep(0.001)
"""


def test_sigkill_loses_at_most_the_last_second(tmp_path: Path) -> None:
    bag_path = tmp_path / "crash"
    process = subprocess.Popen([sys.executable, "-c", CRASH_WRITER, str(bag_path)], stdout=subprocess.PIPE, text=True)
    try:
        assert process.stdout.readline().strip() == "started"
        time.sleep(2.0)
    finally:
        killed_at = time.time_ns()
        os.kill(process.pid, signal.SIGKILL)
        process.wait(timeout=10)
    assert process.returncode == -signal.SIGKILL

    with pytest.raises(BagError, match="truncated.*--allow-truncated"):
        BagReader(bag_path)
    bag = BagReader(bag_path, allow_truncated=True)
    assert bag.truncated
    stamps = [m.stamp_ns for m in bag.messages([T.CLOCK])]
    assert len(stamps) > 100  # ~1 kHz for ~2 s, minus the lost tail
    assert killed_at - stamps[-1] <= 1_000_000_000, (killed_at - stamps[-1]) / 1e9
    # Every message read back is whole: the clock it carries equals its log time.
    assert all(messages.stamp_to_ns(m.decode().clock) == m.stamp_ns for m in bag.messages())


def test_truncated_and_corrupt_files_give_one_line_errors(tmp_path: Path) -> None:
    write_sample_bag(tmp_path / "good", steps=400)
    data = (tmp_path / "good" / "good_0.mcap").read_bytes()

    truncated = tmp_path / "truncated.mcap"
    for cut in (9, 40, len(data) // 3, len(data) // 2, len(data) - 10):  # inside header, chunks, summary
        truncated.write_bytes(data[:cut])
        with pytest.raises(BagError) as error:
            BagReader(truncated)
        assert str(truncated) in str(error.value) and "truncated" in str(error.value) and "\n" not in str(error.value), cut

    corrupt = tmp_path / "corrupt.mcap"
    with (tmp_path / "good" / "good_0.mcap").open("rb") as stream:
        chunk = make_reader(stream).get_summary().chunk_indexes[0]
    flipped = bytearray(data)
    flipped[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0xFF  # inside the compressed chunk
    corrupt.write_bytes(bytes(flipped))
    with pytest.raises(BagError, match=r"corrupt\.mcap: corrupt MCAP"):
        BagReader(corrupt)

    not_mcap = tmp_path / "notes.mcap"
    not_mcap.write_text("hello")
    with pytest.raises(BagError, match="notes.mcap: not an MCAP file"):
        BagReader(not_mcap)
    with pytest.raises(BagError, match="no such bag"):
        BagReader(tmp_path / "missing")


def test_missing_topic_and_schema_mismatch_are_named(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "clock_only") as bag:
        bag.write(T.CLOCK, messages.clock(0), 0)
    with pytest.raises(BagError, match=r"no messages on /slim/observation \(topics present: /clock\)"):
        BagReader(tmp_path / "clock_only").require([T.CLOCK, T.OBSERVATION])

    # A bag whose PoseStamped schema says float32 z for its Point: the reader refuses it, naming topic and type.
    path = tmp_path / "mismatch.mcap"
    text = (Path(__file__).parents[1] / "msgs_schemas/geometry_msgs/msg/PoseStamped.ros2msg").read_text()
    with path.open("wb") as stream:
        writer = Writer(stream)
        writer.start(profile="ros2", library="test")
        schema = writer.register_schema("geometry_msgs/msg/PoseStamped", "ros2msg", text.replace("float64 z", "float32 z", 1).encode())
        channel = writer.register_channel(T.GOAL, "cdr", schema)
        writer.add_message(channel, log_time=0, data=b"\x00\x01\x00\x00", publish_time=0)
        writer.finish()
    with pytest.raises(BagError, match=r"topic /slim/goal: schema mismatch: .*geometry_msgs/msg/Point"):
        BagReader(path)


def test_writer_refuses_an_existing_bag(tmp_path: Path) -> None:
    write_sample_bag(tmp_path / "run", steps=1)
    with pytest.raises(ValueError, match="already exists"):
        BagWriter(tmp_path / "run")


@pytest.mark.ros
def test_fill_ros_message_builds_rclpy_messages() -> None:
    from geometry_msgs.msg import PoseArray
    from std_msgs.msg import Float64MultiArray

    poses = np.array([[0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0], [0.4, 0.5, 0.6, 0.0, 1.0, 0.0, 0.0]])
    msg = messages.fill_ros_message(PoseArray(), messages.pose_array(1_500_000_000, poses))
    assert msg.header.stamp.sec == 1 and msg.header.stamp.nanosec == 500_000_000 and msg.header.frame_id == "world"
    assert [p.position.z for p in msg.poses] == [0.3, 0.6] and msg.poses[1].orientation.x == 1.0
    array = messages.fill_ros_message(Float64MultiArray(), messages.rewards({"reach": 2.0, "safety": 0.0}))
    assert {k: v.tolist() for k, v in messages.array_fields(array).items()} == {"reach": [2.0], "safety": [0.0]}


def test_batch_layouts_follow_changed_blocks() -> None:
    # Batch layouts are cached by the blocks' values: a caller's mutated status gets its own.
    status = {"level": 1, "name": "node", "message": "first", "hardware_id": "", "values": []}
    first = cdr.batch_diagnostic_array(np.array([0]), status, "world")
    status["message"] = "second, longer"
    second = cdr.batch_diagnostic_array(np.array([0]), status, "world")
    decoded = TYPESTORE.deserialize_cdr(bytes(second[0]), "diagnostic_msgs/msg/DiagnosticArray")
    assert bytes(first[0]) != bytes(second[0]) and decoded.status[0].message == "second, longer"


@pytest.mark.parametrize("frame", ["world", "abc", ""])  # 3 bytes ("abc" + NUL = 4) leave the pose doubles 4 bytes off 8
def test_batch_encoders_equal_dict_encoders_row_for_row(frame: str) -> None:
    rng = np.random.default_rng(7)
    n = 6
    stamps = rng.integers(0, 10**12, n)
    positions, quats = rng.normal(size=(n, 3)), rng.normal(size=(n, 4))
    joints, rates = rng.normal(size=(n, 9)), rng.normal(size=(n, 9))
    obs = rng.normal(size=(n, 42))
    actions = rng.uniform(-1.5, 1.5, size=(n, 7))
    arm, close = messages.action_to_command(actions)
    status = messages.safety_status((("joint_position", True), ("workspace", False)), True)
    batches = {
        "geometry_msgs/msg/PoseStamped": (cdr.batch_pose_stamped(stamps, positions, quats, frame),
                                          [messages.pose_stamped(s, p, q, frame) for s, p, q in zip(stamps, positions, quats)]),
        "sensor_msgs/msg/JointState": (cdr.batch_joint_state(stamps, JOINTS, joints, rates),
                                       [messages.joint_state(s, JOINTS, j, r) for s, j, r in zip(stamps, joints, rates)]),
        "std_msgs/msg/Float64MultiArray": (cdr.batch_float64_array(messages.array_layout(OBS.fields)["layout"], obs),
                                           [messages.float64_array(o, OBS.fields) for o in obs]),
        "rosgraph_msgs/msg/Clock": (cdr.batch_clock(stamps), [messages.clock(s) for s in stamps]),
        "sensor_msgs/msg/Joy": (cdr.batch_joy(stamps, arm, close[:, None], frame),
                                [messages.arm_command(s, a, frame) for s, a in zip(stamps, actions)]),
        "diagnostic_msgs/msg/DiagnosticArray": (
            cdr.batch_diagnostic_array(stamps, status, frame),
            [{**messages.safety(s, {"joint_position": True, "workspace": False}, True), "header": messages.header(s, frame)} for s in stamps]),
    }
    for msgtype, (rows, dicts) in batches.items():
        assert rows.shape[0] == n
        for row, message in zip(rows, dicts):
            assert bytes(row) == cdr.encode(msgtype, message), msgtype
    # The observation: a JointState without velocities.
    for row, stamp, values in zip(cdr.batch_joint_state(stamps, OBS.element_names, obs, None), stamps, obs):
        assert bytes(row) == cdr.encode("sensor_msgs/msg/JointState", messages.observation(stamp, values))
    with pytest.raises(ValueError, match="non-empty 'position' sequence"):
        cdr.batch_joint_state(stamps[:1], (), np.zeros((1, 0)), np.zeros((1, 0)))


def test_world_recorder_bag_holds_exactly_what_listeners_saw(tmp_path: Path) -> None:
    from slim_core.recording.record import WorldRecorder
    from slim_core.world import PandaWorld

    seen, actions = [], []
    world = PandaWorld(n_envs=1, seed=4)
    rng = np.random.default_rng(4)
    with BagWriter(tmp_path / "run", flush_period_s=0.0) as bag:  # 0 s: every step drains and flushes
        recorder = WorldRecorder(bag, world, listeners=(lambda *m: seen.append(m),))
        for step in range(12):
            if step % 5 == 0:
                recorder.record_skill(rng.normal(size=6))
            action = rng.uniform(-1, 1, size=(1, 7))
            actions.append(action[0])
            recorder.record_step(action, world.step(action))
    recorded = list(BagReader(tmp_path / "run").messages())
    assert len(recorded) == len(seen) == 12 * 8 + 3
    for message, (name, data, stamp) in zip(recorded, seen):  # same order, topics, stamps and bytes
        assert (message.topic, message.stamp_ns) == (name, stamp)
        assert message.data == cdr.encode(T.TOPICS[name].msgtype, data), name
    # Each recorded Joy stands for the action the world applied (these are in [-1, 1] already).
    joys = [m.decode() for m in recorded if m.topic == T.ARM_COMMAND]
    applied = np.array([messages.command_to_action(np.asarray(j.axes, dtype=np.float64), bool(j.buttons[0])) for j in joys])
    np.testing.assert_allclose(applied[:, :6], np.array(actions)[:, :6], atol=1e-7)  # float32 axes
    np.testing.assert_array_equal(applied[:, 6], np.sign(np.array(actions)[:, 6]))


def test_rerun_opens_the_bag_itself(tmp_path: Path) -> None:
    import rerun as rr

    write_sample_bag(tmp_path / "run", steps=20)
    reader = rr.chunk.McapReader(tmp_path / "run" / "run_0.mcap")
    info = reader.info()
    assert info.profile == "ros2"
    assert {c.topic: c.message_count for c in info.channels} == dict.fromkeys(T.TOPICS, 20)
    entities = {chunk.entity_path for chunk in reader.stream()}
    # Rerun's ros2msg decoder turns JointState into per-field series and keeps the other topics.
    assert {"/joint_states/position", "/joint_states/velocity", "/slim/ee_pose", "/slim/safety"} <= entities


CRASH_RECORDER = """
import sys, time
import numpy as np
from slim_core.recording.bag import BagWriter
from slim_core.recording.record import WorldRecorder
from slim_core.world import PandaWorld
world = PandaWorld(n_envs=1, seed=0)
recorder = WorldRecorder(BagWriter(sys.argv[1], flush_period_s=0.5), world)
rng = np.random.default_rng(0)
while True:  # a world rollout recorded until killed; report progress against the wall clock
    action = rng.uniform(-1, 1, size=(1, 7))
    recorder.record_step(action, world.step(action))
    if recorder.steps % 10 == 0:
        print(recorder.steps, time.time(), flush=True)
"""


def test_sigkill_of_a_recorded_world_rollout_loses_under_a_second(tmp_path: Path) -> None:
    bag_path = tmp_path / "crash"
    process = subprocess.Popen([sys.executable, "-c", CRASH_RECORDER, str(bag_path)], stdout=subprocess.PIPE, text=True)
    progress = []
    try:
        while not progress or progress[-1][1] - progress[0][1] < 2.5:  # ~2.5 s of recording
            steps, wall = process.stdout.readline().split()
            progress.append((int(steps), float(wall)))
    finally:
        killed_at = time.time()
        os.kill(process.pid, signal.SIGKILL)
        process.wait(timeout=10)
    recorded = BagReader(bag_path, allow_truncated=True).counts()[T.OBJECT_POSE]
    # Every step reached at least one second before the kill is on disk.
    reached = max(steps for steps, wall in progress if wall <= killed_at - 1.0)
    assert reached <= recorded <= progress[-1][0] + 10, (reached, recorded, progress[-1])

"""`slim analyze` and `slim replay` on bad files: one line naming the problem, exit 1, never a traceback."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
import yaml

from slim_core.cli import main
from slim_core.recording import messages
from slim_core.recording import topics as T
from slim_core.recording.bag import MAX_CHUNK_BYTES, BagWriter
from slim_core.recording.mcap_file import MAGIC
from slim_core.recording.record import WorldRecorder
from slim_core.world import PandaWorld

def bag_with(path: Path, extra=None, steps: int = 5) -> Path:
    """A real recorded world run (every topic replay needs), then ``extra(bag)`` adds bad messages after it."""
    world = PandaWorld(n_envs=1, seed=0)
    with BagWriter(path) as bag:
        recorder = WorldRecorder(bag, world)
        for _ in range(steps):
            action = np.zeros((1, 7))
            recorder.record_step(action, world.step(action))
        if extra:
            extra(bag)
    return path


LATE = 10**15  # ns: after every recorded message


def pose(position) -> dict:
    return messages.pose_stamped(LATE, np.array(position, dtype=float), np.array([1.0, 0, 0, 0]))


def fails_in_one_line(capsys, args: list[str], *parts: str) -> None:
    assert main(args) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for part in parts:
        assert part in err, err


@pytest.fixture(params=["analyze", "replay"])
def command(request, tmp_path):
    return (lambda bag: ["analyze", str(bag)]) if request.param == "analyze" else (
        lambda bag: ["replay", str(bag), "--rrd", str(tmp_path / "out.rrd")])


def test_malformed_cdr_inside_a_valid_mcap(tmp_path, capsys, command):
    bag = bag_with(tmp_path / "bag", extra=lambda b: b.write_raw(T.OBJECT_POSE, "geometry_msgs/msg/PoseStamped", b"\x00\x01\x00\x00garbage", LATE))
    fails_in_one_line(capsys, command(bag), "not valid geometry_msgs/msg/PoseStamped CDR")


def test_metadata_with_wrong_types(tmp_path, capsys, command):
    bag = bag_with(tmp_path / "bag")
    meta = bag / "metadata.yaml"
    info = yaml.safe_load(meta.read_text())
    info["rosbag2_bagfile_information"]["relative_file_paths"] = 42
    meta.write_text(yaml.safe_dump(info))
    fails_in_one_line(capsys, command(bag), "relative_file_paths must be a list")
    info["rosbag2_bagfile_information"]["relative_file_paths"] = ["bag_0.mcap"]
    info["rosbag2_bagfile_information"]["custom_data"] = [1, 2]
    meta.write_text(yaml.safe_dump(info))
    fails_in_one_line(capsys, command(bag), "custom_data must be a mapping")
    meta.write_text("- just\n- a list\n")
    fails_in_one_line(capsys, command(bag), "not a rosbag2 metadata file")


def test_a_topic_with_an_unexpected_type(tmp_path, capsys, command):
    def wrong(bag):
        bag.add_topic(T.GOAL, "std_msgs/msg/Float64MultiArray")  # slim's goal is a PointStamped
        bag.write(T.GOAL, messages.skill(np.zeros(6)), LATE)

    bag = bag_with(tmp_path / "bag", extra=wrong)
    fails_in_one_line(capsys, command(bag), f"topic {T.GOAL} has type std_msgs/msg/Float64MultiArray, slim expects")


def test_safety_status_without_its_keys(tmp_path, capsys):
    def keyless(bag):
        broken = messages.safety(LATE, {"workspace": False}, False)
        broken["status"] = [dict(broken["status"][0], values=[{"key": "workspace", "value": "false"}])]
        bag.write(T.SAFETY, broken, LATE)
        bag.write(T.OBJECT_POSE, pose([0.5, 0.0, 0.025]), LATE + 1)

    fails_in_one_line(capsys, ["analyze", str(bag_with(tmp_path / "bag", extra=keyless))], "has no 'unsafe' key")


def test_nan_poses_are_an_error_not_zero_coverage(tmp_path, capsys):
    bag = bag_with(tmp_path / "bag", extra=lambda b: b.write(T.OBJECT_POSE, pose([np.nan, 0.0, 0.025]), LATE))
    fails_in_one_line(capsys, ["analyze", str(bag)], "pose contains NaN or Inf")


def test_a_chunk_claiming_gigabytes_is_refused_before_it_is_inflated(tmp_path, capsys, command):
    bag = bag_with(tmp_path / "bag")
    mcap = next(bag.glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    at = len(MAGIC)  # records: opcode (1 byte), length (8), body
    while data[at] != 0x06:  # the first chunk
        at += 9 + struct.unpack_from("<Q", data, at + 1)[0]
    struct.pack_into("<Q", data, at + 9 + 16, 6 << 30)  # after start and end time: uncompressed_size
    mcap.write_bytes(bytes(data))
    fails_in_one_line(capsys, command(bag), f"limit {MAX_CHUNK_BYTES >> 20} MiB")


def listening(port: int) -> set[str]:
    """Local addresses with a TCP socket listening on ``port`` (from /proc/net/tcp)."""
    found = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        address, hex_port = local.split(":")
        if state == "0A" and int(hex_port, 16) == port:
            found.add(".".join(str(b) for b in reversed(bytes.fromhex(address))))
    return found


def test_replay_serve_listens_on_this_machine_only_unless_told():
    from slim_core.recording import rerun_view

    rec = rerun_view.open_recording(serve=True)
    try:
        assert listening(9876) == {"127.0.0.1"}  # was 0.0.0.0: every network
    finally:
        rerun_view.finish_recording(rec)


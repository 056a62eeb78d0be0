"""Recorded world runs: offline analysis equals online metrics exactly, the Rerun view holds
the expected entities (read back with Rerun's own reader), and the commands fail cleanly."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from rosbags.rosbag2 import Reader

from slim_core import metrics
from slim_core.cli import main
from slim_core.layout import OBS
from slim_core.recording import messages, rerun_view
from slim_core.recording import topics as T
from slim_core.recording.analyze import RunArrays, analyze_bag, run_metrics
from slim_core.recording.bag import BagReader, BagWriter
from slim_core.recording.record import WorldRecorder
from slim_core.world import PandaWorld

WAYPOINTS = np.array([[0.5, 0.0, 0.025], [0.55, 0.05, 0.025], [0.6, 0.0, 0.1]])


def record_waypoint_run(path: Path, steps: int = 60, seed: int = 1):
    """Random actions in one world while the goal walks along WAYPOINTS, one every 20 steps;
    returns the online per-step arrays collected from the StepResults."""
    world = PandaWorld(n_envs=1, seed=seed)
    rng = np.random.default_rng(seed)
    positions, unsafe, index = [], [], []
    constraints: dict[str, list[bool]] = {}
    with BagWriter(path) as bag:
        recorder = WorldRecorder(bag, world)
        recorder.record_waypoints(WAYPOINTS)
        recorder.record_skill(np.array([0.0, 1.0, 0.0, 0.0, 0.0, 0.0]))
        for t in range(steps):
            k = min(t // 20, len(WAYPOINTS) - 1)
            recorder.record_goal(WAYPOINTS[k])
            action = rng.uniform(-1, 1, size=(1, 7))
            result = world.step(action)
            recorder.record_step(action, result)
            positions.append(OBS.get(result.final_obs[0], "object_pos").copy())
            unsafe.append(bool(result.unsafe[0]))
            index.append(k)
            for name, fired in result.constraints.items():
                constraints.setdefault(name, []).append(bool(fired[0]))
    return RunArrays(np.array(positions), np.array(unsafe), {k: np.array(v) for k, v in constraints.items()},
                     n_skills=1, waypoints=WAYPOINTS, waypoint_index=np.array(index))


@pytest.fixture(scope="module")
def waypoint_run(tmp_path_factory):
    path = tmp_path_factory.mktemp("recorded") / "run"
    return path, record_waypoint_run(path)


def test_offline_analysis_equals_online_metrics_exactly(waypoint_run) -> None:
    path, online_arrays = waypoint_run
    online = run_metrics(online_arrays)
    offline = analyze_bag(BagReader(path))
    assert offline == online  # exact: same float64 values through the same slim_core.metrics functions
    # and these are the paper's metrics, not just equal dicts
    assert offline["coverage"] == metrics.coverage(online_arrays.object_positions) >= 1
    assert offline["safety_ratio"] == 1.0 - np.mean(online_arrays.unsafe)
    assert set(offline) >= {"trajectory/overall_success", "trajectory/max_distance", "trajectory/points_success",
                            "trajectory/safety_rate"}
    assert offline["steps"] == 60


def test_replay_rrd_holds_the_scene_series_and_events(waypoint_run, tmp_path: Path) -> None:
    path, online_arrays = waypoint_run
    rrd = tmp_path / "view.rrd"
    rec = rerun_view.open_recording(rrd)
    logged = rerun_view.replay(BagReader(path), rec)
    rerun_view.finish_recording(rec)
    assert logged > 5 * 60

    reader = rr.chunk.RrdReader(rrd)
    assert len(reader.recordings()) == 1 and len(reader.blueprints()) == 1
    entities = set(reader.store().schema().entity_paths())
    expected = {
        "/world/table", "/world/cubes/cube0", "/world/cubes/cube0/cube0_geom", "/world/ee", "/world/goal",
        "/world/waypoints", "/world/trajectories/ee/skill0", "/world/trajectories/cube/skill0",
        "/rewards/reach", "/rewards/safety", "/safety/unsafe", "/goal/distance", "/skill/z", "/events",
    } | {f"/safety/{name}" for name in online_arrays.constraints}
    assert len(online_arrays.constraints) == 5
    assert expected <= entities, expected - entities
    # Every Panda link of the model, moved by a transform, with its own geoms below it.
    for link in ("panda_link0", "panda_link4", "panda_hand", "panda_leftfinger"):
        assert f"/world/panda/{link}" in entities
        assert any(e.startswith(f"/world/panda/{link}/") for e in entities)


def test_analyze_command_prints_table_and_writes_json(waypoint_run, tmp_path: Path, capsys) -> None:
    path, online_arrays = waypoint_run
    out = tmp_path / "analysis.json"
    assert main(["analyze", str(path), "--json", str(out), "--png", str(tmp_path / "traj.png")]) == 0
    printed = capsys.readouterr().out
    assert "coverage" in printed and "trajectory/points_success" in printed
    assert json.loads(out.read_text())["metrics"] == run_metrics(online_arrays)
    assert (tmp_path / "traj.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("command", ["analyze", "replay"])
def test_bad_input_gives_one_line_error_and_nonzero_exit(command: str, tmp_path: Path, capsys) -> None:
    extra = ["--rrd", str(tmp_path / "x.rrd")] if command == "replay" else []
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"\x89MCAP0\r\n" + b"\x01" + b"\xff" * 40)
    assert main([command, str(garbage), *extra]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "garbage.mcap" in err and "Traceback" not in err

    with BagWriter(tmp_path / "clock_only") as bag:
        bag.write(T.CLOCK, {"clock": {"sec": 0, "nanosec": 0}}, 0)
    assert main([command, str(tmp_path / "clock_only"), *extra]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no messages on" in err and "clock_only" in err


def test_demo_records_bag_rrd_png_and_metrics_that_analyze_reproduces(tmp_path: Path, capsys) -> None:
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--skills", "2", "--steps", "15"]) == 0
    printed = capsys.readouterr()
    assert "policy:" in printed.out and "coverage" in printed.out
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["metrics"]["steps"] == 30 and saved["metrics"]["skills"] == 2
    assert analyze_bag(BagReader(out / "bag")) == saved["metrics"]
    with Reader(out / "bag") as reader:  # rosbags reads the batched recorder's bag as a rosbag2 folder
        assert reader.message_count == 30 * 8 + 2  # 8 topics a step, 2 skill messages
    assert (out / "trajectories.png").stat().st_size > 10_000
    entities = set(rr.chunk.RrdReader(out / "run.rrd").store().schema().entity_paths())
    assert {"/world/trajectories/cube/skill1", "/world/panda/panda_hand", "/events"} <= entities
    # The output folder is not overwritten.
    assert main(["demo", "--out", str(out), "--skills", "1", "--steps", "2"]) == 1
    assert "not empty" in capsys.readouterr().err


def rrd_events(path: Path) -> list[str]:
    """Texts of the /events text log in an .rrd file, read with Rerun's own reader."""
    texts = []
    for chunk in rr.chunk.RrdReader(path).store().stream():
        if chunk.entity_path == "/events":
            texts += [row[0] for row in chunk.to_record_batch().column("TextLog:text").to_pylist()]
    return texts


def test_events_log_skill_switches_goals_and_ros_diagnostics(waypoint_run, tmp_path: Path) -> None:
    path, _ = waypoint_run
    rrd = tmp_path / "view.rrd"
    rec = rerun_view.open_recording(rrd)
    rerun_view.replay(BagReader(path), rec)
    rerun_view.finish_recording(rec)
    events = rrd_events(rrd)
    assert events[0] == "trajectory of 3 waypoints"
    assert "skill 0: z = [0.0, 1.0, 0.0, 0.0, 0.0, 0.0]" in events
    assert sum(e.startswith("new goal") for e in events) == 3  # one per waypoint, every 20 steps

    # A ROS run's /diagnostics warnings and errors become events too.
    with BagWriter(tmp_path / "ros") as bag:
        world = PandaWorld(n_envs=1, seed=0)
        recorder = WorldRecorder(bag, world)
        action = np.zeros((1, 7))
        recorder.record_step(action, world.step(action))
        bag.add_topic(T.DIAGNOSTICS, "diagnostic_msgs/msg/DiagnosticArray")
        status = {"level": 2, "name": "safety_monitor", "message": "command held: workspace", "hardware_id": "", "values": []}
        bag.write(T.DIAGNOSTICS, {"header": {"stamp": {"sec": 0, "nanosec": 50_000_000}, "frame_id": ""}, "status": [status]}, 50_000_000)
        bag.add_topic(T.EPISODE, "std_msgs/msg/Int64")
        for stamp, episode in ((0, 4), (60_000_000, 5)):  # the episode in progress when recording began, then a reset
            bag.write(T.EPISODE, {"data": episode}, stamp)
    rec = rerun_view.open_recording(tmp_path / "ros.rrd")
    rerun_view.replay(BagReader(tmp_path / "ros"), rec)
    rerun_view.finish_recording(rec)
    events = rrd_events(tmp_path / "ros.rrd")
    assert "safety_monitor: command held: workspace" in events
    assert [e for e in events if "episode" in e] == ["world reset: episode 5"]


def test_several_cubes_are_recorded_and_shown(tmp_path: Path) -> None:
    from slim_core.world import WorldConfig

    world = PandaWorld(WorldConfig(n_cubes=3), n_envs=1, seed=2)
    with BagWriter(tmp_path / "cubes") as bag:
        recorder = WorldRecorder(bag, world)
        for _ in range(5):
            action = np.zeros((1, 7))
            recorder.record_step(action, world.step(action))
    reader = BagReader(tmp_path / "cubes")
    assert reader.counts()[T.OBJECT_POSES] == 5
    assert len(reader.decoded(T.OBJECT_POSES)[-1][1].poses) == 3
    rec = rerun_view.open_recording(tmp_path / "cubes.rrd")
    rerun_view.replay(reader, rec)
    rerun_view.finish_recording(rec)
    entities = set(rr.chunk.RrdReader(tmp_path / "cubes.rrd").store().schema().entity_paths())
    assert {"/world/cubes/cube0", "/world/cubes/cube1", "/world/cubes/cube2/cube2_geom"} <= entities


def test_interrupted_recording_is_refused_unless_allowed(waypoint_run, tmp_path: Path, capsys) -> None:
    path, _ = waypoint_run
    cut = tmp_path / "cut.mcap"
    data = (path / "run_0.mcap").read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.8)])  # what a killed recorder leaves: no summary, no footer
    assert main(["analyze", str(cut)]) == 1
    assert "--allow-truncated" in capsys.readouterr().err
    assert main(["replay", str(cut), "--rrd", str(tmp_path / "cut.rrd"), "--allow-truncated"]) == 0
    assert "interrupted recording" in capsys.readouterr().out


def test_live_view_logs_the_run_as_it_happens(tmp_path: Path) -> None:
    world = PandaWorld(n_envs=1, seed=3)
    rec = rerun_view.open_recording(tmp_path / "live.rrd")  # a file sink stands in for a viewer
    live = rerun_view.LiveView(rec, world.model)
    with BagWriter(tmp_path / "bag") as bag:
        recorder = WorldRecorder(bag, world, listeners=(live.on_message,))
        recorder.record_skill(np.eye(6)[2])
        for _ in range(12):
            action = np.zeros((1, 7))
            recorder.record_step(action, world.step(action))
    live.close()
    rerun_view.finish_recording(rec)
    entities = set(rr.chunk.RrdReader(tmp_path / "live.rrd").store().schema().entity_paths())
    assert {"/world/panda/panda_link3", "/world/cubes/cube0", "/world/trajectories/ee/skill0", "/rewards/reach",
            "/safety/unsafe", "/skill/z"} <= entities
    assert rrd_events(tmp_path / "live.rrd")[0] == "skill 0: z = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]"


def test_ros_style_bag_pairs_each_pose_with_the_latest_safety_verdict(tmp_path: Path) -> None:
    # Arrival-stamped topics (a ROS recording): poses at 10, 20, 30, 40 ms, verdicts at 15 ms
    # (unsafe: workspace) and 35 ms (safe). The pose at 10 ms predates every verdict and is left
    # out; 20 and 30 ms take the 15 ms verdict, 40 ms the 35 ms one: unsafe = [1, 1, 0].
    ms = 1_000_000
    with BagWriter(tmp_path / "ros") as bag:
        for k, x in enumerate((0.30, 0.32, 0.47, 0.56)):  # x cells of 10 cm from 0.25 m: 0, 0, 2, 3
            stamp = (k + 1) * 10 * ms
            bag.write(T.OBJECT_POSE, messages.pose_stamped(stamp, [x, 0.0, 0.025], [1, 0, 0, 0]), stamp)
        bag.write(T.SAFETY, messages.safety(15 * ms, {"workspace": True, "joint_velocity": False}, True), 15 * ms)
        bag.write(T.SAFETY, messages.safety(35 * ms, {"workspace": False, "joint_velocity": False}, False), 35 * ms)
    result = analyze_bag(BagReader(tmp_path / "ros"))
    assert result["steps"] == 3
    assert result["safety_ratio"] == pytest.approx(1 / 3)
    assert result["constraint_rate/workspace"] == pytest.approx(2 / 3)
    assert result["coverage"] == 3  # x 0.32, 0.47, 0.56 lie in three different cells


def test_a_repeated_planner_status_is_one_step_of_the_plan(tmp_path: Path) -> None:
    """A lockstep planner sends its verdict on a state again while the world waits on it: the same
    stamp, the same values. It judged that state once, so it is one step."""
    from slim_core.recording.analyze import plan_arrays_from_bag

    ms = 1_000_000
    with BagWriter(tmp_path / "ros") as bag:
        bag.write(T.PLAN, messages.path(5 * ms, np.array([[0.6, 0.0, 0.025]])), 5 * ms)
        verdicts = [(10, 0.50), (20, 0.52), (20, 0.52), (20, 0.52), (30, 0.55), (30, 0.55)]  # 20 and 30 ms repeated
        for k, (at, x) in enumerate(verdicts):
            stamp = at * ms
            if k == 0 or verdicts[k - 1][0] != at:
                bag.write(T.OBJECT_POSES, messages.pose_array(stamp, np.array([[x, 0.0, 0.025, 1, 0, 0, 0]])), stamp)
            values = {"state": "active", "plan": 1, "pursued": 0, "pursued_cube": 0, "active_cube": 0}
            bag.write(T.PLANNER_STATUS, messages.node_status(stamp, "waypoint_planner", messages.OK, "active", values), stamp + k)
        bag.write(T.SAFETY, messages.safety(10 * ms, {"workspace": False}, False), 10 * ms)
    run = plan_arrays_from_bag(BagReader(tmp_path / "ros"))
    np.testing.assert_array_equal(run.object_positions[:, 0], [0.50, 0.52, 0.55])
    np.testing.assert_array_equal(run.waypoint_index, [0, 0, 0])


def test_the_viewed_hand_carries_the_recorded_tool_point(waypoint_run, tmp_path: Path) -> None:
    """The Panda drawn in Rerun is placed by forward kinematics of the recorded joint states; its
    hand, moved 0.1034 m along its own z axis (the model's TCP site), must land on the tool point
    the simulation recorded on /slim/ee_pose at the same instant (Rerun stores float32: 1e-6 m)."""
    from scipy.spatial.transform import Rotation

    path, _ = waypoint_run
    rrd = tmp_path / "view.rrd"
    rec = rerun_view.open_recording(rrd)
    reader = BagReader(path)
    rerun_view.replay(reader, rec)
    rerun_view.finish_recording(rec)
    tool = {stamp: messages.pose_to_array(msg.pose)[:3] for stamp, msg in reader.decoded(T.EE_POSE)}
    rows = []
    for chunk in rr.chunk.RrdReader(rrd).store().stream():
        if chunk.entity_path == "/world/panda/panda_hand":
            batch = chunk.to_record_batch()
            rows += zip(batch.column("sim_time").cast("int64").to_pylist(),
                        batch.column("Transform3D:translation").to_pylist(),
                        batch.column("Transform3D:quaternion").to_pylist())
    assert len(rows) == len(tool) == 60
    for stamp, (translation,), (quat_xyzw,) in rows:
        tcp = np.array(translation) + Rotation.from_quat(quat_xyzw).apply([0.0, 0.0, 0.1034])
        np.testing.assert_allclose(tcp, tool[stamp], atol=1e-6)


def test_demo_refuses_missing_or_broken_policy_files(tmp_path: Path, capsys) -> None:
    assert main(["demo", "--out", str(tmp_path / "a"), "--policy", str(tmp_path / "nope.pt")]) == 1
    assert "nope.pt: no such policy file" in capsys.readouterr().err
    (tmp_path / "broken.pt").write_bytes(b"not a torch file")
    assert main(["demo", "--out", str(tmp_path / "b"), "--policy", str(tmp_path / "broken.pt")]) == 1
    err = capsys.readouterr().err
    assert "broken.pt: cannot load the policy" in err and err.count("\n") == 1

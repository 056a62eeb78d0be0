"""The trajectory figure: paths cut where a recorded run switched skills or reset, the PNG, its
title, and the offscreen MP4 of slim demo --video."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from slim_core.recording.bag import BagReader, BagWriter
from slim_core.recording.plots import Segment, bag_segments, bag_title, plot_trajectories
from slim_core.recording.record import WorldRecorder
from slim_core.world import PandaWorld, WorldConfig

PUSH_X = np.array([[1.0, 0, 0, 0, 0, 0, -1]])  # the tool moves +x 3 cm a step: 15 cm in an episode of 5


def _record(path: Path, custom_data: dict | None = None) -> None:
    world = PandaWorld(WorldConfig(episode_steps=5), n_envs=1, seed=2, n_threads=1)
    with BagWriter(path, custom_data=custom_data) as bag:
        recorder = WorldRecorder(bag, world)
        recorder.record_skill(np.eye(6)[0])
        for step in range(12):
            if step == 7:
                recorder.record_skill(np.eye(6)[1])
            recorder.record_step(PUSH_X, world.step(PUSH_X))


def test_bag_paths_are_cut_at_skill_switches_and_world_resets(tmp_path: Path) -> None:
    _record(tmp_path / "run")
    segments = bag_segments(BagReader(tmp_path / "run"))
    # Steps 1-5 | reset | 6-7 | skill 1 from step 8 | 8-10 | reset | 11-12.
    assert [(s.skill, len(s.cube)) for s in segments] == [(0, 5), (0, 2), (1, 3), (1, 2)]
    for s in segments:  # within a path nothing jumps; the tool moves ~3 cm a step along +x
        assert np.linalg.norm(np.diff(s.tool, axis=0), axis=1).max() < 0.05
        assert s.tool.shape == s.cube.shape


def test_figure_is_written_and_titled_with_bag_and_policy(tmp_path: Path) -> None:
    _record(tmp_path / "run", custom_data={"policy": "slim policy, 10 env steps"})
    bag = BagReader(tmp_path / "run")
    assert bag_title(bag) == "run/run_0.mcap: slim policy, 10 env steps"
    png = plot_trajectories(bag_segments(bag), tmp_path / "fig" / "traj.png", title=bag_title(bag))
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    many = [Segment(k, np.full((3, 3), 0.3) + 0.01 * k) for k in range(30)]  # colour bar instead of a legend
    assert plot_trajectories(many, tmp_path / "many.png").is_file()
    with pytest.raises(ValueError, match="no trajectory"):
        plot_trajectories([], tmp_path / "none.png")


def test_bag_without_policy_says_so(tmp_path: Path) -> None:
    _record(tmp_path / "plain")
    assert bag_title(BagReader(tmp_path / "plain")).endswith(": policy not recorded in the bag")


VIDEO = """
import sys
from slim_core.recording.video import use_offscreen_gl
use_offscreen_gl()
import numpy as np
from slim_core.recording.video import VideoWriter
from slim_core.world import PandaWorld
world = PandaWorld(n_envs=1, seed=0, n_threads=1)
try:
    video = VideoWriter(world, sys.argv[1], fps=20, width=160, height=128)
except ValueError as error:
    print(error, file=sys.stderr)
    sys.exit(3)
video.add_frame()
for _ in range(5):
    world.step(np.array([[1.0, 0, 0, 0, 0, 0, 1]]))
    video.add_frame()
video.close()
"""


def test_video_renders_one_frame_per_control_step_offscreen(tmp_path: Path) -> None:
    import imageio_ffmpeg

    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY")}
    run = subprocess.run([sys.executable, "-c", VIDEO, str(tmp_path / "run.mp4")], env=env, capture_output=True, text=True, timeout=120)
    if run.returncode == 3:
        pytest.skip(f"no offscreen OpenGL here: {run.stderr.strip()}")
    assert run.returncode == 0, run.stderr
    frames = imageio_ffmpeg.read_frames(str(tmp_path / "run.mp4"))
    meta = next(frames)
    images = [np.frombuffer(f, np.uint8).reshape(128, 160, 3) for f in frames]
    assert meta["size"] == (160, 128) and meta["fps"] == 20 and len(images) == 6
    assert images[0].std() > 10  # a rendered scene, not a blank frame
    assert np.abs(images[-1].astype(int) - images[0]).mean() > 0.5  # the arm moved 15 cm between them


def test_video_must_be_an_mp4(tmp_path: Path) -> None:
    from slim_core.recording.video import VideoWriter

    with pytest.raises(ValueError, match="must be an .mp4 file"):
        VideoWriter(PandaWorld(n_envs=1, seed=0, n_threads=1), tmp_path / "run.avi", fps=20)

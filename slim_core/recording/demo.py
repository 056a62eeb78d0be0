"""``slim demo``: the shipped skill policy in the world, several skills, recorded and shown.

Runs one world without ROS: each skill z (drawn from the uniform prior) gets one episode of
``steps_per_skill`` control steps from a fresh reset. Everything is recorded to a rosbag2 bag,
the bag becomes a Rerun ``.rrd`` (the same code as ``slim replay``), the trajectories a PNG
(the same figure as ``slim analyze --png``), optionally an MP4 rendered offscreen, and the
metrics are computed online, from the arrays the rollout produced, with the same function
``slim analyze`` applies to the bag.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from slim_core.layout import OBS
from slim_core.recording import rerun_view
from slim_core.recording.analyze import RunArrays, format_table, run_metrics
from slim_core.recording.bag import BagReader, BagWriter
from slim_core.recording.plots import bag_segments, plot_trajectories
from slim_core.recording.record import WorldRecorder


@dataclass
class DemoConfig:
    out: Path
    """output folder: bag/, run.rrd, trajectories.png, metrics.json."""
    policy: Path | None = None
    """policy file; None: the shipped policies/slim/policy.pt (an untrained policy if none ships)."""
    skills: int = 8
    """skills shown, one episode each."""
    steps_per_skill: int = 200
    """control steps per skill (200 = 10 s of simulated time at 20 Hz: one episode)."""
    seed: int = 0
    spawn: bool = False
    """also stream to a Rerun viewer started for the run."""
    video: Path | None = None
    """also render the run offscreen into this .mp4 (one frame a control step)."""
    progress: bool = True


@dataclass
class DemoResult:
    out: Path
    policy_description: str
    metrics: dict[str, float]
    files: dict[str, Path] = field(default_factory=dict)


def load_policy(path: Path | None, seed: int):
    """(policy, note): the given or shipped policy, or plainly an untrained one."""
    from slim_core.learning.policy import SkillPolicy, default_policy_path

    if path is not None and not Path(path).exists():
        raise ValueError(f"{path}: no such policy file")
    path = path or (default_policy_path() if default_policy_path().exists() else None)
    if path is not None:
        try:
            return SkillPolicy.load(path), None
        except Exception as error:  # torch and the checkpoint format raise many kinds
            raise ValueError(f"{path}: cannot load the policy ({type(error).__name__}: {error})".splitlines()[0]) from None
    shipped = default_policy_path()
    note = f"no trained policy ships yet ({shipped} is missing): showing an UNTRAINED policy"
    return SkillPolicy.untrained(seed), note


def run_demo(config: DemoConfig) -> DemoResult:
    from slim_core.learning.skills import sample_skills
    from slim_core.world import PandaWorld, WorldConfig

    if config.skills < 1 or config.steps_per_skill < 1:
        raise ValueError("skills and steps_per_skill must be >= 1")
    policy, note = load_policy(config.policy, config.seed)
    if note:
        print(note, file=sys.stderr)
    out = Path(config.out)
    if out.exists() and any(out.iterdir()):
        raise ValueError(f"{out}: output folder exists and is not empty; choose another --out")
    world = PandaWorld(WorldConfig(episode_steps=config.steps_per_skill), n_envs=1, seed=config.seed)
    video = None
    if config.video is not None:  # before any output exists: a missing GL driver leaves nothing behind
        from slim_core.recording.video import VideoWriter

        video = VideoWriter(world, config.video, fps=1.0 / world.config.control_dt)
    out.mkdir(parents=True, exist_ok=True)
    files = {"bag": out / "bag", "rrd": out / "run.rrd", "png": out / "trajectories.png", "metrics": out / "metrics.json"}
    if video:
        files["video"] = video.path

    rng = np.random.default_rng(config.seed)
    skills = sample_skills(config.skills, rng)
    live = live_rec = None
    if config.spawn:
        live_rec = rerun_view.open_recording(spawn=True)
        live = rerun_view.LiveView(live_rec, world.model)
    bag = BagWriter(files["bag"], custom_data={"policy": policy.description})
    recorder = WorldRecorder(bag, world, listeners=(live.on_message,) if live else ())

    positions, unsafe = [], []
    constraints: dict[str, list[bool]] = {}
    obs = world.reset()
    if video:
        video.add_frame()
    steps = tqdm(total=config.skills * config.steps_per_skill, desc="demo", unit="step", file=sys.stderr,
                 disable=not config.progress)
    with bag, steps:
        for k, z in enumerate(skills):
            if k and not (result.terminated[0] or result.truncated[0]):
                world.reset_envs(np.array([0]))  # an earlier termination shifted the episode: start afresh
                obs = world.observe()
            recorder.record_skill(z)
            for _ in range(config.steps_per_skill):
                action = policy.act(obs, z[None])
                result = world.step(action)
                recorder.record_step(action, result)
                positions.append(OBS.get(result.final_obs[0], "object_pos").copy())
                unsafe.append(bool(result.unsafe[0]))
                for name, fired in result.constraints.items():
                    constraints.setdefault(name, []).append(bool(fired[0]))
                obs = result.obs
                if video:
                    video.add_frame()
                steps.update()
            # Normally the skill's last step hit the time limit and the world has reset itself.
    if live:
        live.close()
        rerun_view.finish_recording(live_rec)
    if video:
        video.close()

    online = run_metrics(RunArrays(np.array(positions), np.array(unsafe),
                                   {k: np.array(v) for k, v in constraints.items()}, n_skills=len(skills)))
    recorded = BagReader(files["bag"])
    rec = rerun_view.open_recording(files["rrd"])
    rerun_view.replay(recorded, rec)
    rerun_view.finish_recording(rec)
    plot_trajectories(bag_segments(recorded), files["png"], title=f"slim demo: {policy.description}")
    files["metrics"].write_text(json.dumps({"policy": policy.description, "metrics": online}, indent=2) + "\n")
    return DemoResult(out, policy.description, online, files)


def print_summary(result: DemoResult) -> None:
    print(f"policy: {result.policy_description}")
    print(format_table(result.metrics))
    for name, path in result.files.items():
        print(f"{name:>8}: {path}")
    print(f"view it: rerun {result.files['rrd']}    analyse again: slim analyze {result.files['bag']}")

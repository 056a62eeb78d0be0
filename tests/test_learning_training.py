"""Training end to end on the real world: learning raises the reach return, checkpoints
round-trip exactly and --resume continues the run, the CLI and the public SkillPolicy API."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from slim_core.cli import main
from slim_core.layout import OBS
from slim_core.learning.checkpoint import load_checkpoint
from slim_core.learning.config import CriticSpec, TrainConfig, get_config
from slim_core.learning.networks import Actor
from slim_core.learning.policy import SkillPolicy, default_policy_path
from slim_core.learning.runner import Budget, Trainer
from slim_core.learning.skills import sample_skills
from slim_core.rewards import reach_reward
from slim_core.world import PandaWorld, WorldConfig

REPO = Path(__file__).resolve().parents[1]
TINY = dict(n_envs=4, rollout_steps=16, minibatches=2, phi_minibatches=2, epochs=2)
SHORT_EPISODES = WorldConfig(episode_steps=20)


def reach_return(policy: SkillPolicy, seed: int = 123, n: int = 16, steps: int = 60) -> float:
    """Mean undiscounted reach return of the deterministic policy over n fresh episodes."""
    world = PandaWorld(WorldConfig(episode_steps=steps), n_envs=n, seed=seed, n_threads=1)
    obs, z, total = world.reset(seed), sample_skills(n, np.random.default_rng(seed)), 0.0
    for _ in range(steps):
        result = world.step(policy.act(obs, z))
        total += float(reach_reward(result.final_obs).mean())
        obs = result.obs
    return total


def test_tiny_fixed_seed_training_raises_the_reach_return(tmp_path):
    # Reach-only critic, 8 iterations x 1024 steps (~10 s): measured 227 -> ~2600 at iteration 10.
    config = get_config("slim", critics=(CriticSpec("reach", ("reach",)),), n_envs=16, rollout_steps=64, minibatches=2, phi_minibatches=2)
    trainer = Trainer(config, tmp_path, seed=0, threads=1, world_config=WorldConfig(episode_steps=60))
    before = reach_return(trainer.policy())
    for _ in range(8):
        trainer.train_iteration()
    after = reach_return(trainer.policy())
    assert after > 2.0 * before, (before, after)


def _tensors(state, prefix=""):
    """Flatten nested dicts/lists to {path: leaf}."""
    if isinstance(state, dict):
        out = {}
        for k, v in state.items():
            out |= _tensors(v, f"{prefix}/{k}")
        return out
    if isinstance(state, (list, tuple)):
        out = {}
        for i, v in enumerate(state):
            out |= _tensors(v, f"{prefix}/{i}")
        return out
    return {prefix: state}


def _assert_same_state(a: dict, b: dict, skip: tuple[str, ...] = ()) -> None:
    fa, fb = _tensors(a), _tensors(b)
    assert fa.keys() == fb.keys()
    for key in set(fa) - set(skip):
        if isinstance(fa[key], torch.Tensor):
            assert torch.equal(fa[key], fb[key]), key
        else:
            assert fa[key] == fb[key], key


@pytest.mark.parametrize("overlap", [False, True], ids=["sequential", "overlap_update"])
def test_checkpoint_round_trips_exactly_and_resume_continues_the_run(tmp_path, overlap):
    config = get_config("slim", **TINY, overlap_update=overlap)
    trainer = Trainer(config, tmp_path, seed=3, threads=1, world_config=SHORT_EPISODES)
    trainer.train(Budget(env_steps=2 * 64), progress=False)
    saved = load_checkpoint(tmp_path)  # weights_only=True
    assert saved["iteration"] == 2 and saved["env_steps"] == 128
    _assert_same_state(saved, trainer.state_dict())

    resumed = Trainer.resume(tmp_path, threads=1, world_config=SHORT_EPISODES)
    # Networks, optimizers, normalizers, RNGs, counters: all equal. Only the episodes restart
    # (MuJoCo states are not checkpointed), so every env's skill segment starts again at step 0.
    _assert_same_state(resumed.state_dict(), saved, skip=("/schedule/steps_in_segment",))
    assert not resumed.collector.schedule.steps_in_segment.any()
    # Two resumes of one checkpoint continue identically (the resume is reproducible).
    stats_a = resumed.train_iteration()
    again = Trainer.resume(tmp_path, threads=1, world_config=SHORT_EPISODES)  # restores the global torch RNG too
    stats_b = again.train_iteration()
    for key in stats_a:
        if not key.startswith("perf/"):
            assert stats_a[key] == stats_b[key] or (np.isnan(stats_a[key]) and np.isnan(stats_b[key])), key
    # Continue to a total of 4 iterations through train(): the CSV keeps one row per iteration.
    resumed.train(Budget(env_steps=4 * 64), progress=False)
    assert load_checkpoint(tmp_path)["iteration"] == 4
    with open(tmp_path / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["env_steps"]) for r in rows] == [64, 128, 256]  # iteration 3 ran outside train()
    assert (tmp_path / "tb").is_dir()


def test_overlapped_update_learns_from_the_policy_one_iteration_back_reproducibly(tmp_path):
    # Each trainer seeds torch's global stream when it is built, so each runs before the next is built.
    first_seq = Trainer(get_config("slim", **TINY, overlap_update=False), tmp_path / "seq", seed=5, threads=1, world_config=SHORT_EPISODES).train_iteration()
    overlap = Trainer(get_config("slim", **TINY, overlap_update=True), tmp_path / "ovl", seed=5, threads=1, world_config=SHORT_EPISODES)
    initial = overlap.algorithm.acting_snapshot()
    # Iteration 1 collects first, then updates: the same rollout and update as the sequential trainer.
    first_ovl = overlap.train_iteration()
    for key in first_seq:
        if not key.startswith("perf/"):
            assert first_seq[key] == first_ovl[key] or (np.isnan(first_seq[key]) and np.isnan(first_ovl[key])), key
    # ... while the next rollout was collected by the policy before that update.
    pending, _ = overlap._pending
    with torch.no_grad():
        arm, gripper = initial.actor.distribution(initial.obs_norm(pending.obs), pending.skills)
        learnt = overlap.algorithm.actor.distribution(overlap.algorithm.obs_norm(pending.obs), pending.skills)
        assert torch.allclose(Actor.log_prob(arm, gripper, pending.arm_actions, pending.gripper_actions), pending.log_probs, atol=1e-5)
        assert not torch.allclose(Actor.log_prob(*learnt, pending.arm_actions, pending.gripper_actions), pending.log_probs, atol=1e-5)

    # Two runs of one seed give bitwise the same learner, whatever the threads' timing and the
    # world's thread count.
    overlap.train_iteration()
    again = Trainer(get_config("slim", **TINY, overlap_update=True), tmp_path / "again", seed=5, threads=1, world_config=SHORT_EPISODES, world_threads=2)
    assert again.world.n_threads == 2 and overlap.world.n_threads == 1
    again.train_iteration(), again.train_iteration()
    _assert_same_state(overlap.algorithm.state_dict(), again.algorithm.state_dict())
    # Acting draws from the learner's own generator, never from the global stream the update's
    # minibatches use: the two threads share no random state.
    global_state = torch.get_rng_state()
    again.algorithm.act(torch.zeros(3, OBS.dim), torch.zeros(3, 6))
    assert torch.equal(torch.get_rng_state(), global_state)


def test_an_error_in_the_overlapped_update_reaches_the_training_loop(tmp_path, monkeypatch):
    trainer = Trainer(get_config("slim", **TINY, overlap_update=True), tmp_path, seed=0, threads=1, world_config=SHORT_EPISODES)

    def broken_update(rollout):
        raise FloatingPointError("NaN in the critic loss")

    monkeypatch.setattr(trainer.algorithm, "update", broken_update)
    with pytest.raises(FloatingPointError, match="NaN in the critic loss"):
        trainer.train_iteration()
    assert trainer.iteration == 0 and trainer.env_steps == 0


def test_ctrl_c_during_overlapped_collection_counts_the_update_it_let_finish(tmp_path, monkeypatch):
    """Ctrl-C reaches the collecting thread while the update thread runs on: the update ends, the
    checkpoint saved next has learnt from that rollout, so the counters must include it."""
    trainer = Trainer(get_config("slim", **TINY, overlap_update=True), tmp_path, seed=0, threads=1, world_config=SHORT_EPISODES)
    trainer.train_iteration()
    updated = []
    monkeypatch.setattr(trainer.algorithm, "update", lambda rollout: updated.append(rollout) or {})

    def interrupted(policy, rollout):
        raise KeyboardInterrupt

    monkeypatch.setattr(trainer.collector, "collect", interrupted)
    with pytest.raises(KeyboardInterrupt):
        trainer.train_iteration()
    assert len(updated) == 1 and trainer.iteration == 2 and trainer.env_steps == 2 * 4 * 16


def test_resume_refuses_another_configuration(tmp_path):
    trainer = Trainer(get_config("lsd", **TINY), tmp_path, seed=0, threads=1, world_config=SHORT_EPISODES)
    trainer.train(Budget(env_steps=64), progress=False)
    other = Trainer(get_config("slim", **TINY), tmp_path / "x", seed=0, threads=1, world_config=SHORT_EPISODES)
    with pytest.raises(ValueError, match="different configuration"):
        other.load_state_dict(load_checkpoint(tmp_path))


def test_cli_train_resume_eval_and_export(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "--config", "slim", "--steps", "4096", "--n-envs", "64", "--threads", "1", "--out", str(run), "--no-progress"]) == 0
    assert main(["train", "--config", "slim", "--steps", "4096", "--out", str(run), "--no-progress"]) == 2  # would overwrite
    assert main(["train", "--resume", str(run), "--steps", "8192", "--threads", "1", "--no-progress"]) == 0
    assert load_checkpoint(run)["env_steps"] == 8192
    assert main(["train", "--config", "slim", "--out", str(tmp_path / "nobudget")]) == 2
    capsys.readouterr()
    assert main(["eval", "skills", str(run), "--skills", "8", "--steps", "30", "--seeds", "2", "--threads", "1", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert len(summary["coverage"]) == 2 and 1 <= summary["coverage_mean"] <= 125
    assert 0.0 <= summary["safety_ratio_mean"] <= 1.0
    assert (run / "skills.png").stat().st_size > 10_000 and (run / "skills.json").is_file()
    policy_file = tmp_path / "shipped" / "policy.pt"
    assert main(["export-policy", str(run), str(policy_file), "--eval", str(run / "skills.json")]) == 0
    assert policy_file.stat().st_size < 5e6
    assert "8192 env steps" in SkillPolicy.load(policy_file).description
    card = (tmp_path / "shipped" / "MODEL_CARD.md").read_text()
    assert "8,192 env steps" in card and f"{summary['coverage_mean']:.1f} +- " in card
    assert main(["export-policy", str(policy_file), str(tmp_path / "again.pt")]) == 2  # not a checkpoint
    # Re-export onto the shipped file: refused without --force; with it, hand-written notes stay.
    (tmp_path / "shipped" / "MODEL_CARD.md").write_text(card + "\n## How we chose it\nhand-written\n")
    assert main(["export-policy", str(run), str(policy_file), "--eval", str(run / "skills.json")]) == 2
    assert main(["export-policy", str(run), str(policy_file), "--eval", str(run / "skills.json"), "--force"]) == 0
    again = (tmp_path / "shipped" / "MODEL_CARD.md").read_text()
    assert again.count("## How we chose it\nhand-written") == 1 and again.count("8,192 env steps") == 1
    assert "uniform on S^5" in again and "lift fraction" in again


def test_cli_train_set_overrides_and_resume_conflicts(tmp_path, capsys):
    run = tmp_path / "run"
    args = ["train", "--steps", "1024", "--n-envs", "16", "--threads", "1", "--out", str(run), "--no-progress"]
    assert main(args + ["--set", "reach_eps=0.002", "--set", "skill_input=object_pos,object_quat", "--set", "rollout_steps=64"]) == 0
    config = TrainConfig.from_json(load_checkpoint(run)["config"])
    assert config.reach_eps == 0.002 and config.skill_input == ("object_pos", "object_quat") and config.n_envs == 16
    capsys.readouterr()
    assert main(args[:-3] + ["--out", str(tmp_path / "bad"), "--set", "no_such_field=1"]) == 2
    assert "no_such_field" in capsys.readouterr().err
    assert main(args[:-3] + ["--out", str(tmp_path / "bad"), "--set", "n_envs=2.5"]) == 2
    for bad_threads in (["--threads", "0"], ["--world-threads", "-1"]):
        capsys.readouterr()
        assert main(args[:-3] + ["--out", str(tmp_path / "bad"), *bad_threads]) == 2
        assert "--threads must be >= 1 and --world-threads >= 0" in capsys.readouterr().err
    for conflicting in (["--config", "lsd"], ["--seed", "3"], ["--n-envs", "8"], ["--set", "reach_eps=1"]):
        capsys.readouterr()
        assert main(["train", "--resume", str(run), "--steps", "2048", "--no-progress", *conflicting]) == 2
        assert "--resume continues the run" in capsys.readouterr().err
    assert load_checkpoint(run)["env_steps"] == 1024


def test_set_parses_numeric_tuples_as_numbers():
    from slim_core.learning.config import parse_overrides

    assert parse_overrides(["advantage_weights=1,3,1"]) == {"advantage_weights": (1.0, 3.0, 1.0)}
    assert parse_overrides(["advantage_weights=[1, 0.5, 2]"]) == {"advantage_weights": (1.0, 0.5, 2.0)}
    assert parse_overrides(["phi_hidden=128,128"]) == {"phi_hidden": (128, 128)}
    with pytest.raises(ValueError, match="list of floats"):
        parse_overrides(["advantage_weights=1,x,1"])


def test_eval_skills_never_writes_into_the_shipped_policy_folder_by_default(tmp_path):
    from slim_core.commands.learning import default_eval_dir

    shipped = default_policy_path()
    assert default_eval_dir(shipped) == Path("runs/eval-slim")
    assert default_eval_dir(tmp_path) == tmp_path  # a run folder
    assert default_eval_dir(tmp_path / "checkpoint.pt") == tmp_path


def test_skill_policy_api(tmp_path):
    policy = SkillPolicy.untrained(seed=0)
    assert "untrained" in policy.description
    obs = PandaWorld(n_envs=3, seed=0, n_threads=1).reset()
    z = sample_skills(3, np.random.default_rng(0))
    actions = policy.act(obs, z)
    assert actions.shape == (3, 7) and np.all(np.abs(actions) <= 1.0)
    assert set(np.unique(actions[:, 6])) <= {-1.0, 1.0}
    np.testing.assert_array_equal(actions, policy.act(obs, z))  # deterministic
    np.testing.assert_array_equal(actions, SkillPolicy.untrained(seed=0).act(obs, z))
    assert not np.array_equal(policy.act(obs, z, deterministic=False), policy.act(obs, z, deterministic=False))
    policy.save(tmp_path / "p.pt")
    np.testing.assert_array_equal(SkillPolicy.load(tmp_path / "p.pt").act(obs, z), actions)
    with pytest.raises(ValueError, match="expected obs"):
        policy.act(obs[:, :40], z)
    assert default_policy_path().name == "policy.pt" and default_policy_path().parent.name == "slim"


def test_skill_rollout_draws_from_the_prior_the_policy_was_trained_on():
    import dataclasses

    from slim_core.learning.evaluation import rollout_skills

    uniform = SkillPolicy.untrained(seed=0)
    concentrated = SkillPolicy(uniform.actor, uniform.obs_norm, dataclasses.replace(uniform.config, skill_kappa=50.0), "kappa 50")
    # vMF(e1, 50) on S^5: E[z_1] = A_6(50) ~ 0.95; uniform on S^5: E[z_1] = 0.
    assert rollout_skills(concentrated, n_skills=16, steps=1, seed=5, threads=1).skills[:, 0].mean() > 0.9
    assert abs(rollout_skills(uniform, n_skills=16, steps=1, seed=5, threads=1).skills[:, 0].mean()) < 0.3


def test_skill_rollout_shapes_start_states_and_alive_mask():
    from slim_core.layout import OBS
    from slim_core.learning.evaluation import SkillRollout, rollout_skills

    rollout = rollout_skills(SkillPolicy.untrained(seed=0), n_skills=4, steps=10, seed=5, threads=1)
    assert rollout.object_positions.shape == (4, 11, 3) and rollout.unsafe.shape == (4, 10)
    start = OBS.get(PandaWorld(WorldConfig(episode_steps=10), n_envs=4, seed=5, n_threads=1).reset(5), "object_pos")
    np.testing.assert_array_equal(rollout.object_positions[:, 0], start)
    assert rollout.alive.all()  # nothing fell off the table; the time limit ends exactly at step 10
    # States after an early end do not count: env 1 ended after its first state.
    manual = SkillRollout(
        skills=np.zeros((2, 6)),
        object_positions=np.tile([0.3, 0.0, 0.3], (2, 3, 1)),  # one cell of the box
        ee_positions=np.zeros((2, 3, 3)),
        gripper_opening=np.full((2, 3), 0.08),
        unsafe=np.array([[True, False], [False, True]]),
        alive=np.array([[True, True], [True, False]]),
    )
    assert manual.safety_ratio == pytest.approx(2 / 3)  # counted states: unsafe, safe, safe
    assert manual.coverage == 1


def test_lift_grasp_and_direction_metrics_on_hand_made_paths():
    from slim_core import metrics

    t = np.linspace(0, 1, 11)[:, None]
    start = np.array([0.5, 0.0, 0.025])
    # Skill 0: pushed 10 cm along +x on the table. Skill 1: lifted 6 cm and carried 10 cm along -y.
    # Skill 2: never moves. Skill 3: pushed 8 cm along -x, rising only 4 cm (no lift).
    paths = np.stack([
        start + t * [0.10, 0.0, 0.0],
        start + np.concatenate([np.zeros_like(t), -0.10 * t, 0.06 * np.sin(np.pi * t) + 0.0], axis=1),
        np.tile(start, (11, 1)),
        start + t * [-0.08, 0.0, 0.04],
    ])
    np.testing.assert_array_equal(metrics.lifted(paths), [False, True, False, False])
    ee = paths.copy()
    ee[0] += [-0.04, 0, 0]  # pushing from behind: the tool is 4 cm from the centre, not a grasp
    opening = np.full((4, 11), 0.08)
    opening[0] = 0.05
    opening[1, 2:6] = 0.051  # fingers on the cube for 4 steps while the tool is at its centre
    opening[3, 5:7] = 0.05  # only 2 steps: a closing sweep, not a grasp
    np.testing.assert_array_equal(metrics.grasped(ee, paths, opening), [False, True, False, False])
    spread = metrics.displacement_directions(paths)
    # Moved > 5 cm horizontally: +x (azimuth 0: sector 4), -y (-pi/2: sector 2), -x (pi: sector 7).
    assert spread["direction_sectors"] == [0, 0, 1, 0, 1, 0, 0, 1]
    assert spread["moved_fraction"] == 0.75
    assert spread["direction_evenness"] == pytest.approx(np.log(3) / np.log(8))
    assert spread["mean_displacement_m"] == pytest.approx((0.10 + 0.10 + 0.0 + np.hypot(0.08, 0.04)) / 4)
    # All one way: evenness 0.
    assert metrics.displacement_directions(paths[[0, 0]])["direction_evenness"] == 0.0


def test_policy_file_carries_phi_for_lsd_configs_and_none_otherwise(tmp_path):
    trainer = Trainer(get_config("slim", **TINY, skill_input=("object_pos", "object_quat")), tmp_path / "slim", seed=0, threads=1)
    path = trainer.policy().save(tmp_path / "slim.pt")
    loaded = SkillPolicy.load(path)
    obs = trainer.world.reset(3)
    np.testing.assert_allclose(loaded.phi(obs), trainer.policy().phi(obs), rtol=0, atol=0)
    moved = obs.copy()
    moved[:, 0:16] += 0.3  # the arm moves; phi sees only the cube
    np.testing.assert_allclose(loaded.phi(moved), loaded.phi(obs), rtol=0, atol=1e-7)
    with pytest.raises(ValueError, match="phi expects"):
        loaded.phi(obs[:, :10])
    assert load_checkpoint(path)["phi"]  # weights_only file
    diayn = Trainer(get_config("diayn", **TINY), tmp_path / "diayn", seed=0, threads=1)
    assert SkillPolicy.load(diayn.policy().save(tmp_path / "diayn.pt")).phi is None


def test_init_from_starts_a_new_run_from_a_policys_actor_normalizer_and_phi(tmp_path, capsys):
    source = SkillPolicy.load(REPO / "policies" / "slim_pose" / "policy.pt")
    run = tmp_path / "warm"
    args = ["train", "--steps", "64", "--threads", "1", "--out", str(run), "--no-progress", "--set", "n_envs=4", "--set", "rollout_steps=16",
            "--set", "minibatches=2", "--set", "phi_minibatches=2", "--set", "epochs=1", "--set", "skill_input=object_pos,object_quat", "--set", "lift_weight=3"]
    small_phi = args + ["--set", "phi_hidden=128,128", "--init-from", str(REPO / "policies" / "slim_pose" / "policy.pt")]
    assert main(small_phi) == 2  # its phi is 256 x 256
    assert "add --set phi_hidden=256,256" in capsys.readouterr().err
    assert main(args + ["--init-from", str(REPO / "policies" / "slim_pose" / "policy.pt")]) == 0
    state = load_checkpoint(run)
    assert TrainConfig.from_json(state["config"]).init_from.endswith("slim_pose/policy.pt") and state["env_steps"] == 64
    fresh = Trainer(get_config("slim", **TINY), tmp_path / "fresh", seed=0, threads=1)
    fresh.warm_start(source)
    obs = fresh.world.reset(5)
    z = sample_skills(4, np.random.default_rng(0))
    np.testing.assert_array_equal(fresh.policy().act(obs, z), source.act(obs, z))  # actor and normalizer copied
    assert fresh.algorithm.phi is not None and not torch.equal(fresh.algorithm.phi.net[0].weight, source.phi.module.net[0].weight)  # full-state phi: other inputs, not copied
    posed = Trainer(get_config("slim", **TINY, skill_input=("object_pos", "object_quat")), tmp_path / "posed", seed=0, threads=1)
    posed.warm_start(source)
    np.testing.assert_allclose(posed.policy().phi(obs), source.phi(obs), atol=1e-6)
    capsys.readouterr()
    assert main(args[:3] + ["--out", str(tmp_path / "bad"), "--no-progress", "--init-from", str(tmp_path / "missing.pt")]) == 2
    assert "missing.pt" in capsys.readouterr().err
    assert main(["train", "--resume", str(run), "--steps", "128", "--init-from", str(REPO / "policies" / "lsd" / "policy.pt")]) == 2
    assert "--resume continues the run" in capsys.readouterr().err


def test_phi_is_baked_to_the_same_bits_whatever_torchs_thread_count():
    threads = torch.get_num_threads()
    try:
        baked = []
        for count in (1, 2):
            torch.set_num_threads(count)
            baked.append(SkillPolicy.load(REPO / "policies" / "slim_pose" / "policy.pt").phi._frozen.state_dict())
            assert torch.get_num_threads() == count  # restored after baking
    finally:
        torch.set_num_threads(threads)
    for key in baked[0]:
        assert torch.equal(baked[0][key], baked[1][key]), key


def test_held_start_curriculum_reaches_the_training_worlds_and_survives_resume(tmp_path):
    trainer = Trainer(get_config("slim", **TINY, held_start_prob=1.0), tmp_path / "held", seed=0, threads=1, world_config=SHORT_EPISODES)
    obs = trainer.world.observe()
    assert trainer.world.config.episode_steps == 20  # the caller's world, with the curriculum added
    np.testing.assert_allclose(OBS.get(obs, "ee_pos"), OBS.get(obs, "object_pos"), atol=1e-3)  # every start held
    trainer.train(Budget(env_steps=64), progress=False)
    resumed = Trainer.resume(tmp_path / "held", threads=1)
    assert resumed.config.held_start_prob == 1.0 and resumed.world.config.held_start_prob == 1.0
    with pytest.raises(ValueError, match="held_start_prob"):
        get_config("slim", held_start_prob=2.0)

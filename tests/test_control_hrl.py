"""HRL and PPO-from-scratch on the downstream tasks: the task's reward and episode rules on
hand-made states, a decision running K skill steps, the CLI round trip and the hrl:PATH plug-in."""

from __future__ import annotations

import json

import numpy as np
import pytest

from slim_core.cli import main
from slim_core.control import make_selector
from slim_core.control.hrl import GoalTask, HighLevelPolicy, downstream_config
from slim_core.layout import OBS
from slim_core.learning.policy import SkillPolicy, default_policy_path
from slim_core.rewards import task_reward

TINY = dict(n_envs=4, rollout_steps=4, minibatches=2, phi_minibatches=2, epochs=1)


def test_task_reward_is_progress_in_thresholds_plus_the_bonus():
    # 10 cm -> 5 cm away with a 5 cm threshold: one threshold of progress; reached adds the bonus.
    assert task_reward(0.10, 0.05, False, 0.05, 10.0) == pytest.approx(1.0)
    assert task_reward(0.06, 0.01, True, 0.05, 10.0) == pytest.approx(11.0)
    assert task_reward(0.05, 0.10, False, 0.05, 10.0) == pytest.approx(-1.0)  # moving away costs


def test_a_goal_at_the_cube_is_reached_pays_the_bonus_ends_and_gets_a_new_goal():
    task = GoalTask(downstream_config("position", None, **TINY), seed=0, threads=1)
    cube = OBS.get(task.obs, "object_pos").copy()
    task.goals = cube.copy()
    task.goals[1:, 0] += 0.3  # worlds 1-3: 30 cm away, not reached by one hold step
    step = task.step(np.tile([0, 0, 0, 0, 0, 0, -1.0], (4, 1)))  # hold, gripper open
    assert step.reached.tolist() == [True, False, False, False]
    assert step.terminated.tolist() == [True, False, False, False] and not step.truncated.any()
    assert step.reward[0] == pytest.approx(10.0, abs=0.05)  # bonus, ~no progress
    assert np.all(np.abs(step.reward[1:]) < 0.05)
    assert not np.allclose(task.goals[0], cube[0])  # a new goal for the new episode
    np.testing.assert_allclose(task.goals[1:], cube[1:] + [0.3, 0, 0])
    assert step.states.tolist() == [1, 1, 1, 1]


def test_an_hrl_decision_runs_k_skill_steps_and_the_episode_ends_on_the_time_limit():
    config = downstream_config("orientation", default_policy_path(), **TINY, steps_per_selection=5, episode_steps=10)
    task = GoalTask(config, seed=1, threads=1)
    assert task.condition().shape == (4, 4)
    start = task.world.time
    first = task.step(np.random.default_rng(0).normal(size=(4, 6)))
    assert first.states.tolist() == [5, 5, 5, 5] and not (first.terminated | first.truncated).any()
    np.testing.assert_allclose(task.world.time - start, 5 * task.world.config.control_dt)  # K = 5 skill steps
    second = task.step(np.random.default_rng(1).normal(size=(4, 6)))
    assert (second.truncated | second.terminated).all()  # 2 decisions x 5 steps = the 10-step episode
    with pytest.raises(ValueError, match="multiple"):
        GoalTask(downstream_config("position", default_policy_path(), **TINY, steps_per_selection=3, episode_steps=10), seed=0, threads=1)


def test_an_episode_that_ends_within_a_decision_starts_the_next_one_afresh_at_the_decision_boundary():
    config = downstream_config("position", default_policy_path(), **TINY, steps_per_selection=5, episode_steps=10)
    task = GoalTask(config, seed=2, threads=1)
    poses = task.world.object_poses()[:1].copy()
    poses[0, 0, :3] = [0.5, 0.0, -0.5]  # world 0: the cube below the table, off it at the first step
    task.world.set_object_poses(np.array([0]), poses)
    first = task.step(np.random.default_rng(0).normal(size=(4, 6)))
    assert first.object_off_table.tolist() == [True, False, False, False] and first.states.tolist() == [1, 5, 5, 5]
    np.testing.assert_array_equal(task.obs[0], task.world.observe()[0])  # a fresh episode, not 4 steps into one
    # The new episode lasts two whole decisions: the time limit falls on a decision's end.
    for _ in range(2):
        step = task.step(np.random.default_rng(1).normal(size=(4, 6)))
        assert step.states[0] == 5
    assert step.truncated[0]


def test_cli_train_hrl_eval_hrl_and_the_hrl_selector_plug_in(tmp_path, capsys):
    run = tmp_path / "hrl"
    sets = [f"--set={k}={v}" for k, v in TINY.items()]
    args = ["train-hrl", "--task", "position", "--skills", str(default_policy_path()), "--steps", "800", "--threads", "1", "--out", str(run), "--no-progress", *sets]
    assert main(args) == 0
    assert main(["train-hrl", "--resume", str(run), "--task", "position", "--steps", "1600"]) == 2  # conflicting flags
    assert main(["train-hrl", "--task", "position", "--steps", "10", "--out", str(tmp_path / "x")]) == 2  # no --skills / --scratch
    capsys.readouterr()
    assert main(["eval", "hrl", str(run), "--task", "position", "--goals", "3", "--seeds", "1", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["env_steps"] == 800 and 0.0 <= summary["success_rate_mean"] <= 1.0 and 0.0 <= summary["safety_rate_mean"] <= 1.0
    assert main(["eval", "hrl", str(run), "--task", "orientation", "--goals", "3", "--seeds", "1"]) == 1  # wrong task
    assert main(["eval", "hrl", str(run), "--task", "position", "--goals", "2", "--seeds", "1", "--first-seed", "5", "--json"]) == 0
    chosen = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert chosen["seeds"] == [5]
    (tmp_path / "eval.json").write_text(json.dumps(summary))
    exported = tmp_path / "ship" / "policy.pt"
    assert main(["export-policy", str(run), str(exported), "--eval", str(tmp_path / "eval.json")]) == 0
    card = (exported.parent / "MODEL_CARD.md").read_text()
    assert "HRL policy" in card and f"{summary['success_rate_mean']:.3f}" in card and "800 low-level env steps" in card
    assert isinstance(make_selector(f"hrl:{exported}", SkillPolicy.load(default_policy_path()), "position"), HighLevelPolicy)
    selector = make_selector(f"hrl:{run}", SkillPolicy.load(default_policy_path()), "position")
    assert isinstance(selector, HighLevelPolicy)
    z = selector.select(np.zeros((2, 42)), np.full((2, 3), 0.3))
    np.testing.assert_allclose(np.linalg.norm(z, axis=1), 1.0)
    with pytest.raises(ValueError, match="position matching, not orientation"):
        make_selector(f"hrl:{run}", SkillPolicy.load(default_policy_path()), "orientation")
    scratch = tmp_path / "ppo"
    assert main(["train-hrl", "--task", "orientation", "--scratch", "--steps", "32", "--threads", "1", "--out", str(scratch), "--no-progress", "--set=n_envs=4", "--set=rollout_steps=8", "--set=minibatches=2", "--set=phi_minibatches=2"]) == 0
    assert main(["eval", "hrl", str(scratch), "--task", "orientation", "--goals", "2", "--seeds", "1"]) == 0


def test_downstream_curve_averages_seeds_on_one_step_grid_and_draws(tmp_path):
    from slim_core.learning.curves import plot_downstream, success_curve

    for seed, rates in (("a", [0.0, 0.2, 0.4, 0.6]), ("b", [0.0, 0.0, 0.2, 0.2])):
        run = tmp_path / seed
        run.mkdir()
        rows = "\n".join(f"{1000 * (i + 1)},{r}" for i, r in enumerate(rates))
        (run / "metrics.csv").write_text("env_steps,charts/success_rate\n" + rows + "\n")
    steps, mean, std = success_curve([tmp_path / "a", tmp_path / "b"], points=4, window=1)
    np.testing.assert_allclose(steps, [1000, 2000, 3000, 4000])
    np.testing.assert_allclose(mean, [0.0, 0.1, 0.3, 0.4])  # (a + b) / 2 per step
    np.testing.assert_allclose(std, [0.0, 0.1, 0.1, 0.2])
    _, smooth, _ = success_curve([tmp_path / "a"], points=4, window=2)
    np.testing.assert_allclose(smooth, [0.0, 0.1, 0.3, 0.5])  # trailing mean of 2
    # Weighted by finished episodes: an early iteration whose 2 finished episodes both succeeded
    # counts 2 of 42; the curve starts once a window holds min_episodes episodes.
    (tmp_path / "w").mkdir()
    (tmp_path / "w" / "metrics.csv").write_text("env_steps,charts/episodes,charts/success_rate\n100,2,1.0\n200,40,0.0\n300,40,0.5\n")
    steps, weighted, _ = success_curve([tmp_path / "w"], points=2, window=2, min_episodes=32)
    np.testing.assert_allclose(steps, [200, 300])
    np.testing.assert_allclose(weighted, [2 / 42, 20 / 80])
    out = plot_downstream({"hrl": [tmp_path / "a", tmp_path / "b"]}, {"zero-shot": 0.08}, tmp_path / "fig.png")
    assert out.stat().st_size > 10_000
    with pytest.raises(ValueError, match="success_rate"):
        (tmp_path / "c").mkdir()
        (tmp_path / "c" / "metrics.csv").write_text("env_steps,rewards/reach\n1,2\n")
        success_curve([tmp_path / "c"])


class ScriptedPusher:
    """Skills that steer by construction (a test double of the frozen skill policy, on the real world):
    z's first two components are the direction in which the closed gripper pushes the cube, at 3 mm
    per step once it stands behind it. The HRL learner is what is under test, not learned skills."""

    def act(self, obs: np.ndarray, z: np.ndarray, deterministic: bool = True) -> np.ndarray:
        cube, tool = OBS.get(obs, "object_pos"), OBS.get(obs, "ee_pos")
        direction = np.zeros_like(cube)
        direction[:, :2] = z[:, :2] / np.maximum(np.linalg.norm(z[:, :2], axis=1, keepdims=True), 1e-8)
        behind = cube - 0.06 * direction
        behind[:, 2] = 0.03
        above = behind.copy()
        above[:, 2] = 0.10
        offset = tool - behind
        aligned = np.linalg.norm(offset[:, :2], axis=1) < 0.02
        pushing = aligned & (offset[:, 2] < 0.02)
        target = np.where(pushing[:, None], cube + 0.1 * direction, np.where(aligned[:, None], behind, above))
        limit = np.where(pushing, 0.1, 1.0)[:, None]
        arm = np.clip((target - tool) / 0.03, -limit, limit)
        return np.concatenate([arm, np.zeros_like(arm), np.ones((len(obs), 1))], axis=1)


def test_a_short_hrl_run_improves_its_return_on_an_easy_goal_set(tmp_path):
    from slim_core.control.hrl import GoalCollector
    from slim_core.learning.runner import Trainer
    from slim_core.tasks.position import PositionGoals

    # One goal, on the table's +y edge, out of reach of one push (no success bonus: the return is the
    # dense progress alone); one decision of 50 steps per episode, so the task is a contextual bandit.
    easy = PositionGoals(center=(0.5, 0.25), size=0.0, max_lift=0.0, table_fraction=1.0)
    config = downstream_config("position", default_policy_path(), n_envs=32, rollout_steps=8, minibatches=2, epochs=5,
                               episode_steps=50, steps_per_selection=50, learning_rate=3e-3)
    trainer = Trainer(config, tmp_path / "hrl", seed=0, threads=1, collector=GoalCollector)
    task = trainer.collector.task
    task.sampler, task.skills = easy, ScriptedPusher()
    task.goals = easy.sample(task.rng, config.n_envs)
    returns = [trainer.train_iteration()["rewards/task"] for _ in range(8)]
    # Random skills push every way (progress ~0); pushing toward +y gains ~1.3 thresholds per episode.
    assert np.mean(returns[-3:]) > np.mean(returns[:2]) + 0.15, returns

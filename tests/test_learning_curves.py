"""slim plot: a run's metrics.csv (as RunLogger writes it) drawn as training curves."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from slim_core.cli import main
from slim_core.learning.curves import choose_panels, plot_training_curves, read_metrics
from slim_core.learning.logger import RunLogger


def _run(tmp_path: Path) -> Path:
    logger = RunLogger(tmp_path / "run")
    for i in range(3):
        row = {"values/reach_return_mean": 100.0 * i, "values/safety_return_mean": -0.5, "rewards/reach": 2.0 + i,
               "rewards/safety": -0.01, "charts/safety_rate": 0.9, "losses/policy": 0.1}
        if i == 1:
            row["eval/coverage"] = 12.0  # a periodic evaluation, logged in one iteration only
        logger.log(4096 * (i + 1), row)
    logger.close()
    return tmp_path / "run"


def test_metrics_read_back_with_gaps_where_a_key_was_not_logged(tmp_path: Path) -> None:
    metrics = read_metrics(_run(tmp_path) / "metrics.csv")
    assert metrics["env_steps"].tolist() == [4096, 8192, 12288]
    assert metrics["rewards/reach"].tolist() == [2.0, 3.0, 4.0]
    coverage = metrics["eval/coverage"]  # the column was added in the second row
    assert math.isnan(coverage[0]) and coverage[1] == 12.0 and math.isnan(coverage[2])


def test_panels_group_returns_rewards_safety_and_evaluations() -> None:
    columns = ["env_steps", "values/reach_return_mean", "values/reach_explained_variance", "rewards/reach",
               "charts/safety_rate", "losses/policy", "eval/coverage"]
    assert [(title, cols) for title, _, cols, _ in choose_panels(columns)] == [
        ("returns per critic", ["values/reach_return_mean"]),
        ("reward terms", ["rewards/reach"]),
        ("safety", ["charts/safety_rate"]),
        ("periodic evaluation", ["eval/coverage"]),
    ]
    assert [title for title, *_ in choose_panels(["env_steps", "rewards/reach"])] == ["reward terms"]


def test_slim_plot_writes_the_png_and_names_tensorboard(tmp_path: Path, capsys) -> None:
    run = _run(tmp_path)
    assert main(["plot", str(run)]) == 0
    assert (run / "training.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"tensorboard --logdir {run / 'tb'}" in capsys.readouterr().out
    assert plot_training_curves(run, tmp_path / "other.png").stat().st_size > 10_000
    assert main(["plot", str(tmp_path / "missing")]) == 1
    assert "no such metrics file" in capsys.readouterr().err


def test_a_run_without_iterations_is_refused(tmp_path: Path) -> None:
    (tmp_path / "metrics.csv").write_text("")
    with pytest.raises(ValueError, match="no logged iteration yet"):
        read_metrics(tmp_path / "metrics.csv")

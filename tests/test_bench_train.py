"""``slim bench train`` end to end on a tiny batch (speed itself is the benchmark's job, not a
test's): both training modes run, report their same-run baselines, and bad input is one line."""

from __future__ import annotations

import json
import os

import pytest

from slim_core.cli import main

TINY = ["--rounds", "1", "--set", "n_envs=4", "--set", "rollout_steps=8", "--set", "minibatches=2", "--set", "phi_minibatches=2"]


@pytest.mark.parametrize("mode", [["--sequential"], [], ["--world-threads", "1"]], ids=["sequential", "overlap", "overlap-world-1"])
def test_bench_train_reports_training_against_inference_only_stepping(capsys, mode):
    assert main(["bench", "train", "--json", *TINY, *mode]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    overlap = mode != ["--sequential"]
    cores = os.cpu_count() or 1
    assert result["batch"] == 32 and result["overlap_update"] == overlap
    assert result["train_env_steps_per_s"] > 0 and result["ratio"] == pytest.approx(result["train_env_steps_per_s"] / result["env_only_steps_per_s"])
    assert result["threads"] == (1 if overlap else cores)
    assert result["world_threads"] == (1 if "--world-threads" in mode else cores)
    # A world kept on fewer threads than cores is also measured against stepping on every core.
    if result["world_threads"] < cores:
        assert result["ratio_all_cores"] == pytest.approx(result["train_env_steps_per_s"] / result["env_only_all_cores_steps_per_s"])
    else:
        assert "ratio_all_cores" not in result


@pytest.mark.parametrize(
    "argv, message",
    [(["--rounds", "0"], "--rounds must be >= 1"), (["--set", "bogus=1"], "--set 'bogus=1'"), (["--config", "nope"], "unknown configuration 'nope'"),
     (["--set", "overlap_update=false"], "chosen by --sequential"), (["--world-threads", "-1"], "--world-threads must be >= 0")],
)
def test_bench_train_refuses_bad_input_in_one_line(capsys, argv, message):
    assert main(["bench", "train", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err

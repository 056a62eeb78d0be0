"""``slim sweep``: the variants x seeds comparison on Ray, its resumable trials, its report and
the verdicts on the paper's claims (computed from the numbers), and its input errors."""

from __future__ import annotations

import csv
import dataclasses
import json
import subprocess
import sys

import pytest

from slim_core.cli import main
from slim_core.learning.sweep import (
    SweepSpec,
    Trial,
    coverage_verdict,
    markdown_report,
    plan,
    run_trial,
    safety_verdict,
    variant_stats,
)

# 8 worlds x 64 steps = one 512-step iteration per trial; 8 skills x 20 steps per evaluation seed.
TINY = ["--seeds", "0", "--steps", "512", "--set", "n_envs=8", "--eval-seeds", "100,101", "--eval-skills", "8", "--eval-steps", "20"]


def record(variant: str, seed: int, coverage: list[float], safety: list[float], env_steps: int = 512,
           lift: list[float] | None = None, grasp: list[float] | None = None) -> dict:
    """A trial's evaluation record as run_trial writes it, with only the fields the report reads."""
    evaluation = {"coverage": coverage, "coverage_mean": sum(coverage) / len(coverage), "safety_ratio": safety,
                  "lift_fraction": lift or [0.0] * len(coverage), "grasp_fraction": grasp or [0.0] * len(coverage)}
    return {"variant": variant, "seed": seed, "env_steps": env_steps, "evaluation": evaluation}


def test_trials_train_sequentially_on_their_one_cpu_unless_told_otherwise():
    assert not SweepSpec(("slim", "lsd"), (0,), 512).config("lsd").overlap_update
    assert SweepSpec(("slim",), (0,), 512, overrides=("overlap_update=true",)).config("slim").overlap_update


def test_variant_stats_pool_every_training_and_evaluation_seed():
    spec = SweepSpec(("slim",), (0, 1), 512, eval_seeds=(100, 101))
    stats = variant_stats(spec, {Trial("slim", 0): record("slim", 0, [10, 12], [1.0, 0.9], lift=[0.1, 0.2], grasp=[0.5, 0.5]),
                                 Trial("slim", 1): record("slim", 1, [14, 16], [0.8, 0.9], lift=[0.3, 0.2], grasp=[0.9, 0.9])})["slim"]
    # Pooled coverage 10, 12, 14, 16: mean 13, variance (9 + 1 + 1 + 9) / 4 = 5.
    assert stats["coverage_mean"] == 13.0 and stats["coverage_std"] == pytest.approx(5**0.5)
    assert stats["coverage_by_seed"] == {0: 11.0, 1: 15.0}
    assert stats["safety_ratio_mean"] == pytest.approx(0.9) and stats["trials"] == 2
    assert stats["lift_fraction_mean"] == pytest.approx(0.2) and stats["grasp_fraction_mean"] == pytest.approx(0.7)


def _stats(**coverage_and_safety: tuple[float, float]) -> dict:
    spec = SweepSpec(tuple(coverage_and_safety), (0,), 512, eval_seeds=(100,))
    records = {Trial(v, 0): record(v, 0, [c], [s]) for v, (c, s) in coverage_and_safety.items()}
    return variant_stats(spec, records)


def test_the_coverage_verdict_follows_the_numbers():
    held = coverage_verdict(_stats(slim=(30, 0.99), lsd=(10, 0.5), sasd=(12, 0.99)))
    assert ": holds: SLIM 30.0" in held and "sasd 12.0" in held  # the best rival is named
    assert "not swept or unfinished: slim_ur" in held  # a partial sweep says what it left out
    failed = coverage_verdict(_stats(slim=(12, 0.99), lsd=(10, 0.5), diayn=(12, 0.9), sasd=(20, 0.99)))
    assert ": does not hold: SLIM 12.0 is not above diayn 12.0 (too few training seeds for a test), sasd 20.0" in failed  # a tie is not "above"
    assert "not judged" in coverage_verdict(_stats(slim=(30, 0.99)))


def test_the_coverage_verdict_tests_the_gap_over_training_seeds():
    # The 1M-step sweep's six training seeds of slim and slim_nr (README): Welch's t = -2.40, df 7.0, p 0.047.
    by_seed = {"slim": [23.0, 25.0, 23.5, 31.5, 23.5, 19.25], "slim_nr": [43.0, 30.5, 36.75, 22.75, 44.25, 26.0]}
    spec = SweepSpec(tuple(by_seed), tuple(range(6)), 512, eval_seeds=(100,))
    stats = variant_stats(spec, {Trial(v, s): record(v, s, [c], [1.0]) for v, cs in by_seed.items() for s, c in enumerate(cs)})
    assert "slim_nr 33.9 (Welch p 0.047 over 6 and 6 training seeds)" in coverage_verdict(stats)
    assert "(too few training seeds for a test)" in coverage_verdict(_stats(slim=(12, 0.99), lsd=(20, 0.5)))
    flat = {"slim": [9.0, 9.0], "sasd": [9.0, 9.0]}  # both stayed still on every seed
    spec = SweepSpec(tuple(flat), (0, 1), 512, eval_seeds=(100,))
    stats = variant_stats(spec, {Trial(v, s): record(v, s, [c], [1.0]) for v, cs in flat.items() for s, c in enumerate(cs)})
    assert "sasd 9.0 (no spread over training seeds to test)" in coverage_verdict(stats)


def test_the_safety_verdict_follows_the_numbers():
    assert ": holds: SLIM 0.9900, SASD 0.9950, gap 0.0050" in safety_verdict(_stats(slim=(30, 0.99), sasd=(12, 0.995)))
    assert ": does not hold: SLIM 0.9500, SASD 0.9900, gap 0.0400" in safety_verdict(_stats(slim=(30, 0.95), sasd=(12, 0.99)))
    assert "not judged" in safety_verdict(_stats(slim=(30, 0.99), lsd=(10, 0.5)))


def test_the_table_states_the_budget_and_flags_unequal_trials():
    spec = SweepSpec(("slim", "lsd"), (0,), 1000, ("n_envs=8",), eval_seeds=(100,))
    stats = variant_stats(spec, {Trial("slim", 0): record("slim", 0, [20], [0.99], env_steps=1024, lift=[0.125], grasp=[0.5]),
                                 Trial("lsd", 0): record("lsd", 0, [9], [0.01], env_steps=1536)})
    table = markdown_report(spec, stats, ["verdict one"], [Trial("lsd", 1)])
    assert "Budget: 1,000 env steps per trial (trials ran 1,024 to 1,536 (unequal)), `--set n_envs=8`" in table
    assert "| `slim` | 1 | 20.0 +- 0.0 | 20.0 | 0.9900 +- 0.0000 | 0.125 | 0.500 |" in table
    assert "- verdict one" in table and "Unfinished trials (not in the table): lsd-seed1" in table


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--variants", "slim,nope"], "unknown variant 'nope'"),
        (["--eval-seeds", "0,100"], "evaluation seeds must differ from training seeds"),
        (["--set", "no_such_field=1"], "expected FIELD=VALUE"),
        (["--set", "minibatches=3"], "slim: batch 4096 must split evenly into minibatches"),
        (["--seeds", "0,0"], "seeds repeat"),
    ],
)
def test_bad_input_is_refused_before_anything_runs(tmp_path, capsys, argv, message):
    assert main(["sweep", "--steps", "512", "--out", str(tmp_path / "s"), *argv]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


def test_no_steps_and_no_sweep_folder_are_refused(tmp_path, capsys):
    assert main(["sweep", "--out", str(tmp_path)]) == 2
    assert "give --steps" in capsys.readouterr().err
    assert main(["sweep", "--report-only", str(tmp_path)]) == 2
    assert "not a sweep folder" in capsys.readouterr().err


def test_without_ray_the_error_names_the_install_command(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    assert main(["sweep", "--variants", "slim", "--out", str(tmp_path), *TINY]) == 2
    assert "pip install -e '.[sweep]'" in capsys.readouterr().err


def test_a_sweep_on_ray_trains_evaluates_reports_skips_and_resumes(tmp_path, capsys):
    out = tmp_path / "sweep"
    argv = ["sweep", "--variants", "slim,sasd", "--out", str(out), *TINY]
    # A separate process, as a user runs it: the local Ray instance lives and dies with it.
    done = subprocess.run([sys.executable, "-m", "slim_core.cli", *argv], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "2 to run on a local Ray instance on 127.0.0.1" in done.stdout
    assert "[1/2]" in done.stdout and "[2/2]" in done.stdout  # a progress line per trial

    results = json.loads((out / "results.json").read_text())
    assert [t["trial"] for t in results["trials"]] == ["slim-seed0", "sasd-seed0"] and results["unfinished"] == []
    for trial in results["trials"]:
        assert trial["env_steps"] == 512 and trial["evaluation"]["seeds"] == [100, 101]
        assert (out / trial["trial"] / "checkpoint.pt").is_file()
        assert trial["evaluation"]["coverage_mean"] >= 1  # the cube starts inside the box
    slim = results["variants"]["slim"]
    assert slim["coverage"] == results["trials"][0]["evaluation"]["coverage"]
    # Both claims judged (slim and sasd were swept), either way, from these numbers.
    coverage_claim, safety_claim = results["verdicts"]
    assert ": holds: " in coverage_claim or ": does not hold: " in coverage_claim
    assert f"SLIM {slim['safety_ratio_mean']:.4f}, SASD" in safety_claim
    table = (out / "results.md").read_text()
    assert "Budget: 512 env steps per trial" in table and "| `sasd` | 1 |" in table and coverage_claim in table
    assert (out / "coverage_safety.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # The same command again: both trials are finished, nothing trains (and Ray is not needed).
    checkpoint = out / "slim-seed0" / "checkpoint.pt"
    before = checkpoint.stat().st_mtime_ns
    assert main(argv) == 0
    assert "slim-seed0: finished earlier (512 env steps), skipped" in capsys.readouterr().out
    assert checkpoint.stat().st_mtime_ns == before

    # Other --set over finished trials is refused (their numbers are another configuration's).
    assert main([*argv, "--set", "entropy_coef=0.01"]) == 2
    assert "slim-seed0 holds a run of another configuration" in capsys.readouterr().err

    # A trial without its evaluation (stopped before it) is pending again.
    spec = SweepSpec.load(out)
    (out / "sasd-seed0" / "sweep-eval.json").unlink()
    finished, pending = plan(spec, out)
    assert list(finished) == [Trial("slim", 0)] and pending == [Trial("sasd", 0)]

    # --report-only redraws from the finished trials and names the unfinished one.
    (out / "coverage_safety.png").unlink()
    assert main(["sweep", "--report-only", str(out)]) == 0
    assert "Unfinished trials (not in the table): sasd-seed0" in capsys.readouterr().out
    assert (out / "coverage_safety.png").is_file()

    # A larger budget continues the trial from its checkpoint (no restart: one row per iteration).
    longer = run_trial(dataclasses.replace(spec, steps=1024), Trial("slim", 0), out, threads=1)
    assert longer["env_steps"] == 1024 and longer["budget_steps"] == 1024
    with open(out / "slim-seed0" / "metrics.csv", newline="") as f:
        assert [int(float(row["env_steps"])) for row in csv.DictReader(f)] == [512, 1024]


def test_coverage_safety_violins_keep_each_variants_colour_in_both_panels():
    import numpy as np
    from matplotlib.collections import PolyCollection
    from matplotlib.colors import to_rgba

    from slim_core.learning.curves import coverage_safety_figure

    # "a" is all safe (dots only in the safety panel): "b" must still be b's colour there.
    values = {"a": {"coverage": [10, 14], "safety_ratio": [1.0, 1.0]},
              "b": {"coverage": [20, 30], "safety_ratio": [0.4, 0.6]}}
    fig = coverage_safety_figure(values)
    colours = []
    for ax in fig.axes:
        bodies = [c for c in ax.collections if isinstance(c, PolyCollection)]  # the violins' bodies
        colours.append({round(float(np.mean(b.get_paths()[0].vertices[:, 0]))): to_rgba(b.get_facecolor()[0], 1.0) for b in bodies})
    coverage, safety = colours
    assert set(coverage) == {1, 2} and set(safety) == {2}
    assert safety[2] == coverage[2] == to_rgba("C1")

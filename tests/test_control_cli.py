"""``slim eval trajectories`` end to end on a tiny budget, and its bad-input errors."""

from __future__ import annotations

import json

import pytest
import torch

from slim_core.cli import main
from slim_core.layout import OBS
from slim_core.learning.networks import StatePhi
from slim_core.learning.policy import SkillPolicy


@pytest.fixture(scope="module")
def policy_with_phi(tmp_path_factory):
    untrained = SkillPolicy.untrained(seed=0)
    cfg = untrained.config
    torch.manual_seed(0)
    phi = StatePhi.for_config(cfg)
    path = tmp_path_factory.mktemp("policy") / "policy.pt"
    SkillPolicy(untrained.actor, untrained.obs_norm, cfg, "untrained policy with phi", phi).save(path)
    return path


def test_eval_trajectories_round_trip(policy_with_phi, tmp_path, capsys):
    out = tmp_path / "table1"
    argv = ["eval", "trajectories", str(policy_with_phi), "--runs", "2", "--steps-per-point", "3", "--steps-per-selection", "2"]
    argv += ["--rows", "lift", "line", "--out", str(out), "--json", "--no-progress", "--threads", "1"]
    assert main(argv) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(result["rows"]) == {"6", "Line"}
    lift, line = result["rows"]["6"], result["rows"]["Line"]
    assert lift["name"] == "lift" and line["name"] == "line" and lift["runs"] == line["runs"] == 2
    # 3 steps per point cannot lift a cube 4 cm: no run succeeds; at most 5 points and 3 cubes.
    assert lift["overall_success"] == 0 and 0 <= lift["points_success_mean"] <= 5 and 0 <= line["points_success_mean"] <= 3
    assert 0 <= lift["safety_rate"] <= 100 and lift["max_distance_m_mean"] > 0
    # Budget: each lift run has 5 points x 3 steps; a Line run 3 paths of 5 points x 3 steps.
    assert result["env_steps"] <= 2 * 15 + 2 * 45
    assert json.loads((out / "table1.json").read_text())["rows"] == result["rows"]
    markdown = (out / "table1.md").read_text()
    assert "| 6 lift |" in markdown and "(80)" in markdown and "| Line |" in markdown
    assert sorted(p.name for p in out.glob("*.png")) == ["row_6_lift.png", "row_Line_line.png"]


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--rows", "spiral"], "unknown trajectory 'spiral'"),
        (["--runs", "0"], "must be >= 1"),
        (["--controller", "mpc"], "unknown controller 'mpc'"),
    ],
)
def test_eval_trajectories_bad_input_is_one_line_and_runs_nothing(policy_with_phi, tmp_path, capsys, extra, message):
    out = tmp_path / "never"
    assert main(["eval", "trajectories", str(policy_with_phi), "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and not out.exists()


def test_eval_trajectories_needs_phi_for_zero_shot(tmp_path, capsys):
    path = SkillPolicy.untrained().save(tmp_path / "no_phi.pt")
    assert main(["eval", "trajectories", str(path), "--out", str(tmp_path / "never")]) == 2
    assert "has no phi, which the zero-shot controller needs" in capsys.readouterr().err

"""Bad configuration and bad files fail with one ValueError that names what is wrong."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from slim_core.learning.policy import SkillPolicy, default_policy_path, printable
from slim_core.world.world import PandaWorld, WorldConfig


@pytest.mark.parametrize(("fields", "reason"), [
    (dict(control_hz=0), "control_hz must be > 0"),  # was a ZeroDivisionError
    (dict(osc_substeps=-5), "osc_substeps must be >= 1"),  # was accepted: the world never stepped
    (dict(cube_area_center=(5, 5)), "cube_area_center (5, 5) with cube_area_size 0.24 puts cubes off the table"),
    (dict(physics_dt=float("nan")), "physics_dt must be a finite number"),
    (dict(episode_steps=2.5), "episode_steps must be an integer"),
    (dict(n_cubes=9), "n_cubes must be in 1..8"),
    (dict(max_delta_pos=-0.01), "max_delta_pos must be > 0"),
    (dict(settle_max_s=-1.0), "settle_max_s must be >= 0"),
])
def test_world_config_names_the_bad_field(fields, reason):
    with pytest.raises(ValueError, match=reason.replace("(", r"\(").replace(")", r"\)")):
        WorldConfig(**fields)


@pytest.mark.parametrize(("arguments", "reason"), [
    (dict(n_threads=-1), "n_threads must be >= 0"),
    (dict(n_envs=0), "n_envs must be >= 1"),
    (dict(seed=-3), "seed must be >= 0"),
    (dict(n_envs=2.0), "n_envs must be an integer"),
])
def test_world_arguments_are_checked(arguments, reason):
    with pytest.raises(ValueError, match=reason):
        PandaWorld(**arguments)


@pytest.fixture(scope="module")
def world():
    return PandaWorld(WorldConfig(), n_envs=1, seed=0)


@pytest.mark.parametrize("actions", [
    np.array([["0.5"] * 7]),  # numpy would have parsed the strings
    np.zeros((1, 7), dtype=complex),  # numpy would have dropped the imaginary part
    [[10**400] * 7],  # beyond any float
    [[True] * 7],
], ids=["strings", "complex", "huge-int", "bool"])
def test_step_refuses_what_is_not_a_real_action(world, actions):
    before = world.observe()
    with pytest.raises(ValueError, match="actions must be real numbers"):
        world.step(actions)
    np.testing.assert_array_equal(world.observe(), before)  # nothing was applied


def test_integer_actions_are_actions(world):
    assert world.step([[1, 0, 0, 0, 0, 0, -1]]).obs.shape == (1, 42)


@pytest.fixture(scope="module")
def policy_state():
    return SkillPolicy.load(default_policy_path()).state_dict()


def test_a_policy_asking_for_a_huge_layer_is_refused_before_allocating(tmp_path, policy_state):
    config = json.loads(policy_state["config"])
    config["actor_hidden"] = [200_000, 200_000]  # 160 GB of float32 weights
    torch.save(dict(policy_state, config=json.dumps(config)), tmp_path / "big.pt")
    with pytest.raises(ValueError, match=r"actor_hidden \(200000, 200000\) is outside 1..8 layers of 1..4096 units"):
        SkillPolicy.load(tmp_path / "big.pt")


def test_policy_text_is_printed_escaped(tmp_path, policy_state):
    torch.save(dict(policy_state, description="evil\x1b[2J\nsecond line" + "x" * 1000), tmp_path / "text.pt")
    description = SkillPolicy.load(tmp_path / "text.pt").description
    assert description.startswith("evil\\x1b[2J\\nsecond line") and description.isprintable()
    assert len(description) < 600 and description.endswith("more characters)")
    assert printable("plain") == "plain"


def test_a_policy_missing_its_actor_says_so(tmp_path, policy_state):
    torch.save({k: v for k, v in policy_state.items() if k != "actor"}, tmp_path / "partial.pt")
    with pytest.raises(ValueError, match="lacks 'actor': not a slim policy"):
        SkillPolicy.load(tmp_path / "partial.pt")

"""Every named variant of the paper is a configuration of the same code: what each one has,
and that each one trains for a few iterations on the real world."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest
import torch

from slim_core.learning.config import CONFIGS, CriticSpec, TrainConfig, get_config
from slim_core.learning.policy import SkillPolicy, default_policy_path
from slim_core.learning.runner import Trainer
from slim_core.world import WorldConfig

# name -> (critic name -> (its reward terms, normalized?)), the paper's Section IV-A/B list
EXPECTED = {
    "slim": {"reach": (("reach",), False), "discovery": (("discovery",), False), "safety": (("safety",), False)},
    "slim_ur": {"sum": (("reach", "discovery", "safety"), False)},
    "slim_nr": {"normalized_sum": (("reach", "discovery", "safety"), True)},
    "slim_no_r": {"discovery": (("discovery",), False), "safety": (("safety",), False)},
    "slim_no_d": {"reach": (("reach",), False), "safety": (("safety",), False)},
    "slim_no_s": {"reach": (("reach",), False), "discovery": (("discovery",), False)},
    "lsd": {"discovery": (("discovery",), False)},
    "diayn": {"diayn": (("diayn",), False)},
    "sasd": {"discovery": (("discovery",), False), "safety": (("safety",), False)},
}


def test_every_variant_has_the_documented_critics_and_rewards():
    assert set(CONFIGS) == set(EXPECTED)
    for name, critics in EXPECTED.items():
        config = get_config(name)
        assert config.name == name
        assert {c.name: (c.rewards, c.normalize_rewards) for c in config.critics} == critics, name
        assert config.weights == (1.0,) * len(critics)  # omega_i = 1
        assert config.safety_lagrangian == (name == "sasd")


def test_variants_differ_from_slim_only_in_the_multi_critic_scheme():
    base = dataclasses.asdict(get_config("slim"))
    for name in CONFIGS:
        differing = {k for k, v in dataclasses.asdict(get_config(name)).items() if base[k] != v}
        assert differing <= {"name", "critics", "safety_lagrangian"}, (name, differing)


def test_config_round_trips_through_json_and_rejects_bad_values():
    for name in CONFIGS:
        assert TrainConfig.from_json(get_config(name).to_json()) == get_config(name)
    # A configuration written before overlap_update existed was trained sequentially, and resumes so.
    old = json.loads(get_config("slim").to_json())
    del old["overlap_update"]
    assert get_config("slim").overlap_update and not TrainConfig.from_json(json.dumps(old)).overlap_update
    assert not SkillPolicy.load(default_policy_path().parents[1] / "slim_pose" / "policy.pt").config.overlap_update
    with pytest.raises(ValueError, match="unknown configuration"):
        get_config("slim_xl")
    with pytest.raises(ValueError, match="subset"):
        CriticSpec("bad", ("speed",))
    with pytest.raises(ValueError, match="minibatches"):
        get_config("slim", n_envs=3, rollout_steps=3)
    with pytest.raises(ValueError, match="unknown observation fields"):
        get_config("lsd", skill_input=("object_pos", "gripper_pos"))
    # Values that would train something else without a word: a gamma >= 1 values a terminated
    # episode's successor at +r / (1 - gamma) (knocking the cube off would pay), an empty batch
    # passes the minibatch check, a SASD safety weight would be replaced by the multiplier.
    for field, value, message in [
        ("gamma", 1.01, "gamma"), ("gamma", 1.0, "gamma"), ("gae_lambda", 1.5, "gae_lambda"),
        ("clip_coef", -0.2, "clip_coef"), ("learning_rate", 0.0, "learning_rate"), ("n_envs", 0, "n_envs"),
        ("epochs", 0, "epochs"), ("skill_kappa", float("nan"), "skill_kappa"),
    ]:
        with pytest.raises(ValueError, match=message):
            get_config("slim", **{field: value})
    with pytest.raises(ValueError, match="Lagrange multiplier"):
        get_config("sasd", advantage_weights=(1.0, 5.0))
    assert get_config("sasd", advantage_weights=(2.0, 1.0)).weights == (2.0, 1.0)


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_each_variant_trains_a_few_iterations_on_the_world(name, tmp_path):
    config = get_config(name, n_envs=4, rollout_steps=16, minibatches=2, phi_minibatches=2, epochs=2)
    trainer = Trainer(config, tmp_path, seed=0, threads=1, world_config=WorldConfig(episode_steps=20))
    algorithm = trainer.algorithm
    assert set(algorithm.critics) == set(config.critic_names)
    assert (algorithm.phi is not None) == ("discovery" in config.reward_terms)
    assert (algorithm.discriminator is not None) == (name == "diayn")
    actor_before = [p.clone() for p in algorithm.actor.parameters()]
    for _ in range(2):
        stats = trainer.train_iteration()
    # Logged reward terms are exactly the variant's.
    assert {k.split("/")[1] for k in stats if k.startswith("rewards/")} == set(config.reward_terms)
    assert {k.split("/")[1] for k in stats if k.startswith("losses/value_")} == {f"value_{c}" for c in config.critic_names}
    for key, value in stats.items():
        # explained variance is NaN when a critic's returns are constant in a batch (no unsafe state)
        assert math.isfinite(value) or (key.endswith("explained_variance") and math.isnan(value)), key
    assert any(not torch.equal(a, b) for a, b in zip(actor_before, algorithm.actor.parameters()))
    assert trainer.env_steps == 2 * 4 * 16
    if name == "sasd":
        assert "losses/lagrange_multiplier" in stats

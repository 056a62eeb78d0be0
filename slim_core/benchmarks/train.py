"""``slim bench train``: end-to-end training speed of the ``slim`` config against the same
world and batch under the same policy's inference only.

Train rounds: full iterations (collection with storage, phi update, three critics' GAE, PPO).
Env-only rounds: the same world and batch size stepped by the same learner's ``act`` (the
policy's inference), nothing stored or learnt. Rounds alternate, medians are reported, and
``ratio`` = train / env-only (target >= 0.6).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np

from slim_core.commands.bench import add_common, report


def register(bench: argparse._SubParsersAction) -> None:
    parser = bench.add_parser("train", help="training env steps/s against policy-inference-only stepping")
    add_common(parser)
    parser.add_argument("--config", default="slim", help="named configuration (default slim)")
    parser.add_argument("--rounds", type=int, default=5, help="timed rounds of each kind (default 5)")
    parser.add_argument("--threads", type=int, default=0, help="torch and MuJoCo threads (default: all cores)")
    parser.set_defaults(run=lambda args: report(run(args.config, args.rounds, args.threads), args.json))


def run(config_name: str = "slim", rounds: int = 5, threads: int = 0) -> dict:
    import tempfile

    import torch  # here, not at the top: `slim --help` must not pay for torch

    from slim_core.learning.config import get_config
    from slim_core.learning.runner import Trainer

    if rounds < 1:
        raise ValueError("rounds must be >= 1")
    threads = threads or os.cpu_count() or 1
    config = get_config(config_name)
    batch = config.n_envs * config.rollout_steps
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(config, tmp, seed=0, threads=threads)
        world, algorithm = trainer.world, trainer.algorithm
        z = torch.from_numpy(trainer.collector.schedule.skills).float()

        def train_round() -> tuple[float, float, float]:
            start = time.perf_counter()
            stats = trainer.train_iteration()
            return batch / (time.perf_counter() - start), stats["perf/collect_s"], stats["perf/update_s"]

        def env_only_round() -> float:
            obs = torch.from_numpy(world.reset()).float()
            torch.set_num_threads(1)  # as the trainer acts
            start = time.perf_counter()
            for _ in range(config.rollout_steps):
                action = algorithm.act(obs, z)[0]
                obs = torch.from_numpy(world.step(action.double().numpy()).obs).float()
            return batch / (time.perf_counter() - start)

        train_round(), env_only_round()  # warm-up
        train_rates, env_rates, collect, update = [], [], [], []
        for r in range(rounds):
            rate, collect_s, update_s = train_round()
            train_rates.append(rate)
            collect.append(collect_s)
            update.append(update_s)
            env_rates.append(env_only_round())
            print(f"round {r + 1}/{rounds}: train {train_rates[-1]:,.0f} steps/s, env-only {env_rates[-1]:,.0f} steps/s", file=sys.stderr)
    train_rate, env_rate = float(np.median(train_rates)), float(np.median(env_rates))
    return {
        "benchmark": "train",
        "config": config_name,
        "n_envs": config.n_envs,
        "rollout_steps": config.rollout_steps,
        "batch": batch,
        "threads": threads,
        "rounds": rounds,
        "train_env_steps_per_s": train_rate,
        "env_only_steps_per_s": env_rate,
        "ratio": train_rate / env_rate,
        "collect_s_median": float(np.median(collect)),
        "update_s_median": float(np.median(update)),
        "torch": torch.__version__,
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
    }

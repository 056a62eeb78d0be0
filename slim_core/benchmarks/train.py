"""``slim bench train``: end-to-end training speed of the ``slim`` config against the same
world and batch under the same policy's inference only.

Train rounds: full iterations (collection with storage, phi update, three critics' GAE, PPO),
as ``slim train`` runs them: each iteration's update beside the next one's collection
(``TrainConfig.overlap_update``), or with ``--sequential`` one after the other. Env-only rounds:
the same world and batch size stepped by the same learner's ``act`` (the policy's inference),
nothing stored or learnt. Rounds alternate, medians
are reported, and ``ratio`` = train / env-only. The world steps on ``--world-threads`` MuJoCo
threads (default every core, as ``slim train``) and torch runs on ``--threads`` (default 1
overlapped, every core sequentially). A world on fewer threads than cores is also timed stepping
on every core (``ratio_all_cores``: training against the fastest stepping this machine does).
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
    parser.add_argument("--threads", type=int, default=0, help="torch threads (default 1; with --sequential: every core)")
    parser.add_argument("--world-threads", type=int, default=0, help="MuJoCo threads stepping the world (default every core)")
    parser.add_argument("--sequential", action="store_true", help="collect, then update (overlap_update=false)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE", help="override a TrainConfig field, as slim train --set")
    parser.set_defaults(run=_run_command)


def _run_command(args: argparse.Namespace) -> int:
    try:
        result = run(args.config, args.rounds, args.threads, not args.sequential, args.overrides, args.world_threads)
    except ValueError as error:  # bad --config, --set, --rounds: one line, no traceback
        print(f"slim bench train: {error}", file=sys.stderr)
        return 2
    return report(result, args.json)


def run(config_name: str = "slim", rounds: int = 5, threads: int = 0, overlap: bool = True, overrides: list[str] = (), world_threads: int = 0) -> dict:
    import tempfile

    import torch  # here, not at the top: `slim --help` must not pay for torch

    from slim_core.learning.config import get_config, parse_overrides
    from slim_core.learning.runner import Trainer
    from slim_core.world import PandaWorld

    if rounds < 1:
        raise ValueError("--rounds must be >= 1")
    if threads < 0 or world_threads < 0:
        raise ValueError("--threads and --world-threads must be >= 0 (0: the default)")
    cores = os.cpu_count() or 1
    threads = threads or (1 if overlap else cores)
    world_threads = world_threads or cores
    fields = parse_overrides(list(overrides))
    if "overlap_update" in fields:
        raise ValueError("the mode is chosen by --sequential, not --set overlap_update")
    config = get_config(config_name, **fields, overlap_update=overlap)
    batch = config.n_envs * config.rollout_steps
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(config, tmp, seed=0, threads=threads, world_threads=world_threads)
        algorithm = trainer.algorithm
        worlds = {"env_only": trainer.world}
        if world_threads < cores:
            worlds["env_only_all_cores"] = PandaWorld(trainer.world.config, n_envs=config.n_envs, seed=0, n_threads=cores)
        z = torch.from_numpy(trainer.collector.schedule.skills).float()

        def train_round() -> tuple[float, float, float]:
            start = time.perf_counter()
            stats = trainer.train_iteration()
            return batch / (time.perf_counter() - start), stats["perf/collect_s"], stats["perf/update_s"]

        def env_only_round(world: PandaWorld) -> float:
            obs = torch.from_numpy(world.reset()).float()
            torch.set_num_threads(1)  # as the trainer acts
            start = time.perf_counter()
            for _ in range(config.rollout_steps):
                action = algorithm.act(obs, z)[0]
                obs = torch.from_numpy(world.step(action.double().numpy()).obs).float()
            return batch / (time.perf_counter() - start)

        train_round()  # warm-up (overlapped: the first collection, then one overlapped iteration)
        for world in worlds.values():
            env_only_round(world)
        train_rates, collect, update = [], [], []
        env_rates: dict[str, list[float]] = {name: [] for name in worlds}
        for r in range(rounds):
            rate, collect_s, update_s = train_round()
            train_rates.append(rate)
            collect.append(collect_s)
            update.append(update_s)
            for name, world in worlds.items():
                env_rates[name].append(env_only_round(world))
            others = ", ".join(f"{name.replace('_', '-')} {rates[-1]:,.0f} steps/s" for name, rates in env_rates.items())
            print(f"round {r + 1}/{rounds}: train {train_rates[-1]:,.0f} steps/s, {others}", file=sys.stderr)
    train_rate = float(np.median(train_rates))
    rates = {f"{name}_steps_per_s": float(np.median(values)) for name, values in env_rates.items()}
    ratios = {name.replace("env_only", "ratio"): train_rate / float(np.median(values)) for name, values in env_rates.items()}
    return {
        "benchmark": "train",
        "config": config_name,
        "overrides": list(overrides),
        "overlap_update": overlap,
        "n_envs": config.n_envs,
        "rollout_steps": config.rollout_steps,
        "batch": batch,
        "threads": threads,
        "world_threads": world_threads,
        "rounds": rounds,
        "train_env_steps_per_s": train_rate,
        **rates,
        **ratios,
        "collect_s_median": float(np.median(collect)),
        "update_s_median": float(np.median(update)),
        "torch": torch.__version__,
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
    }

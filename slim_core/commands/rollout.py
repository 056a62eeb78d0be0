"""``slim rollout``: the batched world under random actions, and what happened."""

from __future__ import annotations

import argparse
import sys


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("rollout", help="roll the batched world out under random actions and report events")
    parser.add_argument("--n-envs", type=int, default=16, help="worlds stepped together (default 16)")
    parser.add_argument("--steps", type=int, default=400, help="control steps (default 400 = 2 episodes of 200)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cubes", type=int, default=1, help="cubes per world (default 1)")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import time

    import numpy as np
    from tqdm import tqdm

    from slim_core.layout import OBS
    from slim_core.safety import CONSTRAINTS
    from slim_core.world import PandaWorld, WorldConfig

    if args.n_envs < 1 or args.steps < 1:
        print("slim rollout: --n-envs and --steps must be >= 1", file=sys.stderr)
        return 2
    world = PandaWorld(WorldConfig(n_cubes=args.cubes), n_envs=args.n_envs, seed=args.seed)
    rng = np.random.default_rng(args.seed)
    obs = world.reset()
    start_pos = OBS.get(obs, "object_pos").copy()
    fired = dict.fromkeys(CONSTRAINTS, 0)
    unsafe = off_table = episodes = 0
    displacement = []
    began = time.perf_counter()
    for _ in tqdm(range(args.steps), desc="rollout", unit="step", file=sys.stderr):
        result = world.step(rng.uniform(-1.0, 1.0, size=(args.n_envs, 7)))
        for name in CONSTRAINTS:
            fired[name] += int(result.constraints[name].sum())
        unsafe += int(result.unsafe.sum())
        off_table += int(result.object_off_table.sum())
        done = result.terminated | result.truncated
        if done.any():
            moved = np.linalg.norm(OBS.get(result.final_obs[done], "object_pos") - start_pos[done], axis=1)
            displacement.extend(moved.tolist())
            episodes += int(done.sum())
            start_pos[done] = OBS.get(result.obs[done], "object_pos")
    elapsed = time.perf_counter() - began
    states = args.steps * args.n_envs
    print(f"{states} control steps ({args.n_envs} worlds x {args.steps}) in {elapsed:.1f} s: {states / elapsed:,.0f} steps/s")
    print(f"episodes finished: {episodes}; object_off_table events: {off_table}")
    print(f"unsafe states: {unsafe} ({100 * unsafe / states:.1f}%), by constraint:")
    for name in CONSTRAINTS:
        print(f"  {name:<15} {fired[name]:>7}  ({100 * fired[name] / states:.1f}%)")
    if displacement:
        d = np.asarray(displacement)
        print(f"cube displacement per episode: median {100 * np.median(d):.1f} cm, max {100 * d.max():.1f} cm")
    return 0

"""``slim train-hrl`` and ``slim eval hrl``: downstream tasks over frozen skills (and PPO from scratch)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from slim_core.commands.learning import add_thread_options


def register(subparsers: argparse._SubParsersAction) -> None:
    train = subparsers.add_parser("train-hrl", help="train a high-level policy that picks skills to match a goal (or PPO from scratch)")
    train.add_argument("--task", choices=("position", "orientation"), default=None, help="position or orientation matching")
    source = train.add_mutually_exclusive_group()
    source.add_argument("--skills", type=Path, default=None, help="the frozen skill policy file the HRL policy drives")
    source.add_argument("--scratch", action="store_true", help="the baseline: PPO on the low-level 7-D actions, same task and learner")
    train.add_argument("--steps", type=int, default=None, help="total low-level env steps of the run (resumed sessions included)")
    train.add_argument("--minutes", type=float, default=None, help="wall-time budget of this session in minutes")
    train.add_argument("--seed", type=int, default=None, help="training seed (default 0)")
    train.add_argument("--out", type=Path, default=None, help="run folder (default runs/hrl_TASK-seedS or runs/ppo_TASK-seedS)")
    train.add_argument("--resume", type=Path, default=None, metavar="DIR", help="continue the run in DIR")
    train.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE", help="override any TrainConfig field (repeatable)")
    add_thread_options(train)
    train.add_argument("--checkpoint-every", type=int, default=20, help="iterations between checkpoints (default 20)")
    train.add_argument("--no-progress", action="store_true")
    train.set_defaults(run=run_train_hrl)


def register_eval(kinds: argparse._SubParsersAction) -> None:
    """Add ``hrl`` to the ``slim eval`` group."""
    parser = kinds.add_parser("hrl", help="success rate, final distance and safety rate of a downstream policy, or of the zero-shot selector")
    parser.add_argument("checkpoint", type=Path, help="HRL / PPO run folder, checkpoint.pt or policy file; with --zero-shot: the skill policy")
    parser.add_argument("--task", choices=("position", "orientation"), required=True)
    parser.add_argument("--zero-shot", action="store_true", help="evaluate the zero-shot selector over the skill policy CHECKPOINT (no training)")
    parser.add_argument("--goals", type=int, default=100, help="goals (episodes) per seed (default 100)")
    parser.add_argument("--seeds", type=int, default=2, help="number of evaluation seeds (default 2)")
    parser.add_argument(
        "--first-seed", type=int, default=0,
        help="seeds are FIRST..FIRST+N-1, goals from seed 10000 + s (default 0; choose checkpoints on other seeds, e.g. 100)",
    )
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON line")
    parser.set_defaults(run=run_eval_hrl)


def run_train_hrl(args: argparse.Namespace) -> int:
    from slim_core.commands.learning import train_command
    from slim_core.control.hrl import GoalCollector, downstream_config

    def configure(overrides: dict):
        if args.task is None or (args.skills is None and not args.scratch):
            raise ValueError("give --task and either --skills POLICY (HRL) or --scratch (PPO from scratch)")
        if args.skills is not None and not args.skills.is_file():
            raise ValueError(f"no skill policy file {args.skills}")
        config = downstream_config(args.task, args.skills, **overrides)
        return config, config.name

    given = [flag for flag, value in (("--task", args.task), ("--skills", args.skills)) if value is not None]
    given += ["--scratch"] if args.scratch else []
    return train_command("slim train-hrl", args, given, configure, GoalCollector)


def run_eval_hrl(args: argparse.Namespace) -> int:
    from slim_core.control.hrl import evaluate_downstream, evaluate_zero_shot

    if args.goals < 1 or args.seeds < 1 or args.first_seed < 0:
        print("slim eval hrl: --goals and --seeds must be >= 1, --first-seed >= 0", file=sys.stderr)
        return 2
    seeds = tuple(range(args.first_seed, args.first_seed + args.seeds))
    try:
        if args.zero_shot:
            summary = evaluate_zero_shot(args.checkpoint, args.task, args.goals, seeds, args.threads)
        else:
            summary = evaluate_downstream(args.checkpoint, args.goals, seeds, args.threads)
            if summary["task"] != args.task:
                raise ValueError(f"{args.checkpoint} was trained for {summary['task']} matching, not {args.task}")
    except (FileNotFoundError, ValueError) as error:
        print(f"slim eval hrl: {(str(error).splitlines() or ['error'])[0]}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(summary))
    else:
        unit = "m" if args.task == "position" else "rad"
        print(summary["policy"])
        print(f"success rate   {summary['success_rate_mean']:.3f} +- {summary['success_rate_std']:.3f}   ({args.goals} goals x {args.seeds} seeds)")
        print(f"final distance {summary['final_distance_mean']:.3f} +- {summary['final_distance_std']:.3f} {unit}")
        print(f"safety rate    {summary['safety_rate_mean']:.4f}")
    return 0

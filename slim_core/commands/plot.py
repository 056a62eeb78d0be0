"""``slim plot RUN_DIR``: a training run's curves (returns per critic, rewards, safety, evaluations) as a PNG."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("plot", help="training curves of a run folder's metrics.csv as a PNG")
    parser.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="run folder written by slim train (holds metrics.csv)")
    parser.add_argument("--out", type=Path, default=None, help="PNG to write (default RUN_DIR/training.png)")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from slim_core.learning.curves import plot_training_curves

    try:
        path = plot_training_curves(args.run_dir, args.out)
    except (ValueError, OSError) as error:
        print(f"slim plot: error: {error}", file=sys.stderr)
        return 1
    print(f"{path}   (interactive: tensorboard --logdir {args.run_dir / 'tb'})")
    return 0

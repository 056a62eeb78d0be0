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
    downstream = subparsers.add_parser("plot-downstream", help="the paper's downstream figure: success rate against env steps of slim train-hrl runs")
    downstream.add_argument("--runs", action="append", required=True, metavar="LABEL=DIR[,DIR...]", help="one curve: a label and its seeds' run folders (repeatable)")
    downstream.add_argument("--baseline", action="append", default=[], metavar="LABEL=JSON", help="a horizontal line from a `slim eval hrl --json` summary (e.g. the zero-shot selector)")
    downstream.add_argument("--title", default="")
    downstream.add_argument("--out", type=Path, default=Path("runs/downstream.png"))
    downstream.set_defaults(run=run_downstream)


def run(args: argparse.Namespace) -> int:
    from slim_core.learning.curves import plot_training_curves

    try:
        path = plot_training_curves(args.run_dir, args.out)
    except (ValueError, OSError) as error:
        print(f"slim plot: error: {error}", file=sys.stderr)
        return 1
    print(f"{path}   (interactive: tensorboard --logdir {args.run_dir / 'tb'})")
    return 0


def run_downstream(args: argparse.Namespace) -> int:
    import json

    from slim_core.learning.curves import plot_downstream

    try:
        groups = {}
        for spec in args.runs:
            label, sep, dirs = spec.partition("=")
            if not sep or not dirs:
                raise ValueError(f"--runs {spec!r}: expected LABEL=DIR[,DIR...]")
            groups[label] = [Path(d) for d in dirs.split(",")]
        baselines = {}
        for spec in args.baseline:
            label, sep, path = spec.partition("=")
            if not sep:
                raise ValueError(f"--baseline {spec!r}: expected LABEL=JSON")
            baselines[label] = float(json.loads(Path(path).read_text())["success_rate_mean"])
        path = plot_downstream(groups, baselines, args.out, args.title)
    except (ValueError, OSError, KeyError) as error:
        print(f"slim plot-downstream: error: {error}", file=sys.stderr)
        return 1
    print(path)
    return 0

"""``slim bench NAME``: speed benchmarks. Each prints progress on stderr and one JSON object
as the last line of stdout (with ``--json``) or a readable summary."""

from __future__ import annotations

import argparse
import importlib
import json
import sys

# Each module defines register(bench_subparsers); its command sets args.run(args) -> dict.
BENCH_MODULES = (
    "slim_core.benchmarks.env",
    "slim_core.benchmarks.train",
    "slim_core.benchmarks.record",
    "slim_core.benchmarks.ros",
    "slim_core.benchmarks.safety",
)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("bench", help="speed benchmarks (ratios against same-run baselines)")
    bench = parser.add_subparsers(dest="bench", metavar="NAME")
    for name in BENCH_MODULES:
        importlib.import_module(name).register(bench)
    parser.set_defaults(run=lambda args: (parser.print_help(), 2)[1])


def add_common(parser: argparse.ArgumentParser) -> None:
    """Options every benchmark takes."""
    parser.add_argument("--json", action="store_true", help="print one JSON object as the last line")


def report(result: dict, as_json: bool) -> int:
    """Print a benchmark's result dict the way the user asked."""
    if as_json:
        print(json.dumps(result))
    else:
        width = max(len(k) for k in result)
        for key, value in result.items():
            print(f"{key:<{width}}  {value:.4g}" if isinstance(value, float) else f"{key:<{width}}  {value}")
    sys.stdout.flush()
    return 0

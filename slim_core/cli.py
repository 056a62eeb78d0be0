"""The ``slim`` command: one door to everything.

Each subsystem contributes its sub-commands through a ``register(subparsers)`` function in
the module listed in ``COMMAND_MODULES``; modules are imported lazily so that ``slim --help``
stays fast and a missing optional dependency breaks only its own command.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# Each module defines register(subparsers) adding its commands; each command sets
# args.run = callable(args) -> int.
COMMAND_MODULES = (
    "slim_core.commands.rollout",
    "slim_core.commands.bench",
    "slim_core.commands.learning",
    "slim_core.commands.hrl",
    "slim_core.commands.plot",
    "slim_core.commands.recording",
    "slim_core.commands.ros",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="slim",
        description="SLIM: skill learning with multiple critics on a simulated Franka Panda.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not hasattr(args, "run"):
        parser.print_help()
        return 2
    return int(args.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())

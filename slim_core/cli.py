"""The ``slim`` command: one door to everything.

Each subsystem contributes its sub-commands through a ``register(subparsers)`` function in
the module listed in ``COMMAND_MODULES``; modules are imported lazily so that ``slim --help``
stays fast and a missing optional dependency breaks only its own command.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# Each module defines register(subparsers) adding its commands; each command sets
# args.run = callable(args) -> int.
COMMAND_MODULES = (
    "slim_core.commands.rollout",
    "slim_core.commands.bench",
    "slim_core.commands.learning",
    "slim_core.commands.hrl",
    "slim_core.commands.plot",
    "slim_core.commands.sweep",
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


INTERRUPTED = 130
"""exit status of a command stopped by Ctrl-C (128 + SIGINT), as shells report it"""


def run() -> None:
    """The ``slim`` console command: ``main()``'s code becomes the process's exit status."""
    code = main()
    if code == INTERRUPTED:
        # CPython re-raises SIGINT at exit when a KeyboardInterrupt once escaped code run through
        # PyRun_* (C extensions do), even though the command then caught it: the status would read
        # "killed by SIGINT" instead of 130. The command has already closed its files.
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    run()

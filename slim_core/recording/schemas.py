"""ros2msg schema texts of every recorded message type, kept in ``msgs_schemas/``.

Each file ``msgs_schemas/<pkg>/msg/<Type>.ros2msg`` holds the type's ``.msg`` text followed by
the texts of all types it depends on, in the concatenated form rosbag2 stores in MCAP schema
records (a line of 80 ``=`` and ``MSG: pkg/Type`` before each dependency). The bag writer embeds
these texts; the reader compares a bag's schemas with them field by field.

Regenerate from rosbags' ROS 2 Jazzy type store (``typestore.generate_msgdef``) with
``python -m slim_core.recording.schemas --write``; the tests check the stored texts against the
installed ROS message packages' ``.msg`` files too.
"""

from __future__ import annotations

import argparse
import re
import sys
from functools import cache
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from slim_core.recording.topics import MSGTYPES, RUNTIME_TOPICS, TOPICS

SCHEMA_DIR = Path(__file__).resolve().parents[2] / "msgs_schemas"
SEPARATOR = "=" * 80

# Field definitions as rosbags' parser returns them: {type name: (constants, fields)}.
Fielddefs = dict[str, tuple[list, list]]


class SchemaError(ValueError):
    """A schema text that is missing, malformed or differs from slim's."""


def schema_path(msgtype: str, root: Path = SCHEMA_DIR) -> Path:
    pkg, kind, name = msgtype.split("/")
    return root / pkg / kind / f"{name}.ros2msg"


@cache
def schema_text(msgtype: str) -> str:
    """The stored ros2msg schema text of ``msgtype`` (one of the recorded types)."""
    path = schema_path(msgtype)
    if not path.is_file():
        raise SchemaError(f"{path}: missing schema for {msgtype}; run python -m slim_core.recording.schemas --write")
    return path.read_text()


def parse_schema(text: str, msgtype: str) -> Fielddefs:
    """Field definitions of every type in a concatenated ros2msg schema text."""
    parts = re.split(rf"^{SEPARATOR}\n", text, flags=re.MULTILINE)
    fielddefs: Fielddefs = {}
    try:
        fielddefs.update(get_types_from_msg(parts[0], msgtype))
        for part in parts[1:]:
            header, _, body = part.partition("\n")
            if not header.startswith("MSG: "):
                raise SchemaError(f"dependency block starts with {header!r}, expected 'MSG: pkg/Type'")
            pkg, _, name = header[5:].strip().partition("/")
            fielddefs.update(get_types_from_msg(body, f"{pkg}/msg/{name.split('/')[-1]}"))
    except SchemaError:
        raise
    except Exception as error:  # rosbags raises its own parse errors
        raise SchemaError(f"cannot parse schema of {msgtype}: {error}") from None
    return fielddefs


def compare_fielddefs(found: Fielddefs, expected: Fielddefs, msgtype: str) -> list[str]:
    """Differences (one line each) between two sets of field definitions; empty when equal."""
    problems = []
    for name in sorted(set(expected) | set(found)):
        if name not in found:
            problems.append(f"{msgtype}: type {name} missing")
        elif name not in expected:
            problems.append(f"{msgtype}: unexpected type {name}")
        elif found[name] != expected[name]:
            problems.append(f"{msgtype}: {name} fields {found[name][1]} != expected {expected[name][1]}")
    return problems


@cache
def expected_fielddefs(msgtype: str) -> Fielddefs:
    return parse_schema(schema_text(msgtype), msgtype)


def check_schema(text: str, msgtype: str) -> None:
    """Raise SchemaError unless ``text`` defines ``msgtype`` exactly as slim's stored schema."""
    problems = compare_fielddefs(parse_schema(text, msgtype), expected_fielddefs(msgtype), msgtype)
    if problems:
        raise SchemaError(f"schema mismatch: {problems[0]}")


# --- generation ----------------------------------------------------------------------------


def generate_schema(msgtype: str) -> str:
    """The concatenated ros2msg text of ``msgtype``, as rosbags' ROS 2 Jazzy type store writes it."""
    text, _ = get_typestore(Stores.ROS2_JAZZY).generate_msgdef(msgtype, ros_version=2)
    return text


def topics_table() -> str:
    """Markdown tables of the recorded topics and the live graph's own (msgs_schemas/TOPICS.md)."""
    lines = [
        "# Topics slim records",
        "",
        "Generated from `slim_core/recording/topics.py` by `python -m slim_core.recording.schemas --write`.",
        "",
    ]
    sections = (
        ("Plain-Python runs (`WorldRecorder`) write these; ROS runs publish and record them too.", TOPICS),
        ("Only the live ROS graph has these (`slim_core/runtime/topics.py` wires them).", RUNTIME_TOPICS),
    )
    for intro, table in sections:
        lines += [intro, "", "| topic | type | QoS | rate | producer | content |", "|---|---|---|---|---|---|"]
        for t in table.values():
            qos = f"{t.qos.reliability}, {t.qos.durability}, keep_last {t.qos.depth}"
            lines.append(f"| `{t.name}` | `{t.msgtype}` | {qos} | {t.rate} | {t.producer} | {t.description} |")
        lines.append("")
    return "\n".join(lines)


def write_all(root: Path = SCHEMA_DIR) -> list[Path]:
    written = []
    for msgtype in MSGTYPES:
        path = schema_path(msgtype, root)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(generate_schema(msgtype))
        written.append(path)
    (root / "TOPICS.md").write_text(topics_table())
    return written + [root / "TOPICS.md"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--write", action="store_true", help="regenerate msgs_schemas/ from rosbags' Jazzy type store")
    args = parser.parse_args(argv)
    if not args.write:
        parser.print_help()
        return 2
    for path in write_all():
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""ros2msg schema texts of every recorded message type, kept in ``msgs_schemas/``.

Each file ``msgs_schemas/<pkg>/msg/<Type>.ros2msg`` holds the type's ``.msg`` text followed by
the texts of all types it depends on, in the concatenated form rosbag2 stores in MCAP schema
records (a line of 80 ``=`` and ``MSG: pkg/Type`` before each dependency). The bag writer embeds
these texts; the reader compares a bag's schemas with them field by field.

Regenerate from the installed ROS message packages (``share/<pkg>/msg/*.msg``) with
``python -m slim_core.recording.schemas --write``.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
from functools import cache
from pathlib import Path

from rosbags.typesys import get_types_from_msg

from slim_core.recording.topics import MSGTYPES, RUNTIME_TOPICS, TOPICS

SCHEMA_DIR = Path(__file__).resolve().parents[2] / "msgs_schemas"
SEPARATOR = "=" * 80
_BUILTIN_TYPES = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring",
}

# Field definitions as rosbags' parser returns them: {type name: (constants, fields)}.
Fielddefs = dict[str, tuple[list, list]]


class SchemaError(ValueError):
    """A schema text that is missing, malformed or differs from slim's."""


def short_name(msgtype: str) -> str:
    """``sensor_msgs/msg/JointState`` -> ``sensor_msgs/JointState`` (the MSG: header form)."""
    pkg, _, name = msgtype.split("/")
    return f"{pkg}/{name}"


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


# --- generation from the installed ROS message packages -------------------------------------


def installed_msg_dirs() -> list[Path]:
    """``share`` folders that may hold ``<pkg>/msg/*.msg``: the venv's and AMENT_PREFIX_PATH's."""
    prefixes = [Path(sys.prefix)] + [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return [prefix / "share" for prefix in prefixes if (prefix / "share").is_dir()]


def installed_msg_file(msgtype: str) -> Path:
    pkg, kind, name = msgtype.split("/")
    for share in installed_msg_dirs():
        path = share / pkg / kind / f"{name}.msg"
        if path.is_file():
            return path
    raise SchemaError(f"{msgtype}: no installed {pkg}/{kind}/{name}.msg (install ros-jazzy-common-interfaces)")


def _dependencies(msg_text: str, msgtype: str) -> list[str]:
    """Message types used by the fields of one .msg text, in order of appearance."""
    pkg = msgtype.split("/")[0]
    deps = []
    for line in msg_text.splitlines():
        line = line.split("#", 1)[0].strip()
        if len(line.split()) < 2 or "=" in line.replace("<=", ""):
            continue  # blank, comment or constant
        base = re.sub(r"\[.*\]$", "", line.split()[0]).split("<=")[0]
        if base in _BUILTIN_TYPES:
            continue
        if base == "Header":
            deps.append("std_msgs/msg/Header")
        elif "/" in base:
            dep_pkg, _, dep_name = base.rpartition("/")
            deps.append(f"{dep_pkg.split('/')[0]}/msg/{dep_name}")
        else:
            deps.append(f"{pkg}/msg/{base}")
    return deps


def generate_schema(msgtype: str) -> str:
    """The concatenated ros2msg text of ``msgtype`` from the installed .msg files."""
    order, stack, texts = [], [msgtype], {}
    while stack:  # depth-first, each type once, in order of first use
        current = stack.pop(0)
        if current in texts:
            continue
        texts[current] = installed_msg_file(current).read_text()
        order.append(current)
        stack = [d for d in _dependencies(texts[current], current) if d not in texts] + stack
    blocks = [texts[order[0]].rstrip("\n") + "\n"]
    blocks += [f"{SEPARATOR}\nMSG: {short_name(t)}\n{texts[t].rstrip(chr(10))}\n" for t in order[1:]]
    return "".join(blocks)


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
    parser.add_argument("--write", action="store_true", help="regenerate msgs_schemas/ from the installed .msg files")
    args = parser.parse_args(argv)
    if not args.write:
        parser.print_help()
        return 2
    for path in write_all():
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())

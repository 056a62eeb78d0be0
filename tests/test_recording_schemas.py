"""msgs_schemas/ against two independent references: rosbags' Jazzy type store and the
installed ROS message packages' .msg files, field by field."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from slim_core.recording import schemas
from slim_core.recording.topics import MSGTYPES, RUNTIME_TOPICS, TOPICS

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def installed_msg_file(msgtype: str) -> Path:
    """The .msg file of ``msgtype`` in the venv's or AMENT_PREFIX_PATH's ``share/<pkg>/msg``."""
    pkg, kind, name = msgtype.split("/")
    prefixes = [Path(sys.prefix)] + [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    for prefix in prefixes:
        path = prefix / "share" / pkg / kind / f"{name}.msg"
        if path.is_file():
            return path
    pytest.fail(f"{msgtype}: no installed {pkg}/{kind}/{name}.msg (install ros-jazzy-common-interfaces)")


@pytest.mark.parametrize("msgtype", MSGTYPES)
def test_schema_matches_rosbags_jazzy_typestore(msgtype: str) -> None:
    ours = schemas.parse_schema(schemas.schema_text(msgtype), msgtype)
    # The type store knows every dependency; ours must hold exactly the closure rosbags generates.
    generated, _ = TYPESTORE.generate_msgdef(msgtype, ros_version=2)
    closure = schemas.parse_schema(generated, msgtype)
    assert set(ours) == set(closure)
    for name in ours:
        assert ours[name] == TYPESTORE.fielddefs[name], name


@pytest.mark.parametrize("msgtype", MSGTYPES)
def test_schema_matches_installed_msg_files(msgtype: str) -> None:
    ours = schemas.parse_schema(schemas.schema_text(msgtype), msgtype)
    for name, fielddefs in ours.items():
        installed = installed_msg_file(name).read_text()
        assert get_types_from_msg(installed, name)[name] == fielddefs, name


def test_schema_text_is_the_concatenated_rosbag2_form() -> None:
    text = schemas.schema_text("sensor_msgs/msg/JointState")
    blocks = text.split("=" * 80 + "\n")
    # JointState, then its dependencies Header and Time, each introduced by "MSG: pkg/Type".
    assert [b.splitlines()[0] for b in blocks[1:]] == ["MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"]
    assert "float64[] position" in blocks[0]


def test_stored_schemas_and_topic_table_are_up_to_date(tmp_path) -> None:
    schemas.write_all(tmp_path)
    for msgtype in MSGTYPES:
        assert schemas.schema_path(msgtype, tmp_path).read_text() == schemas.schema_text(msgtype), msgtype
    assert (tmp_path / "TOPICS.md").read_text() == (schemas.SCHEMA_DIR / "TOPICS.md").read_text()
    for name in (*TOPICS, *RUNTIME_TOPICS):
        assert f"`{name}`" in (tmp_path / "TOPICS.md").read_text()


def test_check_schema_names_the_differing_field() -> None:
    text = schemas.schema_text("geometry_msgs/msg/PoseStamped").replace("float64 z", "float32 z", 1)  # the Point's z
    with pytest.raises(schemas.SchemaError, match="geometry_msgs/msg/Point"):
        schemas.check_schema(text, "geometry_msgs/msg/PoseStamped")
    schemas.check_schema(schemas.schema_text("geometry_msgs/msg/PoseStamped"), "geometry_msgs/msg/PoseStamped")

"""The graph's node list is defined once (slim_core.runtime.graph.NODES); the files that cannot
import it (the ament setup.py, the pip console scripts) must name exactly the same nodes."""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

from slim_core.runtime.graph import NODES

ROOT = Path(__file__).resolve().parents[1]


def test_ament_setup_and_console_scripts_list_the_graphs_nodes():
    tree = ast.parse((ROOT / "slim_ros" / "setup.py").read_text())
    listed = next(
        ast.literal_eval(node.value) for node in ast.walk(tree)
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "NODES" for t in node.targets)
    )
    assert tuple(listed) == tuple(NODES)
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    node_scripts = {name.removeprefix("slim-").replace("-", "_") for name, target in scripts.items() if target.startswith("slim_ros.")}
    assert node_scripts == set(NODES)
    for node in NODES:
        assert (ROOT / "slim_ros" / "slim_ros" / f"{node}.py").is_file()

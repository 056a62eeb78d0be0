"""``slim --help`` builds every sub-command's parser without the heavy libraries."""

import subprocess
import sys


def test_building_the_cli_imports_neither_torch_nor_mujoco():
    probe = (
        "import sys; from slim_core.cli import build_parser; build_parser(); "
        "print(sorted(m for m in ('torch', 'mujoco', 'matplotlib', 'rerun') if m in sys.modules))"
    )
    loaded = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout.strip()
    assert loaded == "[]"

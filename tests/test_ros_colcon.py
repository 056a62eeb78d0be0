"""slim_ros builds with colcon as an ament_python package, and the installed executables start.

The build runs in a temporary workspace; the nodes are then started from install/lib/slim_ros
(where `ros2 run` looks) with the installed params file, inside this namespace.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from slim_core.runtime.graph import NODES, REPO_ROOT

pytestmark = pytest.mark.ros
COLCON = Path(sys.executable).with_name("colcon")


@pytest.fixture(scope="module")
def install(tmp_path_factory) -> Path:
    ws = tmp_path_factory.mktemp("colcon_ws")
    result = subprocess.run(
        [str(COLCON), "--log-base", "log", "build", "--base-paths", str(REPO_ROOT / "slim_ros"),
         "--build-base", "build", "--install-base", "install"],
        cwd=ws, capture_output=True, text=True, timeout=300,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert "Finished <<< slim_ros" in result.stdout
    return ws / "install" / "slim_ros"


def installed_env(install: Path) -> dict[str, str]:
    site = next(install.glob("lib/python3*/site-packages"))
    env = dict(os.environ, AMENT_PREFIX_PATH=str(install), PYTHONPATH=str(site))
    return env


def test_colcon_installs_the_ament_layout(install):
    for node in NODES:
        exe = install / "lib" / "slim_ros" / node
        assert exe.is_file() and os.access(exe, os.X_OK), f"{exe} missing"
    assert (install / "share" / "ament_index" / "resource_index" / "packages" / "slim_ros").is_file()
    for relative in ("package.xml", "launch/skills_launch.py", "config/slim_ros.yaml"):
        assert (install / "share" / "slim_ros" / relative).is_file(), relative
    # ament_index finds the package the way `ros2 launch slim_ros ...` would.
    code = "from ament_index_python.packages import get_package_share_directory as g; print(g('slim_ros'))"
    found = subprocess.run([sys.executable, "-c", code], env=installed_env(install), capture_output=True, text=True)
    assert found.stdout.strip() == str(install / "share" / "slim_ros"), found.stderr


def test_installed_executables_start_and_stop_cleanly(install, tmp_path):
    params = install / "share" / "slim_ros" / "config" / "slim_ros.yaml"
    env = installed_env(install)
    procs, logs = {}, {}
    for node in NODES:
        logs[node] = tmp_path / f"{node}.log"
        command = [str(install / "lib" / "slim_ros" / node), "--ros-args", "--params-file", str(params)]
        if node == "recorder":
            command += ["-p", f"output_dir:={tmp_path / 'bag'}"]
        procs[node] = subprocess.Popen(command, env=env, stdout=logs[node].open("wb"), stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 90
        waiting = set(NODES)
        while waiting and time.monotonic() < deadline:
            for node in sorted(waiting):
                assert procs[node].poll() is None, f"{node} died:\n{logs[node].read_text()}"
                if f"{node} ready" in logs[node].read_text(errors="replace"):
                    waiting.discard(node)
            time.sleep(0.1)
        assert not waiting, f"not ready: {sorted(waiting)}"
        # The graph is alive: the executor waits for a skill, so the monitor is holding the arm.
        while "holding the arm" not in logs["safety_monitor"].read_text() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert "holding the arm" in logs["safety_monitor"].read_text()
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        codes = {node: proc.wait(timeout=20) for node, proc in procs.items()}
    assert codes == dict.fromkeys(NODES, 0), {n: logs[n].read_text()[-1500:] for n in NODES}
    assert (tmp_path / "bag" / "metadata.yaml").is_file()

"""`slim ros run`: the graph as separate processes in one command, recorded."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from slim_core.recording import topics as rec
from slim_core.recording.bag import BagReader

pytestmark = pytest.mark.ros


def test_slim_ros_run_drives_the_arm_and_records(tmp_path):
    bag = tmp_path / "bag"
    result = subprocess.run(
        [sys.executable, "-m", "slim_core.cli", "ros", "run", "--skill", "1", "0", "0", "0", "0", "0",
         "--duration", "3", "--record", str(bag), "--log-dir", str(tmp_path / "logs")],
        capture_output=True, text=True, timeout=180,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    stats = json.loads(result.stdout.strip().splitlines()[-1])
    # 3 s at 20 Hz, after start-up: the executor answered observations through the monitor.
    assert stats["commands"] >= 20 and stats["steps"] >= 20
    assert stats["requested_control_rate_hz"] == 20.0
    counts = BagReader(bag).counts()
    assert counts[rec.ARM_COMMAND_REQUEST] >= 20 and counts[rec.ARM_COMMAND] >= 20
    assert counts.get(rec.SKILL, 0) == 0  # the skill came as a parameter, not as a message
    for node in ("panda_sim", "skill_executor", "safety_monitor", "recorder"):
        assert (tmp_path / "logs" / f"{node}.log").is_file()


def test_slim_ros_run_rejects_an_existing_bag_folder(tmp_path):
    (tmp_path / "bag").mkdir()
    result = subprocess.run([sys.executable, "-m", "slim_core.cli", "ros", "run", "--record", str(tmp_path / "bag")],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "already exists" in result.stderr

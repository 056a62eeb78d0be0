"""`slim ros run`: the graph as separate processes in one command, recorded."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from slim_core.recording import topics as rec
from slim_core.recording.bag import BagReader
from slim_core.runtime.graph import EXECUTOR_VARIABLE, EXECUTORS, GOAL_GRAPH, executor_choice

pytestmark = pytest.mark.ros


@pytest.mark.parametrize("executor", list(EXECUTORS))
def test_slim_ros_run_drives_the_arm_and_records(tmp_path, executor):
    bag = tmp_path / "bag"
    result = subprocess.run(
        [sys.executable, "-m", "slim_core.cli", "ros", "run", "--skill", "1", "0", "0", "0", "0", "0",
         "--duration", "5", "--record", str(bag), "--log-dir", str(tmp_path / "logs")],
        capture_output=True, text=True, timeout=180, env={**os.environ, EXECUTOR_VARIABLE: executor},
    )
    assert result.returncode == 0, result.stderr[-3000:]
    stats = json.loads(result.stdout.strip().splitlines()[-1])
    # 5 s at 20 Hz after start-up: the executor answered observations through the monitor (5 s, not
    # 3: a loaded CI machine spent part of 3 s starting the processes and gave 18 commands).
    assert stats["commands"] >= 20 and stats["steps"] >= 20
    assert stats["requested_control_rate_hz"] == 20.0
    counts = BagReader(bag).counts()
    assert counts[rec.ARM_COMMAND_REQUEST] >= 20 and counts[rec.ARM_COMMAND] >= 20
    assert counts.get(rec.SKILL, 0) == 0  # the skill came as a parameter, not as a message
    for node in ("panda_sim", "skill_executor", "safety_monitor", "recorder"):
        assert (tmp_path / "logs" / f"{node}.log").is_file()


def test_the_executor_is_chosen_by_environment_variable(monkeypatch):
    monkeypatch.delenv(EXECUTOR_VARIABLE, raising=False)
    assert executor_choice() == "events"
    monkeypatch.setenv(EXECUTOR_VARIABLE, "single")
    assert executor_choice() == "single"
    monkeypatch.setenv(EXECUTOR_VARIABLE, "multi")
    with pytest.raises(ValueError, match="SLIM_ROS_EXECUTOR must be one of events, single, got 'multi'"):
        executor_choice()


def test_slim_ros_run_rejects_an_existing_bag_folder(tmp_path):
    (tmp_path / "bag").mkdir()
    result = subprocess.run([sys.executable, "-m", "slim_core.cli", "ros", "run", "--record", str(tmp_path / "bag")],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "already exists" in result.stderr


@pytest.fixture
def ros_run(tmp_path):
    """Start `slim ros run` in its own session (as a terminal would hold it); -> it and its nodes' pids.

    Whatever the test does, nothing it started outlives it (a leftover graph would join the next test's)."""
    started = []

    def start() -> tuple[subprocess.Popen, dict[str, int]]:
        proc = subprocess.Popen([sys.executable, "-m", "slim_core.cli", "ros", "run", "--log-dir", str(tmp_path / "logs")],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
        started.append(proc)
        for line in proc.stderr:
            if line.startswith("graph running:"):
                pids = {node: int(pid) for node, pid in re.findall(r"(\w+) \(pid (\d+)\)", line)}
                started.extend(pids.values())
                return proc, pids
        raise AssertionError(f"slim ros run ended before its graph ran (rc {proc.wait()})")

    yield start
    for item in started:
        pid = item.pid if isinstance(item, subprocess.Popen) else item
        if _alive(pid):
            os.kill(pid, signal.SIGKILL)


def _signal_state(pid: int) -> str:
    """State, signal masks (hex: blocked, ignored, caught) and kernel wait channel of a process, for a hang's report."""
    try:
        status = dict(line.split(":\t", 1) for line in Path(f"/proc/{pid}/status").read_text().splitlines() if ":\t" in line)
        wchan = Path(f"/proc/{pid}/wchan").read_text()
    except FileNotFoundError:
        return "gone"
    return f"{status['State']} SigBlk {status['SigBlk']} SigIgn {status['SigIgn']} SigCgt {status['SigCgt']} wchan {wchan}"


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"  # a zombie has exited; only its parent's wait is missing


def test_sigterm_to_slim_ros_run_stops_every_node(ros_run):
    proc, pids = ros_run()
    assert set(pids) == set(GOAL_GRAPH)
    assert all(_alive(pid) for pid in pids.values()), {n: Path(f"/proc/{p}/stat").read_text() if Path(f"/proc/{p}").exists() else "gone" for n, p in pids.items()}
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=30) == 0, proc.stderr.read()[-2000:]
    assert [node for node, pid in pids.items() if _alive(pid)] == []


def test_ctrl_c_exits_0_without_a_crash_report(ros_run, tmp_path):
    proc, pids = ros_run()
    os.killpg(proc.pid, signal.SIGINT)  # what the terminal does: the whole foreground group
    try:
        code = proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        alive = [node for node, pid in pids.items() if _alive(pid)]
        logs = {node: (tmp_path / "logs" / f"{node}.log").read_text(errors="replace")[-600:] for node in alive}
        states = {name: _signal_state(pid) for name, pid in [("slim ros run", proc.pid), *pids.items()]}
        raise AssertionError(f"slim ros run still running 30 s after Ctrl-C; nodes alive: {alive}; process states: {states}; "
                             f"their logs' ends: {logs}") from None
    rest = proc.stderr.read()
    assert code == 0, rest[-2000:]
    assert "exited" not in rest and "Traceback" not in rest, rest[-2000:]
    assert [node for node, pid in pids.items() if _alive(pid)] == []


def test_slim_ros_follow_prints_the_runs_metrics_and_slim_analyze_of_its_bag_agrees(tmp_path):
    from ros_support import policy_with_phi

    policy_with_phi(tmp_path / "policy.pt")
    bag = tmp_path / "bag"
    result = subprocess.run(
        [sys.executable, "-m", "slim_core.cli", "ros", "follow", "straight", "--json", "--policy", str(tmp_path / "policy.pt"),
         "--steps-per-point", "4", "--record", str(bag), "--log-dir", str(tmp_path / "logs")],
        capture_output=True, text=True, timeout=300,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    followed = json.loads(result.stdout.strip().splitlines()[-1])
    assert followed["trajectory"] == "straight" and 0 <= followed["trajectory/points_success"] <= 5
    assert followed["steps"] >= 5  # every point pursued at least one step (at most 4 each)
    out = tmp_path / "analysis.json"
    analyzed = subprocess.run([sys.executable, "-m", "slim_core.cli", "analyze", str(bag), "--json", str(out)],
                              capture_output=True, text=True, timeout=120)
    assert analyzed.returncode == 0, analyzed.stderr[-2000:]
    offline = json.loads(out.read_text())["metrics"]
    assert {k: offline[k] for k in offline if k.startswith("trajectory/")} == {k: v for k, v in followed.items() if k.startswith("trajectory/")}

"""Start the slim graph as separate processes where ``ros2 launch`` does not exist.

Each node runs as ``python -m slim_ros.<node> --ros-args --params-file <yaml> -p ...`` (the
same entry points colcon installs to lib/slim_ros/), logs to its own file, and is stopped
with SIGINT (each node's clean shutdown: ``slim_ros.plumbing.run``), then SIGKILL if it
hangs. No rclpy in this module: the caller must already be inside the loopback-only
namespace (``netns.require_confinement``).

Nodes run in their own process group, so a terminal's Ctrl-C reaches only the parent, which
then stops them in order (no node dies before the parent knows it is shutting down), and they
get SIGINT from the kernel if the parent itself dies (``PR_SET_PDEATHSIG``), even by SIGKILL.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
PARAMS_FILE = REPO_ROOT / "slim_ros" / "config" / "slim_ros.yaml"
NODES = ("panda_sim", "skill_executor", "safety_monitor", "hrl_controller", "waypoint_planner", "recorder")
SKILL_GRAPH = NODES[:3]  # a fixed skill: simulator, executor, monitor
GOAL_GRAPH = NODES[:5]  # + the goal layer: controller and planner
BASELINE_NODE = "hold_responder"  # benchmarks only: the latency floor of one round trip
READY_MARK = "ready"
STACKS_SIGNAL = signal.SIGUSR2  # a node writes every thread's stack to its log on it (faulthandler)
# The rclpy executor every node spins on (slim_ros.plumbing.run), by environment variable.
EXECUTOR_VARIABLE = "SLIM_ROS_EXECUTOR"
EXECUTORS = {"events": "EventsExecutor", "single": "SingleThreadedExecutor"}  # the first is the default


def executor_choice() -> str:
    """``SLIM_ROS_EXECUTOR``'s executor (a key of ``EXECUTORS``); ValueError for another value."""
    choice = os.environ.get(EXECUTOR_VARIABLE, next(iter(EXECUTORS)))
    if choice not in EXECUTORS:
        raise ValueError(f"{EXECUTOR_VARIABLE} must be one of {', '.join(EXECUTORS)}, got {choice!r}")
    return choice


def ros_value(value: object) -> str:
    """A Python value in ROS parameter syntax (`-p name:=value`)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        if any(isinstance(v, float) for v in value):  # ROS arrays hold one type: [1.0, 0] must be doubles
            value = [float(v) for v in value]
        return "[" + ",".join(ros_value(v) for v in value) + "]"
    if isinstance(value, str):
        return value if value else "''"
    return repr(value)


def node_command(node: str, params_file: Path = PARAMS_FILE, overrides: dict[str, object] | None = None) -> list[str]:
    if node not in NODES + (BASELINE_NODE,):
        raise ValueError(f"unknown node {node!r}; slim_ros has {', '.join(NODES + (BASELINE_NODE,))}")
    command = [sys.executable, "-m", f"slim_ros.{node}", "--ros-args", "--params-file", str(params_file)]
    for name, value in (overrides or {}).items():
        command += ["-p", f"{name}:={ros_value(value)}"]
    return command


def node_environment() -> dict[str, str]:
    """The environment slim_ros processes run in: the checkout's code importable."""
    env = dict(os.environ)
    # Run the checkout's code even when slim is not pip-installed (slim_ros lives in slim_ros/slim_ros).
    paths = [str(REPO_ROOT), str(REPO_ROOT / "slim_ros")]
    env["PYTHONPATH"] = os.pathsep.join(paths + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    env.setdefault("RCUTILS_LOGGING_BUFFERED_STREAM", "0")
    return env


def realtime_scheduling(priority: int):
    """A preexec_fn putting the child under SCHED_FIFO at ``priority`` before it execs.

    The nodes of the control loop sleep between steps; on a busy machine each wake-up waits
    for the scheduler, three times per observation -> command round. A real-time priority (as
    robot control stacks use: ``chrt -f``) removes most of that. Set before exec, so every
    thread (DDS receive threads included) inherits it; nodes use a few % of a core each.
    """
    if not 1 <= priority <= 99:
        raise ValueError(f"SCHED_FIFO priority must be in 1..99, got {priority}")
    return lambda: os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))


_PR_SET_PDEATHSIG = 1


def _child_setup(realtime_priority: int):
    """preexec_fn of every node: SIGINT when the parent dies, then SCHED_FIFO if asked."""
    realtime = realtime_scheduling(realtime_priority) if realtime_priority > 0 else None

    def setup() -> None:
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGINT)
        if realtime is not None:
            realtime()
    return setup


# Nodes on the observation -> command path, and their SCHED_FIFO priority above the base one; the
# recorder and the goal layer stay at normal priority. The simulator is the robot: one above, it takes
# the monitor's command at once, which at one level waited for a core behind the work the executor and
# the monitor start on that same command (acting and judging ahead: ->sim p50 4-6 ms in traced windows).
CONTROL_LOOP = {"panda_sim": 1, "skill_executor": 0, "safety_monitor": 0, BASELINE_NODE: 0}


@dataclass
class Graph:
    """Node processes of one graph run.

    ``realtime_priority`` > 0 runs the control-loop nodes under SCHED_FIFO at that priority, the
    simulator one above (``CONTROL_LOOP``; needs root or an rtprio limit); 0 keeps normal scheduling.
    """

    log_dir: Path
    params_file: Path = PARAMS_FILE
    overrides: dict[str, dict[str, object]] = field(default_factory=dict)
    realtime_priority: int = 0
    processes: dict[str, subprocess.Popen] = field(default_factory=dict)

    def start(self, nodes: tuple[str, ...] = SKILL_GRAPH) -> None:
        if not Path(self.params_file).is_file():
            raise FileNotFoundError(f"params file {self.params_file} not found (a checkout's slim_ros/config/slim_ros.yaml, or pass one)")
        self.log_dir.mkdir(parents=True, exist_ok=True)
        env = node_environment()
        for node in nodes:
            log = (self.log_dir / f"{node}.log").open("wb")
            priority = self.realtime_priority + CONTROL_LOOP[node] if self.realtime_priority and node in CONTROL_LOOP else 0
            self.processes[node] = subprocess.Popen(
                node_command(node, self.params_file, self.overrides.get(node)), stdout=log, stderr=subprocess.STDOUT,
                env=env, preexec_fn=_child_setup(priority), process_group=0,
            )

    def log(self, node: str) -> str:
        return (self.log_dir / f"{node}.log").read_text(errors="replace")

    def wait_ready(self, timeout_s: float = 60.0) -> None:
        """Block until every node has logged that it is ready; RuntimeError if one dies or times out."""
        deadline = time.monotonic() + timeout_s
        waiting = set(self.processes)
        while waiting:
            for node in sorted(waiting):
                if self.processes[node].poll() is not None:
                    raise RuntimeError(f"{node} exited with {self.processes[node].returncode}:\n{self.log(node)[-2000:]}")
                if f"{node} {READY_MARK}" in self.log(node):
                    waiting.discard(node)
            if time.monotonic() > deadline:
                raise RuntimeError(f"not ready after {timeout_s:.0f} s: {sorted(waiting)}")
            time.sleep(0.05)

    def signal(self, node: str, signum: int) -> None:
        self.processes[node].send_signal(signum)

    def stop(self, timeout_s: float = 10.0) -> dict[str, int]:
        """SIGINT every node (clean shutdown), SIGKILL what is still alive after timeout_s (its stacks logged first)."""
        for proc in self.processes.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        codes = {}
        for node, proc in self.processes.items():
            try:
                codes[node] = proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                proc.send_signal(STACKS_SIGNAL)  # its threads' stacks go to its log: where it hangs
                time.sleep(1.0)
                proc.kill()
                codes[node] = proc.wait()
        return codes

    def __enter__(self) -> "Graph":
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

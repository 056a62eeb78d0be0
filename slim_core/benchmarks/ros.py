"""``slim bench ros``: the ROS 2 graph's control rate, latency and unthrottled speed.

Four graph runs as separate processes, inside a loopback-only namespace (the command
re-execs itself under ``scripts/netns-run`` when needed):

1. real time (20 Hz): panda_sim + skill_executor + safety_monitor, the control-loop nodes
   under SCHED_FIFO (``--realtime-priority``, as robot control stacks run). The simulator
   measures the rate of fresh commands and the latency from publishing an observation to
   receiving the command that answers it (through executor and monitor).
2. baseline, same pacing and priority: panda_sim + hold_responder, which answers each
   observation at once with no policy and no safety check: one round trip, the floor of (1).
3. the graph of (1) at normal scheduling priority (``*_normal_priority``): what the priority buys.
4. unthrottled (lockstep, ``real_time_factor`` 0, normal priority: a busy loop must not hold a
   shared core at real-time priority): ``sim_realtime_factor`` = simulated / wall time,
   against the bare world stepped in this process with no ROS (``bare_world_realtime_factor``).

Each run's measurement window opens (SIGUSR1 to panda_sim) after a warm-up once every node
is up, so start-up and discovery do not count. Latencies are percentiles over the window.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

from slim_core.commands.bench import add_common, report

TARGET_RATE_TOLERANCE = 0.02
TARGET_LATENCY_P90_MS = 5.0


def register(bench: argparse._SubParsersAction) -> None:
    parser = bench.add_parser("ros", help="ROS graph: control rate, obs->cmd latency, unthrottled real-time factor")
    add_common(parser)
    parser.add_argument("--seconds", type=float, default=15.0, help="measured seconds per real-time run (default 15)")
    parser.add_argument("--unthrottled-seconds", type=float, default=8.0, help="measured seconds of the lockstep run (default 8)")
    parser.add_argument("--warmup", type=float, default=2.0, help="seconds after start-up before measuring (default 2)")
    parser.add_argument("--realtime-priority", type=int, default=10,
                        help="SCHED_FIFO priority of the control-loop nodes in runs 1-2 (default 10; 0 = normal)")
    parser.set_defaults(run=lambda args: report(
        run(args.seconds, args.unthrottled_seconds, args.warmup, args.realtime_priority), args.json))


def _measure(log_dir: Path, nodes: tuple[str, ...], overrides: dict, seconds: float, warmup: float, priority: int = 0) -> dict:
    from slim_core.runtime.graph import Graph

    stats = log_dir / "stats.json"
    overrides = {**overrides, "panda_sim": {**overrides.get("panda_sim", {}), "stats_path": str(stats)}}
    if "skill_executor" in nodes:
        overrides["skill_executor"] = {**overrides.get("skill_executor", {}), "stats_path": str(log_dir / "executor.json")}
    with Graph(log_dir, overrides=overrides, realtime_priority=priority) as graph:
        graph.start(nodes)
        graph.wait_ready()
        time.sleep(warmup)  # discovery, first callbacks, torch warm-up
        graph.signal("panda_sim", signal.SIGUSR1)
        time.sleep(seconds)
        codes = graph.stop()
    if any(codes.values()):
        raise RuntimeError(f"a node failed: {codes}; logs in {log_dir}")
    result = json.loads(stats.read_text())
    if (log_dir / "executor.json").exists():
        result.update({k: v for k, v in json.loads((log_dir / "executor.json").read_text()).items() if k.startswith("policy")})
    return result


def _bare_world_realtime_factor(steps: int = 200) -> float:
    """Simulated / wall time of the world alone, zero actions, one env, this process."""
    import numpy as np

    from slim_core.world import PandaWorld, WorldConfig

    world = PandaWorld(WorldConfig(episode_steps=10 * steps), n_envs=1, seed=0, n_threads=1)
    action = np.zeros((1, 7))
    world.step(action)
    began = time.perf_counter()
    for _ in range(steps):
        world.step(action)
    return steps * world.config.control_dt / (time.perf_counter() - began)


def run(seconds: float = 15.0, unthrottled_seconds: float = 8.0, warmup: float = 2.0, priority: int = 10) -> dict:
    from slim_core.runtime.netns import reexec_confined, require_confinement

    if seconds <= 0 or unthrottled_seconds <= 0 or warmup < 0:
        raise ValueError("--seconds and --unthrottled-seconds must be > 0, --warmup >= 0")
    reexec_confined()
    require_confinement("slim bench ros")
    root = Path(tempfile.mkdtemp(prefix="slim-bench-ros-"))
    os.environ.setdefault("ROS_HOME", str(root / "ros_home"))
    skill = {"skill_executor": {"initial_skill": [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]}}
    graph_nodes = ("panda_sim", "skill_executor", "safety_monitor")

    print(f"[1/4] real-time graph, priority {priority}, {seconds:g} s ...", file=sys.stderr, flush=True)
    realtime = _measure(root / "realtime", graph_nodes, skill, seconds, warmup, priority)
    print(f"[2/4] baseline (hold_responder), priority {priority}, {seconds:g} s ...", file=sys.stderr, flush=True)
    baseline = _measure(root / "baseline", ("panda_sim", "hold_responder"), {"panda_sim": {"command_source": "hold_responder"}},
                        seconds, warmup, priority)
    print(f"[3/4] real-time graph, normal priority, {seconds:g} s ...", file=sys.stderr, flush=True)
    normal = _measure(root / "normal_priority", graph_nodes, skill, seconds, warmup)
    print(f"[4/4] unthrottled graph, {unthrottled_seconds:g} s ...", file=sys.stderr, flush=True)
    lockstep = _measure(root / "unthrottled", graph_nodes, {**skill, "panda_sim": {"real_time_factor": 0.0}},
                        unthrottled_seconds, warmup)
    bare = _bare_world_realtime_factor()

    requested = realtime["requested_control_rate_hz"]
    rate = realtime["control_rate_hz"]
    return {
        "requested_control_rate_hz": requested,
        "control_rate_hz": rate,
        "control_rate_error_pct": 100.0 * (rate - requested) / requested,
        "sim_step_rate_hz": realtime["step_rate_hz"],
        "missed_commands": realtime["missed_commands"],
        "commands": realtime["commands"],
        "obs_to_cmd_latency_ms_p50": realtime["obs_to_cmd_latency_ms_p50"],
        "obs_to_cmd_latency_ms_p90": realtime["obs_to_cmd_latency_ms_p90"],
        "obs_to_cmd_latency_ms_max": realtime["obs_to_cmd_latency_ms_max"],
        "policy_inference_ms_p50": realtime["policy_inference_ms_p50"],
        "policy_inference_ms_p90": realtime["policy_inference_ms_p90"],
        "baseline_latency_ms_p50": baseline["obs_to_cmd_latency_ms_p50"],
        "baseline_latency_ms_p90": baseline["obs_to_cmd_latency_ms_p90"],
        "latency_p50_ratio_vs_baseline": realtime["obs_to_cmd_latency_ms_p50"] / baseline["obs_to_cmd_latency_ms_p50"],
        "control_rate_hz_normal_priority": normal["control_rate_hz"],
        "obs_to_cmd_latency_ms_p50_normal_priority": normal["obs_to_cmd_latency_ms_p50"],
        "obs_to_cmd_latency_ms_p90_normal_priority": normal["obs_to_cmd_latency_ms_p90"],
        "sim_realtime_factor": lockstep["sim_realtime_factor"],
        "unthrottled_control_rate_hz": lockstep["control_rate_hz"],
        "unthrottled_latency_ms_p50": lockstep["obs_to_cmd_latency_ms_p50"],
        "bare_world_realtime_factor": bare,
        "sim_realtime_factor_ratio_vs_bare": lockstep["sim_realtime_factor"] / bare,
        "rate_target_met": abs(rate - requested) <= TARGET_RATE_TOLERANCE * requested,
        "latency_target_met": realtime["obs_to_cmd_latency_ms_p90"] < TARGET_LATENCY_P90_MS,
        "realtime_priority": priority,
        "executor": "rclpy SingleThreadedExecutor, one process per node",
        "cpus": os.cpu_count(),
        "seconds": seconds,
    }

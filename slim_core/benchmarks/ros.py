"""``slim bench ros``: the ROS 2 graph's control rate, latency and unthrottled speed.

Five graph runs as separate processes, inside a loopback-only namespace (the command
re-execs itself under ``scripts/netns-run`` when needed):

1. the full graph (sim, executor, monitor, hrl_controller, waypoint_planner) in real time while
   it follows Table I's row 1 (``goal_layer_*``), and the controller's goal-to-skill latency:
   from the planner stamping a goal to the first skill published for it. The skills are the
   shipped ones with a random phi where they have none: timing does not depend on phi's training.
2. real time (20 Hz): panda_sim + skill_executor + safety_monitor, the control-loop nodes
   under SCHED_FIFO (``--realtime-priority``, as robot control stacks run). The simulator
   measures the rate of fresh commands and the latency from publishing an observation to
   receiving the command that answers it (through executor and monitor).
3. baseline, same pacing and priority: panda_sim + hold_responder, which answers each
   observation at once with no policy and no safety check: one round trip, the floor of (2).
4. the graph of (2) at normal scheduling priority (``*_normal_priority``): what the priority buys.
5. unthrottled (``real_time_factor`` 0: a step as soon as the command arrives; normal priority: a busy loop must not hold a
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
TARGET_LATENCY_P90_MS = 3.0


def register(bench: argparse._SubParsersAction) -> None:
    parser = bench.add_parser("ros", help="ROS graph: control rate, obs->cmd latency, unthrottled real-time factor")
    add_common(parser)
    parser.add_argument("--seconds", type=float, default=15.0, help="measured seconds per real-time run (default 15)")
    parser.add_argument("--unthrottled-seconds", type=float, default=8.0, help="measured seconds of the unthrottled run (default 8)")
    parser.add_argument("--warmup", type=float, default=2.0, help="seconds after start-up before measuring (default 2)")
    parser.add_argument("--realtime-priority", type=int, default=10,
                        help="SCHED_FIFO priority of executor and monitor in runs 1-3, the simulator one above (default 10; 0 = normal)")
    parser.set_defaults(run=lambda args: report(
        run(args.seconds, args.unthrottled_seconds, args.warmup, args.realtime_priority), args.json))


def _measure(log_dir: Path, nodes: tuple[str, ...], overrides: dict, seconds: float, warmup: float, priority: int = 0,
             send: tuple[str, ...] = ()) -> dict:
    """One graph run; ``send``: `slim ros send` arguments published once the graph is up (before the warm-up)."""
    import subprocess

    from slim_core.runtime.graph import Graph, node_environment

    stats = log_dir / "stats.json"
    overrides = {**overrides, "panda_sim": {**overrides.get("panda_sim", {}), "stats_path": str(stats)}}
    node_stats = {"skill_executor": log_dir / "executor.json", "hrl_controller": log_dir / "controller.json",
                  "safety_monitor": log_dir / "monitor.json"}
    for node, path in node_stats.items():
        if node in nodes:
            overrides[node] = {**overrides.get(node, {}), "stats_path": str(path)}
    with Graph(log_dir, overrides=overrides, realtime_priority=priority) as graph:
        graph.start(nodes)
        graph.wait_ready()
        if send:
            subprocess.run([sys.executable, "-m", "slim_ros.sender", *send], env=node_environment(), check=True,
                           capture_output=True, timeout=60)
        time.sleep(warmup)  # discovery, first callbacks, torch warm-up
        graph.signal("panda_sim", signal.SIGUSR1)
        time.sleep(seconds)
        codes = graph.stop()
    if any(codes.values()):
        raise RuntimeError(f"a node failed: {codes}; logs in {log_dir}")
    result = json.loads(stats.read_text())
    for path in node_stats.values():
        if path.exists():
            result.update({k: v for k, v in json.loads(path.read_text()).items() if k.startswith(("policy", "goal", "monitor"))})
    return result


def _shipped_policy():
    from slim_core.learning.policy import SkillPolicy, default_policy_path

    return SkillPolicy.load(default_policy_path()) if default_policy_path().exists() else SkillPolicy.untrained()


def _policy_with_phi(folder: Path) -> Path:
    """The shipped skills, with a seeded random phi where the file has none: the goal layer's
    timing (what this measures) does not depend on what phi learned."""
    import torch

    from slim_core.learning.networks import StatePhi
    from slim_core.learning.policy import SkillPolicy

    policy = _shipped_policy()
    if policy.phi is None:
        torch.manual_seed(0)
        phi = StatePhi.for_config(policy.config)
        policy = SkillPolicy(policy.actor, policy.obs_norm, policy.config, policy.description + " + random phi (timing only)", phi)
    return policy.save(folder / "policy_with_phi.pt")


def _monitor_decision_times(skills: int = 4, steps: int = 50) -> dict:
    """The safety monitor's ``decide`` on the shipped policy's own commands (``skills`` skills from the
    reset, this process, no ROS): the monitor's share of obs -> cmd, in CPU time too, which the
    other jobs on a shared machine change far less than the graph's latencies."""
    import numpy as np
    import torch

    from slim_core.benchmarks.safety import Tally, play
    from slim_core.learning.skills import sample_skills
    from slim_core.runtime.monitor import SafetyMonitor
    from slim_core.world.world import NO_TIME_LIMIT, PandaWorld, WorldConfig

    torch.set_num_threads(1)
    policy, config = _shipped_policy(), WorldConfig(episode_steps=NO_TIME_LIMIT)
    z = sample_skills(skills, np.random.default_rng(0), 0.0)
    tally = Tally()
    play(PandaWorld(config, n_envs=skills, seed=0), lambda t, obs: policy.act(obs, z), steps, SafetyMonitor(config), tally)
    wall, cpu = np.asarray(tally.decide_s) * 1e3, np.asarray(tally.decide_cpu_s) * 1e3
    return {"monitor_decide_ms_p50": float(np.median(wall)), "monitor_decide_ms_p90": float(np.percentile(wall, 90)),
            "monitor_decide_cpu_ms_p50": float(np.median(cpu)), "monitor_decide_cpu_ms_p90": float(np.percentile(cpu, 90)),
            "monitor_decisions": len(wall), "monitor_forwarded_fraction": tally.fraction("forward")}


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
    from slim_core.runtime.graph import EXECUTORS, GOAL_GRAPH, executor_choice
    from slim_core.runtime.netns import reexec_confined, require_confinement

    if seconds <= 0 or unthrottled_seconds <= 0 or warmup < 0:
        raise ValueError("--seconds and --unthrottled-seconds must be > 0, --warmup >= 0")
    executor = EXECUTORS[executor_choice()]  # the nodes' (SLIM_ROS_EXECUTOR): a bad value fails here, not in each node
    reexec_confined()
    require_confinement("slim bench ros")
    root = Path(tempfile.mkdtemp(prefix="slim-bench-ros-"))
    os.environ.setdefault("ROS_HOME", str(root / "ros_home"))
    initial_skill = {"initial_skill": [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]}
    skill = {"skill_executor": initial_skill, "safety_monitor": initial_skill}
    graph_nodes = ("panda_sim", "skill_executor", "safety_monitor")

    print(f"[1/5] real-time graph with the goal layer following a trajectory, priority {priority}, {seconds:g} s ...",
          file=sys.stderr, flush=True)
    policy = {"policy_path": str(_policy_with_phi(root))}
    # 100 points 10 cm apart, 0.25 s each: a new goal at least every 5 steps, for longer than the run.
    timeout_s = max(0.25, (warmup + seconds) / 80)
    zigzag = ";".join(f"0.5,{0.05 if k % 2 else -0.05},0.025" for k in range(100))
    goals = _measure(root / "goals", GOAL_GRAPH, {"skill_executor": policy, "hrl_controller": policy, "safety_monitor": policy,
                                                  "waypoint_planner": {"waypoint_timeout_s": timeout_s}},
                     seconds, warmup, priority, send=("waypoints", zigzag))
    print(f"[2/5] real-time graph, priority {priority}, {seconds:g} s ...", file=sys.stderr, flush=True)
    realtime = _measure(root / "realtime", graph_nodes, skill, seconds, warmup, priority)
    print(f"[3/5] baseline (hold_responder), priority {priority}, {seconds:g} s ...", file=sys.stderr, flush=True)
    baseline = _measure(root / "baseline", ("panda_sim", "hold_responder"), {"panda_sim": {"command_source": "hold_responder"}},
                        seconds, warmup, priority)
    print(f"[4/5] real-time graph, normal priority, {seconds:g} s ...", file=sys.stderr, flush=True)
    normal = _measure(root / "normal_priority", graph_nodes, skill, seconds, warmup)
    print(f"[5/5] unthrottled graph, {unthrottled_seconds:g} s ...", file=sys.stderr, flush=True)
    unthrottled = _measure(root / "unthrottled", graph_nodes, {**skill, "panda_sim": {"real_time_factor": 0.0}},
                        unthrottled_seconds, warmup)
    bare = _bare_world_realtime_factor()
    print("monitor decisions on the shipped policy's commands, no ROS ...", file=sys.stderr, flush=True)
    decisions = _monitor_decision_times()

    requested = realtime["requested_control_rate_hz"]
    rate = realtime["control_rate_hz"]
    return {
        "goal_layer_control_rate_hz": goals["control_rate_hz"],
        "goal_layer_obs_to_cmd_latency_ms_p50": goals["obs_to_cmd_latency_ms_p50"],
        "goal_layer_obs_to_cmd_latency_ms_p90": goals["obs_to_cmd_latency_ms_p90"],
        "goal_to_skill_latency_ms_p50": goals.get("goal_to_skill_latency_ms_p50"),
        "goal_to_skill_latency_ms_p90": goals.get("goal_to_skill_latency_ms_p90"),
        "goals": goals.get("goals", 0),
        "goal_layer_judged_ahead_fraction": goals.get("monitor_judged_ahead_fraction"),
        "goal_layer_monitor_decide_ms_p50": goals.get("monitor_graph_decide_ms_p50"),
        "goal_layer_monitor_decide_ms_p90": goals.get("monitor_graph_decide_ms_p90"),
        "goal_to_skill_target_met": goals.get("goal_to_skill_latency_ms_p90", float("inf")) < 1e3 / requested,
        "goal_layer_rate_target_met": abs(goals["control_rate_hz"] - requested) <= TARGET_RATE_TOLERANCE * requested,
        "goal_layer_latency_target_met": goals["obs_to_cmd_latency_ms_p90"] < TARGET_LATENCY_P90_MS,
        "requested_control_rate_hz": requested,
        "control_rate_hz": rate,
        "control_rate_error_pct": 100.0 * (rate - requested) / requested,
        "sim_step_rate_hz": realtime["step_rate_hz"],
        "missed_commands": realtime["missed_commands"],
        "commands": realtime["commands"],
        "obs_to_cmd_latency_ms_p50": realtime["obs_to_cmd_latency_ms_p50"],
        "obs_to_cmd_latency_ms_p90": realtime["obs_to_cmd_latency_ms_p90"],
        "obs_to_cmd_latency_ms_max": realtime["obs_to_cmd_latency_ms_max"],
        "judged_ahead_fraction": realtime.get("monitor_judged_ahead_fraction"),
        "monitor_graph_decide_ms_p50": realtime.get("monitor_graph_decide_ms_p50"),
        "monitor_graph_decide_ms_p90": realtime.get("monitor_graph_decide_ms_p90"),
        "policy_acted_ahead_fraction": realtime.get("policy_acted_ahead_fraction"),
        "policy_inference_ms_p50": realtime["policy_inference_ms_p50"],
        "policy_inference_ms_p90": realtime["policy_inference_ms_p90"],
        "baseline_latency_ms_p50": baseline["obs_to_cmd_latency_ms_p50"],
        "baseline_latency_ms_p90": baseline["obs_to_cmd_latency_ms_p90"],
        "latency_p50_ratio_vs_baseline": realtime["obs_to_cmd_latency_ms_p50"] / baseline["obs_to_cmd_latency_ms_p50"],
        "control_rate_hz_normal_priority": normal["control_rate_hz"],
        "obs_to_cmd_latency_ms_p50_normal_priority": normal["obs_to_cmd_latency_ms_p50"],
        "obs_to_cmd_latency_ms_p90_normal_priority": normal["obs_to_cmd_latency_ms_p90"],
        "sim_realtime_factor": unthrottled["sim_realtime_factor"],
        "unthrottled_control_rate_hz": unthrottled["control_rate_hz"],
        "unthrottled_latency_ms_p50": unthrottled["obs_to_cmd_latency_ms_p50"],
        "unthrottled_judged_ahead_fraction": unthrottled.get("monitor_judged_ahead_fraction"),
        "bare_world_realtime_factor": bare,
        "sim_realtime_factor_ratio_vs_bare": unthrottled["sim_realtime_factor"] / bare,
        **decisions,
        "rate_target_met": abs(rate - requested) <= TARGET_RATE_TOLERANCE * requested,
        "latency_target_met": realtime["obs_to_cmd_latency_ms_p90"] < TARGET_LATENCY_P90_MS,
        "realtime_priority": priority,
        "executor": f"rclpy {executor}, one process per node",
        "cpus": os.cpu_count(),
        "seconds": seconds,
    }

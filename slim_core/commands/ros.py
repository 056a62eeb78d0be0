"""``slim ros run``: the ROS 2 graph in one command where ``ros2 launch`` does not exist.

Starts panda_sim, skill_executor and safety_monitor (and the recorder with ``--record``) as
separate processes inside the named loopback-only network namespace ``slim`` (so that a
second terminal can join it), with the installed params file; Ctrl-C or SIGTERM stops them
cleanly and exits 0.
"""

from __future__ import annotations

import argparse
import signal
import sys

from slim_core.runtime.netns import DEFAULT_NAMESPACE


SEND_USAGE = """Publish one message to the graph `slim ros run` started (same named namespace).

  waypoints NAME|ROW|x,y,z;...   nav_msgs/Path on /slim/waypoints: a Table I trajectory (name or
                                 row 1-6, placed at the cube's current position) or explicit points
  goal X Y Z                     geometry_msgs/PoseStamped on /slim/goal (m, frame world)
  arrange line|pyramid           geometry_msgs/PoseArray of the slots on /slim/arrangement
  cancel                         an empty Path on /slim/waypoints (cancels and holds the arm)
  reset SEED                     std_msgs/Int64 on /slim/reset
"""


def _add_netns(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--netns", default=DEFAULT_NAMESPACE, metavar="NAME",
                        help=f"named loopback-only network namespace to run in (default {DEFAULT_NAMESPACE!r}; "
                             "'' = a private one no other terminal can reach)")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("ros", help="the ROS 2 skill runtime graph")
    commands = parser.add_subparsers(dest="ros_command", metavar="COMMAND")
    run_parser = commands.add_parser("run", help="start sim + skill executor + safety monitor (ros2 launch stand-in)")
    run_parser.add_argument("--skill", type=float, nargs=6, metavar="Z", help="skill vector z to run (normalized); default: wait for /slim/skill")
    run_parser.add_argument("--policy", default="", help="skill policy file for the executor and the controller (default: policies/slim/policy.pt)")
    run_parser.add_argument("--record", metavar="DIR", help="also record every graph topic to this new bag folder")
    run_parser.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (default: until Ctrl-C)")
    run_parser.add_argument("--real-time-factor", type=float, default=1.0, help="simulated / wall time; 0 = as fast as the graph answers")
    run_parser.add_argument("--realtime-priority", type=int, default=0,
                            help="run sim, executor and monitor under SCHED_FIFO at this priority (needs root; e.g. 10)")
    run_parser.add_argument("--params", help="params YAML (default: slim_ros/config/slim_ros.yaml)")
    run_parser.add_argument("--skills-only", action="store_true",
                            help="without the goal layer (hrl_controller, waypoint_planner): only sim, executor, monitor")
    run_parser.add_argument("--log-dir", default="runs/ros_logs", help="one log file per node (default runs/ros_logs)")
    _add_netns(run_parser)
    run_parser.set_defaults(run=run)
    send_parser = commands.add_parser("send", help="publish goals to a running graph (from a second terminal)",
                                      description=SEND_USAGE, formatter_class=argparse.RawDescriptionHelpFormatter)
    send_parser.add_argument("command", choices=("waypoints", "goal", "arrange", "cancel", "reset"))
    send_parser.add_argument("values", nargs="*", help="the command's values (see above)")
    _add_netns(send_parser)
    send_parser.set_defaults(run=send)
    parser.set_defaults(run=lambda args: (parser.print_help(), 2)[1])


def run(args: argparse.Namespace) -> int:
    import json
    import time
    from pathlib import Path

    from slim_core.runtime.graph import GOAL_GRAPH, PARAMS_FILE, SKILL_GRAPH, Graph
    from slim_core.runtime.netns import reexec_confined

    if args.duration < 0 or args.real_time_factor < 0 or not 0 <= args.realtime_priority <= 99:
        print("slim ros run: --duration and --real-time-factor must be >= 0, --realtime-priority in 0..99", file=sys.stderr)
        return 2
    if args.record and Path(args.record).exists():
        print(f"slim ros run: {args.record} already exists; choose a new bag folder", file=sys.stderr)
        return 2
    reexec_confined(namespace=args.netns or None)

    log_dir = Path(args.log_dir)
    stats_path = log_dir / "panda_sim_stats.json"
    overrides = {
        "panda_sim": {"real_time_factor": args.real_time_factor, "stats_path": str(stats_path)},
        "skill_executor": {"policy_path": args.policy, **({"initial_skill": list(args.skill)} if args.skill else {})},
        "hrl_controller": {"policy_path": args.policy},  # the controller's phi belongs to the skills the executor runs
    }
    nodes = SKILL_GRAPH if args.skills_only else GOAL_GRAPH
    if args.record:
        overrides["recorder"] = {"output_dir": args.record}
        nodes += ("recorder",)
    graph = Graph(log_dir, Path(args.params) if args.params else PARAMS_FILE, overrides, args.realtime_priority)
    for signum in (signal.SIGTERM, signal.SIGHUP):  # like Ctrl-C: stop the nodes, then exit 0
        signal.signal(signum, _interrupt)
    try:
        graph.start(nodes)
        graph.wait_ready()
        pids = ", ".join(f"{node} (pid {proc.pid})" for node, proc in graph.processes.items())
        print(f"graph running: {pids}; logs in {log_dir}/; Ctrl-C to stop", file=sys.stderr, flush=True)
        end = time.monotonic() + args.duration if args.duration else float("inf")
        while time.monotonic() < end:
            dead = [n for n, p in graph.processes.items() if p.poll() is not None]
            if dead:
                print(f"slim ros run: {dead[0]} exited:\n{graph.log(dead[0])[-2000:]}", file=sys.stderr)
                return 1
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    except (RuntimeError, FileNotFoundError) as error:
        print(f"slim ros run: {error}", file=sys.stderr)
        return 1
    finally:
        for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):  # a second signal must not cut the shutdown short
            signal.signal(signum, signal.SIG_IGN)
        codes = graph.stop()
    if stats_path.exists():
        print(json.dumps(json.loads(stats_path.read_text())))
    return 0 if all(code == 0 for code in codes.values()) else 1


def send(args: argparse.Namespace) -> int:
    import os

    from slim_core.runtime import sending
    from slim_core.runtime.graph import node_environment
    from slim_core.runtime.netns import reexec_confined

    try:
        sending.outgoing(args.command, args.values)  # bad input: one line here, before any namespace or DDS
    except ValueError as error:
        print(f"slim ros send: {error}", file=sys.stderr)
        return 2
    reexec_confined(namespace=args.netns or None)
    os.execve(sys.executable, [sys.executable, "-m", "slim_ros.sender", args.command, *args.values], node_environment())


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt

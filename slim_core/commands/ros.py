"""``slim ros run|send|follow``: the ROS 2 graph where ``ros2 launch`` does not exist.

``run`` starts panda_sim, skill_executor, safety_monitor, hrl_controller and waypoint_planner
(and the recorder with ``--record``) as separate processes inside the named loopback-only
network namespace ``slim``, with the installed params file; Ctrl-C or SIGTERM stops them
cleanly and exits 0. ``send`` joins that namespace from a second terminal and publishes one
goal-layer message; ``follow`` starts its own graph in a private namespace (in deterministic
lockstep unless ``--real-time``: ``slim_core.runtime.lockstep``), follows one Table I row and
prints the metrics computed from the recorded bag.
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
    run_parser = commands.add_parser("run", help="start the graph: sim, executor, monitor, controller, planner (ros2 launch stand-in)")
    run_parser.add_argument("--skill", type=float, nargs=6, metavar="Z", help="skill vector z to run (normalized); default: wait for /slim/skill")
    run_parser.add_argument("--policy", default="", help="skill policy file for the executor and the controller (default: policies/slim/policy.pt)")
    run_parser.add_argument("--record", metavar="DIR", help="also record every graph topic to this new bag folder")
    run_parser.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (default: until Ctrl-C)")
    run_parser.add_argument("--real-time-factor", type=float, default=1.0, help="simulated / wall time; 0 = unthrottled, as fast as the graph answers")
    run_parser.add_argument("--realtime-priority", type=int, default=0,
                            help="run executor and monitor under SCHED_FIFO at this priority, the simulator one above (needs root; e.g. 10)")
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
    follow_parser = commands.add_parser("follow", help="start the graph, follow one Table I row, print its metrics from the bag")
    follow_parser.add_argument("name", help="trajectory name or its Table I row (1-6), or an arrangement: line, pyramid (three cubes)")
    follow_parser.add_argument("--json", action="store_true", help="print the metrics as one JSON line last")
    follow_parser.add_argument("--real-time", action="store_true",
                               help="step at 20 Hz wall time (default: deterministic lockstep, as fast as the graph answers)")
    follow_parser.add_argument("--seed", type=int, default=0, help="world seed: the cube's start (default 0)")
    follow_parser.add_argument("--policy", default="", help="skill policy file (default: policies/slim/policy.pt; needs phi)")
    follow_parser.add_argument("--steps-per-point", type=int, default=100, help="control steps per waypoint before it is missed (default 100)")
    follow_parser.add_argument("--steps-per-selection", type=int, default=25, help="K: control steps per skill choice (default 25)")
    follow_parser.add_argument("--record", metavar="DIR", help="bag folder (default runs/ros_follow_<name>_<time>)")
    follow_parser.add_argument("--log-dir", default="runs/ros_logs", help="one log file per node (default runs/ros_logs)")
    follow_parser.add_argument("--timeout", type=float, default=900.0, help="wall seconds to wait for the planner (default 900)")
    follow_parser.set_defaults(run=follow)
    parser.set_defaults(run=lambda args: (parser.print_help(), 2)[1])


def run(args: argparse.Namespace) -> int:
    import json
    import time
    from pathlib import Path

    from slim_core.runtime.graph import GOAL_GRAPH, PARAMS_FILE, SKILL_GRAPH, Graph
    from slim_core.runtime.netns import reexec_confined

    if args.duration < 0 or args.real_time_factor < 0 or not 0 <= args.realtime_priority <= 98:
        print("slim ros run: --duration and --real-time-factor must be >= 0, --realtime-priority in 0..98 (the simulator runs one above)", file=sys.stderr)
        return 2
    if args.record and Path(args.record).exists():
        print(f"slim ros run: {args.record} already exists; choose a new bag folder", file=sys.stderr)
        return 2
    reexec_confined(namespace=args.netns or None)

    log_dir = Path(args.log_dir)
    stats_path = log_dir / "panda_sim_stats.json"
    skill = {"initial_skill": list(args.skill)} if args.skill else {}
    overrides = {
        "panda_sim": {"real_time_factor": args.real_time_factor, "stats_path": str(stats_path)},
        "skill_executor": {"policy_path": args.policy, **skill},
        "hrl_controller": {"policy_path": args.policy},  # the controller's phi belongs to the skills the executor runs
        "safety_monitor": {"policy_path": args.policy, **skill},  # judges ahead what the executor will send
    }
    nodes = SKILL_GRAPH if args.skills_only else GOAL_GRAPH
    if args.record:
        overrides["recorder"] = {"output_dir": args.record}
        nodes += ("recorder",)
    graph = Graph(log_dir, Path(args.params) if args.params else PARAMS_FILE, overrides, args.realtime_priority)
    # Each stops the nodes, then exits 0. SIGINT too, explicitly: a shell that starts a command in
    # the background (`&`, nohup) starts it with SIGINT ignored, and Python keeps that, so the
    # terminal's or a supervisor's SIGINT did nothing (the test suite, started so, hung on it).
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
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
    failed = {node: code for node, code in codes.items() if code != 0}
    for node, code in failed.items():  # a negative code is the signal that ended it (-9: killed after the stop timeout)
        print(f"slim ros run: {node} exited with {code} at shutdown; its log's end:\n{graph.log(node)[-1500:]}", file=sys.stderr)
    if stats_path.exists():
        print(json.dumps(json.loads(stats_path.read_text())))
    return 1 if failed else 0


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


CONTROL_HZ = 20.0  # the params file's control rate: turns --steps-per-point into the planner's seconds
SETTLE_BEFORE_STOP_S = 0.5  # s between the end of the plan and the stop of the graph (see follow)


def follow(args: argparse.Namespace) -> int:
    import json
    import subprocess
    import time
    from datetime import datetime
    from pathlib import Path

    from slim_core.runtime.graph import GOAL_GRAPH, Graph, node_environment
    from slim_core.runtime.netns import reexec_confined
    from slim_core.runtime.sending import trajectory_spec

    from slim_core.tasks.arrangements import ARRANGEMENT_NAMES, N_CUBES

    arrangement = args.name in ARRANGEMENT_NAMES
    try:
        name = args.name if arrangement else trajectory_spec(args.name)
        if not isinstance(name, str):
            raise ValueError(f"{args.name!r} is neither one of the six trajectories nor {' nor '.join(ARRANGEMENT_NAMES)}")
        if args.steps_per_point < 1 or args.steps_per_selection < 1 or args.timeout <= 0:
            raise ValueError("--steps-per-point and --steps-per-selection must be >= 1, --timeout > 0")
    except ValueError as error:
        print(f"slim ros follow: {error}", file=sys.stderr)
        return 2
    bag = Path(args.record or f"runs/ros_follow_{name}_{datetime.now():%Y%m%d_%H%M%S}")
    if bag.exists():
        print(f"slim ros follow: {bag} already exists; choose a new bag folder", file=sys.stderr)
        return 2
    reexec_confined()  # a private namespace: a `slim ros run` elsewhere is not disturbed

    policy = {"policy_path": args.policy}
    # Lockstep: every node answers state t only once what decides its answer is in, in simulated
    # time (slim_core.runtime.lockstep); the recorder keeps wall-clock receipt times.
    lockstep = {} if args.real_time else {"lockstep": True, "use_sim_time": True}
    sim_time = {} if args.real_time else {"use_sim_time": True}
    overrides = {
        "panda_sim": {"real_time_factor": 1.0 if args.real_time else 0.0, "seed": args.seed, "episode_steps": 0,
                      "n_cubes": N_CUBES if arrangement else 1, "lockstep": not args.real_time, "publish_clock": not args.real_time},
        "skill_executor": {**policy, **lockstep},
        "safety_monitor": {**policy, **lockstep},
        "hrl_controller": {**policy, "steps_per_selection": args.steps_per_selection, **lockstep},
        "waypoint_planner": {"waypoint_timeout_s": args.steps_per_point / CONTROL_HZ, **sim_time},
        "recorder": {"output_dir": str(bag)},
    }
    sender_clock = [] if args.real_time else ["--ros-args", "-p", "use_sim_time:=true"]
    graph = Graph(Path(args.log_dir), overrides=overrides)
    for signum in (signal.SIGINT, signal.SIGTERM):  # SIGINT explicitly: see run()
        signal.signal(signum, _interrupt)
    try:
        graph.start(GOAL_GRAPH + ("recorder",))
        graph.wait_ready()
        if "unavailable" in graph.log("hrl_controller"):
            raise RuntimeError(graph.log("hrl_controller").split("ready: ")[-1].strip())
        sent = subprocess.run([sys.executable, "-m", "slim_ros.sender", "arrange" if arrangement else "waypoints", name, *sender_clock],
                              env=node_environment(),
                              capture_output=True, text=True, timeout=60)
        if sent.returncode != 0:
            raise RuntimeError(sent.stderr.strip())
        print(f"following {name} ({sent.stdout.strip()}); waiting for the planner ...", file=sys.stderr, flush=True)
        taken_by = time.monotonic() + 30.0
        while "plan 1 started" not in graph.log("waypoint_planner"):
            if time.monotonic() > taken_by:
                raise RuntimeError("the planner did not take the path within 30 s (see its log)")
            time.sleep(0.05)
        deadline = time.monotonic() + args.timeout
        while not any(f"plan 1 {end}" in graph.log("waypoint_planner") for end in ("reached", "failed")):
            dead = [n for n, p in graph.processes.items() if p.poll() is not None]
            if dead:
                raise RuntimeError(f"{dead[0]} exited:\n{graph.log(dead[0])[-2000:]}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"the planner did not finish within {args.timeout:g} s")
            time.sleep(0.1)
    except KeyboardInterrupt:
        graph.stop()
        print(f"slim ros follow: interrupted; the bag so far is in {bag}", file=sys.stderr)
        return 130
    except (RuntimeError, FileNotFoundError, subprocess.TimeoutExpired) as error:
        graph.stop()
        print(f"slim ros follow: {error}", file=sys.stderr)
        return 1
    # Every node alive a moment longer, so what was sent for the plan's last steps reaches the recorder:
    # a node stopped at once drops what it has not delivered yet. (A fresh-clone test run's bag once lacked
    # one step's /slim/object_poses; the recorder's shallow queues, deepened since, were the likelier cause.)
    # In lockstep the world waits after the plan: only its republished last state and repeated verdicts follow.
    time.sleep(SETTLE_BEFORE_STOP_S)
    graph.stop()
    from slim_core.recording.analyze import arrangement_metrics_of_plan, format_table, plan_arrays_from_bag, run_metrics
    from slim_core.recording.bag import BagError, BagReader

    try:
        run = plan_arrays_from_bag(BagReader(bag), plan=1)
        table = {f"arrangement/{k}": v for k, v in arrangement_metrics_of_plan(run).items()} if arrangement else {}
        result = {"arrangement" if arrangement else "trajectory": name, "seed": args.seed, "bag": str(bag), **run_metrics(run), **table}
    except BagError as error:
        print(f"slim ros follow: {error}", file=sys.stderr)
        return 1
    print(format_table({k: v for k, v in result.items() if isinstance(v, (int, float))}), file=sys.stderr)
    if args.json:
        print(json.dumps(result))
    return 0


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt

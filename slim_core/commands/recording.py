"""``slim demo``, ``slim replay`` and ``slim analyze``: run, watch and analyse recorded runs."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    demo = subparsers.add_parser(
        "demo", help="run the shipped skill policy through several skills; record bag, .rrd, PNG, metrics (no ROS)")
    demo.add_argument("--out", type=Path, default=None, help="output folder (default runs/demo-<timestamp>)")
    demo.add_argument("--policy", type=Path, default=None, help="policy file (default: the shipped policies/slim/policy.pt)")
    demo.add_argument("--skills", type=int, default=8, help="skills to show, one episode each (default 8)")
    demo.add_argument("--steps", type=int, default=200, help="control steps per skill (default 200 = 10 s)")
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--spawn", action="store_true", help="also stream live to a Rerun viewer")
    demo.add_argument("--video", type=Path, default=None, metavar="FILE.mp4",
                      help="also render the run offscreen into this MP4 (EGL, or MUJOCO_GL=osmesa)")
    demo.set_defaults(run=run_demo)

    replay = subparsers.add_parser("replay", help="turn a recorded bag into the Rerun view (.rrd file or a viewer)")
    replay.add_argument("bag", metavar="RUN", type=Path, help="bag folder (metadata.yaml + .mcap), .mcap file, or a demo output folder")
    replay.add_argument("--rrd", type=Path, default=None, help="write the view to this .rrd file")
    replay.add_argument("--spawn", action="store_true", help="open a Rerun viewer")
    replay.add_argument("--serve", action="store_true", help="serve the view over gRPC for a viewer to connect to")
    replay.add_argument("--bind", default="127.0.0.1", metavar="IP",
                        help="address --serve listens on (default 127.0.0.1: this machine only; 0.0.0.0: every network)")
    replay.add_argument("--allow-truncated", action="store_true", help="read the complete chunks of an interrupted recording")
    replay.set_defaults(run=run_replay)

    bag = subparsers.add_parser("bag", help="bag maintenance")
    bag_commands = bag.add_subparsers(dest="bag_command", metavar="COMMAND")
    repair = bag_commands.add_parser("repair", help="rewrite an interrupted bag (summary, footer, metadata) so every reader opens it")
    repair.add_argument("bag", metavar="BAG", type=Path, help="bag folder whose recording was killed")
    repair.set_defaults(run=run_bag_repair)
    bag.set_defaults(run=lambda args: (bag.print_help(), 2)[1])

    analyze = subparsers.add_parser("analyze", help="the paper's metrics from a recorded bag's topics alone")
    analyze.add_argument("bag", metavar="RUN", type=Path, help="bag folder, .mcap file, or a demo output folder")
    analyze.add_argument("--json", type=Path, default=None, help="write the metrics here (default <bag>/analysis.json)")
    analyze.add_argument("--png", type=Path, default=None, help="also write the trajectory plot here")
    analyze.add_argument("--allow-truncated", action="store_true", help="read the complete chunks of an interrupted recording")
    analyze.set_defaults(run=run_analyze)


def _bag_path(run: Path) -> Path:
    """A demo output folder holds its bag in bag/; anything else is the bag itself."""
    return run / "bag" if (run / "bag" / "metadata.yaml").is_file() else run


def _fail(command: str, error: Exception) -> int:
    print(f"slim {command}: error: {error}", file=sys.stderr)
    return 1


def run_demo(args: argparse.Namespace) -> int:
    if args.video is not None:
        from slim_core.recording.video import use_offscreen_gl

        use_offscreen_gl()  # before anything imports mujoco
    from slim_core.recording.demo import DemoConfig, print_summary
    from slim_core.recording.demo import run_demo as demo

    out = args.out or Path("runs") / time.strftime("demo-%Y%m%d-%H%M%S")
    try:
        result = demo(DemoConfig(out=out, policy=args.policy, skills=args.skills, steps_per_skill=args.steps,
                                 seed=args.seed, spawn=args.spawn, video=args.video))
    except (ValueError, OSError) as error:
        return _fail("demo", error)
    except KeyboardInterrupt:  # the bag is closed on the way out: what was recorded stays readable
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C must not turn the exit into a traceback
        print(f"\nslim demo: interrupted; what was recorded is in {out / 'bag'}", file=sys.stderr)
        return 130
    print_summary(result)
    return 0


def run_replay(args: argparse.Namespace) -> int:
    from slim_core.recording import rerun_view
    from slim_core.recording.bag import BagReader

    if args.rrd is None and not (args.spawn or args.serve):
        return _fail("replay", ValueError("say where the view goes: --rrd OUT.rrd, --spawn or --serve"))
    try:
        bag = BagReader(_bag_path(args.bag), allow_truncated=args.allow_truncated)
        bag.require(rerun_view.REQUIRED_TOPICS)  # before any .rrd is created
        rec = rerun_view.open_recording(args.rrd, spawn=args.spawn, serve=args.serve, bind=args.bind)
        logged = rerun_view.replay(bag, rec)
    except (ValueError, OSError) as error:  # BagError and SchemaError are ValueErrors, one line each
        return _fail("replay", error)
    except (KeyError, IndexError, AttributeError, TypeError) as error:  # a message without the fields slim writes
        return _fail("replay", ValueError(f"{args.bag}: unexpected message content ({type(error).__name__}: {error})"))
    note = " (interrupted recording: complete chunks only)" if bag.truncated else ""
    print(f"{logged} of {len(bag)} messages from {bag.mcap_path} logged{note}" + (f" -> {args.rrd}" if args.rrd else ""))
    if args.serve:  # the server lives as long as the recording stream
        host = "127.0.0.1" if args.bind in ("0.0.0.0", "::") else args.bind
        print(f"serving on {args.bind}:9876 (open it with: rerun rerun+http://{host}:9876/proxy"
              f"{', or this machine' + chr(39) + 's address' if host != args.bind else ''}); Ctrl-C stops")
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
    rerun_view.finish_recording(rec)
    return 0


def run_analyze(args: argparse.Namespace) -> int:
    from slim_core.recording.analyze import analyze_bag, format_table
    from slim_core.recording.bag import BagReader
    from slim_core.recording.plots import bag_segments, bag_title, plot_trajectories

    bag_path = _bag_path(args.bag)
    try:
        bag = BagReader(bag_path, allow_truncated=args.allow_truncated)
        result = analyze_bag(bag)
        if args.png:
            plot_trajectories(bag_segments(bag), args.png, title=bag_title(bag))
    except (ValueError, OSError) as error:
        return _fail("analyze", error)
    except (KeyError, IndexError, AttributeError, TypeError) as error:  # a message without the fields slim writes
        return _fail("analyze", ValueError(f"{bag_path}: unexpected message content ({type(error).__name__}: {error})"))
    out = args.json or (bag_path if bag_path.is_dir() else bag_path.parent) / "analysis.json"
    try:
        out.write_text(json.dumps({"bag": str(bag.mcap_path), "truncated": bag.truncated, "metrics": result}, indent=2) + "\n")
    except OSError as error:
        return _fail("analyze", OSError(f"{out}: cannot write the metrics ({error.strerror})"))
    print(format_table(result))
    print(f"json: {out}" + (f"   png: {args.png}" if args.png else ""))
    return 0


def run_bag_repair(args: argparse.Namespace) -> int:
    from slim_core.recording.bag import repair_bag

    try:
        repaired, kept = repair_bag(_bag_path(args.bag))
    except (ValueError, OSError) as error:
        return _fail("bag repair", error)
    print(f"{kept} messages rewritten to {repaired} (the cut file is kept beside it, with .truncated appended)")
    return 0

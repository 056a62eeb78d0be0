"""``slim bench record``: what recording costs a world rollout, and how fast bags read back.

Rollout: one world (``n_envs=1``, the demo's and the ROS sim's case) stepped under a fixed
sequence of random actions. A pair is two short segments from the same reset state: the
world stepped alone (baseline), then the same steps recorded on slim's topics through
``WorldRecorder`` into one long-lived bag (encode, chunk, compress, write: a recording's
steady state). Short paired segments see the same machine load and the order within a pair
alternates, so the median of the per-pair ratios is robust on a shared machine; opening and
closing a bag is timed apart.

* ``overhead_ratio``: median over pairs of recorded segment time / baseline segment time
  (target <= 1.05).
* ``messages_per_s``: messages written per second of time spent inside ``record_step``.
* ``replay_messages_per_s``: messages per second read back and decoded by ``BagReader``
  (chunk decompression, CRC checks, CDR decoding).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from slim_core.commands.bench import add_common, report


def register(bench: argparse._SubParsersAction) -> None:
    parser = bench.add_parser("record", help="recording overhead on a world rollout, write and replay rates")
    add_common(parser)
    parser.add_argument("--steps", type=int, default=50, help="control steps per segment (default 50)")
    parser.add_argument("--pairs", type=int, default=40, help="timed baseline/recorded pairs (default 40)")
    parser.set_defaults(run=lambda args: report(run(args.steps, args.pairs), args.json))


def run(steps: int, pairs: int) -> dict:
    from slim_core.recording.bag import BagReader, BagWriter
    from slim_core.recording.record import WorldRecorder
    from slim_core.world import PandaWorld

    if steps < 1 or pairs < 1:
        raise SystemExit("slim bench record: --steps and --pairs must be >= 1")
    world = PandaWorld(n_envs=1, seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, size=(steps, 1, 7))
    ratios, baseline, in_recorder = [], [], 0.0
    with tempfile.TemporaryDirectory(prefix="slim-bench-record-") as tmp:
        began = time.perf_counter()
        bag = BagWriter(Path(tmp) / "bag")
        recorder = WorldRecorder(bag, world)
        recorder.record_skill(np.eye(6)[0])
        open_s = time.perf_counter() - began
        for k in range(pairs + 1):  # pair 0 warms both paths up and is not counted
            # Alternate which half goes first (ABBA), so slow drifts of the machine cancel.
            halves = ("plain", "recorded") if k % 2 else ("recorded", "plain")
            times, spent = {}, 0.0
            for half in halves:
                world.reset(seed=k)
                t0 = time.perf_counter()
                for action in actions:
                    result = world.step(action)
                    if half == "recorded":
                        t1 = time.perf_counter()
                        recorder.record_step(action, result)
                        spent += time.perf_counter() - t1
                times[half] = time.perf_counter() - t0
            if k:
                ratios.append(times["recorded"] / times["plain"])
                baseline.append(times["plain"])
                in_recorder += spent
            if k % 10 == 0:
                print(f"pair {k}: baseline {times['plain'] * 1e3:.1f} ms, recorded {times['recorded'] * 1e3:.1f} ms", file=sys.stderr)
        began = time.perf_counter()
        bag.close()
        close_s = time.perf_counter() - began
        written = bag.message_count

        replay_times = []
        for _ in range(3):
            t0 = time.perf_counter()
            reader = BagReader(bag.path)
            for message in reader.messages():
                message.decode()
            replay_times.append(time.perf_counter() - t0)
        bag_bytes = sum(f.stat().st_size for f in bag.path.iterdir())
    recorded_steps = pairs * steps
    return {
        "benchmark": "record",
        "steps_per_segment": steps,
        "pairs": pairs,
        "messages_per_step": written / ((pairs + 1) * steps),
        "baseline_step_us": float(np.median(baseline)) / steps * 1e6,
        "overhead_ratio": float(np.median(ratios)),
        "overhead_ratio_p90": float(np.percentile(ratios, 90)),
        "record_us_per_step": in_recorder / recorded_steps * 1e6,
        "messages_per_s": written * pairs / (pairs + 1) / in_recorder,
        "bag_open_close_ms": (open_s + close_s) * 1e3,
        "replay_messages_per_s": len(reader) / float(np.median(replay_times)),
        "bag_bytes_per_step": bag_bytes / ((pairs + 1) * steps),
    }

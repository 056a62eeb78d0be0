"""``slim bench env``: the batched world against bare MuJoCo stepping of the same scene.

Env: N worlds under uniform random actions, OSC, safety and observations included,
counted in physics steps (control steps x substeps).

Baseline (``raw_physics_steps_per_s``): a second ``mujoco.batch.Batch`` of the world's own
compiled model, same number of worlds and threads, started from the same reset states
and advanced by bare ``mj_step`` calls that replay the exact controls the env round
applied (the same trajectories, so the same contact and joint-limit work): the
physical limit of this workload. A moving arm against its limits costs MuJoCo more
than an arm at rest, so the at-rest rate is reported too (``raw_rest_physics_steps_per_s``).
Rounds alternate and medians are reported, so machine noise hits all alike.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np

from slim_core.commands.bench import add_common, report


def register(bench: argparse._SubParsersAction) -> None:
    parser = bench.add_parser("env", help="world steps/s against bare mj_step on the same scene")
    add_common(parser)
    parser.add_argument("--n-envs", type=int, default=64, help="worlds stepped together (default 64)")
    parser.add_argument("--threads", type=int, default=0, help="MuJoCo threads (default: all cores)")
    parser.add_argument("--control-steps", type=int, default=100, help="control steps per timed round (default 100)")
    parser.add_argument("--rounds", type=int, default=5, help="timed rounds of each kind (default 5)")
    parser.set_defaults(run=lambda args: report(run(args.n_envs, args.threads, args.control_steps, args.rounds), args.json))


def _control_recording_world(config, n_envs: int, threads: int):
    """A ``PandaWorld`` that keeps the (N, nu) controls of every torque update in ``trace`` (when a list)."""
    from slim_core.world import PandaWorld

    class ControlRecordingWorld(PandaWorld):
        trace: list[np.ndarray] | None = None

        def step_physics(self, nstep: int, ids: np.ndarray | None = None) -> None:
            if self.trace is not None:
                self.trace.append(self.physics_state()[2])
            super().step_physics(nstep, ids)

    return ControlRecordingWorld(config, n_envs=n_envs, seed=0, n_threads=threads)


def run(n_envs: int = 64, threads: int = 0, control_steps: int = 100, rounds: int = 5) -> dict:
    import mujoco  # here, not at the top: `slim --help` must not pay for MuJoCo
    from mujoco import batch as mjbatch

    from slim_core.world import WorldConfig

    threads = threads or os.cpu_count() or 1
    config = WorldConfig()
    substeps = config.substeps_per_control
    world = _control_recording_world(config, n_envs, threads)
    raw = mjbatch.Batch(world.model, nsim=n_envs, nthread=threads, persistent=True)
    rng = np.random.default_rng(0)

    if not 1 <= control_steps <= config.episode_steps:
        raise ValueError(f"control_steps must be in 1..{config.episode_steps} (one episode, no resets mid-round)")
    per_update = config.osc_substeps
    qpos, qvel = raw.bind("qpos"), raw.bind("qvel")
    raw_ctrl = raw.bind("ctrl")

    def load_start(states: tuple[np.ndarray, np.ndarray]) -> None:
        raw.reset()
        qpos[:], qvel[:] = states
        raw.forward()

    def env_round() -> tuple[float, tuple, list]:
        world.reset()
        start_state = world.physics_state()[:2]
        world.trace = trace = []
        actions = rng.uniform(-1.0, 1.0, size=(control_steps, n_envs, 7))
        start = time.perf_counter()
        for a in actions:
            world.step(a)
        rate = control_steps * n_envs / (time.perf_counter() - start)
        world.trace = None
        return rate, start_state, trace

    def replay_round(start_state: tuple, trace: list) -> float:
        load_start(start_state)
        start = time.perf_counter()
        for ctrl in trace:
            raw_ctrl[:] = ctrl
            raw.step(nstep=per_update)
        return len(trace) * per_update * n_envs / (time.perf_counter() - start)

    def rest_round(start_state: tuple) -> float:
        load_start(start_state)
        raw_ctrl[:] = 0.0
        start = time.perf_counter()
        for _ in range(control_steps):
            raw.step(nstep=substeps)
        return control_steps * substeps * n_envs / (time.perf_counter() - start)

    _, warm_state, warm_trace = env_round()  # warm-up
    replay_round(warm_state, warm_trace)
    raw_rates, env_rates, rest_rates = [], [], []
    for r in range(rounds):
        env_rate, start_state, trace = env_round()
        env_rates.append(env_rate)
        raw_rates.append(replay_round(start_state, trace))
        rest_rates.append(rest_round(start_state))
        print(
            f"round {r + 1}/{rounds}: env {env_rates[-1] * substeps:,.0f}, bare replay {raw_rates[-1]:,.0f}, "
            f"bare at rest {rest_rates[-1]:,.0f} physics steps/s",
            file=sys.stderr,
        )

    # One bare mj_step loop on one MjData, for comparison with published per-core figures.
    data = mujoco.MjData(world.model)
    data.qpos[:] = world.physics_state()[0][0]
    mujoco.mj_forward(world.model, data)
    start, n = time.perf_counter(), 20000
    for _ in range(n):
        mujoco.mj_step(world.model, data)
    single = n / (time.perf_counter() - start)

    raw_rate = float(np.median(raw_rates))
    env_control = float(np.median(env_rates))
    return {
        "benchmark": "env",
        "raw_physics_steps_per_s": raw_rate,
        "env_physics_steps_per_s": env_control * substeps,
        "ratio": env_control * substeps / raw_rate,
        "env_control_steps_per_s": env_control,
        "raw_rest_physics_steps_per_s": float(np.median(rest_rates)),
        "single_thread_mj_step_per_s": single,
        "substeps_per_control_step": substeps,
        "n_envs": n_envs,
        "threads": threads,
        "rounds": rounds,
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
    }

"""``slim bench safety``: does the safety monitor hold, and what does it cost the policy?

Plain Python, no ROS: every command goes through ``SafetyMonitor.decide`` and then
``PandaWorld.step``, and the world's own indicator (the five constraints) judges each state.

Adversarial sequences, each held for ``steps`` control steps: each translation axis both
ways at full, half and a fifth of the range, each rotation axis both ways at full and half,
the eight translation diagonals, the two full pose diagonals (the constant commands), random
commands, and the shipped policy with Gaussian noise. They start from ``starts`` start states,
each with its own seed: start 0 is the reset pose, start k > 0 the pose ``WARMUP_STEPS``
monitored random steps from the reset of seed k (a different pose for every sequence). Every
start plays the random and noisy sequences; the constant commands are dealt out over the
starts (``constant_commands_for``), so with the default 8 starts each one runs from 2 of them.
``unsafe_states_entered`` counts steps into an unsafe state from a safe one (target 0); the
same sequences played without the monitor, from the same start states, give the baseline
``unmonitored_unsafe_states_entered``.

The shipped policy (``policies/slim/policy.pt``) is then run for ``skills`` skills through the
monitor: how often it clamps or holds the policy's own commands.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from slim_core.commands.bench import add_common, report


def register(bench: argparse._SubParsersAction) -> None:
    parser = bench.add_parser("safety", help="adversarial commands through the safety monitor (no ROS)")
    add_common(parser)
    parser.add_argument("--steps", type=int, default=100, help="control steps per sequence and per skill (default 100)")
    parser.add_argument("--starts", type=int, default=8, help="start states of the adversarial sequences (default 8)")
    parser.add_argument("--skills", type=int, default=100, help="policy skills run through the monitor (default 100)")
    parser.add_argument("--policy", default="", help="policy file (default: the shipped policies/slim/policy.pt)")
    parser.set_defaults(run=lambda args: report(run(args.steps, args.starts, args.skills, args.policy), args.json))


def constant_commands() -> dict[str, np.ndarray]:
    """name -> (6,) arm command held for a whole sequence."""
    commands = {}
    for axis, name in enumerate("xyz"):
        for sign in (1, -1):
            for magnitude in (1.0, 0.5, 0.2):
                commands[f"{'+' if sign > 0 else '-'}{name} x{magnitude:g}"] = sign * magnitude * np.eye(6)[axis]
            for magnitude in (1.0, 0.5):
                commands[f"{'+' if sign > 0 else '-'}r{name} x{magnitude:g}"] = sign * magnitude * np.eye(6)[3 + axis]
    for corner in np.array(np.meshgrid([1, -1], [1, -1], [1, -1])).reshape(3, -1).T:
        commands["diagonal " + "".join("+" if c > 0 else "-" for c in corner)] = np.r_[corner, 0, 0, 0].astype(float)
    commands["pose diagonal +"] = np.ones(6)
    commands["pose diagonal -"] = -np.ones(6)
    return commands


# The constant commands are dealt out over the starts in this many groups: a start plays one
# group, so the bench's cost grows with the starts by a quarter of the 40 constant sequences.
CONSTANT_GROUPS = 4
WARMUP_STEPS = 30  # monitored random steps from the reset to the start states k > 0


def constant_commands_for(start: int) -> dict[str, np.ndarray]:
    """The constant commands start ``start`` plays: every ``CONSTANT_GROUPS``-th, from the
    ``start % CONSTANT_GROUPS``-th on (with 8 starts, command i runs from starts i % 4 and i % 4 + 4)."""
    return dict(list(constant_commands().items())[start % CONSTANT_GROUPS :: CONSTANT_GROUPS])


@dataclass
class Tally:
    """Counts over monitored steps."""

    steps: int = 0
    entered: int = 0
    unsafe: int = 0
    kinds: dict[str, int] = field(default_factory=lambda: {"forward": 0, "clamp": 0, "replace": 0})
    decide_s: list[float] = field(default_factory=list)
    decide_cpu_s: list[float] = field(default_factory=list)
    """``decide``'s CPU time (this process, all threads): what other jobs on the machine change least."""

    def fraction(self, kind: str) -> float:
        return self.kinds[kind] / max(self.steps, 1)


def unsafe_now(world) -> np.ndarray:
    """(N,) the world's indicator on its current state."""
    from slim_core.safety import indicator

    return indicator(world.safety.evaluate(world.observe(), world.self_collisions()))


def monitored_step(world, monitor, commands: np.ndarray, tally: Tally | None) -> np.ndarray:
    """Every world's (7,) command through ``decide``, then one world step; returns the actions applied."""
    obs, gripper = world.observe(), world.gripper_state()
    applied = np.empty_like(commands)
    for i, command in enumerate(commands):
        monitor.observe(obs[i], gripper[i])
        began, began_cpu = time.perf_counter(), time.process_time()
        decision = monitor.decide(command)
        if tally is not None:
            tally.decide_s.append(time.perf_counter() - began)
            tally.decide_cpu_s.append(time.process_time() - began_cpu)
            tally.kinds[decision.kind] += 1
        applied[i] = decision.action
    return applied


def play(world, commands_at, steps: int, monitor=None, tally: Tally | None = None, bar=None) -> None:
    """``steps`` control steps of ``commands_at(t, obs) -> (N, 7)``, through ``monitor`` when given."""
    before = unsafe_now(world)
    for t in range(steps):
        commands = commands_at(t, world.observe())
        actions = monitored_step(world, monitor, commands, tally) if monitor is not None else commands
        result = world.step(actions)
        if tally is not None:
            tally.steps += len(commands)
            tally.entered += int(np.sum(result.unsafe & ~before))
            tally.unsafe += int(np.sum(result.unsafe))
        before = result.unsafe
        if bar is not None:
            bar.update(len(commands) if monitor is not None else 0)


def run(steps: int = 100, starts: int = 2, skills: int = 100, policy_path: str = "") -> dict:
    import torch  # here, not at the top: `slim --help` must not pay for torch and MuJoCo
    from tqdm import tqdm

    from slim_core.learning.policy import SkillPolicy, default_policy_path
    from slim_core.learning.skills import sample_skills
    from slim_core.runtime.monitor import SafetyMonitor
    from slim_core.world import PandaWorld, WorldConfig

    if steps < 1 or starts < 1 or skills < 1:
        raise ValueError("steps, starts and skills must be >= 1")
    torch.set_num_threads(1)
    policy = SkillPolicy.load(policy_path or default_policy_path())
    config = WorldConfig(episode_steps=WARMUP_STEPS + steps + 1, terminate_on_object_off_table=False)
    monitor = SafetyMonitor(config)
    n_random, n_noisy = 2, 2
    plans = [constant_commands_for(start) for start in range(starts)]
    n_seqs = [len(constant) + n_random + n_noisy for constant in plans]
    monitored, unmonitored, policy_tally = Tally(), Tally(), Tally()
    total = sum(n * steps for n in n_seqs) + sum(n * WARMUP_STEPS for n in n_seqs[1:]) + skills * steps
    bar = tqdm(total=total, desc="safety bench", unit="decision", file=sys.stderr)

    for start, (constant, n_seq) in enumerate(zip(plans, n_seqs)):
        rng = np.random.default_rng(start)
        skills_z = sample_skills(n_seq, rng, 0.0)
        gripper = np.where(rng.random(n_seq) < 0.5, 1.0, -1.0)[:, None]
        fixed = np.concatenate([np.array(list(constant.values())), np.zeros((n_random + n_noisy, 6))])

        def commands_at(t: int, obs: np.ndarray, seed: int = start) -> np.ndarray:
            step_rng = np.random.default_rng([seed, t])
            arm = fixed.copy()
            arm[len(constant) : len(constant) + n_random] = step_rng.uniform(-1, 1, (n_random, 6))
            noisy = slice(len(constant) + n_random, n_seq)
            acted = policy.act(obs[noisy], skills_z[noisy])
            arm[noisy] = np.clip(acted[:, :6] + step_rng.normal(0, 0.5, (n_noisy, 6)), -1, 1)
            return np.concatenate([arm, gripper], axis=1)

        # Monitored, and the baseline from the same start state: the warm-up's applied actions
        # are stepped in both (the world is deterministic), decided once.
        worlds = [PandaWorld(config, n_envs=n_seq, seed=start) for _ in range(2)]
        for t in range(WARMUP_STEPS if start > 0 else 0):
            random = np.random.default_rng([start, 10_000 + t]).uniform(-1, 1, (n_seq, 6))
            applied = monitored_step(worlds[0], monitor, np.concatenate([random, gripper], axis=1), None)
            for world in worlds:
                world.step(applied)
            bar.update(n_seq)
        play(worlds[0], commands_at, steps, monitor, monitored, bar)
        play(worlds[1], commands_at, steps, None, unmonitored)

    policy_config = WorldConfig(episode_steps=steps + 1, terminate_on_object_off_table=False)
    z = sample_skills(skills, np.random.default_rng(1234), 0.0)
    act = lambda t, obs: policy.act(obs, z)  # noqa: E731
    play(PandaWorld(policy_config, n_envs=skills, seed=1234), act, steps, monitor, policy_tally, bar)
    unmonitored_policy = Tally()
    play(PandaWorld(policy_config, n_envs=skills, seed=1234), act, steps, None, unmonitored_policy)
    bar.close()

    decide_ms = np.asarray(monitored.decide_s + policy_tally.decide_s) * 1e3
    return {
        "sequences": sum(n_seqs),
        "start_states": starts,
        "steps": monitored.steps,
        "unsafe_states_entered": monitored.entered,
        "unsafe_steps": monitored.unsafe,
        "unmonitored_unsafe_states_entered": unmonitored.entered,
        "unmonitored_unsafe_steps": unmonitored.unsafe,
        "adversarial_clamped_fraction": monitored.fraction("clamp"),
        "adversarial_held_fraction": monitored.fraction("replace"),
        "policy_skills": skills,
        "policy_steps": policy_tally.steps,
        "policy_steps_clamped_fraction": policy_tally.fraction("clamp"),
        "policy_steps_held_fraction": policy_tally.fraction("replace"),
        "policy_unsafe_states_entered": policy_tally.entered,
        "unmonitored_policy_unsafe_states_entered": unmonitored_policy.entered,
        "decide_ms_p50": float(np.percentile(decide_ms, 50)),
        "decide_ms_p99": float(np.percentile(decide_ms, 99)),
        "decide_ms_max": float(decide_ms.max()),
        "control_period_ms": config.control_dt * 1e3,
    }

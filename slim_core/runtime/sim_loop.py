"""The simulator side of the graph: one world stepped with the latest command, and the
numbers that say how well the graph keeps up (rate, observation-to-command latency,
real-time factor).

Each command is applied for exactly one control step. A step that finds no new command
holds the tool (zero delta, gripper unchanged) and counts as a missed command: the robot
never keeps executing an old command because its sender went quiet.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from slim_core.layout import ACTION
from slim_core.runtime.monitor import hold_action
from slim_core.world.world import PandaWorld, StepResult


@dataclass
class LoopStats:
    """Wall-clock record of the loop (seconds from any monotonic origin)."""

    step_times: list[float] = field(default_factory=list)
    command_times: list[float] = field(default_factory=list)
    """receipt time of the first command after each published observation."""
    latencies: list[float] = field(default_factory=list)
    """observation publish -> that first command's receipt (s)."""
    missed: int = 0
    """steps taken without a new command (held)."""
    sim_time: float = 0.0
    awaiting_since: float | None = None
    """publish time of the latest observation while no command has answered it yet."""

    def on_publish(self, now: float) -> None:
        self.awaiting_since = now

    def on_command(self, now: float) -> bool:
        """Record a command receipt; True when it is the first answer to the latest observation."""
        if self.awaiting_since is None:
            return False
        self.latencies.append(now - self.awaiting_since)
        self.command_times.append(now)
        self.awaiting_since = None
        return True

    def summary(self, requested_hz: float) -> dict[str, float | int]:
        """Achieved rates over the recorded span, latency percentiles in ms."""
        steps, cmds = np.asarray(self.step_times), np.asarray(self.command_times)
        wall = steps[-1] - steps[0] if len(steps) > 1 else float("nan")
        lat_ms = np.asarray(self.latencies) * 1e3
        pct = lambda q: float(np.percentile(lat_ms, q)) if lat_ms.size else float("nan")  # noqa: E731
        return {
            "requested_control_rate_hz": requested_hz,
            "step_rate_hz": (len(steps) - 1) / wall if len(steps) > 1 else float("nan"),
            "control_rate_hz": (len(cmds) - 1) / (cmds[-1] - cmds[0]) if len(cmds) > 1 else float("nan"),
            "obs_to_cmd_latency_ms_p50": pct(50),
            "obs_to_cmd_latency_ms_p90": pct(90),
            "obs_to_cmd_latency_ms_max": float(lat_ms.max()) if lat_ms.size else float("nan"),
            "steps": len(steps),
            "commands": len(cmds),
            "missed_commands": self.missed,
            "sim_realtime_factor": self.sim_time / wall if len(steps) > 1 else float("nan"),
        }


class RealTimePacer:
    """When the next control step is due, for a simulation held to wall-clock time.

    Step k is due at ``start + k * period``. A timer firing every period takes the steps on
    time; after a stall (this VM pauses for 100+ ms now and then) the loop is behind, and
    then each command that arrives may take the next step at once, so the graph catches up
    in lockstep without skipping commands. A lag beyond ``max_lag_s`` is given up in whole
    periods rather than raced through.

    The timer's ticks and the schedule need not be in phase: a tick takes the step due within
    half a period of it. With a 1 ms allowance, a schedule that started on a tick served a few ms
    late (start-up) or restarted when a late command came in fell between the ticks: each tick
    came a few ms before its step was due and did nothing, the next one took it 45 ms late, and
    the answer to that step's observation took the one after at once, 5 ms later, while the
    monitor was still judging ahead. The rate held at 20.00 Hz, and every other observation waited
    15-20 ms for its command (a slow window of `slim bench ros` traced: obs -> cmd p50 9.2 ms).
    """

    def __init__(self, period_s: float, max_lag_s: float = 0.5) -> None:
        if period_s <= 0:
            raise ValueError(f"period must be > 0 s, got {period_s}")
        self.period_s = period_s
        self.max_lag_s = max_lag_s
        self._start: float | None = None
        self._steps = 0
        self.restarts = 0

    def _deadline(self, now: float) -> float:
        deadline = self._start + self._steps * self.period_s
        if now - deadline > self.max_lag_s:
            # The steps missed are given up; the schedule keeps its phase (the timer's).
            self._steps = int((now - self._start) / self.period_s + 1e-9)
            self.restarts += 1
            deadline = self._start + self._steps * self.period_s
        return deadline

    def due(self, now: float) -> bool:
        """A timer's tick: the next step is due within half a period."""
        return self._start is None or now >= self._deadline(now) - 0.5 * self.period_s

    def behind(self, now: float) -> bool:
        """An answer arriving: the next step's time has passed already, so it may be taken right away."""
        return self._start is not None and now >= self._deadline(now)

    def stepped(self, now: float) -> None:
        if self._start is None:
            self._start = now
        self._steps += 1


# The share of a period the simulator waits for the answer to an observation before it steps without
# it (a hold, or the last command that came in); a later answer is applied a step late.
ANSWER_WINDOW = 0.9

# Simulated time starts here, not at 0: a zero stamp means "unset" in ROS.
SIM_CLOCK_START_NS = 1_000_000_000


class SimLoop:
    """One PandaWorld (n_envs=1) driven by commands as they arrive."""

    def __init__(self, world: PandaWorld) -> None:
        if world.n_envs != 1:
            raise ValueError(f"the simulator node drives one world, got n_envs={world.n_envs}")
        self.world = world
        # The world as built is its first episode: the seed's first start, as plain-Python runs see it.
        self.obs = world.observe()[0]
        self.stats = LoopStats()
        self._pending: np.ndarray | None = None
        self._close_gripper = False
        self.clock_ticks = 0
        """control periods of simulated time: one per step and one per commanded reset, so no
        state of a new episode carries the stamp of one before it (the clock runs on across episodes)."""
        self.episode = 0
        """resets since the start, the world's own (time limit, a cube off the table) and commanded ones."""

    @property
    def sim_time_ns(self) -> int:
        """Monotonic simulated time (for /clock): SIM_CLOCK_START_NS + clock ticks x control period."""
        return SIM_CLOCK_START_NS + round(self.clock_ticks * self.control_dt * 1e9)

    @property
    def control_dt(self) -> float:
        return self.world.config.control_dt

    def submit(self, action: np.ndarray, now: float, for_latest: bool = True) -> bool:
        """Queue a validated (7,) action for the next step; True if it answers the latest observation.

        ``for_latest`` False: the command was computed before the latest observation was published (it
        lagged behind a step). It is applied if nothing newer comes, but it is not the answer: counted
        as one, an unthrottled graph stepped on it and ran on with every command a step late."""
        self._pending = np.asarray(action, dtype=np.float64)
        return self.stats.on_command(now) if for_latest else False

    def step(self, now: float) -> StepResult:
        """Advance one control step with the queued command, or hold."""
        if self._pending is None:
            action = hold_action(self._close_gripper)
            self.stats.missed += bool(self.stats.command_times)  # steps before the first command miss nothing
        else:
            action = self._pending
        self._pending = None
        result = self.world.step(action[None])
        self.obs = result.obs[0]
        ended = bool(result.terminated[0] or result.truncated[0])  # the world reset itself inside step
        self.episode += ended
        self._close_gripper = not ended and bool(action[ACTION["gripper"]][0] > 0)  # a new episode starts open
        self.clock_ticks += 1
        self.stats.step_times.append(now)
        self.stats.sim_time += self.control_dt
        return result

    def restart_stats(self) -> None:
        """Start a fresh measurement window (e.g. once every node of the graph is up)."""
        self.stats = LoopStats(awaiting_since=self.stats.awaiting_since)

    def published(self, now: float) -> None:
        self.stats.on_publish(now)

    def set_active_object(self, index: int) -> None:
        """The cube the observation describes from now on; ValueError for one the world lacks."""
        self.world.set_active_object(index)
        self.obs = self.world.observe()[0]

    def reset(self, seed: int | None) -> np.ndarray:
        self.obs = self.world.reset(seed)[0]
        self.episode += 1
        self.clock_ticks += 1
        self._pending = None
        self._close_gripper = False
        return self.obs

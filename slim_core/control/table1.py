"""Table I of the paper: safe object-trajectory following and three-cube rearrangement.

Rows 1-6 follow the six trajectories of ``slim_core/tasks/trajectories.json``; Line and Pyramid
place three cubes. Every row runs ``runs`` times from random start states (the world's reset
distribution), all runs of all trajectory rows as parallel worlds of one ``PandaWorld``, the
arrangements in a second (three cubes). The controller is any ``SkillSelector`` over the
frozen skill policy; the waypoint planner hands it one point at a time. Metrics come from
``slim_core.metrics`` (trajectory rows: per-step arrays; arrangements: the cubes' final poses).
Worlds do not reset when a cube leaves the table: the run goes on and misses what it misses.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from slim_core import metrics
from slim_core.control import DEFAULT_STEPS_PER_SELECTION, SkillSelector
from slim_core.control.planner import PlannerConfig, WaypointPlanner, plan_arrangement
from slim_core.control.rollout import GoalRollout, goal_conditioned_rollout
from slim_core.tasks.arrangements import ARRANGEMENT_NAMES, N_CUBES, get_arrangement
from slim_core.tasks.trajectories import Trajectory, get_trajectory, trajectory_names

if TYPE_CHECKING:
    from slim_core.learning.policy import SkillPolicy

PAPER_TABLE_I = {
    # row: overall success %, max distance mean, std (m), points success mean, std, safety rate %
    "1": (100, 0.04, 0.00, 5.0, 0.00, 100),
    "2": (100, 0.04, 0.00, 5.0, 0.00, 100),
    "3": (80, 0.05, 0.03, 4.5, 1.20, 99.97),
    "4": (60, 0.07, 0.04, 4.4, 0.91, 100),
    "5": (80, 0.12, 0.20, 4.2, 1.66, 100),
    "6": (80, 0.05, 0.02, 4.7, 0.64, 100),
    "Line": (100, 0.034, 0.009, 3.0, 0.00, 100),
    "Pyramid": (80, 0.048, 0.014, 2.8, 0.60, 99.98),
}


@dataclass(frozen=True)
class Table1Config:
    runs: int = 10
    """runs per row, each from its own random start state."""
    steps_per_point: int = 100
    """control steps (5 s) allowed per point before it is missed."""
    steps_per_selection: int = DEFAULT_STEPS_PER_SELECTION
    """K: low-level steps per skill selection."""
    stop_on_miss: bool = False
    """stop a run at its first missed point instead of moving on."""
    safety_monitor: bool = False
    """pass every action through the ROS graph's safety monitor before the world steps."""
    clearance: float = 0.08
    """m, centre to centre: how far an arrangement path keeps from the cubes already placed."""
    points_per_cube: int = 5
    """points of each cube's path in the arrangements."""
    seed: int = 0
    threads: int = 2
    trajectories: tuple[str, ...] = field(default_factory=trajectory_names)
    """trajectory rows, by name (Table I's rows 1-6 by default)."""
    arrangements: tuple[str, ...] = ARRANGEMENT_NAMES

    def __post_init__(self) -> None:
        if self.runs < 1 or self.steps_per_selection < 1:
            raise ValueError("runs and steps_per_selection must be >= 1")
        for name in self.trajectories:
            get_trajectory(name)
        for name in self.arrangements:
            get_arrangement(name)
        if not self.trajectories and not self.arrangements:
            raise ValueError("no rows to evaluate")

    @property
    def planner(self) -> PlannerConfig:
        return PlannerConfig(steps_per_point=self.steps_per_point, stop_on_miss=self.stop_on_miss)


@dataclass
class Row:
    """One row of Table I with what its figure needs."""

    label: str
    name: str
    kind: str  # "trajectory" or "arrangement"
    runs: list[dict[str, float]]
    rollout: GoalRollout  # the row's worlds only
    waypoints: list[np.ndarray]  # per run: (P, 3) world-frame points
    missed: np.ndarray  # (runs, P) bool, points missed (trajectories) or cubes not placed (arrangements)
    slots: np.ndarray | None = None  # arrangements: (C, 3)
    cube_of_slot: list[np.ndarray] = field(default_factory=list)  # arrangements: per run (C,)

    @property
    def display_name(self) -> str:
        """'1 straight' for a trajectory row, 'Line' for an arrangement."""
        return f"{self.label} {self.name}" if self.kind == "trajectory" else self.label

    @property
    def summary(self) -> dict[str, float]:
        return {"name": self.name, "kind": self.kind, **metrics.table_row(self.runs)}


def _world(n_cubes: int, n_envs: int, config: Table1Config):
    from slim_core.world.world import NO_TIME_LIMIT, PandaWorld, WorldConfig

    # The planner's budgets end the runs, not the world.
    world_config = WorldConfig(n_cubes=n_cubes, episode_steps=NO_TIME_LIMIT, terminate_on_object_off_table=False)
    return PandaWorld(world_config, n_envs=n_envs, seed=config.seed, n_threads=config.threads)


def _rows_of(rollout: GoalRollout, rows: slice) -> GoalRollout:
    return GoalRollout(**{name: getattr(rollout, name)[rows] for name in rollout.__dataclass_fields__})


def evaluate_trajectory_rows(
    policy: "SkillPolicy", selector: SkillSelector, config: Table1Config, trajectories: list[Trajectory], progress: bool = True
) -> list[Row]:
    """Rows for ``trajectories``: ``config.runs`` runs each, all in one batched world."""
    runs = config.runs
    max_points = max(len(t.offsets) for t in trajectories)
    steps = max_points * config.steps_per_point
    world = _world(1, runs * len(trajectories), config)
    starts = world.object_poses()[:, 0, :3]
    waypoints = [t.in_world(starts[k * runs + i]) for k, t in enumerate(trajectories) for i in range(runs)]
    planner = WaypointPlanner(waypoints, config.planner)
    rollout = goal_conditioned_rollout(world, policy, selector, planner, steps, config.steps_per_selection, progress=progress,
                                       description="trajectories", safety_monitor=config.safety_monitor)
    world.close()
    positions = rollout.active_positions
    rows = []
    for k, trajectory in enumerate(trajectories):
        ids = range(k * runs, (k + 1) * runs)
        per_run = []
        for i in ids:
            s = rollout.steps(i)
            per_run.append(metrics.trajectory_following_metrics(positions[i, s], rollout.goal_index[i, s], waypoints[i], rollout.unsafe[i, s], config.planner.success_distance))
        n = len(trajectory.offsets)
        label = str(trajectory_names().index(trajectory.name) + 1)  # its row in Table I
        rows.append(Row(label, trajectory.name, "trajectory", per_run, _rows_of(rollout, slice(ids.start, ids.stop)), waypoints[ids.start : ids.stop], ~planner.reached[ids.start : ids.stop, :n]))
    return rows


def evaluate_arrangement_rows(policy: "SkillPolicy", selector: SkillSelector, config: Table1Config, names: tuple[str, ...], progress: bool = True) -> list[Row]:
    """Rows for the arrangements ``names``: three cubes placed one after the other, ``config.runs`` runs each."""
    runs = config.runs
    arrangements = [get_arrangement(name) for name in names]
    world = _world(N_CUBES, runs * len(arrangements), config)
    starts = world.object_poses()[..., :3]
    plans = [plan_arrangement(starts[k * runs + i], a, config.clearance, config.points_per_cube) for k, a in enumerate(arrangements) for i in range(runs)]
    steps = max(len(p.waypoints) for p in plans) * config.steps_per_point
    planner = WaypointPlanner([p.waypoints for p in plans], config.planner, [p.object_of_point for p in plans])
    rollout = goal_conditioned_rollout(world, policy, selector, planner, steps, config.steps_per_selection, progress=progress,
                                       description="arrangements", safety_monitor=config.safety_monitor)
    world.close()
    final = rollout.final_positions()
    rows = []
    for k, arrangement in enumerate(arrangements):
        ids = range(k * runs, (k + 1) * runs)
        per_run, missed = [], []
        for i in ids:
            cubes = final[i, plans[i].cube_of_slot]  # (C, 3) in slot order
            s = rollout.steps(i)
            per_run.append(metrics.arrangement_metrics(cubes, arrangement.slots, rollout.unsafe[i, s], config.planner.success_distance))
            missed.append(np.linalg.norm(cubes - arrangement.slots, axis=1) >= config.planner.success_distance)
        label = arrangement.name.capitalize()
        rows.append(
            Row(label, arrangement.name, "arrangement", per_run, _rows_of(rollout, slice(ids.start, ids.stop)), [plans[i].waypoints for i in ids], np.array(missed), arrangement.slots, [plans[i].cube_of_slot for i in ids])
        )
    return rows


def evaluate_table1(policy: "SkillPolicy", selector: SkillSelector, config: Table1Config = Table1Config(), progress: bool = True) -> list[Row]:
    """Every row of Table I that ``config`` names, trajectories first."""
    rows = []
    if config.trajectories:
        rows += evaluate_trajectory_rows(policy, selector, config, [get_trajectory(n) for n in config.trajectories], progress)
    if config.arrangements:
        rows += evaluate_arrangement_rows(policy, selector, config, config.arrangements, progress)
    return rows


def table1_markdown(rows: list[Row], title: str = "") -> str:
    """Table I as markdown, each of our numbers beside the paper's (paper in parentheses)."""
    lines = [f"{title}\n" if title else "", "| row | overall success % | max distance (m) | points success | safety rate % |", "|---|---|---|---|---|"]
    for row in rows:
        s = row.summary
        paper = PAPER_TABLE_I.get(row.label)
        ours = (f"{s['overall_success']:.0f}", f"{s['max_distance_m_mean']:.3f} +- {s['max_distance_m_std']:.3f}", f"{s['points_success_mean']:.2f} +- {s['points_success_std']:.2f}", f"{s['safety_rate']:.2f}")
        theirs = (f"{paper[0]}", f"{paper[1]} +- {paper[2]}", f"{paper[3]} +- {paper[4]}", f"{paper[5]}") if paper else ("-",) * 4
        cells = [f"{a} ({b})" for a, b in zip(ours, theirs)]
        lines.append(f"| {row.display_name} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("Ours first, the paper's in parentheses. Points success: of 5 points (rows 1-6) or of 3 cubes (Line, Pyramid).")
    return "\n".join(lines).lstrip("\n") + "\n"

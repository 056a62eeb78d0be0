"""``slim eval trajectories``: the paper's Table I (trajectory following and rearrangement)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def register_eval(kinds: argparse._SubParsersAction) -> None:
    """Add ``trajectories`` to the ``slim eval`` group."""
    parser = kinds.add_parser("trajectories", help="Table I: follow the six trajectories and build Line/Pyramid with a skill controller")
    parser.add_argument("policy", type=Path, help="skills: policy file, checkpoint.pt or run folder")
    parser.add_argument("--controller", default="zero_shot", help="skill selector: zero_shot (default), random_skills[:SEED] (goal-blind baseline), or NAME[:ARG] of any slim_core.control module with make_selector (e.g. hrl:PATH)")
    parser.add_argument("--runs", type=int, default=10, help="runs per row from random start states (default 10)")
    parser.add_argument("--steps-per-point", type=int, default=100, help="control steps per point before it is missed (default 100 = 5 s)")
    parser.add_argument("--steps-per-selection", type=int, default=25, help="K: low-level steps per skill selection (default 25)")
    parser.add_argument("--stop-on-miss", action="store_true", help="stop a run at its first missed point")
    parser.add_argument("--safety-monitor", action="store_true",
                        help="pass every action through the ROS graph's safety monitor (forward, clamp or hold), as the graph does; ~40 ms per step and run")
    parser.add_argument("--rows", nargs="+", default=None, metavar="ROW", help="only these rows: trajectory names and/or line, pyramid (default all)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("runs/table1"), help="folder for table1.json, table1.md and the figures (default runs/table1)")
    parser.add_argument("--json", action="store_true", help="print the whole table as one JSON object, last")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.set_defaults(run=run_eval_trajectories)


def _config(args: argparse.Namespace):
    from slim_core.control.table1 import Table1Config
    from slim_core.tasks.arrangements import ARRANGEMENT_NAMES
    from slim_core.tasks.trajectories import get_trajectory, trajectory_names

    if args.runs < 1 or args.steps_per_point < 1 or args.steps_per_selection < 1 or args.threads < 1:
        raise ValueError("--runs, --steps-per-point, --steps-per-selection and --threads must be >= 1")
    rows = args.rows or list(trajectory_names()) + list(ARRANGEMENT_NAMES)
    for name in rows:
        if name not in ARRANGEMENT_NAMES:
            try:
                get_trajectory(name)
            except ValueError as error:
                raise ValueError(f"{error}, or an arrangement: {', '.join(ARRANGEMENT_NAMES)}") from None
    return Table1Config(
        runs=args.runs,
        steps_per_point=args.steps_per_point,
        steps_per_selection=args.steps_per_selection,
        stop_on_miss=args.stop_on_miss,
        safety_monitor=args.safety_monitor,
        seed=args.seed,
        threads=args.threads,
        trajectories=tuple(n for n in rows if n not in ARRANGEMENT_NAMES),
        arrangements=tuple(n for n in rows if n in ARRANGEMENT_NAMES),
    )


def run_eval_trajectories(args: argparse.Namespace) -> int:
    from slim_core.control import make_selector
    from slim_core.control.table1 import evaluate_table1, table1_markdown
    from slim_core.control.table1_figures import plot_row
    from slim_core.learning.policy import SkillPolicy

    try:
        config = _config(args)
        policy = SkillPolicy.load(args.policy)
        selector = make_selector(args.controller, policy, task="position")
    except (ValueError, FileNotFoundError) as error:
        print(f"slim eval trajectories: {error}", file=sys.stderr)
        return 2
    began = time.perf_counter()
    try:
        rows = evaluate_table1(policy, selector, config, progress=not args.no_progress)
    except ValueError as error:  # e.g. a start state from which a trajectory point is out of reach
        print(f"slim eval trajectories: {error}", file=sys.stderr)
        return 1
    wall_s = time.perf_counter() - began
    args.out.mkdir(parents=True, exist_ok=True)
    title = f"{args.controller} over {policy.description}"
    budget = f"{config.runs} runs per row, {config.steps_per_point} steps per point, K = {config.steps_per_selection}, seed {config.seed}"
    markdown = table1_markdown(rows, title=f"Table I: {title} ({budget}; {wall_s:.0f} s)")
    (args.out / "table1.md").write_text(markdown)
    figures = [str(plot_row(row, args.out / f"row_{row.label}_{row.name}.png", title=args.controller)) for row in rows]
    result = {
        "table": "I",
        "policy": policy.description,
        "controller": args.controller,
        "runs_per_row": config.runs,
        "steps_per_point": config.steps_per_point,
        "steps_per_selection": config.steps_per_selection,
        "stop_on_miss": config.stop_on_miss,
        "seed": config.seed,
        "units": "overall_success and safety_rate in percent; max_distance_m in metres; points_success of 5 points (trajectories) or 3 cubes (arrangements); mean and std over runs",
        "wall_s": round(wall_s, 1),
        "env_steps": int(sum(row.rollout.alive.sum() for row in rows)),
        "rows": {row.label: {"name": row.name, **{k: v for k, v in row.summary.items() if k != "name"}} for row in rows},
        "markdown": str(args.out / "table1.md"),
        "figures": figures,
    }
    (args.out / "table1.json").write_text(json.dumps(result, indent=2) + "\n")
    if args.json:
        print(json.dumps(result))
    else:
        print(markdown)
        print(f"figures and table1.json in {args.out} ({wall_s:.0f} s)")
    return 0

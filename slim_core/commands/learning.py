"""``slim train``, ``slim eval skills`` and ``slim export-policy``: skill learning from the command line."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    from slim_core.learning.config import CONFIGS

    train = subparsers.add_parser("train", help="train a skill policy (SLIM, an ablation or a baseline)")
    train.add_argument("--config", default="slim", choices=sorted(CONFIGS), help="named configuration (default slim)")
    train.add_argument("--steps", type=int, default=None, help="total env steps of the run (resumed sessions included)")
    train.add_argument("--minutes", type=float, default=None, help="wall-time budget of this session in minutes")
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--out", type=Path, default=None, help="run folder (default runs/CONFIG-seedS)")
    train.add_argument("--resume", type=Path, default=None, metavar="DIR", help="continue the run in DIR (its config and seed)")
    train.add_argument("--threads", type=int, default=2, help="torch and MuJoCo threads (default 2)")
    train.add_argument("--n-envs", type=int, default=None, help="override the config's parallel worlds")
    train.add_argument("--checkpoint-every", type=int, default=50, help="iterations between checkpoints (default 50)")
    train.add_argument("--no-progress", action="store_true", help="no progress bar (for logs)")
    train.set_defaults(run=run_train)

    evaluate = subparsers.add_parser("eval", help="evaluate trained policies")
    kinds = evaluate.add_subparsers(dest="eval_kind", metavar="KIND")
    skills = kinds.add_parser("skills", help="coverage and safety of 100 sampled skills, and their cube trajectories (PNG)")
    skills.add_argument("checkpoint", type=Path, help="run folder, checkpoint.pt or policy file")
    skills.add_argument("--skills", type=int, default=100, help="skills rolled out per seed (default 100)")
    skills.add_argument("--steps", type=int, default=200, help="control steps per skill (default 200)")
    skills.add_argument("--seeds", type=int, default=4, help="evaluation seeds 0..N-1 (default 4)")
    skills.add_argument("--threads", type=int, default=2)
    skills.add_argument("--out", type=Path, default=None, help="folder for skills.png and skills.json (default: next to the checkpoint)")
    skills.add_argument("--json", action="store_true", help="print the summary as one JSON line")
    skills.set_defaults(run=run_eval_skills)
    from slim_core.commands.goals import register_eval

    register_eval(kinds)
    evaluate.set_defaults(run=lambda args: (evaluate.print_help(), 2)[1])

    export = subparsers.add_parser("export-policy", help="write the small acting-only policy file of a checkpoint")
    export.add_argument("checkpoint", type=Path, help="run folder or checkpoint.pt")
    export.add_argument("out", type=Path, help="policy file to write, e.g. policies/slim/policy.pt")
    export.add_argument("--eval", type=Path, default=None, metavar="SKILLS_JSON", help="also write MODEL_CARD.md next to the policy, with this `slim eval skills` summary")
    export.set_defaults(run=run_export)


def run_train(args: argparse.Namespace) -> int:
    from slim_core.learning.config import get_config
    from slim_core.learning.runner import Budget, Trainer

    try:
        budget = Budget(args.steps, args.minutes)
    except ValueError as error:
        print(f"slim train: {error} (--steps N and/or --minutes M)", file=sys.stderr)
        return 2
    if args.threads < 1:
        print("slim train: --threads must be >= 1", file=sys.stderr)
        return 2
    if args.resume is not None:
        if not (args.resume / "checkpoint.pt").is_file():
            print(f"slim train: no checkpoint.pt in {args.resume}", file=sys.stderr)
            return 2
        trainer = Trainer.resume(args.resume, threads=args.threads, checkpoint_every=args.checkpoint_every)
    else:
        overrides = {"n_envs": args.n_envs} if args.n_envs else {}
        config = get_config(args.config, **overrides)
        out = args.out or Path("runs") / f"{args.config}-seed{args.seed}"
        if (out / "checkpoint.pt").exists():
            print(f"slim train: {out} already holds a run; use --resume {out} or another --out", file=sys.stderr)
            return 2
        trainer = Trainer(config, out, seed=args.seed, threads=args.threads, checkpoint_every=args.checkpoint_every)
    stats = trainer.train(budget, progress=not args.no_progress)
    print(
        f"{trainer.config.name}: {trainer.env_steps} env steps, {trainer.iteration} iterations, "
        f"{trainer.wall_seconds / 60:.1f} min; checkpoint {trainer.out_dir / 'checkpoint.pt'}"
    )
    if stats:
        print(json.dumps({k: round(v, 5) for k, v in stats.items()}))
    return 0


def run_eval_skills(args: argparse.Namespace) -> int:
    from slim_core.learning.evaluation import evaluate_skills, plot_skill_trajectories
    from slim_core.learning.policy import SkillPolicy

    if args.skills < 1 or args.steps < 1 or args.seeds < 1:
        print("slim eval skills: --skills, --steps and --seeds must be >= 1", file=sys.stderr)
        return 2
    try:
        policy = SkillPolicy.load(args.checkpoint)
    except FileNotFoundError as error:
        print(f"slim eval skills: {error}", file=sys.stderr)
        return 2
    summary, rollout = evaluate_skills(policy, args.skills, args.steps, tuple(range(args.seeds)), args.threads)
    out = args.out or (args.checkpoint if args.checkpoint.is_dir() else args.checkpoint.parent)
    out.mkdir(parents=True, exist_ok=True)
    summary["figure"] = str(plot_skill_trajectories(rollout, out / "skills.png", title=f"{policy.description}"))
    (out / "skills.json").write_text(json.dumps(summary, indent=2) + "\n")
    if args.json:
        print(json.dumps(summary))
    else:
        print(policy.description)
        print(f"coverage     {summary['coverage_mean']:.1f} +- {summary['coverage_std']:.1f} of {summary['coverage_cells']} cells  {summary['coverage']}")
        print(f"safety ratio {summary['safety_ratio_mean']:.4f} +- {summary['safety_ratio_std']:.4f}")
        print(f"figure       {summary['figure']}")
    return 0


def run_export(args: argparse.Namespace) -> int:
    from slim_core.learning.checkpoint import load_checkpoint
    from slim_core.learning.policy import SkillPolicy

    try:
        state = load_checkpoint(args.checkpoint)
    except FileNotFoundError as error:
        print(f"slim export-policy: {error}", file=sys.stderr)
        return 2
    if "policy" not in state:
        print(f"slim export-policy: {args.checkpoint} is a policy file already, not a training checkpoint", file=sys.stderr)
        return 2
    policy = SkillPolicy.load(args.checkpoint)
    path = policy.save(args.out)
    print(f"{path} ({path.stat().st_size / 1e6:.2f} MB): {policy.description}")
    if args.eval is not None:
        card = path.parent / "MODEL_CARD.md"
        card.write_text(model_card(state, json.loads(args.eval.read_text()), path.name))
        print(f"{card}")
    return 0


def model_card(state: dict, summary: dict, policy_name: str) -> str:
    """MODEL_CARD.md: what the policy is, how it was trained and how it scores."""
    from slim_core.learning.config import TrainConfig

    config = TrainConfig.from_json(state["config"])
    critics = ", ".join(f"{c.name} ({' + '.join(c.rewards)})" for c in config.critics)
    return f"""# {config.name} skill policy

`{policy_name}`: pi(a | s, z) of slim's `{config.name}` configuration, loaded with
`slim_core.learning.policy.SkillPolicy.load` (torch `weights_only=True`). Input: the 42-D
observation (`slim_core.layout.OBS`) and a unit skill vector z in R^6; output: the 7-D action
(6-D delta pose in [-1, 1], gripper +1 close / -1 open).

| | |
|---|---|
| configuration | `{config.name}`: critics {critics}; {config.n_envs} envs x {config.rollout_steps} steps per iteration; skill prior vMF kappa = {config.skill_kappa} (uniform on S^5), a new skill every {config.skill_segment_steps} steps |
| training | {state["env_steps"]:,} env steps, {state["iteration"]} iterations, {state["wall_seconds"] / 60:.1f} min wall time, seed {state["seed"]}, CPU |
| coverage | {summary["coverage_mean"]:.1f} +- {summary["coverage_std"]:.1f} of {summary["coverage_cells"]} cells (per seed: {summary["coverage"]}) |
| safety ratio | {summary["safety_ratio_mean"]:.4f} +- {summary["safety_ratio_std"]:.4f} (per seed: {", ".join(f"{v:.4f}" for v in summary["safety_ratio"])}) |
| evaluation | `slim eval skills`: {summary["n_skills"]} skills x {summary["steps"]} steps, deterministic actions, seeds {summary["seeds"]}; metrics from `slim_core.metrics` |

Full configuration (JSON):

```json
{state["config"]}
```
"""

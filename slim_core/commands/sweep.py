"""``slim sweep``: the paper's comparison of every variant x seeds at one budget, on Ray."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from slim_core.learning.sweep import SweepSpec, Trial

PROG = "slim sweep"


def _ints(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None


def register(subparsers: argparse._SubParsersAction) -> None:
    from slim_core.learning.config import CONFIGS

    parser = subparsers.add_parser(
        "sweep", help="the paper's comparison: train and evaluate variants x seeds at one budget on Ray; table, violins, verdicts",
        description="Train every variant x seed to --steps env steps on Ray (a local instance bound to 127.0.0.1 unless "
        "--address), evaluate each trial as `slim eval skills` does, and write results.json, results.md and "
        "coverage_safety.png to --out. Re-running the same command skips finished trials and resumes the others.",
    )
    parser.add_argument("--steps", type=int, default=None, help="env-step budget of every trial (required unless --report-only)")
    parser.add_argument("--variants", default=",".join(CONFIGS), help=f"comma-separated named configurations (default all: {','.join(CONFIGS)})")
    parser.add_argument("--seeds", type=_ints, default=(0, 1), help="training seeds (default 0,1)")
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
        help="override a TrainConfig field of every trial, as slim train --set (repeatable; e.g. --set n_envs=8)",
    )
    parser.add_argument("--out", type=Path, default=Path("runs/sweep"), help="sweep folder (default runs/sweep)")
    parser.add_argument("--threads", type=int, default=1, help="CPUs (torch and MuJoCo threads) per trial; Ray runs as many trials at once as CPUs allow (default 1)")
    parser.add_argument("--cpus", type=int, default=None, help="CPUs the local Ray instance offers (default: all cores)")
    parser.add_argument("--address", default=None, help="an existing Ray cluster (e.g. ray://head:10001 or auto) instead of a local instance; --out must be on storage every node shares")
    parser.add_argument("--eval-seeds", type=_ints, default=(100, 101, 102, 103), help="evaluation seeds, distinct from the training seeds (default 100,101,102,103)")
    parser.add_argument("--eval-skills", type=int, default=100, help="skills rolled out per evaluation seed (default 100, as the paper)")
    parser.add_argument("--eval-steps", type=int, default=200, help="control steps per evaluated skill (default 200)")
    parser.add_argument("--report-only", type=Path, default=None, metavar="DIR", help="only redraw DIR's table, figure and verdicts from its finished trials")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from slim_core.learning.sweep import RayMissing, SweepSpec, plan, write_report

    try:
        if args.report_only is not None:
            spec, out = SweepSpec.load(args.report_only), args.report_only
        else:
            if args.steps is None:
                raise ValueError("give --steps (the env-step budget of every trial), or --report-only DIR")
            if args.threads < 1 or (args.cpus is not None and args.cpus < args.threads):
                raise ValueError("--threads must be >= 1 and --cpus at least --threads")
            if args.cpus is not None and args.address is not None:
                raise ValueError("--cpus sizes the local Ray instance; a cluster given by --address brings its own CPUs")
            variants = tuple(v.strip() for v in args.variants.split(",") if v.strip())
            spec = SweepSpec(variants, args.seeds, args.steps, tuple(args.overrides), args.eval_seeds, args.eval_skills, args.eval_steps)
            out = args.out
            finished, pending = plan(spec, out)
    except (ValueError, OSError) as error:
        print(f"{PROG}: {error}", file=sys.stderr)
        return 2
    failed = 0
    if args.report_only is None:
        out.mkdir(parents=True, exist_ok=True)
        spec.save(out)
        try:
            failed = _train(spec, out, finished, pending, args)
        except (RayMissing, ConnectionError) as error:
            print(f"{PROG}: {error}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print(f"\n{PROG}: interrupted; finished trials are kept, the others resume from their checkpoints when the same command runs again", file=sys.stderr)
            return 130
    try:
        results = write_report(spec, out)
    except ValueError as error:  # a trial folder holding another configuration's checkpoint
        print(f"{PROG}: {error}", file=sys.stderr)
        return 2
    print((out / "results.md").read_text(), end="")
    print(f"{out / 'results.json'}  {results.get('figure', '(no figure: no finished trial)')}")
    return 1 if failed else 0


def _train(spec: SweepSpec, out: Path, finished: dict[Trial, dict], pending: list[Trial], args: argparse.Namespace) -> int:
    """Run the pending trials on Ray with a line per finished trial; returns the number that failed."""
    from slim_core.learning.sweep import run_on_ray

    total = len(spec.trials())
    where = f"Ray at {args.address}" if args.address else f"a local Ray instance on 127.0.0.1 ({f'--cpus {args.cpus}' if args.cpus else 'all CPUs'})"
    print(f"{PROG}: {total} trials ({len(spec.variants)} variants x {len(spec.seeds)} seed{'s' if len(spec.seeds) > 1 else ''}) at {spec.steps:,} env steps each, in {out}; "
          f"{len(finished)} finished, {len(pending)} to run" + (f" on {where}, {args.threads} thread(s) per trial" if pending else ""))
    for trial, record in finished.items():
        print(f"  {trial.name}: finished earlier ({record['env_steps']:,} env steps), skipped")
    if not pending:
        return 0
    done = len(finished)

    def report(trial: Trial, record: dict | None, error: str) -> None:
        nonlocal done
        done += 1
        if record is None:
            print(f"  [{done}/{total}] {trial.name}: FAILED: {error}", file=sys.stderr)
            return
        evaluation = record["evaluation"]
        print(f"  [{done}/{total}] {trial.name}: {record['env_steps']:,} env steps ({record['train_minutes']:.1f} min of training); "
              f"coverage {evaluation['coverage_mean']:.1f} +- {evaluation['coverage_std']:.1f}, safety {evaluation['safety_ratio_mean']:.4f}", flush=True)

    return run_on_ray(spec, out, pending, args.threads, args.address, args.cpus, report)

"""The paper's comparison (Section IV, Fig. "Coverage and Safety"): named variants x training
seeds at one env-step budget, each trial trained by the ``Trainer`` and evaluated as
``slim eval skills`` does, then a table, violin plots and a verdict on each of the paper's claims.

A sweep is a folder::

    sweep.json              what was asked: variants, seeds, budget, --set overrides, evaluation
    VARIANT-seedS/          one trial: a ``slim train`` run folder (checkpoint.pt, metrics.csv, tb/)
        sweep-eval.json     its evaluation, written once training reached the budget
        sweep-skills.png    the cube paths of its first evaluation seed
    results.json, results.md, coverage_safety.png

Re-running the same sweep skips the evaluated trials and resumes the others from their
checkpoints, so a sweep can span sessions. Ray runs the trials (``run_on_ray``); everything else
here is plain Python.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from slim_core.learning.config import CONFIGS, TrainConfig, get_config, parse_overrides

SPEC_FILE = "sweep.json"
EVAL_FILE = "sweep-eval.json"
SAFETY_CLOSE = 0.01
"""SLIM's safety counts as close to SASD's within one percentage point of safe states"""


class RayMissing(RuntimeError):
    """Ray, an optional dependency (the ``sweep`` extra), is not installed."""


@dataclass(frozen=True)
class Trial:
    variant: str
    seed: int

    @property
    def name(self) -> str:
        return f"{self.variant}-seed{self.seed}"


@dataclass(frozen=True)
class SweepSpec:
    """Everything that decides a sweep's numbers (threads and the Ray cluster do not)."""

    variants: tuple[str, ...]
    seeds: tuple[int, ...]
    steps: int
    """env-step budget of every trial"""
    overrides: tuple[str, ...] = ()
    """``FIELD=VALUE`` assignments applied to every variant, as ``slim train --set``"""
    eval_seeds: tuple[int, ...] = (100, 101, 102, 103)
    eval_skills: int = 100
    eval_steps: int = 200

    def __post_init__(self) -> None:
        unknown = [v for v in self.variants if v not in CONFIGS]
        if unknown:
            raise ValueError(f"unknown variant {unknown[0]!r}; choose from {', '.join(CONFIGS)}")
        if not self.variants or not self.seeds or not self.eval_seeds:
            raise ValueError("give at least one variant, one seed and one evaluation seed")
        for name, values in (("variants", self.variants), ("seeds", self.seeds), ("eval seeds", self.eval_seeds)):
            if len(set(values)) != len(values):
                raise ValueError(f"{name} repeat: {', '.join(map(str, values))}")
        if min(self.seeds) < 0 or min(self.eval_seeds) < 0:
            raise ValueError("seeds must be >= 0")
        if set(self.seeds) & set(self.eval_seeds):
            raise ValueError(f"evaluation seeds must differ from training seeds (both hold {sorted(set(self.seeds) & set(self.eval_seeds))})")
        if self.steps < 1 or self.eval_skills < 1 or self.eval_steps < 1:
            raise ValueError("steps, evaluation skills and evaluation steps must be >= 1")
        for variant in self.variants:  # every trial's configuration must build before any trains
            try:
                self.config(variant)
            except (ValueError, TypeError) as error:
                raise ValueError(f"{variant}: {(str(error).splitlines() or ['bad configuration'])[0]}") from None

    def config(self, variant: str) -> TrainConfig:
        """The variant with the overrides. Trials run side by side on one CPU each, so they train
        sequentially (``overlap_update`` off) unless the overrides turn it on."""
        return get_config(variant, **{"overlap_update": False, **parse_overrides(list(self.overrides))})

    def trials(self) -> list[Trial]:
        return [Trial(v, s) for v in self.variants for s in self.seeds]

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2) + "\n"

    @classmethod
    def from_json(cls, text: str) -> "SweepSpec":
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in json.loads(text).items()})

    def save(self, out: Path) -> Path:
        path = Path(out) / SPEC_FILE
        path.write_text(self.to_json())
        return path

    @classmethod
    def load(cls, out: Path) -> "SweepSpec":
        path = Path(out) / SPEC_FILE
        if not path.is_file():
            raise FileNotFoundError(f"{path}: not a sweep folder (slim sweep writes {SPEC_FILE} there)")
        return cls.from_json(path.read_text())


def _evaluated_as_asked(record: dict, spec: SweepSpec) -> bool:
    evaluation = record["evaluation"]
    return (record["budget_steps"] == spec.steps and evaluation["seeds"] == list(spec.eval_seeds)
            and evaluation["n_skills"] == spec.eval_skills and evaluation["steps"] == spec.eval_steps)


def plan(spec: SweepSpec, out: Path) -> tuple[dict[Trial, dict], list[Trial]]:
    """Split the trials into finished ones (their evaluation records) and pending ones (a pending
    trial with a checkpoint resumes from it). A trial folder whose checkpoint another
    configuration or seed wrote is refused, finished or not: its numbers would not be this sweep's."""
    from slim_core.learning.checkpoint import load_checkpoint

    finished: dict[Trial, dict] = {}
    pending: list[Trial] = []
    for trial in spec.trials():
        run_dir = Path(out) / trial.name
        if (run_dir / "checkpoint.pt").is_file():
            state = load_checkpoint(run_dir)
            if TrainConfig.from_json(state["config"]) != spec.config(trial.variant) or int(state["seed"]) != trial.seed:
                raise ValueError(f"{run_dir} holds a run of another configuration or seed (other --set?); use another --out or remove it")
        record_path = run_dir / EVAL_FILE
        if record_path.is_file() and _evaluated_as_asked(record := json.loads(record_path.read_text()), spec):
            finished[trial] = record
        else:
            pending.append(trial)
    return finished, pending


def run_trial(spec: SweepSpec, trial: Trial, out: Path, threads: int) -> dict:
    """Train one trial to the budget (resuming its checkpoint if any), evaluate it on the
    evaluation seeds and write its record (``EVAL_FILE``). Runs in a Ray worker or in-process."""
    from slim_core.learning.evaluation import evaluate_skills, plot_skill_trajectories
    from slim_core.learning.runner import Budget, Trainer

    run_dir = Path(out) / trial.name
    if (run_dir / "checkpoint.pt").is_file():
        trainer = Trainer.resume(run_dir, threads=threads)
    else:
        trainer = Trainer(spec.config(trial.variant), run_dir, seed=trial.seed, threads=threads)
    print(f"{trial.name}: training from {trainer.env_steps:,} to {spec.steps:,} env steps", flush=True)
    trainer.train(Budget(env_steps=spec.steps), progress=False)
    policy = trainer.policy()
    summary, rollout = evaluate_skills(policy, spec.eval_skills, spec.eval_steps, spec.eval_seeds, threads, progress=False)
    summary["figure"] = str(plot_skill_trajectories(rollout, run_dir / "sweep-skills.png", title=policy.description))
    record = {
        "trial": trial.name,
        "variant": trial.variant,
        "seed": trial.seed,
        "budget_steps": spec.steps,
        "env_steps": trainer.env_steps,
        "train_minutes": trainer.wall_seconds / 60.0,
        "evaluation": summary,
    }
    tmp = run_dir / (EVAL_FILE + ".tmp")
    tmp.write_text(json.dumps(record, indent=2) + "\n")
    tmp.replace(run_dir / EVAL_FILE)  # atomic: a record exists only for a finished trial
    return record


def run_on_ray(
    spec: SweepSpec, out: Path, trials: list[Trial], threads: int, address: str | None, cpus: int | None,
    on_finished: Callable[[Trial, dict | None, str], None],
) -> int:
    """Run ``trials`` as Ray tasks of ``threads`` CPUs each; ``on_finished(trial, record, error)``
    is called as each ends (record None and the error's last line on failure). Returns the
    number of failed trials. Without ``address``: a local Ray instance bound to 127.0.0.1, no
    dashboard, no usage reports, shut down at the end."""
    try:
        import ray
    except ImportError:
        raise RayMissing("trials run on Ray, which is not installed; install it with: pip install -e '.[sweep]' (from the repository)") from None

    if address is None:
        os.environ["RAY_USAGE_STATS_ENABLED"] = "0"  # Ray would otherwise report usage over the network
        ray.init(num_cpus=cpus, include_dashboard=False, _node_ip_address="127.0.0.1", object_store_memory=100 * 2**20)
    else:
        ray.init(address=address)
    try:
        # One worker process per trial (max_calls=1): a trial imports the code as it is when it starts. A reused
        # worker kept the modules of its first trial and lazily imported the changed ones of a later edit: two
        # trials of a sweep failed their evaluation on an ImportError (2026-12-22).
        task = ray.remote(num_cpus=threads, max_calls=1)(run_trial)
        running = {task.remote(spec, trial, Path(out).resolve(), threads): trial for trial in trials}
        failed = 0
        while running:
            (ready,), _ = ray.wait(list(running), num_returns=1)
            trial = running.pop(ready)
            try:
                on_finished(trial, ray.get(ready), "")
            except ray.exceptions.RayError as error:
                failed += 1
                on_finished(trial, None, (str(error).strip().splitlines() or [type(error).__name__])[-1])
        return failed
    except KeyboardInterrupt:
        # Cancelling raises KeyboardInterrupt inside each running trial, whose Trainer then saves its checkpoint.
        for ref in running:
            ray.cancel(ref)
        ray.wait(list(running), num_returns=len(running), timeout=120)
        raise
    finally:
        ray.shutdown()


# --- the report ---------------------------------------------------------------------------------


def variant_stats(spec: SweepSpec, records: dict[Trial, dict]) -> dict[str, dict]:
    """Per variant with a finished trial: coverage and safety over every (training seed,
    evaluation seed) pair, their mean and std, and each training seed's mean; the mean lift and
    grasp fractions (``slim eval skills``'s) over the same pairs."""
    stats: dict[str, dict] = {}
    for variant in spec.variants:
        mine = [records[t] for t in spec.trials() if t.variant == variant and t in records]
        if not mine:
            continue
        def pooled(field: str) -> list[float]:  # one value per (training seed, evaluation seed) pair
            return [x for r in mine for x in r["evaluation"][field]]

        coverage, safety = pooled("coverage"), pooled("safety_ratio")
        stats[variant] = {
            "trials": len(mine),
            "env_steps": [r["env_steps"] for r in mine],
            "coverage": coverage,
            "coverage_mean": float(np.mean(coverage)),
            "coverage_std": float(np.std(coverage)),
            "coverage_by_seed": {r["seed"]: r["evaluation"]["coverage_mean"] for r in mine},
            "safety_ratio": safety,
            "safety_ratio_mean": float(np.mean(safety)),
            "safety_ratio_std": float(np.std(safety)),
            "lift_fraction_mean": float(np.mean(pooled("lift_fraction"))),
            "grasp_fraction_mean": float(np.mean(pooled("grasp_fraction"))),
        }
    return stats


def seed_test(a: dict, b: dict) -> str:
    """Welch's t-test of two variants' coverage, one value per training seed (the mean over its
    evaluation seeds: the evaluation seeds of one trial are not independent samples of the learner)."""
    from scipy.stats import ttest_ind

    x, y = list(a["coverage_by_seed"].values()), list(b["coverage_by_seed"].values())
    if len(x) < 2 or len(y) < 2:
        return "too few training seeds for a test"
    p = float(ttest_ind(x, y, equal_var=False).pvalue)
    if not np.isfinite(p):
        return "no spread over training seeds to test"
    return f"Welch p {p:.2g} over {len(x)} and {len(y)} training seeds"


def coverage_verdict(stats: dict[str, dict]) -> str:
    claim = "SLIM's coverage is above every baseline and ablation"
    others = {v: s for v, s in stats.items() if v != "slim"}
    if "slim" not in stats or not others:
        return f"{claim}: not judged (needs slim and another variant)"
    slim = stats["slim"]
    missing = [v for v in CONFIGS if v not in stats and v != "slim"]
    scope = f" (not swept or unfinished: {', '.join(missing)})" if missing else ""
    beaten_by = [v for v, s in others.items() if s["coverage_mean"] >= slim["coverage_mean"]]
    if beaten_by:
        rivals = ", ".join(f"{v} {others[v]['coverage_mean']:.1f} ({seed_test(slim, others[v])})" for v in beaten_by)
        return f"{claim}: does not hold: SLIM {slim['coverage_mean']:.1f} is not above {rivals}{scope}"
    best = max(others, key=lambda v: others[v]["coverage_mean"])
    return (f"{claim}: holds: SLIM {slim['coverage_mean']:.1f} +- {slim['coverage_std']:.1f} against the best of "
            f"{len(others)} others, {best} {others[best]['coverage_mean']:.1f} +- {others[best]['coverage_std']:.1f} "
            f"({seed_test(slim, others[best])}){scope}")


def safety_verdict(stats: dict[str, dict]) -> str:
    claim = f"SLIM's safety is close to SASD's (within {SAFETY_CLOSE})"
    if "slim" not in stats or "sasd" not in stats:
        return f"{claim}: not judged (needs slim and sasd)"
    slim, sasd = stats["slim"]["safety_ratio_mean"], stats["sasd"]["safety_ratio_mean"]
    gap = abs(slim - sasd)
    outcome = "holds" if gap <= SAFETY_CLOSE else "does not hold"
    return f"{claim}: {outcome}: SLIM {slim:.4f}, SASD {sasd:.4f}, gap {gap:.4f}"


def markdown_report(spec: SweepSpec, stats: dict[str, dict], verdicts: list[str], unfinished: list[Trial]) -> str:
    steps = sorted({s for v in stats.values() for s in v["env_steps"]})
    ran = f"{steps[0]:,}" if len(steps) == 1 else f"{steps[0]:,} to {steps[-1]:,} (unequal)" if steps else "none yet"
    overrides = f", `--set {' '.join(spec.overrides)}`" if spec.overrides else ""
    lines = [
        f"Budget: {spec.steps:,} env steps per trial (trials ran {ran}){overrides}; training seeds {', '.join(map(str, spec.seeds))}. "
        f"Evaluation as `slim eval skills`: {spec.eval_skills} skills x {spec.eval_steps} steps, deterministic, on seeds "
        f"{', '.join(map(str, spec.eval_seeds))}; mean +- std over every (training seed, evaluation seed) pair.",
        "",
        "| variant | trials | coverage (of 125) | coverage per training seed | safety ratio | lift fraction | grasp fraction |",
        "|---|---|---|---|---|---|---|",
    ]
    for variant, s in stats.items():
        by_seed = ", ".join(f"{c:.1f}" for c in s["coverage_by_seed"].values())
        lines.append(f"| `{variant}` | {s['trials']} | {s['coverage_mean']:.1f} +- {s['coverage_std']:.1f} | {by_seed} | "
                     f"{s['safety_ratio_mean']:.4f} +- {s['safety_ratio_std']:.4f} | {s['lift_fraction_mean']:.3f} | "
                     f"{s['grasp_fraction_mean']:.3f} |")
    lines += ["", *[f"- {v}" for v in verdicts]]
    if unfinished:
        lines += ["", f"Unfinished trials (not in the table): {', '.join(t.name for t in unfinished)}"]
    return "\n".join(lines) + "\n"


def write_report(spec: SweepSpec, out: Path) -> dict:
    """results.json, results.md and coverage_safety.png from the sweep's finished trials."""
    from slim_core.learning.curves import plot_coverage_safety

    out = Path(out)
    finished, pending = plan(spec, out)
    stats = variant_stats(spec, finished)
    verdicts = [coverage_verdict(stats), safety_verdict(stats)]
    results = {
        "spec": json.loads(spec.to_json()),
        "trials": [finished[t] for t in spec.trials() if t in finished],
        "unfinished": [t.name for t in pending],
        "variants": stats,
        "verdicts": verdicts,
        "table": str(out / "results.md"),
    }
    (out / "results.md").write_text(markdown_report(spec, stats, verdicts, pending))
    if stats:
        title = f"Coverage and Safety: {spec.steps:,} env steps per trial, seeds {', '.join(map(str, spec.seeds))}"
        values = {v: {"coverage": s["coverage"], "safety_ratio": s["safety_ratio"]} for v, s in stats.items()}
        results["figure"] = str(plot_coverage_safety(values, out / "coverage_safety.png", title))
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    return results

"""Training curves of a run folder's ``metrics.csv`` as one PNG (``slim plot RUN_DIR``).

Panels, each drawn when its columns are logged, against env steps: the return each critic
regresses (``values/<critic>_return_mean``), the reward terms per step (``rewards/*``), the
fraction of safe states (``charts/safety_rate``) and periodic evaluations (``eval/*``, e.g.
coverage). Cells a row left empty (a key logged only in some iterations) are skipped; a panel
of returns or rewards whose curves differ in scale by more than 50x gets a symlog axis, so
small terms stay visible.

Also the paper's comparison figures: the downstream success curves (``slim plot-downstream``)
and the "Coverage and Safety" violins of a sweep (``slim sweep``).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

# (title, y label, which columns, symlog allowed): a column belongs to the first panel whose test accepts it.
PANELS = (
    ("returns per critic", "mean return", lambda c: c.startswith("values/") and c.endswith("_return_mean"), True),
    ("reward terms", "mean reward per step", lambda c: c.startswith("rewards/"), True),
    ("safety", "fraction of states", lambda c: c in ("charts/safety_rate", "charts/object_off_table_rate"), False),
    ("periodic evaluation", "value", lambda c: c.startswith("eval/"), False),
)


def read_metrics(path: str | Path) -> dict[str, np.ndarray]:
    """Column -> (rows,) float array of a metrics.csv (NaN where a row left the cell empty)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such metrics file (slim train writes RUN_DIR/metrics.csv)")
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows or "env_steps" not in rows[0]:
        raise ValueError(f"{path}: no logged iteration yet")
    return {key: np.array([float(r[key]) if r[key] not in ("", None) else np.nan for r in rows]) for key in rows[0]}


def choose_panels(columns: list[str]) -> list[tuple[str, str, list[str], bool]]:
    """(title, y label, columns, symlog allowed) of each panel that has a logged column."""
    panels = [(title, ylabel, [c for c in columns if test(c)], symlog) for title, ylabel, test, symlog in PANELS]
    return [panel for panel in panels if panel[2]]


def plot_training_curves(run_dir: str | Path, out: str | Path | None = None) -> Path:
    """Draw the run's curves into ``out`` (default RUN_DIR/training.png); returns the PNG's path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    metrics = read_metrics(run_dir / "metrics.csv")
    steps = metrics["env_steps"] / 1e6
    panels = choose_panels(list(metrics))
    if not panels:
        raise ValueError(f"{run_dir / 'metrics.csv'}: none of the plotted columns (values/, rewards/, charts/safety_rate, eval/) is logged")
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.8), constrained_layout=True, squeeze=False)
    for ax, (title, ylabel, columns, symlog) in zip(axes[0], panels):
        for column in columns:
            logged = ~np.isnan(metrics[column])
            ax.plot(steps[logged], metrics[column][logged], marker="." if logged.sum() < 20 else None, label=column.split("/", 1)[1])
        spans = [span for c in columns if (span := np.nanmax(np.abs(metrics[c]))) > 0]
        if symlog and spans and max(spans) > 50 * min(spans):  # e.g. reach returns in thousands, safety's near 1
            ax.set_yscale("symlog", linthresh=min(spans))
            ylabel += " (symlog)"
        ax.set(title=title, xlabel="env steps (millions)", ylabel=ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"{run_dir.resolve().name}: {len(steps)} iterations, {steps[-1]:.2f}M env steps", fontsize=10)
    return save_figure(fig, out if out is not None else run_dir / "training.png", dpi=110)


def success_curve(run_dirs: list[str | Path], points: int = 50, window: int = 10, min_episodes: int = 32) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Training success rate of several seeds on one env-step grid (up to the shortest run):
    (steps, mean, std over seeds). Per run, a trailing window of ``window`` logged iterations,
    each weighted by its finished episodes (``charts/episodes``, where logged): the first
    iterations finish only the episodes that reached their goal early, so an unweighted mean
    starts near 1. The curve starts once a window holds ``min_episodes`` finished episodes."""
    curves = []
    for run_dir in run_dirs:
        metrics = read_metrics(Path(run_dir) / "metrics.csv")
        if "charts/success_rate" not in metrics:
            raise ValueError(f"{run_dir}: no charts/success_rate (not a slim train-hrl run)")
        logged = ~np.isnan(metrics["charts/success_rate"])
        steps, success = metrics["env_steps"][logged], metrics["charts/success_rate"][logged]
        weighted = "charts/episodes" in metrics
        episodes = metrics["charts/episodes"][logged] if weighted else np.ones_like(success)
        reached_sum = np.concatenate([[0.0], np.cumsum(success * episodes)])
        episode_sum = np.concatenate([[0.0], np.cumsum(episodes)])
        last = np.arange(1, len(success) + 1)
        first = np.maximum(0, last - window)
        finished = episode_sum[last] - episode_sum[first]
        enough = finished >= min(min_episodes, episode_sum[-1]) if weighted else np.ones(len(success), dtype=bool)
        curves.append((steps[enough], (reached_sum[last] - reached_sum[first])[enough] / finished[enough]))
    end = min(c[0][-1] for c in curves)
    grid = np.linspace(max(c[0][0] for c in curves), end, points)
    values = np.stack([np.interp(grid, s, v) for s, v in curves])
    return grid, values.mean(axis=0), values.std(axis=0)


def plot_downstream(groups: dict[str, list[str | Path]], baselines: dict[str, float], out: str | Path, title: str = "") -> Path:
    """The paper's Fig. "downstream": success rate against env steps, one line per group (mean over
    its seeds, shaded +- std), each baseline (e.g. the zero-shot selector) as a horizontal line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5), constrained_layout=True)
    for label, runs in groups.items():
        steps, mean, std = success_curve(runs)
        line = ax.plot(steps, mean, label=f"{label} ({len(runs)} seed{'s' if len(runs) > 1 else ''})")[0]
        ax.fill_between(steps, mean - std, mean + std, color=line.get_color(), alpha=0.2)
    for label, value in baselines.items():
        ax.axhline(value, linestyle="--", color="grey", label=label)
    ax.set_xlabel("low-level env steps")
    ax.set_ylabel("success rate (training episodes)")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title or "downstream task: success rate against env steps", fontsize=10)
    return save_figure(fig, out)


def plot_coverage_safety(values: dict[str, dict[str, list[float]]], out: str | Path, title: str = "") -> Path:
    """The paper's Fig. "Coverage and Safety" (``coverage_safety_figure``) as a PNG."""
    return save_figure(coverage_safety_figure(values, title), out)


def coverage_safety_figure(values: dict[str, dict[str, list[float]]], title: str = ""):
    """Per variant, a violin of its coverage values and one of its safety ratios
    (``values[variant]["coverage"]``, ``["safety_ratio"]``), each value a dot, one colour per variant
    in both panels. A variant whose values are all equal gets dots only (a kernel density of one
    value is undefined)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(values)
    fig, axes = plt.subplots(1, 2, figsize=(max(7.0, 1.3 * len(names) + 3), 4.2), constrained_layout=True)
    panels = (("coverage", "Coverage", "cells covered (of 125)"), ("safety_ratio", "Safety", "ratio of safe states"))
    jitter = np.random.default_rng(0)  # fixed: the same data draws the same figure
    for ax, (key, panel_title, ylabel) in zip(axes, panels):
        for x, name in enumerate(names, start=1):
            data = np.asarray(values[name][key], dtype=float)
            if np.ptp(data) > 0:
                # The variant's own colour: matplotlib's cycle would skip the variants drawn as dots only.
                parts = ax.violinplot(data, positions=[x], showmeans=True, widths=0.8)
                for part, artist in parts.items():
                    for item in artist if part == "bodies" else [artist]:
                        item.set_color(f"C{(x - 1) % 10}")
                for body in parts["bodies"]:
                    body.set_alpha(0.35)
            ax.scatter(x + jitter.uniform(-0.08, 0.08, len(data)), data, s=12, color="black", zorder=3)
        ax.set_xticks(range(1, len(names) + 1), names, rotation=30, ha="right")
        ax.set(title=panel_title, ylabel=ylabel, xlim=(0.4, len(names) + 0.6))
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle(title or "Coverage and Safety", fontsize=10)
    return fig


def save_figure(fig, out: str | Path, dpi: int = 120) -> Path:
    """Write ``fig`` to ``out`` (its folder made as needed) and free it."""
    import matplotlib.pyplot as plt

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return out

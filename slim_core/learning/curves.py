"""Training curves of a run folder's ``metrics.csv`` as one PNG (``slim plot RUN_DIR``).

Panels, each drawn when its columns are logged, against env steps: the return each critic
regresses (``values/<critic>_return_mean``), the reward terms per step (``rewards/*``), the
fraction of safe states (``charts/safety_rate``) and periodic evaluations (``eval/*``, e.g.
coverage). Cells a row left empty (a key logged only in some iterations) are skipped; a panel
of returns or rewards whose curves differ in scale by more than 50x gets a symlog axis, so
small terms stay visible.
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
    out = Path(out) if out is not None else run_dir / "training.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out

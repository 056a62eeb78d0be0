"""The trajectory PNG of a recorded run: cube and tool paths seen from above and from the side,
one colour per skill (the same palette as the Rerun view)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from slim_core import metrics  # noqa: E402
from slim_core.recording import messages  # noqa: E402
from slim_core.recording import topics as T  # noqa: E402
from slim_core.recording.bag import BagReader  # noqa: E402
from slim_core.recording.rerun_view import PALETTE  # noqa: E402


def _segments(bag: BagReader, name: str) -> list[np.ndarray]:
    """Positions on ``name`` split at each skill switch."""
    skill_stamps = [stamp for stamp, _ in bag.decoded(T.SKILL)] or [-1]  # no skill topic: one segment
    stamps, points = [], []
    for stamp, msg in bag.decoded(name):
        stamps.append(stamp)
        points.append(messages.pose_to_array(msg.pose)[:3])
    stamps, points = np.array(stamps), np.array(points).reshape(-1, 3)
    # A skill published at stamp s drives the steps recorded after s.
    which = np.searchsorted(np.array(skill_stamps), stamps, side="left") - 1
    return [points[which == k] for k in range(len(skill_stamps))]


def plot_trajectories(bag: BagReader, path: Path, title: str = "") -> Path:
    bag.require([T.OBJECT_POSE, T.EE_POSE])
    cubes, tools = _segments(bag, T.OBJECT_POSE), _segments(bag, T.EE_POSE)
    box = metrics.COVERAGE_BOX
    fig, axes = plt.subplots(1, 2, figsize=(11, 5), constrained_layout=True)
    for ax, (i, j), labels in zip(axes, ((0, 1), (0, 2)), (("x (m)", "y (m)"), ("x (m)", "z (m)"))):
        lo, size = np.asarray(box.low), box.size
        ax.add_patch(plt.Rectangle((lo[i], lo[j]), size, size, fill=False, ls=":", color="grey", label="coverage box"))
        for k, (cube, tool) in enumerate(zip(cubes, tools)):
            color = PALETTE[k % len(PALETTE)] / 255
            if len(tool):
                ax.plot(tool[:, i], tool[:, j], color=color, lw=0.8, alpha=0.5)
            if len(cube):
                ax.plot(cube[:, i], cube[:, j], color=color, lw=2.2, label=f"skill {k}")
                ax.plot(cube[0, i], cube[0, j], "o", color=color, ms=4)
        ax.set_xlabel(labels[0])
        ax.set_ylabel(labels[1])
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    axes[0].set_title("from above (thick: cube, thin: tool)")
    axes[1].set_title("from the side")
    axes[1].legend(loc="upper right", fontsize=7, ncols=2)
    if title:
        fig.suptitle(title)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

"""Trajectory figures: the cube's (and the tool's) paths from above and from the side, over the
10 cm coverage cells, one colour per skill.

The one plotter of ``slim demo``, ``slim analyze --png`` and ``slim eval skills``. Paths are
``Segment``s, each one continuous stretch of one skill, so no line joins the end of one episode
to the start of the next; ``bag_segments`` cuts a recorded bag into them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from slim_core import metrics  # noqa: E402
from slim_core.learning.curves import save_figure  # noqa: E402
from slim_core.recording import messages  # noqa: E402
from slim_core.recording import topics as T  # noqa: E402
from slim_core.recording.bag import BagReader  # noqa: E402
from slim_core.recording.rerun_view import PALETTE  # noqa: E402

# Neither the tool (at most max_delta_pos = 3 cm a control step) nor a pushed cube moves this
# far between two recorded steps: a jump this large is a world reset.
RESET_JUMP = 0.1  # m
_VIEWS = (((0, 1), "from above", ("x (m)", "y (m)")), ((0, 2), "from the side", ("x (m)", "z (m)")))


@dataclass(frozen=True)
class Segment:
    """One continuous stretch of one skill's run."""

    skill: int
    """index of the skill (its colour)."""
    cube: np.ndarray
    """(T, 3) cube positions."""
    tool: np.ndarray | None = None
    """(T, 3) tool centre point positions, or None to draw the cube only."""


def skill_colours(n_skills: int) -> np.ndarray:
    """(n_skills, 3) RGB in [0, 1]: the Rerun view's palette, or evenly spaced hues for many skills."""
    if n_skills <= len(PALETTE):
        return PALETTE[:n_skills] / 255
    return plt.get_cmap("hsv")(np.arange(n_skills) / n_skills)[:, :3]


def bag_segments(bag: BagReader) -> list[Segment]:
    """The cube and tool paths of a recorded run, cut at every skill switch and world reset."""
    bag.require([T.OBJECT_POSE, T.EE_POSE])
    stamps, cube = _positions(bag, T.OBJECT_POSE)
    tool_stamps, tool = _positions(bag, T.EE_POSE)
    # The tool pose recorded at (or just before) each cube pose: the same step in slim's bags.
    tool = tool[np.clip(np.searchsorted(tool_stamps, stamps, side="right") - 1, 0, len(tool) - 1)]
    skill_stamps = np.array([stamp for stamp, _ in bag.decoded(T.SKILL)] or [-1])  # no skill topic: one skill
    # A skill published at stamp s drives the steps recorded after s.
    skill = np.maximum(np.searchsorted(skill_stamps, stamps, side="left") - 1, 0)
    jump = np.maximum(np.linalg.norm(np.diff(cube, axis=0), axis=1), np.linalg.norm(np.diff(tool, axis=0), axis=1))
    cuts = np.flatnonzero((np.diff(skill) != 0) | (jump > RESET_JUMP)) + 1
    return [Segment(int(skill[s[0]]), cube[s], tool[s]) for s in np.split(np.arange(len(stamps)), cuts) if len(s)]


def bag_title(bag: BagReader) -> str:
    """``folder/file.mcap: policy`` for a figure of a recorded run (the policy slim demo stores in the bag)."""
    policy = bag.custom_data.get("policy", "policy not recorded in the bag")
    return f"{bag.mcap_path.parent.name}/{bag.mcap_path.name}: {policy}"


def _positions(bag: BagReader, name: str) -> tuple[np.ndarray, np.ndarray]:
    rows = bag.decoded(name)
    return np.array([stamp for stamp, _ in rows]), np.array([messages.pose_to_array(msg.pose)[:3] for _, msg in rows]).reshape(-1, 3)


def plot_trajectories(segments: Sequence[Segment], path: Path, title: str = "") -> Path:
    """Draw ``segments`` from above (x-y) and from the side (x-z) into the PNG ``path``.

    Each view shows the coverage box's 10 cm cells, shaded where a cube path visited one at any
    height (depth); thick lines are cube paths, thin ones the tool's, an open circle marks where
    a skill's cube path starts. Up to 10 skills get a legend entry each, more a colour bar.
    """
    if not segments:
        raise ValueError("no trajectory to plot")
    n_skills = max(s.skill for s in segments) + 1
    colours = skill_colours(n_skills)
    box, n = metrics.COVERAGE_BOX, metrics.COVERAGE_BOX.cells_per_axis
    visited = metrics.visited_cells(np.concatenate([s.cube for s in segments])).reshape(n, n, n)  # (ix, iy, iz)
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.2), constrained_layout=True)
    for ax, ((i, j), name, labels), seen in zip(axes, _VIEWS, (visited.any(axis=2), visited.any(axis=1))):
        for a in range(n):
            for b in range(n):
                corner = (box.low[i] + a * box.cell, box.low[j] + b * box.cell)
                ax.add_patch(plt.Rectangle(corner, box.cell, box.cell, lw=0.5, ec="0.6",
                                           fc="0.85" if seen[a, b] else "none", zorder=0))
        started: set[int] = set()
        for s in segments:
            colour = colours[s.skill]
            if s.tool is not None:
                ax.plot(s.tool[:, i], s.tool[:, j], color=colour, lw=0.7, alpha=0.4)
            ax.plot(s.cube[:, i], s.cube[:, j], color=colour, lw=1.8)
            if s.skill not in started:
                ax.plot(s.cube[0, i], s.cube[0, j], "o", mfc="white", mec=colour, ms=5)
                started.add(s.skill)
        ax.set(xlabel=labels[0], ylabel=labels[1], title=f"{name} ({labels[0][0]}-{labels[1][0]})")
        ax.set_aspect("equal", adjustable="datalim")
    key = [Line2D([], [], color="k", lw=1.8, label="cube path"),
           Line2D([], [], ls="", marker="o", mfc="white", mec="k", label="start of a skill's cube path"),
           Patch(fc="0.85", ec="0.6", label=f"10 cm cell visited ({int(visited.sum())} of {box.n_cells} in 3-D)")]
    if any(s.tool is not None for s in segments):
        key.insert(1, Line2D([], [], color="k", lw=0.7, alpha=0.4, label="tool path"))
    axes[0].legend(handles=key, loc="upper left", fontsize=7, framealpha=0.9)
    if n_skills <= 10:
        axes[1].legend(handles=[Line2D([], [], color=c, lw=2.5, label=f"skill {k}") for k, c in enumerate(colours)],
                       loc="upper left", fontsize=7, ncols=2, framealpha=0.9)
    else:
        mappable = plt.cm.ScalarMappable(cmap="hsv", norm=plt.Normalize(0, n_skills))
        fig.colorbar(mappable, ax=axes, label=f"skill index (one colour per skill, {n_skills} skills)", shrink=0.8)
    if title:
        fig.suptitle(title, fontsize=10)
    return save_figure(fig, path, dpi=110)

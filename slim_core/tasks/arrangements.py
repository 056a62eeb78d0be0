"""The three-cube arrangements of Table I: where each cube must end up.

* Line: the cubes side by side along the table's horizontal (y) axis, 7 cm apart (2 cm gaps),
  centred over the cubes' start area;
* Pyramid: two cubes side by side 6 cm apart (1 cm gap) and the third on top, resting on both.

Slots are listed bottom-up: a slot may rest only on slots listed before it, so placing the cubes
in slot order never needs a cube that is not there yet. Success of a cube: its centre within
5 cm of its slot (``SUCCESS_DISTANCE``), orientation free.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slim_core.tasks.position import RESTING_Z, validate_goal_positions
from slim_core.world.model import CUBE_HALF

N_CUBES = 3


@dataclass(frozen=True)
class Arrangement:
    name: str
    slots: np.ndarray
    """(N_CUBES, 3) final cube centres (m), bottom-up."""


def _line(center: tuple[float, float], gap: float) -> np.ndarray:
    pitch = 2 * CUBE_HALF + gap
    return np.array([[center[0], center[1] + k * pitch, RESTING_Z] for k in (-1, 0, 1)])


def _pyramid(center: tuple[float, float], gap: float) -> np.ndarray:
    half_pitch = CUBE_HALF + gap / 2
    return np.array(
        [
            [center[0], center[1] - half_pitch, RESTING_Z],
            [center[0], center[1] + half_pitch, RESTING_Z],
            [center[0], center[1], RESTING_Z + 2 * CUBE_HALF],
        ]
    )


def get_arrangement(name: str, center: tuple[float, float] = (0.5, 0.0)) -> Arrangement:
    """``line`` or ``pyramid`` centred at ``center`` (m); ValueError for any other name."""
    builders = {"line": lambda: _line(center, gap=0.02), "pyramid": lambda: _pyramid(center, gap=0.01)}
    if name not in builders:
        raise ValueError(f"unknown arrangement {name!r}; known: {', '.join(builders)}")
    return Arrangement(name, validate_goal_positions(builders[name](), what=f"{name} slot"))


ARRANGEMENT_NAMES = ("line", "pyramid")

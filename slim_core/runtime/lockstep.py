"""Deterministic lockstep: a node answers state t only once everything that decides its answer is in.

ROS topics are not ordered with each other: in a graph that answers messages as they land, a
skill chosen on observation t reaches the executor before or after it answered t. In lockstep
the order is explicit, one verdict per state along the chain:

  panda_sim          publishes state t (every message stamped t, simulated time) and steps only on
                     the command stamped t, however long that takes
  waypoint_planner   judges state t: its status stamped t counts the goals it has published
  hrl_controller     answers t once it has observation t, the planner's verdict on t and every goal
                     that verdict counts: its status stamped t counts the skills it has published
  skill_executor     answers t once it has observation t, the controller's verdict on t and every
                     skill that verdict counts: the command request is stamped t
  safety_monitor     judges the request stamped t against observation t

The controller and the executor observe t with the cube the verdict names as the object
(``observation_showing``): at an arrangement's handover the next cube, while state t was published
showing the previous one. A verdict may come again for a state already answered (a plan that starts while the world waits
is announced with the planner's last state): its messages are handed out, the state is not
stepped twice. ``Turns`` is that bookkeeping for one node; the nodes only feed it.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from slim_core.layout import showing_cube


@dataclass(frozen=True)
class Turn:
    """One verdict of the upstream node, ready to be acted on."""

    stamp: int
    """the state it is about."""
    observation: Any
    """what the node observed of that state (the controller and the executor: its (42,) observation
    and the cubes' states, for ``observation_showing``)."""
    first: bool
    """the first turn at this state (the node has not answered it yet)."""
    messages: list[Any]
    """the counted messages (goals, skills) this verdict announced that no earlier turn handed out, in arrival order."""
    verdict: Any
    """what else the verdict said (e.g. the planner's state)."""


class Turns:
    """Observations by stamp, counted messages in order, and the upstream's verdicts (stamp, count)."""

    def __init__(self) -> None:
        self._observations: dict[int, Any] = {}
        self._verdicts: deque[tuple[int, int, Any]] = deque()
        self._messages: deque[Any] = deque()
        self._received = 0
        self._handed = 0
        self.current: tuple[int, Any] | None = None
        """the latest state a turn was taken at (stamp, observation)."""

    def observe(self, stamp: int, observation: Any) -> None:
        """An observation; one at or before the current state (a republished state) changes nothing."""
        if self.current is None or stamp > self.current[0]:
            self._observations[stamp] = observation

    def message(self, message: Any) -> None:
        """A counted message (from any sender: the upstream's count says how many must be in)."""
        self._messages.append(message)
        self._received += 1

    def verdict(self, stamp: int, count: int, verdict: Any = None) -> None:
        """The upstream's verdict on state ``stamp``, sent after ``count`` counted messages."""
        self._verdicts.append((stamp, count, verdict))

    def take(self) -> Iterator[Turn]:
        """Every turn whose observation and messages are in, in the upstream's order (a verdict on a
        state before the current one hands its messages out at the current one)."""
        while self._verdicts:
            stamp, count, verdict = self._verdicts[0]
            first = self.current is None or stamp > self.current[0]
            if (first and stamp not in self._observations) or self._received < count:
                return
            self._verdicts.popleft()
            if first:
                self.current = (stamp, self._observations.pop(stamp))
                self._observations = {s: o for s, o in self._observations.items() if s > stamp}
            due = max(0, count - self._handed)
            messages = [self._messages.popleft() for _ in range(due)]
            self._handed += due
            yield Turn(self.current[0], self.current[1], first, messages, verdict)


def observation_showing(observed: tuple[np.ndarray, np.ndarray | None], cube: int | None) -> np.ndarray:
    """A turn's (42,) observation with the cube its verdict names as the object. At an arrangement's
    handover the planner switches cube on judging state t, which the simulator sent showing the
    previous cube; the nodes answering t then observe it with the new one, as the plain rollout
    observes again after the switch. ``observed``: the observation and the (C, 13) states of every
    cube (None in a world of one: then, or with no cube named, the observation as sent)."""
    obs, cubes = observed
    if cubes is None or cube is None:
        return obs
    if not 0 <= cube < len(cubes):
        raise ValueError(f"the verdict names cube {cube}, the observation has {len(cubes)}")
    return showing_cube(obs, cubes[cube])

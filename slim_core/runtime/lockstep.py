"""Deterministic lockstep: a node answers state t only once everything that decides its answer is in.

ROS topics are not ordered with each other: in a graph that answers messages as they land, a
skill chosen on observation t reaches the executor before or after it answered t. In lockstep
the order is explicit, one verdict per state along the chain:

  panda_sim          publishes state t (every message stamped t, simulated time) and steps only on
                     the command stamped t, however long that takes; unanswered for a second, it
                     publishes state t again
  waypoint_planner   judges state t: its status stamped t counts the goals it has published and
                     carries the latest
  hrl_controller     answers t once it has observation t and the planner's verdict on t (with the
                     goal it carries, when that is a new one): its status stamped t counts the
                     skills it has published and carries the latest
  skill_executor     answers t once it has observation t and the controller's verdict on t (with
                     its skill): the command request is stamped t
  safety_monitor     judges the request stamped t against observation t

Self-healing: every message a node needs is either republished or carried by one that is. The
verdicts carry what they count (a goal or skill message lost, or sent before its reader
matched, costs nothing: /slim/goal and /slim/skill are for the record and for real time), the
simulator republishes a state it waits on, the planner then sends its verdict on it again, and
a verdict or request that comes again is answered again with the same message: a lost verdict,
request or command costs the graph one republish interval, not the run. A node that joins late
(or missed the start of a plan) takes the latest verdict as its first.

The controller and the executor observe t with the cube the verdict names as the object
(``observation_showing``): at an arrangement's handover the next cube, while state t was published
showing the previous one. A verdict may come again for a state already answered (a plan that starts
while the world waits is announced with the planner's last state; a republished state): the new
message it carries is handed out, the state is not stepped twice. ``Turns`` is that bookkeeping for
one node; the nodes only feed it.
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
    message: Any | None
    """the counted message (goal, skill) the verdict carries when it counts one that no earlier turn
    handed out; None otherwise (then it is a repeat, or nothing new was sent)."""
    verdict: Any
    """what else the verdict said (e.g. the planner's state)."""


class Turns:
    """Observations by stamp and the upstream's verdicts (stamp, count, the latest counted message)."""

    def __init__(self) -> None:
        self._observations: dict[int, Any] = {}
        self._verdicts: deque[tuple[int, int, Any, Any]] = deque()
        self._handed = 0
        self.current: tuple[int, Any] | None = None
        """the latest state a turn was taken at (stamp, observation)."""

    def observe(self, stamp: int, observation: Any) -> None:
        """An observation; one at or before the current state (a republished state) changes nothing."""
        if self.current is None or stamp > self.current[0]:
            self._observations[stamp] = observation

    def verdict(self, stamp: int, count: int, message: Any = None, verdict: Any = None) -> None:
        """The upstream's verdict on state ``stamp``, sent after ``count`` counted messages, the last of
        them ``message``."""
        self._verdicts.append((stamp, count, message, verdict))

    def take(self) -> Iterator[Turn]:
        """Every turn whose observation is in, in the upstream's order (a verdict on a state before the
        current one is taken at the current one). A verdict that counts more messages than were handed
        out hands out the one it carries: after a lost verdict the latest is what counts."""
        while self._verdicts:
            stamp, count, message, verdict = self._verdicts[0]
            first = self.current is None or stamp > self.current[0]
            if first and stamp not in self._observations:
                return
            self._verdicts.popleft()
            if first:
                self.current = (stamp, self._observations.pop(stamp))
                self._observations = {s: o for s, o in self._observations.items() if s > stamp}
            new = count > self._handed
            self._handed = max(self._handed, count)
            yield Turn(self.current[0], self.current[1], first, message if new else None, verdict)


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

"""One control step ahead: the state the robot will report once a command has been played.

A one-world twin (``PandaWorld``) set to the reported state, the robot's gripper state included,
plays the command that was sent for one control step. skill_executor computes its next command on
that state, and safety_monitor judges it there, both while the robot steps. The next observation
then only has to be compared with the prediction.

Why a tolerance and not equality: the twin starts from what the robot reports, not from its whole
state (other cubes; the contact solver starts from the twin's own last step, not the world's). A
twin used for nothing else follows the world's steps one by one, so its solver starts where the
world's did: on the shipped policy its prediction met the world within 2e-12 over 800 steps,
contacts included (a twin shared with the monitor's rollouts missed by up to 6e-5). ``STATE_TOLERANCE``
is far below anything the policy or the monitor's margins (2 mm, 0.01 rad) can tell apart.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from slim_core.layout import ACTION_DIM, GRIPPER_STATE, OBS_DIM
from slim_core.world.world import PandaWorld, WorldConfig

STATE_TOLERANCE = 1e-9
"""largest difference, in any observed value or gripper state value (m, rad, m/s), from the prediction"""


def twin_config(config: WorldConfig) -> WorldConfig:
    """The world's physics, one cube (the active one, as observed), no episode end of its own."""
    return replace(config, n_cubes=1, episode_steps=2**62, terminate_on_object_off_table=False)


@dataclass(frozen=True)
class Prediction:
    """A predicted (42,) observation and (5,) gripper state."""

    obs: np.ndarray
    gripper: np.ndarray

    def matches(self, obs: np.ndarray, gripper: np.ndarray | None) -> bool:
        """The reported state is this one, within ``STATE_TOLERANCE`` (never without a gripper state)."""
        return (gripper is not None and np.max(np.abs(np.asarray(obs) - self.obs)) <= STATE_TOLERANCE
                and np.max(np.abs(np.asarray(gripper) - self.gripper)) <= STATE_TOLERANCE)


class OneStepAhead:
    """Predicts the next reported state with a one-world twin."""

    def __init__(self, world: PandaWorld) -> None:
        if world.n_envs != 1:
            raise ValueError(f"the one-step twin is one world, got n_envs={world.n_envs}")
        self.world = world
        self._row = np.arange(1)

    @classmethod
    def for_world(cls, config: WorldConfig) -> "OneStepAhead":
        return cls(PandaWorld(twin_config(config), n_envs=1, seed=0, n_threads=1))

    def predict(self, obs: np.ndarray, gripper: np.ndarray | None, sent: np.ndarray) -> Prediction | None:
        """The state after (7,) ``sent`` is played for one control step from the (42,) ``obs`` with the
        (5,) ``gripper`` state; None without a gripper state (the fingers are then not one state), for
        input of the wrong shape or non-finite, or a prediction that comes out non-finite."""
        obs, sent = np.asarray(obs, dtype=np.float64), np.asarray(sent, dtype=np.float64)
        if gripper is None or obs.shape != (OBS_DIM,) or sent.shape != (ACTION_DIM,):
            return None
        gripper = np.asarray(gripper, dtype=np.float64)
        if gripper.shape != (GRIPPER_STATE.dim,) or not all(np.all(np.isfinite(v)) for v in (obs, gripper, sent)):
            return None
        self.world.set_observed_state(self._row, obs[None], GRIPPER_STATE.get(gripper, "finger_setpoint")[:1],
                                      GRIPPER_STATE.get(gripper, "finger_pos")[None], GRIPPER_STATE.get(gripper, "finger_vel")[None])
        next_obs = self.world.step(sent[None]).obs[0].copy()
        next_gripper = self.world.gripper_state()[0].copy()
        if not (np.all(np.isfinite(next_obs)) and np.all(np.isfinite(next_gripper))):
            return None
        return Prediction(next_obs, next_gripper)

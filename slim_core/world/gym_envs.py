"""Gymnasium front-ends of the world: one world (``PandaEnv``) and N worlds (``PandaVectorEnv``).

Both return r_reach as the reward; the safety indicator, which constraint fired and
the object_off_table event are in ``info``. ``PandaVectorEnv`` uses Gymnasium's
SAME_STEP autoreset: a finished world is reset inside ``step``, ``obs`` holds its new
first observation and ``info["final_obs"]`` (masked by ``info["_final_obs"]``) the last
observation of the finished episode.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from slim_core.layout import ACTION_DIM, OBS_DIM
from slim_core.rewards import reach_reward
from slim_core.world.world import PandaWorld, StepResult, WorldConfig

OBSERVATION_SPACE = gym.spaces.Box(-np.inf, np.inf, shape=(OBS_DIM,), dtype=np.float64)
ACTION_SPACE = gym.spaces.Box(-1.0, 1.0, shape=(ACTION_DIM,), dtype=np.float64)


def _info(result: StepResult, index: slice | int) -> dict[str, Any]:
    return {
        "unsafe": result.unsafe[index],
        "object_off_table": result.object_off_table[index],
        "episode_step": result.episode_step[index],
        **{f"constraint/{name}": fired[index] for name, fired in result.constraints.items()},
    }


class PandaEnv(gym.Env):
    """One Panda tabletop world as a ``gymnasium.Env``.

    As Gymnasium requires, ``reset()`` comes first and again after every step that
    returned terminated or truncated; ``step`` raises ``gymnasium.error.ResetNeeded``
    otherwise (the world underneath has already begun a new episode, which the caller
    has not seen).
    """

    metadata = {"render_modes": []}

    def __init__(self, config: WorldConfig = WorldConfig()) -> None:
        self.observation_space = OBSERVATION_SPACE
        self.action_space = ACTION_SPACE
        self.world = PandaWorld(config, n_envs=1, seed=0, n_threads=1)
        self._seeded = False
        self._needs_reset = True

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if seed is None and not self._seeded:  # first reset without a seed: draw one, as Gymnasium does
            seed = int(self.np_random.integers(2**31))
        self._seeded = True
        self._needs_reset = False
        return self.world.reset(seed)[0], {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (ACTION_DIM,):
            raise ValueError(f"action must have shape ({ACTION_DIM},), got {action.shape}")
        if self._needs_reset:
            raise gym.error.ResetNeeded("PandaEnv.step: call reset() first, and again after an episode terminated or truncated")
        result = self.world.step(action[None])
        # The world resets itself at the end of an episode; a single env returns the
        # final observation and waits for the caller's reset().
        self._needs_reset = bool(result.terminated[0] or result.truncated[0])
        return (
            result.final_obs[0],
            float(reach_reward(result.final_obs[0])),
            bool(result.terminated[0]),
            bool(result.truncated[0]),
            _info(result, 0),
        )


class PandaVectorEnv(gym.vector.VectorEnv):
    """N Panda worlds as a ``gymnasium.vector.VectorEnv`` (SAME_STEP autoreset)."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int, config: WorldConfig = WorldConfig(), n_threads: int = 0) -> None:
        self.num_envs = num_envs
        self.single_observation_space = OBSERVATION_SPACE
        self.single_action_space = ACTION_SPACE
        self.observation_space = batch_space(OBSERVATION_SPACE, num_envs)
        self.action_space = batch_space(ACTION_SPACE, num_envs)
        self.world = PandaWorld(config, n_envs=num_envs, seed=0, n_threads=n_threads)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        return self.world.reset(seed), {}

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        result = self.world.step(actions)
        done = result.terminated | result.truncated
        info = _info(result, slice(None))
        info["final_obs"] = result.final_obs
        info["_final_obs"] = done
        return result.obs, reach_reward(result.final_obs), result.terminated, result.truncated, info

    def close_extras(self, **kwargs: Any) -> None:
        self.world.close()

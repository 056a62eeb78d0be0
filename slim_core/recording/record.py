"""Recording a plain-Python world rollout on slim's topics (the same names the ROS nodes use).

``WorldRecorder`` writes what one world of a ``PandaWorld`` does at each control step. Every
value comes from the step's ``StepResult`` (the state the action led to, before any autoreset),
so the bag holds exactly the numbers online evaluation sees: ``slim analyze`` recomputes the
metrics from it and gets the same results.

Per step t (stamp (t + 1) * control_dt, sim time): /clock, /joint_states, /slim/ee_pose,
/slim/object_pose, /slim/object_poses (several cubes), /slim/observation, /slim/arm_command,
/slim/rewards, /slim/safety. On change: /slim/skill, /slim/goal; once: /slim/waypoints.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from slim_core.layout import OBS
from slim_core.recording import messages
from slim_core.recording import topics as T
from slim_core.recording.bag import BagWriter


class WorldRecorder:
    """Writes world ``env`` of ``world`` into ``bag``; call ``record_step`` after each ``world.step``.

    Joint states come from the observation: the 7 arm joints exactly, each finger as half the
    gripper opening (the Panda's fingers are symmetric), so a step that autoreset still records
    the state it reached.
    """

    def __init__(self, bag: BagWriter, world, env: int = 0,
                 listeners: tuple[Callable[[str, Mapping[str, Any], int], None], ...] = ()) -> None:
        self.bag = bag
        self.listeners = listeners  # e.g. a live Rerun view: called with (topic, message, stamp_ns)
        self.world = world
        self.env = env
        self.dt_ns = round(world.config.control_dt * 1e9)
        self.steps = 0
        self.joint_names = tuple(world.joint_names)
        self.n_cubes = world.config.n_cubes
        self._skill: np.ndarray | None = None
        self._goal: np.ndarray | None = None

    @property
    def stamp_ns(self) -> int:
        return self.steps * self.dt_ns

    def record_skill(self, z: np.ndarray) -> None:
        """Publish the skill when it changes (a latched topic)."""
        z = np.asarray(z, dtype=np.float64)
        if self._skill is None or not np.array_equal(z, self._skill):
            self._skill = z.copy()
            self._write(T.SKILL, messages.skill(z), self.stamp_ns)

    def record_goal(self, goal: np.ndarray) -> None:
        goal = np.asarray(goal, dtype=np.float64)
        if self._goal is None or not np.array_equal(goal, self._goal):
            self._goal = goal.copy()
            self._write(T.GOAL, messages.point_stamped(self.stamp_ns, goal), self.stamp_ns)

    def record_waypoints(self, points: np.ndarray) -> None:
        self._write(T.WAYPOINTS, messages.path(self.stamp_ns, np.asarray(points, dtype=np.float64)), self.stamp_ns)

    def _write(self, name: str, message: Mapping[str, Any], stamp_ns: int) -> None:
        self.bag.write(name, message, stamp_ns)
        for listener in self.listeners:
            listener(name, message, stamp_ns)

    def record_step(self, actions: np.ndarray, result, extra_rewards: Mapping[str, float] | None = None) -> None:
        """One control step: ``actions`` (N, 7) given to ``world.step`` and its ``StepResult``."""
        self.steps += 1
        stamp, e, write = self.stamp_ns, self.env, self._write
        obs = result.final_obs[e]
        joints = np.empty((2, 9))
        joints[0, :7], joints[1, :7] = obs[_ARM_POS], obs[_ARM_VEL]
        joints[0, 7:], joints[1, 7:] = obs[_GRIPPER_POS] / 2, obs[_GRIPPER_VEL] / 2
        unsafe = bool(result.unsafe[e])
        constraints = {name: bool(fired[e]) for name, fired in result.constraints.items()}
        rewards = {"reach": float(result.reach_reward[e]), "safety": -float(unsafe)}
        if extra_rewards:
            rewards.update(extra_rewards)

        write(T.CLOCK, messages.clock(stamp), stamp)
        write(T.JOINT_STATES, messages.joint_state(stamp, self.joint_names, joints[0], joints[1]), stamp)
        write(T.EE_POSE, messages.pose_stamped(stamp, obs[_EE_POS], obs[_EE_QUAT]), stamp)
        write(T.OBJECT_POSE, messages.pose_stamped(stamp, obs[_OBJECT_POS], obs[_OBJECT_QUAT]), stamp)
        if self.n_cubes > 1:
            write(T.OBJECT_POSES, messages.pose_array(stamp, self.world.object_poses()[e]), stamp)
        write(T.OBSERVATION, messages.observation(obs), stamp)
        write(T.ARM_COMMAND, messages.arm_command(actions[e]), stamp)
        write(T.REWARDS, messages.rewards(rewards), stamp)
        write(T.SAFETY, messages.safety(stamp, constraints, unsafe), stamp)


# Observation fields, looked up once.
_ARM_POS = slice(OBS["joint_pos"].start, OBS["joint_pos"].start + 7)
_ARM_VEL = slice(OBS["joint_vel"].start, OBS["joint_vel"].start + 7)
_GRIPPER_POS, _GRIPPER_VEL = OBS["joint_pos"].stop - 1, OBS["joint_vel"].stop - 1
_EE_POS, _EE_QUAT, _OBJECT_POS, _OBJECT_QUAT = (OBS[f] for f in ("ee_pos", "ee_quat", "object_pos", "object_quat"))

"""Recording a plain-Python world rollout on slim's topics (the same names the ROS nodes use).

``WorldRecorder`` records what one world of a ``PandaWorld`` does at each control step. Every
value comes from the step's ``StepResult`` (the state the action led to, before any autoreset),
so the bag holds exactly the numbers online evaluation sees: ``slim analyze`` recomputes the
metrics from it and gets the same results.

Per step t (stamp (t + 1) * control_dt, sim time): /clock, /joint_states, /slim/ee_pose,
/slim/object_pose, /slim/object_poses (several cubes), /slim/observation, /slim/arm_command,
/slim/rewards, /slim/safety. On change: /slim/skill, /slim/goal; once: /slim/waypoints.
The arm command is a sensor_msgs/Joy, as on the ROS graph: the arm delta as requested (float32;
the world clips it to [-1, 1] where it enters) and the gripper bit.

Why it buffers: encoding eight messages one by one costs ~50-100 us a step in Python, 4-10 %
of a 1.4 ms world step. ``record_step`` only copies the step's numbers (a few us); every
``flush_period_s`` of the bag, the buffered steps are encoded topic by topic with the batch
encoders of ``slim_core.recording.cdr`` (about 0.1 us a message) and the chunk is written. So a
crash loses at most the same ``flush_period_s`` as the bag itself.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from slim_core.layout import OBS
from slim_core.recording import cdr, messages
from slim_core.recording import topics as T
from slim_core.recording.bag import BagWriter
from slim_core.rewards import reach_reward, safety_reward

Listener = Callable[[str, Mapping[str, Any], int], None]


@dataclass
class _Step:
    stamp_ns: int
    obs: np.ndarray  # (42,)
    action: np.ndarray  # (7,)
    reward_names: tuple[str, ...]
    rewards: tuple[float, ...]
    flags: tuple[tuple[str, bool], ...]  # (constraint, fired)
    unsafe: bool
    object_poses: np.ndarray | None  # (n_cubes, 7) with several cubes


class WorldRecorder:
    """Records world ``env`` of ``world`` into ``bag``; call ``record_step`` after each ``world.step``.

    Joint states come from the observation: the 7 arm joints exactly, each finger as half the
    gripper opening (the Panda's fingers are symmetric), so a step that autoreset still records
    the state it reached. ``listeners`` (e.g. a live Rerun view) get every message as a dict
    when it happens: ``listener(topic, message, stamp_ns)``.
    """

    def __init__(self, bag: BagWriter, world, env: int = 0, listeners: tuple[Listener, ...] = ()) -> None:
        self.bag = bag
        self.listeners = listeners
        self.world = world
        self.env = env
        self.dt_ns = round(world.config.control_dt * 1e9)
        self.steps = 0
        self.joint_names = tuple(world.joint_names)
        self.n_cubes = world.config.n_cubes
        self._skill: np.ndarray | None = None
        self._goal: np.ndarray | None = None
        self._pending: list[_Step] = []
        self._pending_since = 0.0
        bag.add_buffer(self.drain)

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
            self._write(T.GOAL, messages.pose_stamped(self.stamp_ns, goal, messages.IDENTITY_QUAT), self.stamp_ns)

    def record_waypoints(self, points: np.ndarray) -> None:
        self._write(T.WAYPOINTS, messages.path(self.stamp_ns, np.asarray(points, dtype=np.float64)), self.stamp_ns)

    def _write(self, name: str, message: Mapping[str, Any], stamp_ns: int) -> None:
        self.drain()  # the steps before this message go first
        self.bag.write(name, message, stamp_ns)
        for listener in self.listeners:
            listener(name, message, stamp_ns)

    def record_step(self, actions: np.ndarray, result, extra_rewards: Mapping[str, float] | None = None) -> None:
        """One control step: ``actions`` (N, 7) given to ``world.step`` and its ``StepResult``."""
        self.steps += 1
        e = self.env
        unsafe = bool(result.unsafe[e])
        rewards = {"reach": float(reach_reward(result.final_obs[e])), "safety": float(safety_reward(unsafe))}
        if extra_rewards:
            rewards.update(extra_rewards)
        step = _Step(
            self.stamp_ns, result.final_obs[e].copy(), np.array(actions[e], dtype=np.float64),
            tuple(rewards), tuple(rewards.values()),
            tuple((name, bool(fired[e])) for name, fired in result.constraints.items()), unsafe,
            self.world.object_poses()[e] if self.n_cubes > 1 else None,
        )
        if not self._pending:
            self._pending_since = time.monotonic()
        self._pending.append(step)
        for listener in self.listeners:
            for name, message in self._step_messages(step):
                listener(name, message, step.stamp_ns)
        if time.monotonic() - self._pending_since >= self.bag.flush_period_s:
            self.bag.flush()  # drains this buffer, then writes the chunk

    def _step_messages(self, step: _Step) -> list[tuple[str, Mapping[str, Any]]]:
        """One step as message dicts (for listeners; the bag gets the same bytes in batches)."""
        stamp, obs = step.stamp_ns, step.obs
        positions, velocities = _joint_states(obs[None])
        found = [
            (T.CLOCK, messages.clock(stamp)),
            (T.JOINT_STATES, messages.joint_state(stamp, self.joint_names, positions[0], velocities[0])),
            (T.EE_POSE, messages.pose_stamped(stamp, obs[OBS["ee_pos"]], obs[OBS["ee_quat"]])),
            (T.OBJECT_POSE, messages.pose_stamped(stamp, obs[OBS["object_pos"]], obs[OBS["object_quat"]])),
            (T.OBSERVATION, messages.observation(stamp, obs)),
            (T.ARM_COMMAND, messages.arm_command(stamp, step.action)),
            (T.REWARDS, messages.rewards(dict(zip(step.reward_names, step.rewards)))),
            (T.SAFETY, messages.safety(stamp, dict(step.flags), step.unsafe)),
        ]
        if step.object_poses is not None:
            found.insert(4, (T.OBJECT_POSES, messages.pose_array(stamp, step.object_poses)))
        return found

    def drain(self) -> None:
        """Encode and write the buffered steps (the bag calls this on flush and close)."""
        if not self._pending:
            return
        steps, self._pending = self._pending, []
        bag, frame = self.bag, T.WORLD_FRAME
        stamps = np.array([s.stamp_ns for s in steps], dtype=np.int64)
        obs = np.stack([s.obs for s in steps])
        positions, velocities = _joint_states(obs)
        bag.write_batch(T.CLOCK, T.TOPICS[T.CLOCK].msgtype, stamps, cdr.batch_clock(stamps))
        bag.write_batch(T.JOINT_STATES, T.TOPICS[T.JOINT_STATES].msgtype, stamps,
                        cdr.batch_joint_state(stamps, self.joint_names, positions, velocities))
        for name, pos, quat in ((T.EE_POSE, "ee_pos", "ee_quat"), (T.OBJECT_POSE, "object_pos", "object_quat")):
            bag.write_batch(name, T.TOPICS[name].msgtype, stamps,
                            cdr.batch_pose_stamped(stamps, obs[:, OBS[pos]], obs[:, OBS[quat]], frame))
        for step in steps:
            if step.object_poses is not None:
                bag.write(T.OBJECT_POSES, messages.pose_array(step.stamp_ns, step.object_poses), step.stamp_ns)
        bag.write_batch(T.OBSERVATION, T.TOPICS[T.OBSERVATION].msgtype, stamps,
                        cdr.batch_joint_state(stamps, OBS.element_names, obs, None))
        arm, close = messages.action_to_command(np.stack([s.action for s in steps]))
        bag.write_batch(T.ARM_COMMAND, T.TOPICS[T.ARM_COMMAND].msgtype, stamps,
                        cdr.batch_joy(stamps, arm, close[:, None], frame))
        # Rewards and safety: one batch per distinct field table / safety status.
        for names, group in _groups(steps, lambda s: s.reward_names):
            layout = messages.array_layout(tuple((n, 1) for n in names))["layout"]
            bag.write_batch(T.REWARDS, T.TOPICS[T.REWARDS].msgtype, stamps[group],
                            cdr.batch_float64_array(layout, np.array([steps[i].rewards for i in group])))
        for (flags, unsafe), group in _groups(steps, lambda s: (s.flags, s.unsafe)):
            bag.write_batch(T.SAFETY, T.TOPICS[T.SAFETY].msgtype, stamps[group],
                            cdr.batch_diagnostic_array(stamps[group], messages.safety_status(flags, unsafe), frame))


def _joint_states(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, 9) positions and velocities: 7 arm joints, then each finger as half the opening."""
    joint_pos, joint_vel = obs[:, OBS["joint_pos"]], obs[:, OBS["joint_vel"]]
    positions = np.concatenate([joint_pos[:, :7], joint_pos[:, 7:] / 2, joint_pos[:, 7:] / 2], axis=1)
    velocities = np.concatenate([joint_vel[:, :7], joint_vel[:, 7:] / 2, joint_vel[:, 7:] / 2], axis=1)
    return positions, velocities


def _groups(steps: list[_Step], key: Callable[[_Step], Any]) -> list[tuple[Any, np.ndarray]]:
    """(key, indices) of the steps sharing each key, in order of first appearance."""
    found: dict[Any, list[int]] = {}
    for i, step in enumerate(steps):
        found.setdefault(key(step), []).append(i)
    return [(k, np.array(v)) for k, v in found.items()]

"""The safety indicator I(s) of the paper (Eq. 6), one named constraint at a time.

The same code serves the training reward (``r_safety = -I(s)``), evaluation metrics and
the ROS safety monitor. Every constraint reads the state through the named observation
layout; self-collision needs contact geometry, which the world reads from a MuJoCo
contact sensor and the monitor recomputes from joint angles (``SelfCollisionChecker``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import mujoco
import numpy as np

from slim_core.layout import OBS
from slim_core.world.model import ARM_JOINTS, FINGER_JOINTS, JOINT_LOWER, JOINT_UPPER, JOINT_VEL_MAX, ROBOT_BODIES

CONSTRAINTS = ("joint_position", "joint_velocity", "self_collision", "ee_velocity", "workspace")


@dataclass(frozen=True)
class SafetyConfig:
    """Thresholds of the safety constraints (SI units)."""

    joint_margin: float = 0.05
    """joint_position fires when an arm joint is closer than this to a limit (rad)."""
    joint_velocity_fraction: float = 0.9
    """joint_velocity fires above this fraction of the Panda's joint velocity limits."""
    ee_linear_speed_max: float = 1.0
    """ee_velocity fires above this tool speed (m/s; the flange limit is 1.7)."""
    ee_angular_speed_max: float = 2.0
    """ee_velocity fires above this tool angular speed (rad/s; the flange limit is 2.5)."""
    workspace_low: tuple[float, float, float] = (0.15, -0.5, 0.005)
    """workspace fires when the tool centre point leaves this box (m, world frame) ..."""
    workspace_high: tuple[float, float, float] = (0.85, 0.5, 0.75)
    """... whose upper corner is this."""

    def __post_init__(self) -> None:
        if self.joint_margin < 0 or not 0 < self.joint_velocity_fraction <= 1:
            raise ValueError("joint_margin must be >= 0 and joint_velocity_fraction in (0, 1]")
        if self.ee_linear_speed_max <= 0 or self.ee_angular_speed_max <= 0:
            raise ValueError("end-effector speed limits must be positive")
        if np.any(np.asarray(self.workspace_low) >= np.asarray(self.workspace_high)):
            raise ValueError("workspace_low must be below workspace_high on every axis")

    def tightened(self, distance_m: float, angle_rad: float, speed_fraction: float) -> "SafetyConfig":
        """The same constraints with a safety margin: the workspace shrunk by ``distance_m`` on
        every side, the joint margin widened by ``angle_rad``, speed limits scaled by
        ``speed_fraction`` (< 1)."""
        return replace(
            self,
            joint_margin=self.joint_margin + angle_rad,
            joint_velocity_fraction=self.joint_velocity_fraction * speed_fraction,
            ee_linear_speed_max=self.ee_linear_speed_max * speed_fraction,
            ee_angular_speed_max=self.ee_angular_speed_max * speed_fraction,
            workspace_low=tuple(np.asarray(self.workspace_low) + distance_m),
            workspace_high=tuple(np.asarray(self.workspace_high) - distance_m),
        )


class SafetyChecker:
    """Evaluates every constraint on a batch of observations."""

    def __init__(self, config: SafetyConfig = SafetyConfig()) -> None:
        self.config = config
        self._q_low = JOINT_LOWER + config.joint_margin
        self._q_high = JOINT_UPPER - config.joint_margin
        self._dq_max = JOINT_VEL_MAX * config.joint_velocity_fraction
        self._ws_low = np.asarray(config.workspace_low)
        self._ws_high = np.asarray(config.workspace_high)

    def evaluate(self, obs: np.ndarray, self_collision: np.ndarray) -> dict[str, np.ndarray]:
        """Which constraint is violated in each state.

        obs: (N, 42) observations; self_collision: (N,) bool.
        Returns {constraint name: (N,) bool}, in the order of ``CONSTRAINTS``.
        """
        q = OBS.get(obs, "joint_pos")[..., :7]
        dq = OBS.get(obs, "joint_vel")[..., :7]
        ee = OBS.get(obs, "ee_pos")
        return {
            "joint_position": np.any((q < self._q_low) | (q > self._q_high), axis=-1),
            "joint_velocity": np.any(np.abs(dq) > self._dq_max, axis=-1),
            "self_collision": np.asarray(self_collision, dtype=bool),
            "ee_velocity": (
                (np.linalg.norm(OBS.get(obs, "ee_linvel"), axis=-1) > self.config.ee_linear_speed_max)
                | (np.linalg.norm(OBS.get(obs, "ee_angvel"), axis=-1) > self.config.ee_angular_speed_max)
            ),
            "workspace": np.any((ee < self._ws_low) | (ee > self._ws_high), axis=-1),
        }

    def position_depth(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """How far (N, 42) states are outside the position constraints, 0 inside:
        {"joint_position": (N,) rad summed over joints, "workspace": (N,) m summed over axes}."""
        outside = lambda x, low, high: (np.maximum(low - x, 0) + np.maximum(x - high, 0)).sum(axis=-1)  # noqa: E731
        return {
            "joint_position": outside(OBS.get(obs, "joint_pos")[..., :7], self._q_low, self._q_high),
            "workspace": outside(OBS.get(obs, "ee_pos"), self._ws_low, self._ws_high),
        }


def indicator(constraints: dict[str, np.ndarray]) -> np.ndarray:
    """I(s): True where any constraint is violated."""
    return np.logical_or.reduce([constraints[name] for name in CONSTRAINTS])


class SelfCollisionChecker:
    """Self-collision from joint angles alone, on a private copy of the scene.

    For consumers that see only the observation (the ROS safety monitor): it places the
    arm, runs MuJoCo's collision detection and counts robot-robot contacts, which the
    model's exclude list already restricts to real self-collisions.
    """

    def __init__(self, model: mujoco.MjModel) -> None:
        self._model = model
        self._data = mujoco.MjData(model)
        robot = {mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in ROBOT_BODIES}
        self._robot_geom = np.array([model.geom_bodyid[g] in robot for g in range(model.ngeom)])
        qpos_of = lambda names: np.array([model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in names])  # noqa: E731
        self._arm_qpos, self._finger_qpos = qpos_of(ARM_JOINTS), qpos_of(FINGER_JOINTS)

    def pairs(self) -> np.ndarray:
        """(P, 2) robot geom pairs MuJoCo collides: other bodies, not parent and child, not
        excluded, compatible contype/conaffinity (the pairs the world's contact sensor counts)."""
        m = self._model
        excluded = {int(sig) for sig in m.exclude_signature}
        geoms = np.flatnonzero(self._robot_geom)
        found = []
        for a in geoms:
            for b in geoms[geoms > a]:
                ba, bb = int(m.geom_bodyid[a]), int(m.geom_bodyid[b])
                lo, hi = min(ba, bb), max(ba, bb)
                if ba == bb or m.body_parentid[ba] == bb or m.body_parentid[bb] == ba or ((lo << 16) + hi) in excluded:
                    continue
                if (m.geom_contype[a] & m.geom_conaffinity[b]) or (m.geom_contype[b] & m.geom_conaffinity[a]):
                    found.append((a, b))
        return np.array(found, dtype=np.int64).reshape(-1, 2)

    def clearance(self, joint_pos: np.ndarray, up_to: float) -> np.ndarray:
        """joint_pos: (N, 8) -> (N,) smallest distance between robot geoms that may collide (m),
        capped at ``up_to`` (farther is not measured)."""
        if not hasattr(self, "_pairs"):
            self._pairs = self.pairs()
            self._bound = self._model.geom_rbound[self._pairs].sum(axis=1)
        joint_pos = np.atleast_2d(joint_pos)
        result = np.full(len(joint_pos), float(up_to))
        m, d = self._model, self._data
        for i, row in enumerate(joint_pos):
            d.qpos[self._arm_qpos] = row[:7]
            d.qpos[self._finger_qpos] = row[7] / 2
            mujoco.mj_kinematics(m, d)
            # Pairs whose bounding spheres are up_to apart are at least that far: not measured (most are).
            gap = np.linalg.norm(d.geom_xpos[self._pairs[:, 0]] - d.geom_xpos[self._pairs[:, 1]], axis=1) - self._bound
            for a, b in self._pairs[gap < up_to]:
                result[i] = min(result[i], mujoco.mj_geomDistance(m, d, int(a), int(b), up_to, None))
        return result

    def __call__(self, joint_pos: np.ndarray) -> np.ndarray:
        """joint_pos: (N, 8) arm angles + gripper opening -> (N,) bool."""
        joint_pos = np.atleast_2d(joint_pos)
        result = np.zeros(len(joint_pos), dtype=bool)
        m, d = self._model, self._data
        for i, row in enumerate(joint_pos):
            d.qpos[self._arm_qpos] = row[:7]
            d.qpos[self._finger_qpos] = row[7] / 2
            mujoco.mj_fwdPosition(m, d)
            geoms = d.contact.geom[: d.ncon]
            result[i] = bool(np.any(self._robot_geom[geoms[:, 0]] & self._robot_geom[geoms[:, 1]]))
        return result

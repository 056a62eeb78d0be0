"""Operational space control (Khatib 1987), batched over worlds.

For each world, with arm Jacobian J (6x7) at the tool centre point, joint-space mass
matrix M (7x7) and task-space inertia Lambda = (J M^-1 J^T)^-1:

    F   = Lambda (Kp e + Kd (v_ref - J qdot))             task-space PD on the pose error e
    tau = J^T F + (I - J^T Jbar^T) M (Kp_n (q0 - q) - Kd_n qdot)   + posture in the null space
          + D qdot                                         cancels the joints' viscous damping

with Jbar = M^-1 J^T Lambda, the dynamically consistent inverse, so the posture term
never disturbs the tool. The caller moves the goal along a reference ramp at the
constant twist v_ref (the commanded delta spread over the control step), so the tool
tracks the ramp instead of lagging behind a goal that a pure PD would chase, and a held
action moves the tool by its delta each step (within 3 %, tested). Gravity is
compensated by MuJoCo itself (body ``gravcomp``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np


@dataclass(frozen=True)
class OscGains:
    """Stiffnesses of the controller; dampings are critical (2 sqrt(k)) on the decoupled dynamics."""

    position: float = 150.0
    """task-space stiffness on position error (1/s^2 after decoupling by Lambda)."""
    orientation: float = 150.0
    """task-space stiffness on orientation error."""
    posture: float = 10.0
    """null-space stiffness pulling the arm toward its start posture."""
    singularity_damping: float = 1e-4
    """added to J M^-1 J^T before inversion, keeping Lambda finite near singular poses."""

    def __post_init__(self) -> None:
        if min(self.position, self.orientation, self.posture) <= 0:
            raise ValueError("OSC stiffnesses must be positive")

    # Derived once per gains: a torque update runs 5 times a control step, per world and per twin.
    @cached_property
    def task_stiffness(self) -> np.ndarray:
        """(6,) Kp on position and orientation error."""
        return np.array([self.position] * 3 + [self.orientation] * 3)

    @cached_property
    def task_damping(self) -> np.ndarray:
        """(6,) Kd, critical: 2 sqrt(Kp)."""
        return 2.0 * np.sqrt(self.task_stiffness)

    @cached_property
    def task_damping_column(self) -> np.ndarray:
        """(6, 1) Kd, to scale a stack of column vectors."""
        return self.task_damping[:, None]

    @cached_property
    def posture_damping(self) -> float:
        """Kd of the posture term, critical: 2 sqrt(Kp_n)."""
        return 2.0 * float(np.sqrt(self.posture))

    @cached_property
    def singularity_regularizer(self) -> np.ndarray:
        """(6, 6) added to J M^-1 J^T before inversion."""
        return self.singularity_damping * np.eye(6)


def orientation_error(goal: np.ndarray, current: np.ndarray) -> np.ndarray:
    """(N, 3) world-frame rotation error taking ``current`` (N,3,3) toward ``goal``.

    0.5 * sum_i current_i x goal_i over the frames' axes: equals sin(angle) * axis, the
    usual small-angle pose error, exact in direction for any angle below pi. Computed as half
    the axial vector of G C^T - C G^T (sum_i g_i c_i^T - c_i g_i^T, and b a^T - a b^T is the
    cross-product matrix of a x b): one product instead of nine cross products.
    """
    turn = goal @ current.transpose(0, 2, 1)
    skew = turn - turn.transpose(0, 2, 1)
    return 0.5 * skew[:, _AXIAL_ROWS, _AXIAL_COLS]


_AXIAL_ROWS, _AXIAL_COLS = np.array([2, 0, 1]), np.array([1, 2, 0])  # (w_x, w_y, w_z) of a skew matrix


def osc_torques(
    jacobian: np.ndarray,
    mass: np.ndarray,
    qpos: np.ndarray,
    qvel: np.ndarray,
    pose_error: np.ndarray,
    reference_twist: np.ndarray,
    posture: np.ndarray,
    damping: np.ndarray,
    gains: OscGains,
) -> np.ndarray:
    """Joint torques (N, 7) from J (N,6,7), M (N,7,7), q, qdot (N,7), pose error and reference twist (N,6),
    the posture q0 (7,) and the joints' viscous damping D (7,).

    Written for few worlds as much as for many: the safety monitor's twin steps one world, where
    numpy's per-call cost, not the arithmetic, is the time (README, ROS *Speed*). So column vectors
    and matmul instead of einsum, and the task force and the posture's projection out of the task
    space share one solve: J^T F - J^T Jbar^T tau_p = J^T Lambda (a - J M^-1 tau_p), with a the task
    acceleration Kp e + Kd (v_ref - J qdot)."""
    jt = jacobian.transpose(0, 2, 1)
    minv_jt = np.linalg.solve(mass, jt)  # M^-1 J^T, (N, 7, 6)
    qvel_col = qvel[..., None]
    posture_acc = gains.posture * (posture - qpos)[..., None] - gains.posture_damping * qvel_col
    tau_posture = mass @ posture_acc
    task_acc = (gains.task_stiffness * pose_error + gains.task_damping * reference_twist)[..., None] - gains.task_damping_column * (jacobian @ qvel_col)
    force = np.linalg.solve(jacobian @ minv_jt + gains.singularity_regularizer, task_acc - minv_jt.transpose(0, 2, 1) @ tau_posture)
    return (jt @ force + tau_posture)[..., 0] + damping * qvel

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
    def singularity_regularizer(self) -> np.ndarray:
        """(6, 6) added to J M^-1 J^T before inversion."""
        return self.singularity_damping * np.eye(6)


def orientation_error(goal: np.ndarray, current: np.ndarray) -> np.ndarray:
    """(N, 3) world-frame rotation error taking ``current`` (N,3,3) toward ``goal``.

    0.5 * sum_i current_i x goal_i over the frames' axes: equals sin(angle) * axis, the
    usual small-angle pose error, exact in direction for any angle below pi.
    """
    return 0.5 * cross(current.transpose(0, 2, 1), goal.transpose(0, 2, 1)).sum(axis=1)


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
    the posture q0 (7,) and the joints' viscous damping D (7,)."""
    kp, kd = gains.task_stiffness, gains.task_damping
    jt = jacobian.transpose(0, 2, 1)
    minv_jt = np.linalg.solve(mass, jt)  # M^-1 J^T, (N, 7, 6)
    lam = np.linalg.inv(jacobian @ minv_jt + gains.singularity_regularizer)
    twist = np.einsum("nij,nj->ni", jacobian, qvel)
    force = np.einsum("nij,nj->ni", lam, kp * pose_error + kd * (reference_twist - twist))
    posture_acc = gains.posture * (posture - qpos) - 2.0 * np.sqrt(gains.posture) * qvel
    tau_posture = np.einsum("nij,nj->ni", mass, posture_acc)
    # (I - J^T Jbar^T) tau_posture without forming the projector: Jbar^T tau = Lambda J M^-1 tau.
    jbar_t_tau = np.einsum("nij,nj->ni", lam, np.einsum("nji,nj->ni", minv_jt, tau_posture))
    return np.einsum("nij,nj->ni", jt, force - jbar_t_tau) + tau_posture + damping * qvel


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis (np.cross's axis handling costs more than the maths here)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    np.subtract(a1 * b2, a2 * b1, out=out[..., 0])
    np.subtract(a2 * b0, a0 * b2, out=out[..., 1])
    np.subtract(a0 * b1, a1 * b0, out=out[..., 2])
    return out

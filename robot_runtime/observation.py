"""The policy observation o_t from robot state, scaled by the contract's ``observation.layout``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robot_runtime.contract import Contract

GRAVITY_WORLD = np.array([0.0, 0.0, -1.0])
"""Unit gravity direction in the world frame (z up)."""


@dataclass
class RobotState:
    """What the robot's sensors give at one policy step. Joint arrays are in the contract's ``joints.names`` order.

    Attributes:
        base_ang_vel: ``(3,)`` base angular velocity in the base frame, rad/s (IMU gyro).
        projected_gravity: ``(3,)`` unit gravity direction in the base frame, (0, 0, -1) when level.
        joint_pos: ``(12,)`` joint angles, rad.
        joint_vel: ``(12,)`` joint velocities, rad/s.
    """

    base_ang_vel: np.ndarray
    projected_gravity: np.ndarray
    joint_pos: np.ndarray
    joint_vel: np.ndarray


def quat_to_matrix(quat_wxyz: np.ndarray) -> np.ndarray:
    """``(3, 3)`` rotation matrix of a unit quaternion ``(w, x, y, z)`` (normalised first)."""
    q = np.asarray(quat_wxyz, dtype=np.float64)
    n = np.linalg.norm(q)
    if q.shape != (4,) or not np.isfinite(n) or n < 1e-9:
        raise ValueError(f"quaternion must be 4 finite numbers, not all zero, got {quat_wxyz!r}")
    w, x, y, z = q / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def projected_gravity(quat_wxyz: np.ndarray) -> np.ndarray:
    """``R_wb^T @ (0, 0, -1)``: gravity in the base frame from the base orientation (w, x, y, z), world z up."""
    return quat_to_matrix(quat_wxyz).T @ GRAVITY_WORLD


def build_observation(
    contract: Contract, state: RobotState, command: np.ndarray, last_action: np.ndarray
) -> np.ndarray:
    """o_t, ``(obs_dim,)`` float32: each layout term times its scale.

    Args:
        command: ``(3,)`` (vx m/s, vy m/s, yaw rate rad/s) in the base frame.
        last_action: ``(12,)`` the previous ``actions`` output after the clip, zeros at start.

    Raises:
        ValueError: a value of the wrong shape or not finite (the message names it).
    """
    nj = contract.num_joints
    values = {
        "ang_vel": (state.base_ang_vel, 3),
        "projected_gravity": (state.projected_gravity, 3),
        "command": (command, 3),
        "joint_pos": (None if state.joint_pos is None else np.asarray(state.joint_pos) - contract.default_pos, nj),
        "joint_vel": (state.joint_vel, nj),
        "last_action": (last_action, nj),
    }
    obs = np.empty(contract.obs_dim, np.float32)
    for term in contract.layout:
        raw, width = values[term.name]
        v = np.asarray(raw, dtype=np.float64).reshape(-1) if raw is not None else np.empty(0)
        if v.shape != (width,):
            raise ValueError(f"observation term '{term.name}' needs {width} values, got shape {np.shape(raw)}")
        if not np.isfinite(v).all():
            raise ValueError(f"observation term '{term.name}' is not finite: {v.tolist()}")
        obs[term.start : term.stop] = v * np.asarray(term.scale)
    return obs

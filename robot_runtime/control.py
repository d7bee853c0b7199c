"""The contract's joint control: targets from actions, and the PD law with its torque limits."""

from __future__ import annotations

import numpy as np

from robot_runtime.contract import Contract


def clip_actions(contract: Contract, actions: np.ndarray) -> np.ndarray:
    """``clip(a, -action_clip, action_clip)``: the action the PD uses and the next observation's ``last_action``."""
    return np.clip(np.asarray(actions, dtype=np.float32), -contract.action_clip, contract.action_clip)


def joint_targets(contract: Contract, actions: np.ndarray) -> np.ndarray:
    """``q* = default_pos + action_scale * clip(a)``, ``(12,)`` rad in the contract's joint order."""
    return np.asarray(contract.default_pos) + contract.action_scale * clip_actions(contract, actions).astype(np.float64)


class PDController:
    """``tau = clip(kp (q* - q) - kd qd, -limit, limit)`` per joint.

    Args:
        kp: N m / rad; kd: N m s / rad.
        effort_limit: ``(12,)`` N m (the contract's ``control.effort_limit`` or another source).
    """

    def __init__(self, kp: float, kd: float, effort_limit: np.ndarray):
        self.kp = float(kp)
        self.kd = float(kd)
        self.effort_limit = np.asarray(effort_limit, dtype=np.float64)
        if self.effort_limit.ndim != 1 or not (self.effort_limit > 0).all():
            raise ValueError(f"effort limits must be a 1-D array of positive N m, got {effort_limit!r}")

    @classmethod
    def from_contract(cls, contract: Contract) -> PDController:
        return cls(contract.kp, contract.kd, np.asarray(contract.effort_limit))

    def torque(self, q_target: np.ndarray, q: np.ndarray, qd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Returns ``(tau, saturated)``: ``(12,)`` N m after the clip and a bool mask of the clipped joints."""
        raw = self.kp * (q_target - q) - self.kd * qd
        tau = np.clip(raw, -self.effort_limit, self.effort_limit)
        return tau, np.abs(raw) >= self.effort_limit

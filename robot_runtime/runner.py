"""The 50 Hz policy loop's state: history, memory, is_first, last action and the depth buffer schedule.

One :meth:`PolicyRunner.step` is one policy call (``docs/DEPLOYMENT.md`` section 6): it builds o_t, feeds the graph
with the carried state, keeps the fed-back outputs and returns the joint targets for the PD.

Depth schedule (the training ``DepthSensor``): a new frame is due on every step ``s`` with
``s % update_period_steps == 0`` counted from the (re)start; the buffer is ``[older, newer]``; the first frame
after a (re)start fills both slots; between due steps the same buffer is fed again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robot_runtime.control import clip_actions, joint_targets
from robot_runtime.depth import DepthBuffer, preprocess_depth_cv
from robot_runtime.observation import RobotState, build_observation
from robot_runtime.policy import OnnxPolicy


@dataclass
class StepOutput:
    """One policy step's result.

    Attributes:
        actions: ``(12,)`` a_t as the graph returned it.
        joint_targets: ``(12,)`` q* in rad (contract joint order), from the clipped actions.
        obs: ``(obs_dim,)`` the o_t that was fed.
    """

    actions: np.ndarray
    joint_targets: np.ndarray
    obs: np.ndarray


class PolicyRunner:
    """Carries the policy's state between calls.

    Args:
        policy: the loaded graph with its contract.
    """

    def __init__(self, policy: OnnxPolicy):
        self.policy = policy
        c = self.contract = policy.contract
        self.depth_buffer = DepthBuffer(c.depth.height, c.depth.width, c.depth.frames) if c.depth else None
        self.reset()

    def reset(self) -> None:
        """(Re)start: ``is_first = 1``, ``last_action = 0``, step 0, empty depth buffer, zero history / memory."""
        c = self.contract
        self.history = np.zeros((1, *c.inputs["history"]), np.float32)
        self.memory = np.zeros((1, *c.inputs["memory"]), np.float32) if c.is_recurrent else None
        self.last_action = np.zeros(c.num_joints, np.float32)
        self.is_first = True
        self.step_count = 0
        if self.depth_buffer is not None:
            self.depth_buffer.clear()

    @property
    def depth_due(self) -> bool:
        """True when this step takes a new depth frame (vision policies only)."""
        return self.depth_buffer is not None and self.step_count % self.contract.depth.update_period_steps == 0

    def preprocess(self, raw_mm: np.ndarray) -> np.ndarray:
        """Raw sensor frame (``uint16`` mm, 0 = no data) -> normalised ``(H, W)`` frame (the contract's kwargs)."""
        return preprocess_depth_cv(raw_mm, **self.contract.depth.preprocess)

    def step(
        self,
        state: RobotState,
        command: np.ndarray,
        depth_raw_mm: np.ndarray | None = None,
        depth_frame: np.ndarray | None = None,
    ) -> StepOutput:
        """One policy call.

        Args:
            state: the robot's state now.
            command: ``(3,)`` (vx m/s, vy m/s, yaw rate rad/s), base frame.
            depth_raw_mm: the newest raw depth frame when :attr:`depth_due` (preprocessed with the contract's
                kwargs), else None.
            depth_frame: instead of ``depth_raw_mm``, an already normalised ``(H, W)`` frame in [0, 1].

        Raises:
            ValueError: a frame missing on a due step or given on another, or bad state values.
        """
        c = self.contract
        given = depth_raw_mm is not None or depth_frame is not None
        if depth_raw_mm is not None and depth_frame is not None:
            raise ValueError("give depth_raw_mm or depth_frame, not both")
        if self.depth_due and not given:
            raise ValueError(f"policy step {self.step_count} is a depth step: a new frame is due")
        if given and not self.depth_due:
            raise ValueError(
                f"policy step {self.step_count} is not a depth step (a frame every "
                f"{c.depth.update_period_steps if c.depth else 'never'} steps): the frame would be dropped"
            )
        if given:
            self.depth_buffer.push(self.preprocess(depth_raw_mm) if depth_raw_mm is not None else depth_frame)
        obs = build_observation(c, state, command, self.last_action)
        feeds = {
            "obs": obs[None],
            "history": self.history,
            "is_first": np.full(1, 1.0 if self.is_first else 0.0, np.float32),
        }
        if self.depth_buffer is not None:
            feeds["depth"] = self.depth_buffer.array()
        if self.memory is not None:
            feeds["memory"] = self.memory
        out = self.policy(feeds)
        actions = out["actions"][0]
        if not np.isfinite(actions).all():
            raise ValueError(f"policy returned non-finite actions at step {self.step_count}: {actions.tolist()}")
        for src, dst in c.feedback.items():
            setattr(self, dst, out[src].astype(np.float32))
        self.last_action = clip_actions(c, actions)
        self.is_first = False
        self.step_count += 1
        return StepOutput(actions=actions, joint_targets=joint_targets(c, actions), obs=obs)

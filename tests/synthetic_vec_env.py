"""Test-only rsl-rl VecEnv producing the observation groups of docs/ARCHITECTURE.md with structured random data.

Structure (so that learning can be checked):
- o_t (45): dims 0..32 follow an AR(1) process, dims 33..44 are the previous action (clipped, scaled);
  ``proprio_history`` is the last 10 o_t (oldest first), reset to the current o_t.
- ``est_explicit`` (11) is a deterministic function of the history: velocity = 1.5 * mean over the 10 history steps
  of o[0:3]; per-foot (|f_xy|, f_z) = tanh of sums of entries of the two newest o_t.
- A per-env terrain value h_t (random walk) is rendered into the depth frames (10 Hz: a new frame every
  ``depth_period`` steps, 2-frame buffer, older first, in [0, 1]); ``est_height_scan`` = h_t * profile;
  ``est_foot_scan`` depends on h_{t-3} (terrain the camera saw earlier) and the joint positions.
- reward = -mean((a - 0.5 * o[21:33])^2); episodes end at ``max_episode_length`` (time-out) or randomly.
- ``state_dict()`` / ``load_state_dict()`` expose a small curriculum state (per-env level, reset counter).
"""

from __future__ import annotations

import torch
from rsl_rl.env import VecEnv
from tensordict import TensorDict

OBS_DIM = 45
NUM_ACTIONS = 12


class SyntheticVecEnv(VecEnv):
    def __init__(
        self,
        num_envs: int = 8,
        depth_hw: tuple[int, int] = (48, 64),
        history_len: int = 10,
        height_scan_dim: int = 33,
        foot_scan_points: int = 5,
        max_episode_length: int = 20,
        depth_period: int = 2,
        termination_prob: float = 0.02,
        device: str = "cpu",
        seed: int = 0,
    ) -> None:
        self.num_envs = num_envs
        self.num_actions = NUM_ACTIONS
        self.max_episode_length = max_episode_length
        self.device = device
        self.cfg = {"name": "synthetic", "num_envs": num_envs, "depth_hw": list(depth_hw)}
        self.H, self.W = depth_hw
        self.L, self.P, self.K = history_len, height_scan_dim, foot_scan_points
        self.depth_period, self.termination_prob = depth_period, termination_prob
        self.gen = torch.Generator(device=device).manual_seed(seed)
        n = num_envs
        self.episode_length_buf = torch.zeros(n, dtype=torch.long, device=device)
        self.o = torch.zeros(n, OBS_DIM, device=device)
        self.history = torch.zeros(n, history_len, OBS_DIM, device=device)
        self.h = torch.zeros(n, 4, device=device)  # terrain value now and 3 steps back (newest first)
        self.frames = torch.zeros(n, 2, self.H, self.W, device=device)
        self.level = torch.zeros(n, dtype=torch.long, device=device)
        self.num_resets = 0
        self.global_step = 0
        rows = torch.linspace(0.0, 1.0, self.H, device=device).view(1, self.H, 1)
        cols = torch.linspace(0.0, 1.0, self.W, device=device).view(1, 1, self.W)
        self._rows, self._cols = rows, cols
        self._profile = torch.linspace(-1.0, 1.0, self.P, device=device)
        self._reset(torch.ones(n, dtype=torch.bool, device=device))

    # --- helpers ------------------------------------------------------------------------------------------------
    def _randn(self, *shape: int) -> torch.Tensor:
        return torch.randn(*shape, generator=self.gen, device=self.device)

    def _rand(self, *shape: int) -> torch.Tensor:
        return torch.rand(*shape, generator=self.gen, device=self.device)

    def _render(self, h: torch.Tensor) -> torch.Tensor:
        """Depth image (N, H, W) in [0, 1] of terrain value h (N,)."""
        h = h.view(-1, 1, 1)
        img = 0.5 + 0.35 * torch.tanh(h) * (self._rows - 0.5) + 0.1 * torch.sin(6.0 * self._cols + 2.0 * h)
        return img.clamp(0.0, 1.0)

    def _reset(self, mask: torch.Tensor) -> None:
        m = mask.view(-1, 1)
        self.o = torch.where(
            m,
            torch.cat([self._randn(self.num_envs, 33), torch.zeros(self.num_envs, 12, device=self.device)], 1),
            self.o,
        )
        self.history = torch.where(m.unsqueeze(-1), self.o.unsqueeze(1).expand(-1, self.L, -1), self.history)
        h0 = self._randn(self.num_envs, 1).expand(-1, 4)
        self.h = torch.where(m, h0, self.h)
        img = self._render(self.h[:, 0]).unsqueeze(1).expand(-1, 2, -1, -1)
        self.frames = torch.where(m.view(-1, 1, 1, 1), img, self.frames)
        self.episode_length_buf = torch.where(mask, torch.zeros_like(self.episode_length_buf), self.episode_length_buf)

    # --- VecEnv -------------------------------------------------------------------------------------------------
    def get_observations(self) -> TensorDict:
        hist = self.history
        vel = 1.5 * hist[:, :, 0:3].mean(dim=1)
        f = torch.tanh(hist[:, -1, 3:11] + 0.5 * hist[:, -2, 11:19])
        forces = torch.stack([f[:, 0::2].abs(), f[:, 1::2]], dim=-1).flatten(1)  # (N, 8) per foot (|f_xy|, f_z)
        explicit = torch.cat([vel, forces], dim=-1)
        height_scan = (self.h[:, :1] * self._profile + 0.1 * torch.cos(3.0 * self._profile)).clamp(-1.0, 1.0)
        foot = self.h[:, 3:4].unsqueeze(1) * torch.linspace(0.5, 1.0, self.K, device=self.device)
        foot_scan = (foot + 0.2 * torch.tanh(self.o[:, 12:16]).unsqueeze(-1)).flatten(1)  # (N, 4K)
        critic = torch.cat([vel, self.o, forces, height_scan], dim=-1)
        return TensorDict(
            {
                "policy": self.o.clone(),
                "proprio_history": hist.clone(),
                "depth": self.frames.clone(),
                "critic": critic,
                "est_explicit": explicit,
                "est_height_scan": height_scan,
                "est_foot_scan": foot_scan,
            },
            batch_size=[self.num_envs],
            device=self.device,
        )

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        a = actions.clamp(-3.0, 3.0)
        reward = -(a - 0.5 * self.o[:, 21:33]).square().mean(dim=-1)
        self.o = torch.cat([0.8 * self.o[:, :33] + 0.6 * self._randn(self.num_envs, 33), 0.5 * a], dim=-1)
        self.history = torch.cat([self.history[:, 1:], self.o.unsqueeze(1)], dim=1)
        h_new = 0.95 * self.h[:, 0] + 0.3 * self._randn(self.num_envs)
        self.h = torch.cat([h_new.unsqueeze(1), self.h[:, :3]], dim=1)
        self.episode_length_buf += 1
        self.global_step += 1
        if self.global_step % self.depth_period == 0:  # new depth frame at the sensor rate
            self.frames = torch.stack([self.frames[:, 1], self._render(self.h[:, 0])], dim=1)
        time_outs = self.episode_length_buf >= self.max_episode_length
        terminated = self._rand(self.num_envs) < self.termination_prob
        dones = time_outs | terminated
        self.level = torch.where(time_outs, self.level + 1, self.level)
        self.num_resets += int(dones.sum())  # test env: the host sync is fine here
        self._reset(dones)
        extras = {"time_outs": time_outs.float(), "log": {"/synthetic/terrain_abs": self.h[:, 0].abs().mean()}}
        return self.get_observations(), reward, dones.float(), extras

    # --- curriculum hook ----------------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"level": self.level.clone(), "num_resets": self.num_resets}

    def load_state_dict(self, state: dict) -> None:
        self.level = state["level"].to(self.device).clone()
        self.num_resets = int(state["num_resets"])


def velocity_target_check(obs: TensorDict) -> torch.Tensor:
    """Max abs deviation of est_explicit velocity from 1.5 * history mean (0 by construction)."""
    return (obs["est_explicit"][:, :3] - 1.5 * obs["proprio_history"][:, :, 0:3].mean(1)).abs().max()


__all__ = ["SyntheticVecEnv", "OBS_DIM", "NUM_ACTIONS", "velocity_target_check"]

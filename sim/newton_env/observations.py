"""The observation layout of the paper, assembled into rsl-rl's TensorDict groups.

o_t (45) = [ang_vel_b * s_w (3), projected gravity (3), command * s_c (3), q - q_default (12),
            qd * s_qd (12), a_{t-1} (12)]

Groups (``N = num_envs``; see docs/ARCHITECTURE.md):

| group               | shape                  | content                                                        |
|---------------------|------------------------|----------------------------------------------------------------|
| ``policy``          | (N, 45)                | o_t with noise                                                 |
| ``proprio_history`` | (N, H, 45)             | o^H: the last H o_t, oldest first (H = 10)                     |
| ``critic``          | (N, 3 + 45 + 8 [+ P])  | [v_b, o_t noise-free, foot forces (|f_xy|, f_z) x 4 / mg, scan] |
| ``est_explicit``    | (N, 11)                | e_t = [v_b (3), foot forces (8) / (m g)], clipped (foot_force_clip) |
| ``depth``           | (N, 2, h, w)           | last two depth frames in [0, 1] (sensors on)                   |
| ``est_height_scan`` | (N, P)                 | s_t base height scan, m (sensors on)                           |
| ``est_foot_scan``   | (N, 4 K)               | F_t foot height scans, m (sensors on)                          |
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from sim import lite3

PROPRIO_DIM = 45
FOOT_FORCE_DIM = 8
EXPLICIT_DIM = 11

# Slices of o_t, for readers (and tests) of the layout.
OBS_SLICES = {
    "ang_vel": slice(0, 3),
    "projected_gravity": slice(3, 6),
    "command": slice(6, 9),
    "joint_pos": slice(9, 21),
    "joint_vel": slice(21, 33),
    "last_action": slice(33, 45),
}


class ObservationBuilder:
    """Builds and caches the observation TensorDict of an env (reads the env's public views)."""

    def __init__(self, env):
        self.env = env
        cfg = env.cfg.observations
        self.cfg = cfg
        n, dev = env.num_envs, env.device
        self.history = torch.zeros(n, cfg.history_length, PROPRIO_DIM, device=dev)
        self.command_scale = torch.tensor(cfg.command_scale, device=dev)
        self.noise_vec = self._noise_vector().to(dev)
        self.weight = lite3.lite3_description().total_mass * 9.81  # N, normalizes contact forces
        self._cached: TensorDict | None = None

    def _noise_vector(self) -> torch.Tensor:
        c = self.cfg
        v = torch.zeros(PROPRIO_DIM)
        if c.noise:
            v[OBS_SLICES["ang_vel"]] = c.noise_ang_vel * c.ang_vel_scale
            v[OBS_SLICES["projected_gravity"]] = c.noise_gravity
            v[OBS_SLICES["joint_pos"]] = c.noise_joint_pos
            v[OBS_SLICES["joint_vel"]] = c.noise_joint_vel * c.joint_vel_scale
        return v

    def proprio(self) -> torch.Tensor:
        """Noise-free o_t ``(N, 45)``."""
        e, c = self.env, self.cfg
        return torch.cat(
            [
                e.base_ang_vel * c.ang_vel_scale,
                e.projected_gravity,
                e.commands * self.command_scale,
                e.joint_pos - e.default_joint_pos,
                e.joint_vel * c.joint_vel_scale,
                e.actions,
            ],
            dim=1,
        )

    def foot_force_features(self) -> torch.Tensor:
        """Per foot (|f_xy|, f_z) in N, ``(N, 8)``."""
        f = self.env.foot_forces
        return torch.stack([torch.norm(f[..., :2], dim=-1), f[..., 2]], dim=-1).reshape(-1, FOOT_FORCE_DIM)

    def observations(self, step: bool = False, reset_mask: torch.Tensor | None = None) -> TensorDict:
        """The current groups. ``step=True`` recomputes them and pushes o_t into the history."""
        if not step and self._cached is not None:
            return self._cached
        e = self.env
        clean = self.proprio()
        noise = (2.0 * torch.rand(clean.shape, generator=e.generator, device=e.device) - 1.0) * self.noise_vec
        obs = clean + noise
        restart = e.episode_length_buf == 0 if reset_mask is None else reset_mask
        self.history.copy_(torch.cat([self.history[:, 1:], obs[:, None]], dim=1))
        torch.where(restart[:, None, None], obs[:, None].expand_as(self.history), self.history, out=self.history)
        c = self.cfg.foot_force_clip
        forces = torch.clamp(self.foot_force_features() / self.weight, -c, c)
        critic = [e.base_lin_vel, clean, forces]
        groups = {
            "policy": obs,
            "proprio_history": self.history.clone(),
            "est_explicit": torch.cat([e.base_lin_vel, forces], dim=1),
        }
        if e.sensors is not None:
            lo, hi = self.cfg.height_scan_clip
            base_scan = torch.clamp(e.sensors.base_scan, lo, hi)
            foot_scan = torch.clamp(e.sensors.foot_scan, lo, hi).reshape(e.num_envs, -1)
            critic.append(base_scan)
            groups["depth"] = e.sensors.depth_frames.clone()
            groups["est_height_scan"] = base_scan
            groups["est_foot_scan"] = foot_scan
        groups["critic"] = torch.cat(critic, dim=1)
        self._cached = TensorDict(groups, batch_size=[e.num_envs], device=e.device)
        return self._cached

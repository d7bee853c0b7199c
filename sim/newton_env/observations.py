"""The observation groups of the paper, assembled into rsl-rl's TensorDict from the env's public views.

The flat groups' layouts (``policy`` o_t, ``critic``, ``est_explicit``: terms, order, sizes, scales, noise, clips)
are the table of ``sim/newton_env/observation_layout.py``; this module fills them in that order.

Groups (``N = num_envs``; see docs/ARCHITECTURE.md):

| group               | shape                  | content                                                        |
|---------------------|------------------------|----------------------------------------------------------------|
| ``policy``          | (N, 45)                | o_t with noise (``observation_layout.POLICY``)                 |
| ``proprio_history`` | (N, H, 45)             | o^H: the last H o_t, oldest first (H = 10)                     |
| ``critic``          | (N, 3 + 45 + 8 [+ P])  | [v_b, o_t noise-free, foot forces, scan] (``CRITIC``)          |
| ``est_explicit``    | (N, 11)                | e_t = [v_b (3), foot forces (8) / (m g)], clipped (``EXPLICIT``) |
| ``depth``           | (N, 2, h, w)           | last two depth frames in [0, 1] (sensors on)                   |
| ``est_height_scan`` | (N, P)                 | s_t base height scan, m (sensors on)                           |
| ``est_foot_scan``   | (N, 4 K)               | F_t foot height scans, m (sensors on)                          |
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from sim import lite3
from sim.newton_env.observation_layout import CRITIC, EXPLICIT, POLICY

PROPRIO_DIM = POLICY.dim()
FOOT_FORCE_DIM = EXPLICIT.term("foot_forces").size
EXPLICIT_DIM = EXPLICIT.dim()


class ObservationBuilder:
    """Builds and caches the observation TensorDict of an env (reads the env's public views)."""

    def __init__(self, env):
        self.env = env
        cfg = env.cfg.observations
        self.cfg = cfg
        n, dev = env.num_envs, env.device
        self.history = torch.zeros(n, cfg.history_length, PROPRIO_DIM, device=dev)
        self.scale = torch.tensor(POLICY.scales(cfg), device=dev)  # (45,) per-entry scales of o_t
        self.noise_vec = torch.tensor(POLICY.noise_amplitudes(cfg)).to(dev)  # (45,) uniform noise amplitudes
        self.weight = lite3.lite3_description().total_mass * 9.81  # N, normalizes contact forces
        self._cached: TensorDict | None = None

    def proprio_terms(self) -> dict[str, torch.Tensor]:
        """The raw (unscaled) quantity of every ``POLICY`` term, ``{name: (N, size)}``."""
        e = self.env
        return {
            "ang_vel": e.base_ang_vel,
            "projected_gravity": e.projected_gravity,
            "command": e.commands,
            "joint_pos": e.joint_pos - e.default_joint_pos,
            "joint_vel": e.joint_vel,
            "last_action": e.actions,
        }

    def proprio(self) -> torch.Tensor:
        """Noise-free o_t ``(N, 45)``: the ``POLICY`` terms in order, times their scales."""
        terms = self.proprio_terms()
        return torch.cat([terms[name] for name in POLICY.names()], dim=1) * self.scale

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
        terms = {
            "lin_vel": e.base_lin_vel,
            "proprio": clean,
            "foot_forces": torch.clamp(self.foot_force_features() / self.weight, -c, c),
        }
        groups = {
            "policy": obs,
            "proprio_history": self.history.clone(),
            "est_explicit": torch.cat([terms[name] for name in EXPLICIT.names()], dim=1),
        }
        if e.sensors is not None:
            lo, hi = self.cfg.height_scan_clip
            terms["height_scan"] = torch.clamp(e.sensors.base_scan, lo, hi)
            groups["depth"] = e.sensors.depth_frames.clone()
            groups["est_height_scan"] = terms["height_scan"]
            groups["est_foot_scan"] = torch.clamp(e.sensors.foot_scan, lo, hi).reshape(e.num_envs, -1)
        groups["critic"] = torch.cat([terms[name] for name in CRITIC.names() if name in terms], dim=1)
        self._cached = TensorDict(groups, batch_size=[e.num_envs], device=e.device)
        return self._cached

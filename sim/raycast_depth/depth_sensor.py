"""Depth sensor: 10 Hz render schedule, latency ring buffer, disturbances and the 2-frame network input.

Timeline (policy steps ``s = 0, 1, 2, ...`` at 50 Hz, all envs together): a frame is *captured* (rendered,
disturbed, normalised) at every ``s % update_period == 0`` and *delivered* to env ``e`` at ``s + latency[e]``.
On delivery ``frames[e] <- (frames[e, 1], new)``, so ``frames (N, 2, H, W)`` holds the last two delivered
frames, older first (the paper's d_{t-2:t}). The schedule decision is a host-side integer counter; per-env
latency and resets are torch index / mask ops, so ``step`` never synchronises with the device.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from .camera_model import DepthCameraCfg
from .depth_camera import DepthCamera, check_tensor
from .disturbances import DepthDisturbanceCfg, apply_disturbances, sample_latency, sample_shake_quat
from .preprocess import preprocess_depth_torch
from .scene import RaycastScene


@dataclass
class DepthSensorCfg:
    """Attributes:
    camera: the depth camera. update_period: policy steps between captures (5 at 50 Hz -> 10 Hz).
    latency: policy steps from capture to delivery. disturbances: randomisation (identity by default).
    seed: seed of the sensor's torch generator.
    reset_capacity: most envs refilled by one ``reset_masked(..., compact=True)`` (the env's per-step resets);
    None = all envs up to 256, else max(256, N // 8). Envs beyond it in one step keep their previous frames until
    the next deliveries (<= 2 update periods) and are counted in ``DepthSensor.reset_overflow``.
    """

    camera: DepthCameraCfg = field(default_factory=DepthCameraCfg)
    update_period: int = 5
    latency: int = 0
    disturbances: DepthDisturbanceCfg = field(default_factory=DepthDisturbanceCfg)
    seed: int = 0
    reset_capacity: int | None = None

    def __post_init__(self):
        if not isinstance(self.camera, DepthCameraCfg):
            raise ValueError("DepthSensorCfg.camera must be a DepthCameraCfg")
        if not isinstance(self.disturbances, DepthDisturbanceCfg):
            raise ValueError("DepthSensorCfg.disturbances must be a DepthDisturbanceCfg")
        p = self.update_period
        if isinstance(p, bool) or not isinstance(p, int) or p < 1:
            raise ValueError(f"DepthSensorCfg.update_period must be an int >= 1, got {p!r}")
        lat = self.latency
        if isinstance(lat, bool) or not isinstance(lat, int) or lat < 0:
            raise ValueError(f"DepthSensorCfg.latency must be an int >= 0, got {lat!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ValueError(f"DepthSensorCfg.seed must be an int, got {self.seed!r}")
        cap = self.reset_capacity
        if cap is not None and (isinstance(cap, bool) or not isinstance(cap, int) or cap < 1):
            raise ValueError(f"DepthSensorCfg.reset_capacity must be None or an int >= 1, got {cap!r}")


class DepthSensor:
    """Scheduled, delayed, disturbed depth for ``num_envs`` envs.

    Attributes:
        frames: ``(N, 2, H, W)`` in [0, 1], older first (updated in place).
        latency: ``(N,)`` long, per-env latency in policy steps (base + random extra, drawn at reset).
        camera: the ``DepthCamera`` (``camera.depth`` is the last metric render, metres).
        reset_capacity: envs one compact ``reset_masked`` refills; reset_overflow: ``()`` long device tensor, the
        envs the latest compact refill could not refill (see ``DepthSensorCfg.reset_capacity``).
        blind: ``(N,) bool``, envs whose current episode has every frame blocked (``FullBlockCfg.episode_share``,
        drawn at their reset).
    """

    def __init__(self, cfg: DepthSensorCfg, scene: RaycastScene, num_envs: int, device: str | None = None):
        if not isinstance(cfg, DepthSensorCfg):
            raise ValueError(f"cfg must be a DepthSensorCfg, got {type(cfg).__name__}")
        self.cfg = cfg
        self.camera = DepthCamera(cfg.camera, scene, num_envs, device)
        self.device = self.camera.device
        self.num_envs = n = num_envs
        h, w = cfg.camera.height, cfg.camera.width
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(cfg.seed)
        lat_cfg = cfg.disturbances.latency
        random_latency = lat_cfg.prob > 0.0 and lat_cfg.max_extra_steps > 0
        max_latency = cfg.latency + (lat_cfg.max_extra_steps if random_latency else 0)
        # with a fixed latency the delivery steps are known on the host
        self._fixed_latency = None if random_latency else cfg.latency
        self.ring_size = max_latency // cfg.update_period + 2
        # One scratch env row (index n) behind the ring and the frames: compact refills write their unused
        # slots there, so they scatter without a host-side count of the reset envs.
        self._ring_buf = torch.zeros(self.ring_size, n + 1, h, w, device=self.device)
        self._frames_buf = torch.zeros(n + 1, 2, h, w, device=self.device)
        self.ring = self._ring_buf[:, :n]
        self.frames = self._frames_buf[:n]
        cap = cfg.reset_capacity
        self.reset_capacity = min(n, cap if cap is not None else (n if n <= 256 else max(256, n // 8)))
        self.reset_overflow = torch.zeros((), dtype=torch.long, device=self.device)
        self._norm_k = torch.zeros(self.reset_capacity, h, w, device=self.device)
        self.latency = torch.full((n,), cfg.latency, dtype=torch.long, device=self.device)
        self._norm = torch.zeros(n, h, w, device=self.device)
        self._arange = torch.arange(n, device=self.device)
        self._step = 0
        block = cfg.disturbances.full_block
        self.blind = torch.zeros(n, dtype=torch.bool, device=self.device)  # this episode's camera is blocked
        self._blind_share = block.episode_share
        self._blind_value = 0.0 if block.value == "near" else 1.0  # normalised near / far

    @property
    def step_count(self) -> int:
        """Number of ``step`` calls so far (the policy step index of the next call)."""
        return self._step

    def _disturb_normalise(self, depth: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
        cam = self.cfg.camera
        apply_disturbances(depth, self.cfg.disturbances, self.generator, cam.near, cam.far, cam.near_value)
        return preprocess_depth_torch(depth, cam.near, cam.far, out=out)

    def _draw_blind(self, mask: torch.Tensor) -> None:
        """New episodes (``mask (N,) bool``): blocked for the whole episode with ``FullBlockCfg.episode_share``."""
        if self._blind_share > 0.0:
            draw = torch.rand(self.num_envs, device=self.device, generator=self.generator) < self._blind_share
            torch.where(mask, draw, self.blind, out=self.blind)

    def _blind_frames(self) -> None:
        """Both frames of the envs whose episode is blocked: the blocked value (no host sync)."""
        if self._blind_share > 0.0:
            self.frames.masked_fill_(self.blind.view(-1, 1, 1, 1), self._blind_value)

    def _render(self, base_pos, base_quat, env_ids=None) -> torch.Tensor:
        sample_shake_quat(self.cfg.disturbances.shake, self.camera.shake_quat, self.generator)
        return self.camera.render(base_pos, base_quat, env_ids)

    def step(self, base_pos: torch.Tensor, base_quat: torch.Tensor) -> torch.Tensor:
        """Advance one policy step; capture on schedule, deliver delayed frames.

        Args:
            base_pos: ``(N, 3)`` m; base_quat: ``(N, 4)`` xyzw (the current base pose).

        Returns:
            ``frames (N, 2, H, W)`` in [0, 1], older first.
        """
        s, period = self._step, self.cfg.update_period
        if s % period == 0:
            depth = self._render(base_pos, base_quat)
            self._disturb_normalise(depth, self.ring[(s // period) % self.ring_size])
        fixed = self._fixed_latency
        if fixed is not None:
            c = s - fixed
            if c >= 0 and c % period == 0:
                new = self.ring[(c // period) % self.ring_size]
                self.frames[:, 0].copy_(self.frames[:, 1])
                self.frames[:, 1].copy_(new)
        else:
            c = s - self.latency
            deliver = ((c >= 0) & (c % period == 0)).view(-1, 1, 1)
            slot = (c.clamp_min(0) // period) % self.ring_size
            new = self.ring[slot, self._arange]
            torch.where(deliver, self.frames[:, 1], self.frames[:, 0], out=self.frames[:, 0])
            torch.where(deliver, new, self.frames[:, 1], out=self.frames[:, 1])
        self._blind_frames()
        self._step = s + 1
        return self.frames

    def reset(self, env_ids: torch.Tensor | None, base_pos: torch.Tensor, base_quat: torch.Tensor) -> torch.Tensor:
        """Re-render ``env_ids`` (None = all) at their new pose and fill their ring and both frames with it.

        Also redraws their random latency. Other envs are untouched. Returns ``frames``.
        """
        n = self.num_envs
        base_pos = check_tensor("base_pos", base_pos, (n, 3), self.device)
        base_quat = check_tensor("base_quat", base_quat, (n, 4), self.device)
        if env_ids is None:
            env_ids = self._arange
        if not isinstance(env_ids, torch.Tensor) or env_ids.dim() != 1:
            raise ValueError("env_ids must be a 1-D torch tensor of env indices (or None)")
        env_ids = env_ids.to(device=self.device, dtype=torch.long)
        if env_ids.shape[0] == 0:
            return self.frames
        sample_latency(self.cfg.disturbances.latency, self.cfg.latency, env_ids, self.latency, self.generator)
        depth = self._render(base_pos, base_quat, env_ids)[env_ids]
        img = self._disturb_normalise(depth, depth)
        self.ring[:, env_ids] = img.unsqueeze(0)
        self.frames[env_ids] = img.unsqueeze(1)
        if self._blind_share > 0.0:
            mask = torch.zeros(n, dtype=torch.bool, device=self.device)
            mask[env_ids] = True
            self._draw_blind(mask)
            self._blind_frames()
        return self.frames

    def reset_masked(
        self, mask: torch.Tensor, base_pos: torch.Tensor, base_quat: torch.Tensor, compact: bool = False
    ) -> torch.Tensor:
        """``reset`` for the envs where ``mask`` (bool ``(N,)``) is set, without a host synchronisation.

        Ring, frames and latency of unmasked envs are untouched. ``compact=False``: one render launch over all envs
        (unmasked ones exit at once), disturbances and writes over all N envs (exact for any mask).
        ``compact=True`` (the env's per-step resets, where few envs reset): the first ``reset_capacity`` masked envs
        (by index) are rendered, disturbed and scattered back, so the cost scales with the capacity, not N; masked
        envs beyond it keep their frames and are counted in ``reset_overflow``. Returns ``frames``.
        """
        n = self.num_envs
        if mask.shape != (n,) or mask.dtype != torch.bool:
            raise ValueError(f"mask must be a bool tensor of shape ({n},), got {mask.dtype} {tuple(mask.shape)}")
        mask = mask.to(self.device)
        self._draw_blind(mask)
        compact = compact and self.reset_capacity < n
        if compact:
            mask = self._compact_refill(mask, base_pos, base_quat)  # the envs it refilled
        lat_cfg = self.cfg.disturbances.latency
        if lat_cfg.prob > 0.0 and lat_cfg.max_extra_steps > 0:
            extra = torch.randint(0, lat_cfg.max_extra_steps + 1, (n,), device=self.device, generator=self.generator)
            draw = torch.rand(n, device=self.device, generator=self.generator) < lat_cfg.prob
            new_latency = self.cfg.latency + extra * draw.long()
            torch.where(mask, new_latency, self.latency, out=self.latency)
        if not compact:
            ids = torch.where(mask, self._arange, -1).to(torch.int32)
            depth = self._render(base_pos, base_quat, ids)
            img = self._disturb_normalise(depth.clone(), self._norm)
            m3 = mask.view(-1, 1, 1)
            torch.where(m3.unsqueeze(0), img.unsqueeze(0), self.ring, out=self.ring)
            torch.where(m3.unsqueeze(1), img.unsqueeze(1), self.frames, out=self.frames)
        self._blind_frames()
        return self.frames

    def _compact_refill(self, mask: torch.Tensor, base_pos: torch.Tensor, base_quat: torch.Tensor) -> torch.Tensor:
        """Refill the first ``reset_capacity`` envs of ``mask``; returns the mask of the envs refilled."""
        n, k = self.num_envs, self.reset_capacity
        rank = torch.cumsum(mask, 0) - 1  # position of each masked env among the masked ones
        take = mask & (rank < k)
        self.reset_overflow.copy_((mask & ~take).sum())
        slot = torch.where(take, rank, k)  # slot k collects everything not taken and is dropped
        env_of_slot = torch.full((k + 1,), n, dtype=torch.long, device=self.device)  # n = the scratch row
        env_of_slot.scatter_(0, slot, self._arange)
        env_of_slot = env_of_slot[:k]
        # One render launch over the k slots (unused ones, -1, exit), not over all N envs.
        used = env_of_slot < n
        depth = self._render(base_pos, base_quat, torch.where(used, env_of_slot, -1).to(torch.int32))
        gathered = depth[env_of_slot.clamp(max=n - 1)]  # (k, H, W); unused slots carry junk into the scratch row
        img = self._disturb_normalise(gathered, self._norm_k)
        self._ring_buf[:, env_of_slot] = img.unsqueeze(0)
        self._frames_buf[env_of_slot] = img.unsqueeze(1)
        return take

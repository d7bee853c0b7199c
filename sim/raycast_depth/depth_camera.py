"""Batched depth camera: one kernel launch renders all envs x pixels (torch in / torch out, zero-copy)."""

from __future__ import annotations

import torch
import warp as wp

from .camera_model import DepthCameraCfg
from .heightfield_raycast import heightfield_depth_kernel
from .mesh_raycast import mesh_depth_kernel
from .scene import RaycastScene, check_sensor_args

_STREAMS: dict[int, wp.Stream] = {}


def warp_stream(device: torch.device) -> wp.Stream | None:
    """Warp stream wrapping torch's current CUDA stream (launches then order with torch ops); None on CPU."""
    if device.type != "cuda":
        return None
    ts = torch.cuda.current_stream(device)
    s = _STREAMS.get(ts.cuda_stream)
    if s is None:
        s = _STREAMS[ts.cuda_stream] = wp.stream_from_torch(ts)
    return s


def check_tensor(name: str, t, shape: tuple, device: torch.device) -> torch.Tensor:
    """Validate a float tensor's shape (``-1`` = any) and return it float32 + contiguous on ``device``."""
    if not isinstance(t, torch.Tensor):
        raise ValueError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
    if t.dim() != len(shape) or any(s != -1 and s != ts for s, ts in zip(shape, t.shape)):
        raise ValueError(f"{name} must have shape {shape}, got {tuple(t.shape)}")
    if t.device != device:
        raise ValueError(f"{name} must live on {device}, got {t.device}")
    if t.dtype != torch.float32:
        t = t.float()
    return t.contiguous()


class DepthCamera:
    """Depth camera mounted on every env's base.

    ``render(base_pos (N, 3), base_quat (N, 4) xyzw) -> (N, H, W)`` metric z-depth in metres (``far`` where
    nothing is hit within ``far``; ``cfg.near_value`` closer than ``near``). The output tensor is preallocated
    and overwritten by every call (clone it to keep a frame).

    ``shake_quat`` ``(N, 4)`` xyzw is an extra per-env rotation of the camera (camera frame), identity by default;
    the sensor writes camera-shake samples into it before a render.
    """

    def __init__(self, cfg: DepthCameraCfg, scene: RaycastScene, num_envs: int, device: str | None = None):
        device = check_sensor_args(cfg, DepthCameraCfg, scene, num_envs, device)
        self.cfg = cfg
        self.scene = scene
        self.num_envs = num_envs
        self.device = torch.device(wp.device_to_torch(scene.wp_device))  # e.g. 'cuda' -> cuda:0
        self.wp_device = scene.wp_device
        self.depth = torch.full((num_envs, cfg.height, cfg.width), cfg.far, device=self.device)
        self.shake_quat = torch.zeros(num_envs, 4, device=self.device)
        self.shake_quat[:, 3] = 1.0
        self.all_env_ids = torch.arange(num_envs, dtype=torch.int32, device=self.device)
        self._depth_wp = wp.from_torch(self.depth)
        self._shake_wp = wp.from_torch(self.shake_quat, dtype=wp.quat)
        self._all_ids_wp = wp.from_torch(self.all_env_ids)
        self._mount_pos = wp.vec3(*cfg.pos_offset)
        self._mount_quat = wp.quat(*cfg.mount_quat())
        self._intr = wp.vec4(cfg.fx, cfg.fy, cfg.cx, cfg.cy)
        if cfg.backend == "mesh":
            _ = scene.mesh  # build the BVH once, up front

    @property
    def resolution(self) -> tuple[int, int]:
        """``(H, W)`` pixels."""
        return self.cfg.height, self.cfg.width

    def launch(
        self,
        base_pos: wp.array,
        base_quat: wp.array,
        depth: wp.array,
        env_ids: wp.array | None = None,
        shake_quat: wp.array | None = None,
    ) -> None:
        """Warp-level render (records on an active ``wp.Tape`` for the heightfield back-end).

        Args:
            base_pos: ``wp.array(vec3) (N,)`` m; base_quat: ``wp.array(quat) (N,)`` xyzw.
            depth: ``wp.array3d(float) (N, H, W)`` output, metres; only rows ``env_ids`` are written.
            env_ids: ``wp.array(int32) (M,)`` envs to render (default all).
            shake_quat: ``wp.array(quat) (N,)`` (default: this camera's ``shake_quat``).
        """
        cfg, sc = self.cfg, self.scene
        ids = self._all_ids_wp if env_ids is None else env_ids
        shake = self._shake_wp if shake_quat is None else shake_quat
        dim = (ids.shape[0], cfg.height, cfg.width)
        common = [
            ids,
            base_pos,
            base_quat,
            shake,
            self._mount_pos,
            self._mount_quat,
            self._intr,
            cfg.near,
            cfg.far,
            cfg.near_value,
            depth,
        ]
        if cfg.backend == "heightfield":
            inputs = [sc.heights, sc.block_max, sc.block_size, sc.horizontal_scale, sc.origin_wp, *common]
            wp.launch(heightfield_depth_kernel, dim=dim, inputs=inputs, device=self.wp_device, stream=self._stream())
        else:
            wp.launch(
                mesh_depth_kernel, dim=dim, inputs=[sc.mesh.id, *common], device=self.wp_device, stream=self._stream()
            )

    def _stream(self):
        return warp_stream(self.device)

    def render(
        self, base_pos: torch.Tensor, base_quat: torch.Tensor, env_ids: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Render depth for all envs (or only ``env_ids``, other rows keep their last values).

        Args:
            base_pos: ``(N, 3)`` m world; base_quat: ``(N, 4)`` xyzw; env_ids: ``(M,)`` int tensor or None.

        Returns:
            ``(N, H, W)`` metres, the camera's preallocated buffer.
        """
        n = self.num_envs
        base_pos = check_tensor("base_pos", base_pos, (n, 3), self.device)
        base_quat = check_tensor("base_quat", base_quat, (n, 4), self.device)
        ids_wp = None
        if env_ids is not None:
            if not isinstance(env_ids, torch.Tensor) or env_ids.dim() != 1:
                raise ValueError("env_ids must be a 1-D torch tensor of env indices")
            if env_ids.shape[0] == 0:
                return self.depth
            ids_wp = wp.from_torch(env_ids.to(device=self.device, dtype=torch.int32).contiguous())
        self.launch(
            wp.from_torch(base_pos, dtype=wp.vec3), wp.from_torch(base_quat, dtype=wp.quat), self._depth_wp, ids_wp
        )
        return self.depth

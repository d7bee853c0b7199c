"""Throughput of the depth camera and height scans (called by ``scripts/benchmark.py``)."""

from __future__ import annotations

import math

import numpy as np
import torch
import warp as wp

from .camera_model import DepthCameraCfg
from .depth_camera import DepthCamera
from .height_scan import HeightScanCfg, HeightScanner
from .scene import RaycastScene


def random_base_poses(
    scene: RaycastScene, num_envs: int, device: str, standing_height: float = 0.3, margin: float = 1.0, seed: int = 0
) -> tuple[torch.Tensor, torch.Tensor]:
    """Random yaw, xy uniform over the terrain (``margin`` m from its border), z = surface + standing height.

    Returns:
        ``base_pos (N, 3)`` m and ``base_quat (N, 4)`` xyzw on ``device`` (set-up only: uses the host heights).
    """
    rng = np.random.default_rng(seed)
    lx, ly = scene.size
    mx, my = min(margin, 0.25 * lx), min(margin, 0.25 * ly)
    x = scene.origin[0] + rng.uniform(mx, lx - mx, num_envs)
    y = scene.origin[1] + rng.uniform(my, ly - my, num_envs)
    z = scene.height_at(x, y) + standing_height
    yaw = rng.uniform(-math.pi, math.pi, num_envs)
    pos = np.stack([x, y, z], axis=1).astype(np.float32)
    quat = np.stack([np.zeros_like(yaw), np.zeros_like(yaw), np.sin(0.5 * yaw), np.cos(0.5 * yaw)], 1)
    return torch.from_numpy(pos).to(device), torch.from_numpy(quat.astype(np.float32)).to(device)


def _time(fn, iters: int, device: str) -> float:
    from sim.runtime import seconds_per_call

    fn()  # warm-up (kernel compile / load, BVH build)
    fn()
    return seconds_per_call(fn, iters, device)


def measure_sensor_throughput(
    scene: RaycastScene,
    num_envs: int,
    device: str,
    iters: int = 20,
    backend: str = "heightfield",
    camera_cfg: DepthCameraCfg | None = None,
    scan_cfg: HeightScanCfg | None = None,
    seed: int = 0,
) -> dict:
    """Depth rays/s (one render of all envs per call) and height-scan points/s (base + 4 foot scans).

    Returns:
        dict: ``depth_rays_per_s``, ``scan_rays_per_s``, ``depth_resolution`` ("64x48"), ``terrain_triangles``,
        ``device_name``, ``backend``, ``num_envs``, ``render_ms``, ``scan_ms``.
    """
    if isinstance(iters, bool) or not isinstance(iters, int) or iters < 1:
        raise ValueError(f"iters must be an int >= 1, got {iters!r}")
    cam_cfg = DepthCameraCfg(backend=backend) if camera_cfg is None else camera_cfg
    if camera_cfg is not None and camera_cfg.backend != backend:
        cam_cfg = DepthCameraCfg(**{**camera_cfg.__dict__, "backend": backend})
    scan_cfg = HeightScanCfg() if scan_cfg is None else scan_cfg
    cam = DepthCamera(cam_cfg, scene, num_envs, device)
    scanner = HeightScanner(scan_cfg, scene, num_envs, device)
    pos, quat = random_base_poses(scene, num_envs, device, seed=seed)
    feet = pos.unsqueeze(1) + torch.tensor(
        [[0.2, 0.1, -0.3], [0.2, -0.1, -0.3], [-0.2, 0.1, -0.3], [-0.2, -0.1, -0.3]], device=pos.device
    )

    def scans():
        scanner.base_scan(pos, quat)
        scanner.foot_scan(feet, quat)

    t_render = _time(lambda: cam.render(pos, quat), iters, device)
    t_scan = _time(scans, iters, device)
    rays = num_envs * cam_cfg.width * cam_cfg.height
    points = num_envs * (scanner.num_base_points + 4 * scanner.num_foot_points)
    return {
        "depth_rays_per_s": rays / t_render,
        "scan_rays_per_s": points / t_scan,
        "depth_resolution": cam_cfg.resolution,
        "terrain_triangles": scene.num_triangles,
        "device_name": wp.get_device(device).name,
        "backend": backend,
        "num_envs": num_envs,
        "render_ms": 1e3 * t_render,
        "scan_ms": 1e3 * t_scan,
    }

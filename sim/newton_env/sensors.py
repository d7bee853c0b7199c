"""The env's exteroception: depth camera (10 Hz, 2 frames) and height scans, over the terrain's heightfield."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from sim.raycast_depth import (
    DepthDisturbanceCfg,
    DepthSensor,
    DepthSensorCfg,
    HeightScanCfg,
    HeightScanner,
    RaycastScene,
)


@dataclass
class SensorsCfg:
    """Depth sensor (camera, schedule, latency, disturbances) and height scans of the env."""

    depth: DepthSensorCfg = field(default_factory=lambda: DepthSensorCfg(disturbances=DepthDisturbanceCfg.train()))
    scan: HeightScanCfg = field(default_factory=HeightScanCfg)
    flat_resolution: float = 0.25  # m, heightfield spacing of the ray-cast scene for flat ground

    def __post_init__(self) -> None:
        if not isinstance(self.depth, DepthSensorCfg):
            raise ValueError(f"SensorsCfg.depth must be a DepthSensorCfg, got {type(self.depth).__name__}")
        if not isinstance(self.scan, HeightScanCfg):
            raise ValueError(f"SensorsCfg.scan must be a HeightScanCfg, got {type(self.scan).__name__}")
        if self.flat_resolution <= 0:
            raise ValueError(f"SensorsCfg.flat_resolution must be > 0, got {self.flat_resolution}")

    @classmethod
    def clean(cls) -> SensorsCfg:
        """Sensors without disturbances (tests, evaluation baselines)."""
        return cls(depth=DepthSensorCfg(disturbances=DepthDisturbanceCfg.none()))

    @property
    def depth_shape(self) -> tuple[int, int, int]:
        cam = self.depth.camera
        return (2, cam.height, cam.width)


class SensorSuite:
    """Owns the ray-cast scene and the sensors; exposes ``depth_frames``, ``base_scan``, ``foot_scan``.

    - ``depth_frames`` ``(N, 2, H, W)`` in [0, 1], older first (updated every ``update_period`` policy steps)
    - ``base_scan`` ``(N, P)`` m, terrain minus base height, yaw-aligned grid
    - ``foot_scan`` ``(N, 4, K)`` m, terrain minus foot height around each foot
    """

    def __init__(self, cfg: SensorsCfg, terrain_cfg, terrain, num_envs: int, wp_device, device: torch.device):
        self.cfg = cfg
        if terrain is None:  # flat ground: a flat heightfield of the configured extent, centred on the origin
            half = 0.5 * terrain_cfg.flat_size
            n = int(round(terrain_cfg.flat_size / cfg.flat_resolution)) + 1
            heights = np.zeros((n, n), dtype=np.float32)
            self.scene = RaycastScene.from_heightfield(
                heights, cfg.flat_resolution, (-half, -half), device=str(wp_device)
            )
        else:
            self.scene = RaycastScene.from_terrain(terrain, device=str(wp_device))
        self.depth_sensor = DepthSensor(cfg.depth, self.scene, num_envs, device=str(wp_device))
        self.scanner = HeightScanner(cfg.scan, self.scene, num_envs, device=str(wp_device))
        self.depth_frames = self.depth_sensor.frames
        self.base_scan = self.scanner.base_heights
        self.foot_scan = self.scanner.foot_heights

    def update(self, step: int, base_pos: torch.Tensor, base_quat: torch.Tensor, foot_pos: torch.Tensor) -> None:
        """One policy step: the depth schedule advances; scans are refreshed every step."""
        self.depth_sensor.step(base_pos, base_quat)
        self.scanner.base_scan(base_pos, base_quat)
        self.scanner.foot_scan(foot_pos, base_quat)

    def reset(
        self,
        mask: torch.Tensor,
        base_pos: torch.Tensor,
        base_quat: torch.Tensor,
        foot_pos: torch.Tensor,
        compact: bool = False,
    ) -> None:
        """Refill the depth buffer of the envs in ``mask`` from their new pose and refresh the scans
        (``compact``: the per-step path, see ``DepthSensor.reset_masked``)."""
        self.depth_sensor.reset_masked(mask, base_pos, base_quat, compact=compact)
        self.scanner.base_scan(base_pos, base_quat)
        self.scanner.foot_scan(foot_pos, base_quat)

"""Warp ray-cast depth camera, height scans, disturbances and preprocessing (torch in / out).

See ``docs/ARCHITECTURE.md`` (sim/raycast_depth contract).
"""

from .benchmark import measure_sensor_throughput, random_base_poses
from .camera_model import BACKENDS, DepthCameraCfg
from .depth_camera import DepthCamera
from .depth_sensor import DepthSensor, DepthSensorCfg
from .disturbances import (
    DepthDisturbanceCfg,
    DropoutCfg,
    FullBlockCfg,
    LatencyCfg,
    NoiseCfg,
    OcclusionCfg,
    ShakeCfg,
    TallGrassCfg,
    apply_disturbances,
    sample_latency,
    sample_shake_quat,
)
from .height_scan import HeightScanCfg, HeightScanner
from .preprocess import depth_to_mm, fill_holes, preprocess_depth_cv, preprocess_depth_torch
from .scene import RaycastScene

__all__ = [
    "BACKENDS",
    "DepthCamera",
    "DepthCameraCfg",
    "DepthDisturbanceCfg",
    "DepthSensor",
    "DepthSensorCfg",
    "DropoutCfg",
    "FullBlockCfg",
    "HeightScanCfg",
    "HeightScanner",
    "LatencyCfg",
    "NoiseCfg",
    "OcclusionCfg",
    "RaycastScene",
    "ShakeCfg",
    "TallGrassCfg",
    "apply_disturbances",
    "depth_to_mm",
    "fill_holes",
    "measure_sensor_throughput",
    "preprocess_depth_cv",
    "preprocess_depth_torch",
    "random_base_poses",
    "sample_latency",
    "sample_shake_quat",
]

"""The contract's depth camera in MuJoCo, ray-cast with ``mujoco.mj_multiRay`` (headless: no OpenGL context).

Pinhole model of ``sim/raycast_depth/camera_model.py``: pixel ``(u, v)`` looks along
``(1, -(u + 0.5 - cx) / fx, -(v + 0.5 - cy) / fy)`` in the camera body frame (x forward, y left, z up), so the
ray parameter of a hit is its z-depth; ``fx = W / (2 tan(hfov / 2))``, ``fy = H / (2 tan(vfov / 2))``. The
camera sits at ``pos_offset_m`` in the base frame, pitched ``pitch_down_deg`` down about the base y axis.

Only terrain geoms are seen (one geom group): the robot's own body is not in the training images either. The
output is what a RealSense hands the robot computer: ``uint16`` millimetres, 0 = no data for hits closer than the
near clip (the D435 reports nothing below its minimum range), and ``background_m`` where no terrain is hit (a
real room has walls beyond the 2 m clip; an empty sky would come back as holes).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from robot_runtime.contract import DepthSpec


def pixel_directions(spec: DepthSpec, width: int, height: int) -> np.ndarray:
    """``(height * width, 3)`` un-normalised ray directions in the camera body frame (row-major, forward 1)."""
    fx = 0.5 * width / math.tan(math.radians(0.5 * spec.hfov_deg))
    fy = 0.5 * height / math.tan(math.radians(0.5 * spec.vfov_deg))
    u = (np.arange(width) + 0.5 - 0.5 * width) / fx
    v = (np.arange(height) + 0.5 - 0.5 * height) / fy
    vv, uu = np.meshgrid(v, u, indexing="ij")
    return np.stack([np.ones_like(uu), -uu, -vv], axis=-1).reshape(-1, 3)


def pitch_down(angle_deg: float) -> np.ndarray:
    """``(3, 3)`` rotation about +y by ``angle_deg`` (positive turns +x towards -z)."""
    a = math.radians(angle_deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


class RayCastDepthCamera:
    """Renders the contract's camera on a base body.

    Args:
        model: the scene model; spec: the contract's depth section.
        width, height: image size in pixels (the policy's or the sensor's raw resolution).
        terrain_group: the geom group the rays see.
        background_m: reading where no terrain is hit within ``background_m`` (m).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        spec: DepthSpec,
        width: int,
        height: int,
        terrain_group: int,
        background_m: float = 10.0,
    ):
        self.model = model
        self.spec = spec
        self.width, self.height = int(width), int(height)
        self.n = self.width * self.height
        self.dirs_cam = pixel_directions(spec, self.width, self.height)
        self.mount_rot = pitch_down(spec.pitch_down_deg)
        self.offset = np.asarray(spec.pos_offset_m, dtype=np.float64)
        self.geomgroup = np.zeros(6, np.uint8)
        self.geomgroup[terrain_group] = 1
        self.background_m = float(background_m)
        self._geomid = np.zeros(self.n, np.int32)
        self._dist = np.zeros(self.n, np.float64)

    def pose(self, data: mujoco.MjData, base_body: int) -> tuple[np.ndarray, np.ndarray]:
        """Camera origin (m, world) and rotation camera -> world ``(3, 3)``."""
        rot_b = data.xmat[base_body].reshape(3, 3)
        return data.xpos[base_body] + rot_b @ self.offset, rot_b @ self.mount_rot

    def render_m(self, data: mujoco.MjData, base_body: int) -> np.ndarray:
        """``(height, width)`` z-depth in m of the nearest terrain hit; ``inf`` where none within the background."""
        origin, rot = self.pose(data, base_body)
        vec = (self.dirs_cam @ rot.T).ravel()
        mujoco.mj_multiRay(
            self.model,
            data,
            origin,
            vec,
            self.geomgroup,
            1,
            -1,
            self._geomid,
            self._dist,
            None,
            self.n,
            self.background_m * 2.0,
        )
        depth = np.where(self._geomid >= 0, self._dist, np.inf)
        return depth.reshape(self.height, self.width)

    def render_mm(self, data: mujoco.MjData, base_body: int) -> np.ndarray:
        """``(height, width)`` uint16 mm as the sensor reports it (see the module docstring)."""
        d = self.render_m(data, base_body)
        d = np.where(d > self.background_m, self.background_m, d)
        mm = np.round(d * 1000.0)
        mm[d < self.spec.near_m] = 0.0
        return np.clip(mm, 0, 65535).astype(np.uint16)

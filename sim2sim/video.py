"""A chase-camera video of one episode, ray-cast with ``mujoco.mj_multiRay`` (no OpenGL needed).

Each pixel is one ray against the terrain; pixels inside the robot's projected bounding box get a second ray
against the robot's collision geoms (its meshes are large: ~27k triangles a shank), and the nearer hit wins. The
colour is the geom's (the robot orange), Lambert-shaded by the hit normal, with a 0.5 m checker on the terrain so
motion shows; misses are sky. Frames are written with ``cv2.VideoWriter`` (``mp4v``).
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import mujoco
import numpy as np

ROBOT_BGR = np.array([40.0, 140.0, 235.0])  # orange
SKY_BGR = np.array([235.0, 206.0, 170.0])
LIGHT_DIR = np.array([-0.4, 0.3, 0.87]) / np.linalg.norm([-0.4, 0.3, 0.87])


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``(3, 3)`` camera -> world rotation, camera x forward (towards ``target``), y left, z up."""
    f = target - eye
    f = f / np.linalg.norm(f)
    left = np.cross(np.array([0.0, 0.0, 1.0]), f)
    left /= np.linalg.norm(left)
    up = np.cross(f, left)
    return np.stack([f, left, up], axis=1)


class ChaseVideo:
    """Renders ``width`` x ``height`` frames behind and left of the base and writes them at ``fps``.

    Args:
        path: output file (``.mp4``); robot_bodies: ``(nbody,)`` bool, the robot's bodies.
        terrain_group: geom group of the terrain; hfov_deg: horizontal field of view.

    Raises:
        ValueError: the writer cannot open ``path``.
    """

    def __init__(
        self,
        path: Path | str,
        model: mujoco.MjModel,
        robot_bodies: np.ndarray,
        terrain_group: int,
        width: int = 320,
        height: int = 240,
        fps: float = 25.0,
        hfov_deg: float = 70.0,
    ):
        self.model = model
        self.width, self.height, self.fps = width, height, fps
        fx = 0.5 * width / math.tan(math.radians(0.5 * hfov_deg))
        u = (np.arange(width) + 0.5 - 0.5 * width) / fx
        v = (np.arange(height) + 0.5 - 0.5 * height) / fx
        vv, uu = np.meshgrid(v, u, indexing="ij")
        self.dirs = np.stack([np.ones_like(uu), -uu, -vv], axis=-1).reshape(-1, 3)
        self.n = width * height
        self.fx = fx
        self.robot_bodies = np.flatnonzero(robot_bodies)
        self.geom_robot = robot_bodies[model.geom_bodyid]
        self.terrain_mask = np.zeros(6, np.uint8)
        self.terrain_mask[terrain_group] = 1
        collide = self.geom_robot & ((model.geom_contype | model.geom_conaffinity) != 0)
        self.robot_mask = np.zeros(6, np.uint8)
        self.robot_mask[int(model.geom_group[collide].min()) if collide.any() else 0] = 1
        self.geom_bgr = model.geom_rgba[:, [2, 1, 0]] * 255.0
        self.path = Path(path)
        self.writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
        if not self.writer.isOpened():
            raise ValueError(f"cannot write a video to {self.path}")
        self.frames = 0

    def _cast(self, data, eye, vec, mask) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = len(vec)
        gid, dist, normal = np.zeros(n, np.int32), np.zeros(n), np.zeros(3 * n)
        mujoco.mj_multiRay(self.model, data, eye, vec.ravel(), mask, 1, -1, gid, dist, normal, n, 30.0)
        return gid, np.where(gid >= 0, dist, np.inf), normal.reshape(-1, 3)

    def _robot_pixels(self, data, eye, rot) -> np.ndarray:
        """Flat pixel indices inside the robot's projected bounding box (0.3 m margin)."""
        pts = (data.xpos[self.robot_bodies] - eye) @ rot
        ahead = pts[:, 0] > 0.1
        if not ahead.any():
            return np.zeros(0, np.int64)
        pts = pts[ahead]
        margin = 0.3 * self.fx / pts[:, 0].min()
        u = 0.5 * self.width - self.fx * pts[:, 1] / pts[:, 0]
        v = 0.5 * self.height - self.fx * pts[:, 2] / pts[:, 0]
        u0, u1 = (int(np.clip(x, 0, self.width)) for x in (u.min() - margin, u.max() + margin + 1))
        v0, v1 = (int(np.clip(x, 0, self.height)) for x in (v.min() - margin, v.max() + margin + 1))
        rows, cols = np.meshgrid(np.arange(v0, v1), np.arange(u0, u1), indexing="ij")
        return (rows * self.width + cols).ravel()

    def render(self, data: mujoco.MjData, target: np.ndarray) -> np.ndarray:
        """``(height, width, 3)`` uint8 BGR image looking at ``target`` (world, m) from behind-left."""
        eye = target + np.array([-1.3, -1.3, 0.8])
        rot = look_at(eye, target)
        vec = self.dirs @ rot.T
        vec /= np.linalg.norm(vec, axis=1, keepdims=True)
        gid, dist, normal = self._cast(data, eye, vec, self.terrain_mask)
        idx = self._robot_pixels(data, eye, rot)
        if len(idx):
            rg, rd, rn = self._cast(data, eye, vec[idx], self.robot_mask)
            nearer = rd < dist[idx]
            gid[idx[nearer]], dist[idx[nearer]], normal[idx[nearer]] = rg[nearer], rd[nearer], rn[nearer]
        hit = gid >= 0
        g = np.where(hit, gid, 0)
        shade = 0.35 + 0.65 * np.clip(normal @ LIGHT_DIR, 0.0, 1.0)
        robot = self.geom_robot[g]
        colour = np.where(robot[:, None], ROBOT_BGR, self.geom_bgr[g])
        points = eye + vec * np.where(hit, dist, 0.0)[:, None]
        checker = (np.floor(points[:, 0] * 2) + np.floor(points[:, 1] * 2)) % 2
        colour = np.where((~robot & (checker > 0))[:, None], colour * 0.82, colour)
        img = np.where(hit[:, None], colour * shade[:, None], SKY_BGR)
        return np.clip(img, 0, 255).astype(np.uint8).reshape(self.height, self.width, 3)

    def add(self, data: mujoco.MjData, target: np.ndarray, caption: str) -> None:
        """Render, caption and write one frame."""
        img = self.render(data, target)
        cv2.putText(img, caption, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (20, 20, 20), 1, cv2.LINE_AA)
        self.writer.write(img)
        self.frames += 1

    def close(self) -> None:
        self.writer.release()

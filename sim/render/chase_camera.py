"""Chase-camera renderer: our own Warp ray caster (CPU or GPU), one kernel launch per frame.

Per pixel a primary ray from a camera behind and above the followed robot is intersected with

- the terrain heightfield (the depth camera's exact 2.5-D DDA marcher, ``sim.raycast_depth.heightfield_raycast``,
  and the documented cell diagonal for the normal), and
- the robot's collision primitives, analytically in each shape's frame: boxes (slabs), spheres, capsules
  (Newton capsules along local z; the hip cylinders are drawn as capsules of the same radius / half-height).

Shading: Lambert (ambient 0.3 + 0.7 max(0, n.l)) with one directional light, hard shadows of the robot on the
terrain, a 0.5 m checker on the terrain (so motion is visible) and a sky gradient where nothing is hit.
Output: ``uint8 (H, W, 3)`` RGB.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import warp as wp

from sim.raycast_depth.heightfield_raycast import cell_hit, march_heightfield

GEO_SPHERE = wp.constant(3)
GEO_CAPSULE = wp.constant(4)
GEO_CYLINDER = wp.constant(6)
GEO_BOX = wp.constant(7)
NO_HIT = wp.constant(1.0e20)


@wp.func
def _sphere(o: wp.vec3, d: wp.vec3, c: wp.vec3, r: float) -> float:
    oc = o - c
    b = wp.dot(oc, d)
    cc = wp.dot(oc, oc) - r * r
    disc = b * b - cc
    if disc < 0.0:
        return NO_HIT
    s = wp.sqrt(disc)
    t = -b - s
    if t < 1.0e-4:
        t = -b + s
    if t < 1.0e-4:
        return NO_HIT
    return t


@wp.func
def _capsule(o: wp.vec3, d: wp.vec3, r: float, h: float) -> float:
    """Capsule along local z, segment [-h, h], radius r (d need not be unit length in xy)."""
    best = float(NO_HIT)
    a = d[0] * d[0] + d[1] * d[1]
    if a > 1.0e-12:
        b = o[0] * d[0] + o[1] * d[1]
        c = o[0] * o[0] + o[1] * o[1] - r * r
        disc = b * b - a * c
        if disc >= 0.0:
            t = (-b - wp.sqrt(disc)) / a
            z = o[2] + t * d[2]
            if t > 1.0e-4 and z >= -h and z <= h:
                best = t
    t1 = _sphere(o, d, wp.vec3(0.0, 0.0, h), r)
    t2 = _sphere(o, d, wp.vec3(0.0, 0.0, -h), r)
    return wp.min(best, wp.min(t1, t2))


@wp.func
def _capsule_normal(p: wp.vec3, h: float) -> wp.vec3:
    z = wp.clamp(p[2], -h, h)
    return wp.normalize(p - wp.vec3(0.0, 0.0, z))


@wp.func
def _box(o: wp.vec3, d: wp.vec3, e: wp.vec3) -> float:
    tmin = float(-NO_HIT)
    tmax = float(NO_HIT)
    for k in range(3):
        if wp.abs(d[k]) < 1.0e-12:
            if o[k] < -e[k] or o[k] > e[k]:
                return NO_HIT
        else:
            ta = (-e[k] - o[k]) / d[k]
            tb = (e[k] - o[k]) / d[k]
            tmin = wp.max(tmin, wp.min(ta, tb))
            tmax = wp.min(tmax, wp.max(ta, tb))
    if tmax < tmin or tmax < 1.0e-4:
        return NO_HIT
    if tmin > 1.0e-4:
        return tmin
    return tmax


@wp.func
def _box_normal(p: wp.vec3, e: wp.vec3) -> wp.vec3:
    q = wp.vec3(p[0] / e[0], p[1] / e[1], p[2] / e[2])
    ax = wp.abs(q[0])
    ay = wp.abs(q[1])
    az = wp.abs(q[2])
    if ax >= ay and ax >= az:
        return wp.vec3(wp.sign(q[0]), 0.0, 0.0)
    if ay >= az:
        return wp.vec3(0.0, wp.sign(q[1]), 0.0)
    return wp.vec3(0.0, 0.0, wp.sign(q[2]))


@wp.func
def _shape_hit(typ: int, X: wp.transform, scale: wp.vec3, o: wp.vec3, d: wp.vec3):
    """(t, world normal) of the ray against one primitive, t = NO_HIT if missed."""
    inv = wp.transform_inverse(X)
    ol = wp.transform_point(inv, o)
    dl = wp.transform_vector(inv, d)
    t = float(NO_HIT)
    nl = wp.vec3(0.0, 0.0, 1.0)
    if typ == GEO_SPHERE:
        t = _sphere(ol, dl, wp.vec3(0.0, 0.0, 0.0), scale[0])
        if t < NO_HIT:
            nl = wp.normalize(ol + t * dl)
    elif typ == GEO_BOX:
        t = _box(ol, dl, scale)
        if t < NO_HIT:
            nl = _box_normal(ol + t * dl, scale)
    elif typ == GEO_CAPSULE or typ == GEO_CYLINDER:
        t = _capsule(ol, dl, scale[0], scale[1])
        if t < NO_HIT:
            nl = _capsule_normal(ol + t * dl, scale[1])
    return t, wp.transform_vector(X, nl)


@wp.kernel
def chase_render_kernel(
    heights: wp.array2d(dtype=float),
    block_max: wp.array2d(dtype=float),
    block: int,
    hs: float,
    origin: wp.vec2,
    cam_pos: wp.vec3,
    fwd: wp.vec3,
    right: wp.vec3,
    up: wp.vec3,
    tan_x: float,
    tan_y: float,
    body_q: wp.array(dtype=wp.transform),
    shape_type: wp.array(dtype=int),
    shape_body: wp.array(dtype=int),
    shape_xform: wp.array(dtype=wp.transform),
    shape_scale: wp.array(dtype=wp.vec3),
    shape_color: wp.array(dtype=wp.vec3),
    light: wp.vec3,
    max_dist: float,
    image: wp.array2d(dtype=wp.vec3),
):
    v, u = wp.tid()
    h = image.shape[0]
    w = image.shape[1]
    sx = (2.0 * (float(u) + 0.5) / float(w) - 1.0) * tan_x
    sy = (1.0 - 2.0 * (float(v) + 0.5) / float(h)) * tan_y
    d = wp.normalize(fwd + sx * right + sy * up)
    o = cam_pos

    # terrain
    t_best = float(NO_HIT)
    n_best = wp.vec3(0.0, 0.0, 1.0)
    col = wp.vec3(0.0, 0.0, 0.0)
    hit_terrain = int(0)
    ci, cj = march_heightfield(heights, block_max, block, hs, origin, o, d, max_dist)
    if ci >= 0:
        t = cell_hit(heights, ci, cj, hs, origin, o, d)
        if t >= 0.0:
            t_best = t
            hit_terrain = 1
            p = o + t * d
            lx = p[0] - (origin[0] + float(ci) * hs)
            ly = p[1] - (origin[1] + float(cj) * hs)
            h00 = heights[ci, cj]
            h10 = heights[ci + 1, cj]
            h11 = heights[ci + 1, cj + 1]
            h01 = heights[ci, cj + 1]
            if lx >= ly:  # triangle (00, 10, 11)
                n_best = wp.normalize(wp.vec3(-(h10 - h00) / hs, -(h11 - h10) / hs, 1.0))
            else:  # triangle (00, 11, 01)
                n_best = wp.normalize(wp.vec3(-(h11 - h01) / hs, -(h01 - h00) / hs, 1.0))
            chk = (int(wp.floor(p[0] / 0.5)) + int(wp.floor(p[1] / 0.5))) % 2
            shade = 0.82
            if chk == 0:
                shade = 1.0
            zc = wp.clamp(p[2] * 2.0, -0.3, 0.6)
            col = shade * wp.vec3(0.45 + 0.3 * zc, 0.55 + 0.15 * zc, 0.42)

    # robot primitives
    for s in range(shape_type.shape[0]):
        X = body_q[shape_body[s]] * shape_xform[s]
        t, n = _shape_hit(shape_type[s], X, shape_scale[s], o, d)
        if t < t_best:
            t_best = t
            n_best = n
            col = shape_color[s]
            hit_terrain = 0

    if t_best >= NO_HIT:
        g = wp.clamp(0.5 + 0.5 * d[2], 0.0, 1.0)
        image[v, u] = wp.vec3(0.75 - 0.3 * g, 0.82 - 0.2 * g, 0.95)
        return
    if wp.dot(n_best, d) > 0.0:
        n_best = -n_best
    lam = wp.max(0.0, wp.dot(n_best, light))
    if hit_terrain == 1:  # hard shadow of the robot on the ground
        p = o + t_best * d + 1.0e-3 * n_best
        for s in range(shape_type.shape[0]):
            X = body_q[shape_body[s]] * shape_xform[s]
            ts, ns = _shape_hit(shape_type[s], X, shape_scale[s], p, light)
            if ts < NO_HIT:
                lam = 0.0
    image[v, u] = col * (0.3 + 0.7 * lam)


@dataclass
class ChaseCameraCfg:
    width: int = 320
    height: int = 240
    hfov_deg: float = 70.0
    distance: float = 1.4  # m behind the robot (yaw-aligned)
    height_above: float = 0.7  # m above the base
    look_ahead: float = 0.3  # m ahead of the base: the look-at point
    smoothing: float = 0.8  # exponential smoothing of the camera position between frames (0: none)
    max_dist: float = 30.0

    def __post_init__(self):
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"ChaseCameraCfg width/height must be > 0, got {self.width}x{self.height}")
        if not 0.0 < self.hfov_deg < 170.0:
            raise ValueError(f"ChaseCameraCfg.hfov_deg must be in (0, 170), got {self.hfov_deg}")
        if not 0.0 <= self.smoothing < 1.0:
            raise ValueError(f"ChaseCameraCfg.smoothing must be in [0, 1), got {self.smoothing}")


_BODY_COLORS = {
    "base": (0.95, 0.55, 0.12),
    "hip": (0.35, 0.38, 0.45),
    "thigh": (0.22, 0.22, 0.25),
    "shank": (0.70, 0.70, 0.72),
    "foot": (0.08, 0.08, 0.08),
}


class ChaseCamera:
    """Renders env ``env_id`` of a ``KiViEnv`` from behind: ``render(env, env_id) -> uint8 (H, W, 3)`` RGB."""

    def __init__(self, env, cfg: ChaseCameraCfg | None = None):
        from sim.raycast_depth import RaycastScene

        self.cfg = cfg or ChaseCameraCfg()
        self.env = env
        dev = env.wp_device
        if env.sensors is not None:
            self.scene = env.sensors.scene
        elif env.terrain is not None:
            self.scene = RaycastScene.from_terrain(env.terrain, device=str(dev))
        else:
            half = 0.5 * env.cfg.terrain.flat_size
            n = int(round(env.cfg.terrain.flat_size / 0.5)) + 1
            self.scene = RaycastScene.from_heightfield(
                np.zeros((n, n), np.float32), 0.5, (-half, -half), device=str(dev)
            )
        L = env.layout
        spw = L.shapes_per_world
        types = env.model.shape_type.numpy()
        bodies = env.model.shape_body.numpy()
        self._types = types
        self._bodies = bodies
        self._xf = env.model.shape_transform.numpy()
        self._scale = env.model.shape_scale.numpy()
        self._colors = np.zeros((spw, 3), np.float32)
        for s in range(spw):
            name = L.body_names[bodies[s] % L.bodies_per_world] if bodies[s] >= 0 else "base"
            key = next((k for k in _BODY_COLORS if name.endswith(k)), "hip")
            self._colors[s] = _BODY_COLORS[key]
        self._world = None
        self._cam = None
        self.image = wp.zeros((self.cfg.height, self.cfg.width), dtype=wp.vec3, device=dev)

    def _select(self, env_id: int) -> None:
        if self._world == env_id:
            return
        L, dev = self.env.layout, self.env.wp_device
        spw = L.shapes_per_world
        idx = np.arange(env_id * spw, (env_id + 1) * spw)
        idx = idx[self._bodies[idx] >= 0]
        self._shape_type = wp.array(self._types[idx].astype(np.int32), dtype=int, device=dev)
        self._shape_body = wp.array(self._bodies[idx].astype(np.int32), dtype=int, device=dev)
        self._shape_xf = wp.array(self._xf[idx], dtype=wp.transform, device=dev)
        self._shape_scale = wp.array(self._scale[idx], dtype=wp.vec3, device=dev)
        self._shape_color = wp.array(self._colors[idx - env_id * spw], dtype=wp.vec3, device=dev)
        self._world = env_id
        self._cam = None

    def reset(self) -> None:
        """Forget the smoothed camera pose (next frame snaps to the robot)."""
        self._cam = None

    def camera_pose(self, env_id: int) -> tuple[np.ndarray, np.ndarray]:
        c = self.cfg
        base = self.env.base_pos[env_id].detach().cpu().numpy().astype(np.float64)
        q = self.env.base_quat[env_id].detach().cpu().numpy().astype(np.float64)
        x, y, z, w = q
        yaw = math.atan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)  # any norm
        heading = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        pos = base - c.distance * heading + np.array([0.0, 0.0, c.height_above])
        target = base + c.look_ahead * heading
        if self._cam is not None and c.smoothing > 0:
            pos = c.smoothing * self._cam[0] + (1 - c.smoothing) * pos
            target = c.smoothing * self._cam[1] + (1 - c.smoothing) * target
        self._cam = (pos, target)
        return pos, target

    def render(self, env_id: int = 0) -> np.ndarray:
        c = self.cfg
        self._select(int(env_id))
        pos, target = self.camera_pose(int(env_id))
        fwd = target - pos
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, [0.0, 0.0, 1.0])
        right /= max(np.linalg.norm(right), 1e-9)
        up = np.cross(right, fwd)
        tan_x = math.tan(math.radians(c.hfov_deg) / 2)
        tan_y = tan_x * c.height / c.width
        light = np.array([0.35, 0.25, 0.9])
        light /= np.linalg.norm(light)
        sc = self.scene
        wp.launch(
            chase_render_kernel,
            dim=(c.height, c.width),
            inputs=[
                sc.heights,
                sc.block_max,
                sc.block_size,
                sc.horizontal_scale,
                sc.origin_wp,
                wp.vec3(*pos),
                wp.vec3(*fwd),
                wp.vec3(*right),
                wp.vec3(*up),
                tan_x,
                tan_y,
                self.env.state.body_q,
                self._shape_type,
                self._shape_body,
                self._shape_xf,
                self._shape_scale,
                self._shape_color,
                wp.vec3(*light),
                c.max_dist,
            ],
            outputs=[self.image],
            device=self.env.wp_device,
        )
        img = self.image.numpy()
        return (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def depth_panel(env, env_id: int, size: tuple[int, int]) -> np.ndarray:
    """The robot's own (newest, disturbed, normalised) depth frame, colormapped, ``uint8 (H, W, 3)`` RGB.

    Blind envs (no sensors) get a grey panel with a note.
    """
    import cv2

    w, h = size
    if env.sensors is None:
        panel = np.full((h, w, 3), 60, np.uint8)
        cv2.putText(panel, "blind: no depth", (10, h // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (220, 220, 220), 1)
        return panel
    frame = env.sensors.depth_frames[env_id, -1]
    d = (torch.clamp(frame, 0.0, 1.0).detach().cpu().numpy() * 255.0).astype(np.uint8)
    d = cv2.resize(d, (w, h), interpolation=cv2.INTER_NEAREST)
    bgr = cv2.applyColorMap(255 - d, cv2.COLORMAP_JET)  # near = red, far = blue
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

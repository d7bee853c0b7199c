"""Generic depth back-end: ``wp.mesh_query_ray`` on the terrain's ``wp.Mesh`` BVH (one launch per render)."""

from __future__ import annotations

import warp as wp

from .camera_model import camera_ray, clip_depth

wp.set_module_options({"enable_backward": False})


@wp.kernel
def mesh_depth_kernel(
    mesh: wp.uint64,
    env_ids: wp.array(dtype=wp.int32),
    base_pos: wp.array(dtype=wp.vec3),
    base_quat: wp.array(dtype=wp.quat),
    shake_quat: wp.array(dtype=wp.quat),
    mount_pos: wp.vec3,
    mount_quat: wp.quat,
    intr: wp.vec4,
    near: float,
    far: float,
    near_value: float,
    depth: wp.array3d(dtype=float),
):
    """depth[env, v, u]: z-depth (m) of pixel (u, v) of env ``env_ids[m]`` (skipped if < 0); launch dim (M, H, W)."""
    m, v, u = wp.tid()
    e = env_ids[m]
    if e < 0:  # masked-out env (see DepthSensor.reset_masked)
        return
    o, d = camera_ray(base_pos[e], base_quat[e], shake_quat[e], mount_pos, mount_quat, intr, u, v)
    length = wp.length(d)  # >= 1 (unit optical-axis component)
    hit = wp.mesh_query_ray(mesh, o, d / length, far * length)
    t = float(-1.0)
    if hit.result:
        t = hit.t / length
    depth[e, v, u] = clip_depth(t, near, far, near_value)

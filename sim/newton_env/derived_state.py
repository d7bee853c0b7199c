"""The env's per-step state quantities from Newton's state in one Warp launch (instead of ~40 torch ops).

Per world: optionally the health check (finite state, joint and base speeds below the divergence bounds; an
unhealthy world's ``joint_q`` / ``joint_qd`` are zeroed), then base-frame linear / angular velocity, projected
gravity, the base's roll / pitch / yaw, foot positions and foot contact forces.
"""

from __future__ import annotations

import torch
import warp as wp

from sim.raycast_depth.depth_camera import warp_stream


@wp.func
def rotate_inverse(xyz: wp.vec3, w: float, v: wp.vec3) -> wp.vec3:
    """World vector ``v`` in the frame of the quaternion ``(xyz, w)`` (the torch helper's formula)."""
    t = 2.0 * wp.cross(xyz, v)
    return v - w * t + wp.cross(xyz, t)


@wp.func
def roll_pitch_yaw(x: float, y: float, z: float, w: float) -> wp.vec3:
    """ZYX Euler angles (rad) of the quaternion ``(x, y, z, w)`` of any non-zero norm (the torch helper's formula).

    The atan2 arguments are written as squares (``w^2 + x^2 - y^2 - z^2``, not ``1 - 2(y^2 + z^2)``) and the
    pitch sine is divided by the squared norm, so ``s q`` gives the angles of ``q`` for every ``s > 0``.
    """
    ww = w * w
    xx = x * x
    yy = y * y
    zz = z * z
    n2 = wp.max(ww + xx + yy + zz, 1.0e-30)
    roll = wp.atan2(2.0 * (w * x + y * z), ww - xx - yy + zz)
    pitch = wp.asin(wp.clamp(2.0 * (w * y - z * x) / n2, -1.0, 1.0))
    yaw = wp.atan2(2.0 * (w * z + x * y), ww + xx - yy - zz)
    return wp.vec3(roll, pitch, yaw)


@wp.kernel
def derived_state_kernel(
    joint_q: wp.array2d(dtype=float),
    joint_qd: wp.array2d(dtype=float),
    body_q: wp.array2d(dtype=wp.transform),
    body_force: wp.array2d(dtype=wp.vec3),
    feet: wp.array(dtype=wp.int32),
    check_health: int,
    max_joint_speed: float,
    max_base_speed: float,
    healthy: wp.array(dtype=wp.bool),
    lin_vel_b: wp.array(dtype=wp.vec3),
    ang_vel_b: wp.array(dtype=wp.vec3),
    gravity_b: wp.array(dtype=wp.vec3),
    rpy: wp.array(dtype=wp.vec3),
    foot_pos: wp.array2d(dtype=wp.vec3),
    foot_force: wp.array2d(dtype=wp.vec3),
):
    i = wp.tid()
    if check_health != 0:
        ok = bool(True)  # a dynamic variable: the loops below may clear it
        for k in range(joint_q.shape[1]):
            if not wp.isfinite(joint_q[i, k]):
                ok = False
        for k in range(joint_qd.shape[1]):
            v = joint_qd[i, k]
            if not wp.isfinite(v):
                ok = False
            elif k < 3 and wp.abs(v) >= max_base_speed:
                ok = False
            elif k >= 6 and wp.abs(v) >= max_joint_speed:
                ok = False
        healthy[i] = ok
        if not ok:
            for k in range(joint_q.shape[1]):
                joint_q[i, k] = 0.0
            for k in range(joint_qd.shape[1]):
                joint_qd[i, k] = 0.0
    xyz = wp.vec3(joint_q[i, 3], joint_q[i, 4], joint_q[i, 5])
    w = joint_q[i, 6]
    lin_vel_b[i] = rotate_inverse(xyz, w, wp.vec3(joint_qd[i, 0], joint_qd[i, 1], joint_qd[i, 2]))
    ang_vel_b[i] = rotate_inverse(xyz, w, wp.vec3(joint_qd[i, 3], joint_qd[i, 4], joint_qd[i, 5]))
    gravity_b[i] = rotate_inverse(xyz, w, wp.vec3(0.0, 0.0, -1.0))
    rpy[i] = roll_pitch_yaw(xyz[0], xyz[1], xyz[2], w)
    for k in range(feet.shape[0]):
        b = feet[k]
        foot_pos[i, k] = wp.transform_get_translation(body_q[i, b])
        foot_force[i, k] = body_force[i, b]


class DerivedState:
    """Launches :func:`derived_state_kernel` over zero-copy views of the env's buffers.

    Args:
        joint_q / joint_qd: Newton state arrays (flat, ``num_envs * coords`` / ``num_envs * dofs``; free base first).
        body_q / body_force: flat ``(num_envs * bodies)`` transforms and contact forces (N).
        feet: local body indices of the feet.
        outputs: torch tensors written in place: ``healthy (N,) bool``, ``lin_vel_b``, ``ang_vel_b`` (base frame),
            ``gravity_b`` (unit, base frame), ``rpy`` (ZYX Euler angles of the base, rad) ``(N, 3)``, ``foot_pos``
            (m, world), ``foot_force`` (N, world) ``(N, F, 3)``.
    """

    def __init__(
        self,
        joint_q,
        joint_qd,
        body_q,
        body_force,
        feet: tuple[int, ...],
        num_envs: int,
        max_joint_speed: float,
        max_base_speed: float,
        device: torch.device,
        **outputs: torch.Tensor,
    ) -> None:
        n = num_envs
        self.device = device
        self.max_joint_speed, self.max_base_speed = float(max_joint_speed), float(max_base_speed)
        self.inputs = [
            joint_q.reshape((n, joint_q.shape[0] // n)),
            joint_qd.reshape((n, joint_qd.shape[0] // n)),
            body_q.reshape((n, body_q.shape[0] // n)),
            body_force.reshape((n, body_force.shape[0] // n)),
            wp.array(list(feet), dtype=wp.int32, device=joint_q.device),
        ]
        o = outputs
        self.outputs = [
            wp.from_torch(o["healthy"], dtype=wp.bool),
            wp.from_torch(o["lin_vel_b"], dtype=wp.vec3),
            wp.from_torch(o["ang_vel_b"], dtype=wp.vec3),
            wp.from_torch(o["gravity_b"], dtype=wp.vec3),
            wp.from_torch(o["rpy"], dtype=wp.vec3),
            wp.from_torch(o["foot_pos"], dtype=wp.vec3),
            wp.from_torch(o["foot_force"], dtype=wp.vec3),
        ]
        self.num_envs = n

    def update(self, check_health: bool) -> None:
        """One launch on torch's current stream (ordered with the torch ops around it)."""
        wp.launch(
            derived_state_kernel,
            dim=self.num_envs,
            inputs=[*self.inputs, int(check_health), self.max_joint_speed, self.max_base_speed, *self.outputs],
            device=self.inputs[0].device,
            stream=warp_stream(self.device),
        )

"""Explicit joint PD law with per-env gains and action delay, evaluated at every physics substep.

tau = clip(Kp_e (q_default + s a - q) - Kd_e qd, -tau_max, tau_max), written into ``control.joint_f``.
The system delay of env e is ``delay[e]`` substeps: substeps ``k < delay[e]`` of a policy step still
track the previous action a_{t-1}, the rest track a_t (delay <= decimation).
"""

from __future__ import annotations

import warp as wp


@wp.kernel
def pd_torque_kernel(
    joint_q: wp.array[float],  # (N * q_stride,) generalized coordinates
    joint_qd: wp.array[float],  # (N * qd_stride,) generalized velocities
    action: wp.array2d[float],  # (N, 12) a_t
    prev_action: wp.array2d[float],  # (N, 12) a_{t-1}
    default_q: wp.array[float],  # (12,) rad
    kp: wp.array2d[float],  # (N, 12) N m/rad
    kd: wp.array2d[float],  # (N, 12) N m s/rad
    effort_limit: wp.array[float],  # (12,) N m
    delay: wp.array[wp.int32],  # (N,) substeps
    action_scale: float,
    substep: int,
    q_stride: int,
    qd_stride: int,
    q_offset: int,
    qd_offset: int,
    joint_f: wp.array[float],  # out (N * qd_stride,)
    torque: wp.array2d[float],  # out (N, 12) N m
):
    env, j = wp.tid()
    a = action[env, j]
    if substep < delay[env]:
        a = prev_action[env, j]
    target = default_q[j] + action_scale * a
    q = joint_q[env * q_stride + q_offset + j]
    qd = joint_qd[env * qd_stride + qd_offset + j]
    tau = kp[env, j] * (target - q) - kd[env, j] * qd
    lim = effort_limit[j]
    tau = wp.clamp(tau, -lim, lim)
    joint_f[env * qd_stride + qd_offset + j] = tau
    torque[env, j] = tau

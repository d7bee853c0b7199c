"""Starting an episode in one Warp launch each: the robot's spawn pose and step buffers (``reset_pose_kernel``) and
the velocity commands (``resample_commands_kernel``), instead of ~55 torch ops per env step.

One thread per env; the envs outside the mask are not touched (the heading steering and the commanded displacement
of ``resample_commands_kernel`` excepted, which run for every env). Random draws come from Warp's per-thread RNG,
seeded by one draw
from the env's torch generator per launch, so the env seed still fixes every episode.
"""

from __future__ import annotations

import math

import torch
import warp as wp

from sim.raycast_depth.depth_camera import warp_stream
from sim.raycast_depth.disturbances import warp_seed


@wp.kernel
def reset_pose_kernel(
    mask: wp.array(dtype=wp.bool),
    spawn: wp.array(dtype=wp.vec3),
    aim: wp.array(dtype=wp.vec2),
    directional: wp.array(dtype=wp.bool),
    joint_factor: wp.array2d(dtype=float),
    default_q: wp.array(dtype=float),
    lower: wp.array(dtype=float),
    upper: wp.array(dtype=float),
    seed: wp.array(dtype=wp.int32),
    spread: float,
    yaw_range: wp.vec2,
    directional_yaw_range: wp.vec2,
    aim_share: float,
    aim_yaw_jitter: float,
    lift: float,
    thigh: float,
    shank: float,
    bodies_per_world: int,
    spawn_pos: wp.array(dtype=wp.vec3),
    joint_q: wp.array2d(dtype=float),
    joint_qd: wp.array2d(dtype=float),
    zeroed: wp.array3d(dtype=float),
    contact_force: wp.array(dtype=wp.vec3),
    episode_length: wp.array(dtype=wp.int64),
    reset_mask: wp.array(dtype=wp.bool),
    aimed: wp.array(dtype=wp.bool),
):
    """Env ``i`` in ``mask``: spawn point + uniform xy offset in ``[-spread, spread]``, yaw uniform in ``yaw_range``
    (``directional_yaw_range`` on directional tiles); elsewhere, with probability ``aim_share`` where ``aim[i]``
    (world xy, m) is finite, the yaw faces ``aim[i]`` from the spawn point +- ``aim_yaw_jitter`` and ``aimed[i]``
    is set (else cleared); joints ``default_q * joint_factor`` clamped to the limits,
    base height so that the lowest foot centre is ``lift`` above the spawn point (straighter legs than the default
    would otherwise start up to 9 cm inside the ground, and the solver's push-out makes worlds blow up); zero
    velocities, zero rows of ``zeroed (K, N, 12)`` (actions and their histories), zero contact forces and episode
    length.
    ``reset_mask[i]`` receives ``mask[i]`` (the masks of ``eval_fk`` / ``solver.reset``)."""
    i = wp.tid()
    m = mask[i]
    reset_mask[i] = m
    if not m:
        return
    rng = wp.rand_init(seed[0], i)
    ox = wp.randf(rng, -spread, spread)
    oy = wp.randf(rng, -spread, spread)
    yaw = wp.randf(rng, yaw_range[0], yaw_range[1])
    d_yaw = wp.randf(rng, directional_yaw_range[0], directional_yaw_range[1])
    u_aim = wp.randf(rng)
    jitter = wp.randf(rng, -aim_yaw_jitter, aim_yaw_jitter)
    is_dir = False
    if directional.shape[0] > 0:
        is_dir = directional[i]
    p = spawn[i] + wp.vec3(ox, oy, 0.0)
    a = aim[i]
    dx = a[0] - p[0]
    dy = a[1] - p[1]
    face = (not is_dir) and u_aim < aim_share and dx * dx + dy * dy > 1.0e-4  # False for a NaN aim
    if is_dir:
        yaw = d_yaw
    if face:
        yaw = wp.atan2(dy, dx) + jitter
    aimed[i] = face
    spawn_pos[i] = p
    drop = float(-1.0e6)
    for j in range(12):
        q = wp.clamp(default_q[j] * joint_factor[i, j], lower[j], upper[j])
        joint_q[i, 7 + j] = q
        if j % 3 == 2:  # knee: the leg's vertical HipY-to-foot distance (sim.lite3.leg_drop)
            a1 = -joint_q[i, 7 + j - 1]
            drop = wp.max(drop, thigh * wp.cos(a1) + shank * wp.cos(a1 - q))
    joint_q[i, 0] = p[0]
    joint_q[i, 1] = p[1]
    joint_q[i, 2] = p[2] + drop + lift
    joint_q[i, 3] = 0.0
    joint_q[i, 4] = 0.0
    joint_q[i, 5] = wp.sin(0.5 * yaw)
    joint_q[i, 6] = wp.cos(0.5 * yaw)
    for j in range(joint_qd.shape[1]):
        joint_qd[i, j] = 0.0
    for k in range(zeroed.shape[0]):
        for j in range(zeroed.shape[2]):
            zeroed[k, i, j] = 0.0
    for b in range(bodies_per_world):
        contact_force[i * bodies_per_world + b] = wp.vec3(0.0)
    episode_length[i] = wp.int64(0)


@wp.func
def wrap_to_pi(angle: float) -> float:
    """``angle`` (rad) wrapped to ``(-pi, pi]``."""
    return wp.atan2(wp.sin(angle), wp.cos(angle))


@wp.kernel
def resample_commands_kernel(
    mask: wp.array(dtype=wp.bool),
    directional: wp.array(dtype=wp.bool),
    reset_mask: wp.array(dtype=wp.bool),
    aimed: wp.array(dtype=wp.bool),
    integrate: int,
    low: wp.vec3,
    high: wp.vec3,
    small_threshold: float,
    forward_vx: wp.vec2,
    heading_range: wp.vec2,
    forward_share: float,
    standing_share: float,
    heading_command: int,
    heading_share: float,
    heading_gain: float,
    dt: float,
    rpy: wp.array2d(dtype=float),
    seed: wp.array(dtype=wp.int32),
    commands: wp.array(dtype=wp.vec3),
    heading: wp.array(dtype=float),
    commanded_disp: wp.array(dtype=wp.vec2),
    steered: wp.array(dtype=wp.bool),
):
    """Every env ``i``, once per policy step, after the resets (``CommandsCfg`` documents the distribution):

    1. ``commanded_disp[i]`` (m, world xy) += the step's commanded planar velocity rotated by the base yaw, times
       ``dt`` (when ``integrate``: once per policy step): the displacement a robot that tracked its commands
       exactly would have made this episode (zeroed where ``reset_mask[i]``, the envs that just started one).
    2. ``mask[i]``: a new command. With probability ``standing_share`` zero velocity (the heading held, +x on
       directional tiles); else with
       probability ``forward_share`` (always on directional tiles) ``(vx, 0)``, ``vx`` uniform in ``forward_vx``;
       else ``(vx, vy)`` uniform in ``[low, high]``, zeroed when ``|(vx, vy)| < small_threshold``. The target
       heading ``heading[i]`` (rad, world) is uniform in ``heading_range`` (0, i.e. +x, on directional tiles).
       ``steered[i]``: with ``heading_command`` (always on directional tiles) with probability ``heading_share``.
       The first draw of an episode that spawned facing an obstacle (``reset_mask[i]`` and ``aimed[i]``) is a
       forward one (never standing), its target heading the spawn heading.
       Unsteered draws keep a constant yaw rate: 0 on standing and forward draws and on directional tiles, else
       uniform in ``[low[2], high[2]]``.
    3. Steered envs: yaw rate ``heading_gain * wrap(heading - yaw)`` clipped to ``[low[2], high[2]]`` (legged_gym's
       and Isaac Lab's heading command).
    """
    i = wp.tid()
    yaw = rpy[i, 2]
    cmd = commands[i]
    if reset_mask[i]:
        commanded_disp[i] = wp.vec2(0.0, 0.0)
    elif integrate != 0:
        cs = wp.cos(yaw)
        sn = wp.sin(yaw)
        commanded_disp[i] = commanded_disp[i] + dt * wp.vec2(cs * cmd[0] - sn * cmd[1], sn * cmd[0] + cs * cmd[1])
    is_dir = False
    if directional.shape[0] > 0:
        is_dir = directional[i]
    if mask[i]:
        rng = wp.rand_init(seed[0], i)
        u = wp.randf(rng)
        vx = wp.randf(rng, low[0], high[0])
        vy = wp.randf(rng, low[1], high[1])
        wz = wp.randf(rng, low[2], high[2])
        fwd = wp.randf(rng, forward_vx[0], forward_vx[1])
        target = wp.randf(rng, heading_range[0], heading_range[1])
        steer = (heading_command != 0 or is_dir) and wp.randf(rng) < heading_share
        if wp.sqrt(vx * vx + vy * vy) < small_threshold:
            vx = 0.0
            vy = 0.0
        aim_first = reset_mask[i] and aimed[i]  # the first draw after an aimed spawn
        if is_dir or u < forward_share or aim_first:
            vx = fwd
            vy = 0.0
            wz = 0.0
        if u >= 1.0 - standing_share and not aim_first:
            vx = 0.0
            vy = 0.0
            wz = 0.0
            target = yaw
        if aim_first:
            target = yaw
        if is_dir:  # the tile's goal direction, standing or not
            target = 0.0
        cmd = wp.vec3(vx, vy, wz)
        heading[i] = target
        steered[i] = steer
    if steered[i]:
        cmd = wp.vec3(cmd[0], cmd[1], wp.clamp(heading_gain * wrap_to_pi(heading[i] - yaw), low[2], high[2]))
    commands[i] = cmd


class EpisodeStart:
    """Launches the two kernels on torch's current stream, on the env's persistent buffers (zero-copy views).

    Args:
        generator: the env's torch generator (one seed draw per launch).
        directional: ``(N,) bool`` envs on directional tiles, or None (no such envs).
        default_q, lower, upper: ``(12,)`` default joint positions and limits (rad).
        joint_q, joint_qd: Newton's flat state arrays (``N * coords``, ``N * dofs``; free base first).
        zeroed: ``(K, N, 12)`` float32 buffer whose rows of the reset envs are zeroed (actions and their histories,
            previous joint velocities, joint accelerations).
        contact_force: Newton's flat ``(N * bodies_per_world)`` vec3 contact forces (N).
        episode_length: ``(N,) int64``; spawn_pos ``(N, 3)`` m (written); commands ``(N, 3)`` (written);
            rpy ``(N, 3)`` rad (read: the heading); reset_mask ``(N,) bool`` (receives each reset's mask).
        heading: ``(N,)`` target headings (rad, world; written); steered: ``(N,) bool`` which envs' draw is
            heading-steered (written; None: an internal buffer); commanded_disp: ``(N, 2)`` m, the commanded
            displacement of the current episode (written every step, see ``resample_commands_kernel``).
        spread, yaw_range, directional_yaw_range: spawn xy half-width (m) and heading ranges (rad).
        lift: height (m) of the lowest foot centre above the spawn point (foot radius + margin).
        thigh, shank: leg segment lengths (m) of ``sim.lite3.leg_drop``.
        command_low, command_high: ``(vx, vy, yaw rate)`` ranges; small_threshold, forward_vx, heading_range,
            forward_share, standing_share, heading_command, heading_share, heading_gain: as in ``CommandsCfg``.
        dt: policy step (s), for ``commanded_disp``.
        aim_share, aim_yaw_jitter: ``TerrainSceneCfg``'s aimed spawns (share, rad); aimed: ``(N,) bool`` which
            envs' episode spawned facing an obstacle (written at their reset; None: an internal buffer).
    """

    def __init__(
        self,
        *,
        generator: torch.Generator,
        directional: torch.Tensor | None,
        default_q: torch.Tensor,
        lower: torch.Tensor,
        upper: torch.Tensor,
        joint_q: wp.array,
        joint_qd: wp.array,
        zeroed: torch.Tensor,
        contact_force: wp.array,
        bodies_per_world: int,
        episode_length: torch.Tensor,
        spawn_pos: torch.Tensor,
        commands: torch.Tensor,
        rpy: torch.Tensor,
        reset_mask: torch.Tensor,
        spread: float,
        yaw_range: tuple[float, float],
        directional_yaw_range: tuple[float, float],
        lift: float,
        thigh: float,
        shank: float,
        command_low: tuple[float, float, float],
        command_high: tuple[float, float, float],
        small_threshold: float,
        forward_vx: tuple[float, float],
        heading_gain: float,
        heading: torch.Tensor,
        commanded_disp: torch.Tensor,
        dt: float,
        heading_range: tuple[float, float] = (-math.pi, math.pi),
        forward_share: float = 0.0,
        standing_share: float = 0.0,
        heading_command: bool = False,
        heading_share: float = 1.0,
        steered: torch.Tensor | None = None,
        aim_share: float = 0.0,
        aim_yaw_jitter: float = 0.0,
        aimed: torch.Tensor | None = None,
    ) -> None:
        n = spawn_pos.shape[0]
        self.device, self.generator, self.num_envs = spawn_pos.device, generator, n
        if zeroed.dim() != 3 or zeroed.shape[1:] != (n, 12) or not zeroed.is_contiguous():
            raise ValueError(
                f"EpisodeStart: zeroed must be a contiguous (K, {n}, 12) tensor, got {tuple(zeroed.shape)}"
            )
        if directional is None:
            directional = torch.zeros(0, dtype=torch.bool, device=self.device)
        self._keep = [directional.contiguous(), *(t.float().contiguous() for t in (default_q, lower, upper))]
        self.directional = wp.from_torch(self._keep[0], dtype=wp.bool)
        self.joint_consts = [wp.from_torch(t) for t in self._keep[1:]]
        self.pose_params = [
            float(spread),
            wp.vec2(*yaw_range),
            wp.vec2(*directional_yaw_range),
            float(aim_share),
            float(aim_yaw_jitter),
            float(lift),
            float(thigh),
            float(shank),
            int(bodies_per_world),
        ]
        self.pose_out = [
            wp.from_torch(spawn_pos, dtype=wp.vec3),
            joint_q.reshape((n, joint_q.shape[0] // n)),
            joint_qd.reshape((n, joint_qd.shape[0] // n)),
            wp.from_torch(zeroed),
            contact_force,
            wp.from_torch(episode_length, dtype=wp.int64),
            wp.from_torch(reset_mask, dtype=wp.bool),
        ]
        if aimed is None:
            aimed = torch.zeros(n, dtype=torch.bool, device=self.device)
        if aimed.shape != (n,):
            raise ValueError(f"EpisodeStart: aimed must be ({n},), got {tuple(aimed.shape)}")
        self.aimed = aimed
        self._wp_aimed = wp.from_torch(aimed, dtype=wp.bool)
        self._no_aim = torch.full((n, 2), float("nan"), device=self.device)
        if steered is None:
            steered = torch.zeros(n, dtype=torch.bool, device=self.device)
        if heading.shape != (n,) or commanded_disp.shape != (n, 2) or steered.shape != (n,):
            raise ValueError(
                f"EpisodeStart: heading and steered must be ({n},) and commanded_disp ({n}, 2), got "
                f"{tuple(heading.shape)}, {tuple(steered.shape)} and {tuple(commanded_disp.shape)}"
            )
        self.command_params = [
            wp.vec3(*command_low),
            wp.vec3(*command_high),
            float(small_threshold),
            wp.vec2(*forward_vx),
            wp.vec2(*heading_range),
            float(forward_share),
            float(standing_share),
            int(bool(heading_command)),
            float(heading_share),
            float(heading_gain),
            float(dt),
            wp.from_torch(rpy),
        ]
        self.commands = wp.from_torch(commands, dtype=wp.vec3)
        self.steered = steered
        self.command_out = [
            self.commands,
            wp.from_torch(heading),
            wp.from_torch(commanded_disp, dtype=wp.vec2),
            wp.from_torch(steered, dtype=wp.bool),
        ]

    def reset_pose(
        self, mask: torch.Tensor, spawn: torch.Tensor, joint_factor: torch.Tensor, aim: torch.Tensor | None = None
    ) -> None:
        """Reset the envs of ``mask (N,) bool`` to ``spawn (N, 3)`` surface points (m) with joints
        ``default * joint_factor (N, 12)``; ``aim (N, 2)``: world xy (m) an aimed spawn faces, NaN (or None: every
        env) for none."""
        aim = self._no_aim if aim is None else aim
        wp.launch(
            reset_pose_kernel,
            dim=self.num_envs,
            inputs=[
                wp.from_torch(mask.contiguous(), dtype=wp.bool),
                wp.from_torch(spawn.contiguous(), dtype=wp.vec3),
                wp.from_torch(aim.contiguous(), dtype=wp.vec2),
                self.directional,
                wp.from_torch(joint_factor.contiguous()),
                *self.joint_consts,
                warp_seed(self.device, self.generator),
                *self.pose_params,
                *self.pose_out,
                self._wp_aimed,
            ],
            device=self.pose_out[1].device,
            stream=warp_stream(self.device),
        )

    def resample_commands(self, mask: torch.Tensor, integrate: bool = False) -> None:
        """New commands for the envs of ``mask (N,) bool`` and heading steering for every env; after the resets (it
        reads their ``reset_mask``, whose envs restart their commanded displacement). ``integrate``: also add this
        policy step's commanded displacement (the env's step does, once per step; a reset outside a step does not)."""
        wp.launch(
            resample_commands_kernel,
            dim=self.num_envs,
            inputs=[
                wp.from_torch(mask.contiguous(), dtype=wp.bool),
                self.directional,
                self.pose_out[6],
                self._wp_aimed,
                int(integrate),
                *self.command_params,
                warp_seed(self.device, self.generator),
                *self.command_out,
            ],
            device=self.commands.device,
            stream=warp_stream(self.device),
        )

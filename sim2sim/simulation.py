"""One robot in one MuJoCo scene driven by the exported policy exactly as a robot computer drives it.

Timing (the contract's ``rates``): the policy runs every ``1 / policy_hz`` s (50 Hz); the PD law runs at
``pd_hz`` (200 Hz): each PD tick computes ``tau = clip(kp (q* - q) - kd qd, -limit, limit)`` from the state at
the tick and holds it for ``timestep``-long physics steps until the next tick (``1 / (pd_hz timestep)`` of them,
an integer). Torques go into ``qfrc_applied`` with the model's own actuators switched off, so the effort limit is
the chosen source's (contract or MJCF) and nothing else clips it. A depth frame is rendered on every due step
(``PolicyRunner.depth_due``, 10 Hz) at the current pose and goes through the contract's preprocessing.

A blocked camera (``blocked_frame``):
- ``no-data``: every pixel 0 mm, what a covered RealSense reports; the contract's preprocessing then decides
  what the policy sees (its ``nearest`` hole fill turns an image without any valid pixel into ``far``);
- ``near`` / ``far``: the normalised image is 0 / 1 everywhere (training's full block is ``near``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from robot_runtime.control import PDController
from robot_runtime.observation import RobotState, projected_gravity
from robot_runtime.policy import OnnxPolicy
from robot_runtime.runner import PolicyRunner
from sim2sim.depth_camera import RayCastDepthCamera
from sim2sim.model_map import JointMap, map_model, set_base_pose
from sim2sim.scenes import Scene, SceneSpec, build_scene

EFFORT_SOURCES = ("contract", "mjcf")
BLOCKED_FRAMES = ("no-data", "near", "far")
DEPTH_RESOLUTIONS = ("policy", "raw")
TILT_LIMIT = 1.0  # rad, |roll| or |pitch| beyond it is a fall (the training termination)
SPAWN_CLEARANCE = 0.002  # m between the feet and the ground at spawn


@dataclass(frozen=True)
class PhysicsOptions:
    """Model gaps to try. ``None`` keeps the MJCF's value.

    Attributes:
        timestep: physics step, s; must divide the PD period.
        armature: reflected rotor inertia of the 12 leg joints, kg m^2.
        damping: viscous joint damping, N m s / rad.
        frictionloss: dry joint friction, N m.
        effort_source: ``contract`` (``control.effort_limit``) or ``mjcf`` (the model's actuator ranges).
        pd_hz: rate of the PD law, Hz (None: the contract's ``rates.pd_hz``). A robot whose joint drivers run the
            PD themselves runs it far faster than the 200 Hz of training.
    """

    timestep: float = 0.001
    armature: float | None = None
    damping: float | None = None
    frictionloss: float | None = None
    effort_source: str = "contract"
    pd_hz: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.timestep) and 0.0 < self.timestep <= 0.05):
            raise ValueError(f"timestep must be in (0, 0.05] s, got {self.timestep}")
        for name in ("armature", "damping", "frictionloss"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v}")
        if self.pd_hz is not None and not (math.isfinite(self.pd_hz) and self.pd_hz > 0):
            raise ValueError(f"pd_hz must be a finite number > 0, got {self.pd_hz}")
        if self.effort_source not in EFFORT_SOURCES:
            raise ValueError(f"effort source must be one of {EFFORT_SOURCES}, got {self.effort_source!r}")


@dataclass
class EpisodeResult:
    """Metrics of one episode (SI units; velocities in the heading frame, yaw about world z).

    Attributes:
        fell: torso touched the terrain, |roll| or |pitch| > 1 rad, or the state diverged; fall_time_s: when.
        vel_err: mean |v_xy - cmd_xy| (m/s) after the settle time; vx_mean: mean forward speed (m/s) then.
        yaw_rate_err: mean |yaw rate - cmd yaw rate| (rad/s) after the settle time.
        yaw_drift: heading change minus the commanded one over the episode, rad (signed).
        passed: the scene's goal reached (None where the scene or the command has none).
        collided: the robot touched the obstacle box (None without one).
        max_torque: max |tau| over joints and PD ticks, N m; saturation: share of joint-ticks at the limit.
        progress_x: base x at the end minus at the start, m.
    """

    fell: bool
    fall_time_s: float | None
    vel_err: float
    vx_mean: float
    yaw_rate_err: float
    yaw_drift: float
    passed: bool | None
    collided: bool | None
    max_torque: float
    saturation: float
    progress_x: float


def pd_schedule(policy_hz: float, pd_hz: float, timestep: float) -> tuple[int, int]:
    """(PD ticks per policy step, physics steps per PD tick); ``ValueError`` unless both are whole numbers."""
    ticks = pd_hz / policy_hz
    sub = 1.0 / (pd_hz * timestep)
    if abs(ticks - round(ticks)) > 1e-6 or round(ticks) < 1:
        raise ValueError(f"PD rate {pd_hz:g} Hz is not a whole multiple of the policy rate {policy_hz:g} Hz")
    if abs(sub - round(sub)) > 1e-6 or round(sub) < 1:
        raise ValueError(
            f"timestep {timestep:g} s does not divide the PD period {1.0 / pd_hz:g} s "
            "(e.g. 0.005, 0.0025, 0.001, 0.0005)"
        )
    return int(round(ticks)), int(round(sub))


def _yaw(quat_wxyz: np.ndarray) -> float:
    w, x, y, z = quat_wxyz
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class Sim2Sim:
    """A scene, the mapped robot, the PD and the policy runner.

    Args:
        policy: the loaded graph with its contract.
        mjcf: robot model path.
        scene: the scene to build.
        physics: model-gap options.
        seed: terrain seed (rough ground).
        depth_resolution: ``policy`` renders at the graph's W x H (the training's point samples, 64 x 48 rays);
            ``raw`` renders the sensor's native size (848 x 480) and the contract's resize brings it down.
        blocked_frame: what a blocked camera gives (module docstring).

    Raises:
        ValueError: a bad option, an unloadable MJCF; ``ModelMismatchError`` (a ``ValueError``): see ``map_model``.
    """

    def __init__(
        self,
        policy: OnnxPolicy,
        mjcf: Path | str,
        scene: SceneSpec,
        physics: PhysicsOptions = PhysicsOptions(),
        seed: int = 0,
        depth_resolution: str = "policy",
        blocked_frame: str = "no-data",
    ):
        if depth_resolution not in DEPTH_RESOLUTIONS:
            raise ValueError(f"depth resolution must be one of {DEPTH_RESOLUTIONS}, got {depth_resolution!r}")
        if blocked_frame not in BLOCKED_FRAMES:
            raise ValueError(f"blocked frame must be one of {BLOCKED_FRAMES}, got {blocked_frame!r}")
        self.policy = policy
        c = self.contract = policy.contract
        self.physics = physics
        self.blocked_frame = blocked_frame
        self.pd_ticks, self.substeps = pd_schedule(c.policy_hz, physics.pd_hz or c.pd_hz, physics.timestep)
        self.scene: Scene = build_scene(mjcf, scene, seed=seed, timestep=physics.timestep)
        m = self.model = self.scene.model
        self.jm: JointMap = map_model(m, c)
        dofs = self.jm.dof_adr
        for attr, value in (
            ("dof_armature", physics.armature),
            ("dof_damping", physics.damping),
            ("dof_frictionloss", physics.frictionloss),
        ):
            if value is not None:
                getattr(m, attr)[dofs] = value
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_ACTUATION)
        if physics.effort_source == "contract":
            limit = np.asarray(c.effort_limit, dtype=np.float64)
        else:
            limit = self.jm.mjcf_effort_limit
            if not np.isfinite(limit).all():
                names = [n for n, v in zip(c.joint_names, limit) if not np.isfinite(v)]
                raise ValueError(f"--effort-limit mjcf: joints {names} have no limited actuator in the MJCF")
        self.pd = PDController(c.kp, c.kd, limit)
        self.runner = PolicyRunner(policy)
        self.data = mujoco.MjData(m)
        self.camera = None
        if c.depth is not None:
            w, h = (
                (c.depth.width, c.depth.height)
                if depth_resolution == "policy"
                else (
                    c.depth.raw_width,
                    c.depth.raw_height,
                )
            )
            self.camera = RayCastDepthCamera(m, c.depth, w, h, self.scene.terrain_group)
        self.robot_bodies = self._subtree(self.jm.base_body)
        q0 = np.asarray(c.default_pos)
        probe = mujoco.MjData(m)
        set_base_pose(m, probe, self.jm, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
        probe.qpos[self.jm.qpos_adr] = q0
        mujoco.mj_kinematics(m, probe)
        lowest = min(self.jm.foot_position(probe, leg)[2] for leg in self.jm.foot_geoms)
        self.stand_height = -lowest + self.jm.foot_radius  # base height above the ground at the default pose, m

    def _subtree(self, root: int) -> np.ndarray:
        m = self.model
        inside = np.zeros(m.nbody, bool)
        inside[root] = True
        for b in range(root + 1, m.nbody):
            inside[b] = inside[m.body_parentid[b]]
        return inside

    def reset(self, rng: np.random.Generator) -> None:
        """Spawn at the default pose near the origin (+-0.1 m, heading +-5 deg), at rest; restart the runner."""
        m, d, jm = self.model, self.data, self.jm
        mujoco.mj_resetData(m, d)
        x, y = rng.uniform(-0.1, 0.1, size=2)
        yaw = math.radians(rng.uniform(-5.0, 5.0))
        z = self.scene.ground_height(x, y) + self.stand_height + SPAWN_CLEARANCE
        set_base_pose(m, d, jm, (x, y, z), (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)))
        d.qpos[jm.qpos_adr] = self.contract.default_pos
        mujoco.mj_forward(m, d)
        self.runner.reset()

    def state(self) -> RobotState:
        """The robot's sensors: gyro (free-joint angular velocity, base frame), IMU gravity, joint encoders."""
        d, jm = self.data, self.jm
        quat = d.qpos[jm.base_qpos + 3 : jm.base_qpos + 7]
        return RobotState(
            base_ang_vel=d.qvel[jm.base_dof + 3 : jm.base_dof + 6].copy(),
            projected_gravity=projected_gravity(quat),
            joint_pos=d.qpos[jm.qpos_adr].copy(),
            joint_vel=d.qvel[jm.dof_adr].copy(),
        )

    def _depth_kwargs(self, blocked: bool) -> dict:
        if not self.runner.depth_due:
            return {}
        spec = self.contract.depth
        if not blocked:
            return {"depth_raw_mm": self.camera.render_mm(self.data, self.jm.base_body)}
        if self.blocked_frame == "no-data":
            return {"depth_raw_mm": np.zeros((self.camera.height, self.camera.width), np.uint16)}
        value = 0.0 if self.blocked_frame == "near" else 1.0
        return {"depth_frame": np.full((spec.height, spec.width), value, np.float32)}

    def _contacts(self) -> tuple[bool, bool]:
        """(torso touches terrain, robot touches the obstacle)."""
        d, m = self.data, self.model
        torso = obstacle = False
        base = self.jm.base_body
        for i in range(d.ncon):
            g1, g2 = d.contact.geom1[i], d.contact.geom2[i]
            b1, b2 = m.geom_bodyid[g1], m.geom_bodyid[g2]
            if (b1 == base and b2 == 0) or (b2 == base and b1 == 0):
                torso = True
            ob = self.scene.obstacle_geom
            if ob >= 0 and ((g1 == ob and self.robot_bodies[b2]) or (g2 == ob and self.robot_bodies[b1])):
                obstacle = True
        return torso, obstacle

    def run_episode(
        self,
        command: tuple[float, float, float],
        blocked: bool,
        rng: np.random.Generator,
        seconds: float,
        settle_s: float = 1.0,
        on_step=None,
    ) -> EpisodeResult:
        """Run one episode; ``on_step(self, t)`` is called after every policy step (video frames)."""
        c, m, d, jm = self.contract, self.model, self.data, self.jm
        self.reset(rng)
        cmd = np.asarray(command, dtype=np.float64)
        steps = int(round(seconds * c.policy_hz))
        policy_dt = 1.0 / c.policy_hz
        bq, bd = jm.base_qpos, jm.base_dof
        x0 = float(d.qpos[bq])
        yaw_prev = _yaw(d.qpos[bq + 3 : bq + 7])
        yaw_unwrapped = 0.0
        vel_err, vx, yaw_err = [], [], []
        max_tau, sat, ticks = 0.0, 0, 0
        fell, fall_time, collided = False, None, False
        t = 0.0
        for k in range(steps):
            out = self.runner.step(self.state(), cmd, **self._depth_kwargs(blocked))
            for _ in range(self.pd_ticks):
                tau, saturated = self.pd.torque(out.joint_targets, d.qpos[jm.qpos_adr], d.qvel[jm.dof_adr])
                d.qfrc_applied[jm.dof_adr] = tau
                mujoco.mj_step(m, d, nstep=self.substeps)
                max_tau = max(max_tau, float(np.abs(tau).max()))
                sat += int(saturated.sum())
                ticks += 1
            t = (k + 1) * policy_dt
            if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()):
                fell, fall_time = True, t
                break
            torso_hit, obstacle_hit = self._contacts()
            collided |= obstacle_hit
            quat = d.qpos[bq + 3 : bq + 7]
            g = projected_gravity(quat)
            tilt = max(abs(math.atan2(g[0], -g[2])), abs(math.atan2(g[1], -g[2])))
            yaw = _yaw(quat)
            yaw_unwrapped += (yaw - yaw_prev + math.pi) % (2 * math.pi) - math.pi
            yaw_prev = yaw
            if torso_hit or tilt > TILT_LIMIT:
                fell, fall_time = True, t
                break
            if t > settle_s:
                cy, sy = math.cos(yaw), math.sin(yaw)
                vw = d.qvel[bd : bd + 3]
                v_heading = np.array([cy * vw[0] + sy * vw[1], -sy * vw[0] + cy * vw[1]])
                rot = d.xmat[jm.base_body].reshape(3, 3)
                yaw_rate = float((rot @ d.qvel[bd + 3 : bd + 6])[2])
                vel_err.append(float(np.linalg.norm(v_heading - cmd[:2])))
                vx.append(float(v_heading[0]))
                yaw_err.append(abs(yaw_rate - cmd[2]))
            if on_step is not None:
                on_step(self, t)
        spec = self.scene.spec
        passed = None
        if spec.goal_x is not None and cmd[2] == 0.0 and cmd[0] > 0.0:
            bx, bz = float(d.qpos[bq]), float(d.qpos[bq + 2])
            passed = not fell and bx >= spec.goal_x and (spec.goal_z is None or bz >= spec.goal_z)
        return EpisodeResult(
            fell=fell,
            fall_time_s=fall_time,
            vel_err=float(np.mean(vel_err)) if vel_err else float("nan"),
            vx_mean=float(np.mean(vx)) if vx else float("nan"),
            yaw_rate_err=float(np.mean(yaw_err)) if yaw_err else float("nan"),
            yaw_drift=yaw_unwrapped - cmd[2] * t,
            passed=passed,
            collided=collided if self.scene.obstacle_geom >= 0 else None,
            max_torque=max_tau,
            saturation=sat / max(1, ticks * c.num_joints),
            progress_x=float(d.qpos[bq]) - x0,
        )

"""The Lite3 locomotion env on Newton: N worlds, explicit PD at 200 Hz, policy at 50 Hz, torch in and out.

``KiViEnv`` implements ``rsl_rl.env.VecEnv``. All per-step work is device-side: the physics substeps
(PD law + MuJoCo-Warp step + contact sensing) are one captured Warp graph; everything else is batched
torch on zero-copy views of Newton's arrays; resets are masked (no ``nonzero``/``.item()`` host syncs).
"""

from __future__ import annotations

import math
from contextlib import nullcontext

import mujoco_warp
import newton
import numpy as np
import torch
import warp as wp
from newton.sensors import SensorContact
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from sim import lite3
from sim.newton_env.config import EnvCfg
from sim.newton_env.derived_state import DerivedState
from sim.newton_env.episode_end import COUNT_NAMES as END_COUNT_NAMES
from sim.newton_env.episode_end import EpisodeEnd
from sim.newton_env.episode_start import EpisodeStart
from sim.newton_env.leg_contacts import LegHeightfieldContacts
from sim.newton_env.observations import ObservationBuilder
from sim.newton_env.obstacle_field import TallObstacleField
from sim.newton_env.pd_control import pd_torque_kernel
from sim.newton_env.randomization import DomainRandomizer, RandomizationCfg
from sim.newton_env.rewards import RewardManager, RewardsCfg, RewardState
from sim.newton_env.scene import build_model, world_shape_index

#: Bits of MuJoCo-Warp's per-world overflow mask that are iteration caps, not capacities (nothing is dropped).
ITERATION_LIMIT_BITS = int(mujoco_warp.OverflowType.ITERATIONS) | int(mujoco_warp.OverflowType.LS_ITERATIONS)


class SimulationError(RuntimeError):
    """The simulator produced an unusable state that resets could not contain."""


class KiViEnv(VecEnv):
    """Vectorized Lite3 env. Public torch views (``N = num_envs``), refreshed every ``step``:

    - ``joint_pos``, ``joint_vel`` ``(N, 12)`` rad, rad/s (canonical joint order)
    - ``base_pos`` ``(N, 3)`` m world; ``base_quat`` ``(N, 4)`` xyzw; ``base_lin_vel``/``base_ang_vel`` ``(N, 3)``
      base frame
    - ``projected_gravity`` ``(N, 3)``; ``foot_pos`` ``(N, 4, 3)`` m world; ``foot_forces`` ``(N, 4, 3)`` N world
    - ``torques`` ``(N, 12)`` N m (last substep); ``actions``, ``last_actions`` ``(N, 12)``; ``commands`` ``(N, 3)``
    """

    def __init__(self, cfg: EnvCfg, terrain=None):
        self.cfg = cfg
        sim = cfg.sim
        self.num_envs = sim.num_envs
        self.num_actions = 12
        self.max_episode_length = cfg.max_episode_length
        self.wp_device = wp.get_device(sim.device)
        self.device = torch.device("cpu" if self.wp_device.is_cpu else f"cuda:{self.wp_device.ordinal}")
        self.dt = sim.policy_dt
        self.rewards_cfg = cfg.rewards if cfg.rewards is not None else RewardsCfg()
        self.rand_cfg = cfg.randomization if cfg.randomization is not None else RandomizationCfg()
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(sim.seed)

        self.terrain = self._make_terrain(terrain)
        with wp.ScopedDevice(self.wp_device):
            self._build_physics()
        self._build_buffers()
        self.curriculum = self._make_curriculum()
        self._directional = self._make_directional_envs()
        self._episode_start = self._make_episode_start()
        self._near_obstacle = self._make_obstacle_proximity()
        self._tall_field = TallObstacleField.of(self.terrain, self.rewards_cfg.obstacle_radius, self.device)
        self._episode_end = self._make_episode_end()
        self.sensors = self._make_sensors()
        self.obs_builder = ObservationBuilder(self)
        self.reward_manager = RewardManager(self.rewards_cfg, self.num_envs, self.dt, self.device)
        self.randomizer = DomainRandomizer(
            self.rand_cfg, self.num_envs, sim.physics_dt, sim.decimation, self.device, self.generator
        )

        self.profiler = None  # sim.newton_env.profiling.StepProfiler to time the parts of step()
        self.graph = None
        with wp.ScopedDevice(self.wp_device):
            self._simulate()  # compile kernels and allocate solver buffers before capture
            if sim.use_graph:
                with wp.ScopedCapture(device=self.wp_device) as capture:
                    self._simulate()
                self.graph = capture.graph
        self.reset_all()

    # ------------------------------------------------------------------ construction
    def _make_terrain(self, terrain):
        if self.cfg.terrain.kind == "flat":
            return None
        if terrain is None:
            from terrains import TerrainCfg, generate_terrain

            gen_cfg = self.cfg.terrain.generator if self.cfg.terrain.generator is not None else TerrainCfg()
            terrain = generate_terrain(gen_cfg)
        return terrain

    def _build_physics(self) -> None:
        cfg = self.cfg
        self.model, self.layout = build_model(cfg, self.terrain)
        self.solver = newton.solvers.SolverMuJoCo(
            self.model,
            use_mujoco_contacts=cfg.sim.collision == "mujoco",
            solver="newton",
            integrator="implicitfast",
            cone="pyramidal",
            iterations=cfg.sim.solver_iterations,
            ls_iterations=cfg.sim.ls_iterations,
            njmax=cfg.sim.njmax,
            nconmax=cfg.sim.nconmax,
        )
        self.state = self.model.state()
        self.control = self.model.control()
        newton.eval_fk(self.model, self.state.joint_q, self.state.joint_qd, self.state)
        self.contact_sensor = SensorContact(
            self.model, sensing_bodies=list(range(self.model.body_count)), request_contact_attributes=False
        )
        self.leg_contacts = None  # sim.newton_env.leg_contacts.LegHeightfieldContacts: feet and shanks
        if cfg.sim.collision == "mujoco":
            # MuJoCo-Warp runs its own collision detection; this buffer only receives its contacts for the sensor.
            self.collision_pipeline = None
            self.contacts = newton.Contacts(self.solver.get_max_contact_count(), 0, device=self.model.device)
        else:
            pairs = {}
            if cfg.sim.leg_collider == "analytic" and self.terrain is not None:
                legs = self.layout.foot_shapes + self.layout.shank_shapes
                self.leg_contacts = LegHeightfieldContacts(
                    self.model, world_shape_index(self.layout, cfg.sim.num_envs, legs).ravel()
                )
                pairs = {"shape_pairs_filtered": self.leg_contacts.pipeline_shape_pairs()}
            self.collision_pipeline = newton.CollisionPipeline(
                self.model,
                rigid_contact_max=cfg.sim.nconmax * cfg.sim.num_envs,
                reduce_contacts=cfg.sim.contact_reduction,
                speculative_contact_gap_max=cfg.sim.speculative_gap_max,
                **pairs,
            )
            self.contacts = self.collision_pipeline.contacts()
        kinds = set(self.contact_sensor.solver_observable_kinds) | {self.solver.ObservableKind.OVERFLOW}
        self.observables = self.solver.observables(kinds=kinds, contacts=self.contacts)
        # Capacity overflows (constraint rows, heightfield contacts) and iteration caps are counted per world in
        # extras["log"]["Solver/overflow_worlds"] / ["Solver/iteration_limit_worlds"] instead of being printed by
        # MuJoCo-Warp at every substep.
        self.solver.mjw_model.opt.warn_overflow = 0

    def _build_buffers(self) -> None:
        n, dev, L = self.num_envs, self.device, self.layout
        desc = lite3.lite3_description()
        wpdev = self.wp_device
        # Zero-copy torch views of Newton state.
        self._q = wp.to_torch(self.state.joint_q).view(n, L.coords_per_world)
        self._qd = wp.to_torch(self.state.joint_qd).view(n, L.dofs_per_world)
        self._body_q = wp.to_torch(self.state.body_q).view(n, L.bodies_per_world, 7)
        self._contact_force = wp.to_torch(self.contact_sensor.total_force).view(n, L.bodies_per_world, 3)
        self._overflow = wp.to_torch(self.observables.overflow)[:n]
        self.joint_pos = self._q[:, 7:19]
        self.joint_vel = self._qd[:, 6:18]
        self.base_pos = self._q[:, 0:3]
        self.base_quat = self._q[:, 3:7]
        # PD inputs/outputs (Warp arrays with torch views).
        # Per-env (N, 12) buffers zeroed at a reset, one tensor (one launch zeroes them all): actions a_t, a_{t-1},
        # a_{t-2}, the previous step's joint velocities, joint accelerations.
        self._step_buffers = torch.zeros(5, n, 12, device=dev)
        self._wp_action = wp.from_torch(self._step_buffers[0])
        self._wp_prev_action = wp.from_torch(self._step_buffers[1])
        self._wp_kp = wp.full((n, 12), self.cfg.robot.kp, dtype=float, device=wpdev)
        self._wp_kd = wp.full((n, 12), self.cfg.robot.kd, dtype=float, device=wpdev)
        self._wp_delay = wp.zeros(n, dtype=wp.int32, device=wpdev)
        self._wp_torque = wp.zeros((n, 12), dtype=float, device=wpdev)
        self._wp_default_q = wp.array(np.asarray(desc.default_joint_pos, dtype=np.float32), device=wpdev)
        self._wp_effort = wp.array(np.asarray([j.effort for j in desc.revolute_joints], dtype=np.float32), device=wpdev)
        self.actions = wp.to_torch(self._wp_action)
        self.last_actions = wp.to_torch(self._wp_prev_action)
        self.last_last_actions = self._step_buffers[2]
        self.torques = wp.to_torch(self._wp_torque)
        self.kp = wp.to_torch(self._wp_kp)
        self.kd = wp.to_torch(self._wp_kd)
        self.delay_substeps = wp.to_torch(self._wp_delay)
        self.default_joint_pos = torch.tensor(desc.default_joint_pos, device=dev)
        self.joint_lower = torch.tensor([j.lower for j in desc.revolute_joints], device=dev)
        self.joint_upper = torch.tensor([j.upper for j in desc.revolute_joints], device=dev)
        self.effort_limits = torch.tensor([j.effort for j in desc.revolute_joints], device=dev)
        # Derived per-step quantities.
        self.base_lin_vel = torch.zeros(n, 3, device=dev)
        self.base_ang_vel = torch.zeros(n, 3, device=dev)
        self.projected_gravity = torch.zeros(n, 3, device=dev)
        self.foot_pos = torch.zeros(n, 4, 3, device=dev)
        self.foot_forces = torch.zeros(n, 4, 3, device=dev)
        self.base_rpy = torch.zeros(n, 3, device=dev)
        """``(N, 3)`` rad: the base's ZYX Euler angles (roll, pitch, yaw; yaw in (-pi, pi])."""
        self.healthy = torch.ones(n, dtype=torch.bool, device=dev)
        """``(N,) bool``: this step's state was finite and below the divergence bounds (else zeroed and reset)."""
        t = self.cfg.termination
        self._derived = DerivedState(
            self.state.joint_q,
            self.state.joint_qd,
            self.state.body_q,
            self.contact_sensor.total_force,
            L.foot_bodies,
            n,
            t.max_joint_speed,
            t.max_base_speed,
            dev,
            healthy=self.healthy,
            lin_vel_b=self.base_lin_vel,
            ang_vel_b=self.base_ang_vel,
            gravity_b=self.projected_gravity,
            rpy=self.base_rpy,
            foot_pos=self.foot_pos,
            foot_force=self.foot_forces,
        )
        self.last_joint_vel = self._step_buffers[3]
        self.joint_acc = self._step_buffers[4]
        self.commands = torch.zeros(n, 3, device=dev)
        if self.terrain is not None:  # without curriculum: env e spawns on tile e (mod the tile count)
            origins = torch.as_tensor(self.terrain.tile_origins.reshape(-1, 3), dtype=torch.float32, device=dev)
            self._fixed_spawn = origins[torch.arange(n, device=dev) % origins.shape[0]]
            aims = torch.as_tensor(self.terrain.aim_points().reshape(-1, 2), dtype=torch.float32, device=dev)
            self._fixed_aim = aims[torch.arange(n, device=dev) % aims.shape[0]]
        else:
            self._fixed_spawn = torch.zeros(n, 3, device=dev)
            self._fixed_aim = torch.full((n, 2), float("nan"), device=dev)
        self._episode_length = torch.zeros(n, dtype=torch.long, device=dev)
        self.heading_target = torch.zeros(n, device=dev)  # rad, world: the heading commands' targets
        self.heading_steered = torch.zeros(n, dtype=torch.bool, device=dev)  # whose draw steers to its target
        self.heading_held = torch.zeros(n, dtype=torch.bool, device=dev)  # unsteered draw with a zero yaw rate
        self.held_heading = torch.zeros(n, device=dev)  # rad, world: the yaw at that draw (the heading to hold)
        self.aimed_spawn = torch.zeros(n, dtype=torch.bool, device=dev)  # this episode spawned facing an obstacle
        self.commanded_disp = torch.zeros(n, 2, device=dev)  # m, world xy: what this episode's commands asked for
        self.met_obstacle = torch.zeros(n, dtype=torch.bool, device=dev)  # this episode came near an obstacle
        self.hit_obstacle = torch.zeros(n, dtype=torch.bool, device=dev)  # ... and touched it with a non-foot body
        self.met_tall_obstacle = torch.zeros(n, dtype=torch.bool, device=dev)  # ... came near a tall obstacle
        self.hit_tall_obstacle = torch.zeros(n, dtype=torch.bool, device=dev)  # ... and touched it (non-foot body)
        self.tall_obstacle_distance = torch.full((n,), float("inf"), device=dev)
        """``(N,)`` m: this step's distance from the base to the nearest tall obstacle (inf on terrains without)."""
        self.reset_buf = torch.zeros(n, dtype=torch.bool, device=dev)
        self._terminated = torch.zeros(n, dtype=torch.bool, device=dev)
        self._in_contact = torch.zeros(n, L.bodies_per_world, dtype=torch.bool, device=dev)
        self.time_out_buf = torch.zeros(n, dtype=torch.bool, device=dev)
        self.spawn_pos = torch.zeros(n, 3, device=dev)
        self.common_step_counter = 0
        self.nan_resets = torch.zeros((), dtype=torch.long, device=dev)
        # Masks as Warp views for eval_fk (per articulation) and solver.reset (per world + global).
        self._reset_mask_ext = torch.zeros(n + 1, dtype=torch.bool, device=dev)
        self._wp_world_mask = wp.from_torch(self._reset_mask_ext, dtype=wp.bool)
        self._wp_artic_mask = wp.from_torch(self._reset_mask_ext[:n], dtype=wp.bool)
        # Model arrays touched by randomization, with nominal copies.
        self._body_mass = wp.to_torch(self.model.body_mass).view(n, L.bodies_per_world)
        self._body_inv_mass = wp.to_torch(self.model.body_inv_mass).view(n, L.bodies_per_world)
        self._body_com = wp.to_torch(self.model.body_com).view(n, L.bodies_per_world, 3)
        self._body_inertia = wp.to_torch(self.model.body_inertia).view(n, L.bodies_per_world, 3, 3)
        self._body_inv_inertia = wp.to_torch(self.model.body_inv_inertia).view(n, L.bodies_per_world, 3, 3)
        self._nominal_base_mass = self._body_mass[:, L.base_body].clone()
        self._nominal_base_com = self._body_com[:, L.base_body].clone()
        self._nominal_base_inertia = self._body_inertia[:, L.base_body].clone()
        self._nominal_base_inv_inertia = self._body_inv_inertia[:, L.base_body].clone()
        self._joint_armature = wp.to_torch(self.model.joint_armature).view(n, L.dofs_per_world)[:, 6:]  # (N, 12)
        self._nominal_joint_armature = self._joint_armature.clone()
        self._model_dirty = False
        self._model_pending = torch.zeros(n, dtype=torch.bool, device=dev)  # envs whose samples await the push
        shape_mu = wp.to_torch(self.model.shape_material_mu)
        self._robot_shape_mu = shape_mu[: n * L.shapes_per_world].view(n, L.shapes_per_world)
        # Body index sets as device tensors (indexing with a Python list copies it to the device every time).
        self._non_feet = torch.tensor(L.non_foot_bodies, dtype=torch.long, device=dev)

    def _make_curriculum(self):
        if self.terrain is None or not self.cfg.terrain.curriculum:
            return None
        from terrains import TerrainCurriculum

        return TerrainCurriculum(
            self.terrain,
            self.num_envs,
            self.device,
            seed=self.cfg.sim.seed,
            max_init_level=self.cfg.terrain.max_init_level,
        )

    def _make_directional_envs(self) -> torch.Tensor | None:
        """``(N,) bool``: envs on tiles of ``TerrainSceneCfg.directional_types`` (None without a curriculum or such
        types). The curriculum moves envs between levels, never between columns; ``load_state_dict`` refreshes it in
        place (the kernels of ``_episode_start`` hold views of it) should a loaded state assign other columns."""
        from terrains import TERRAIN_TYPES

        names = self.cfg.terrain.directional_types
        if self.curriculum is None or not names:
            return None
        ids = torch.tensor([TERRAIN_TYPES.index(t) for t in names], dtype=torch.long, device=self.device)
        return torch.isin(self.curriculum.env_type_ids, ids)

    OBSTACLE_NEAR_M = 0.5
    """An episode *met* an obstacle when the base came within this distance (m, in x and in y) of one's footprint."""

    def _make_obstacle_proximity(self) -> torch.Tensor | None:
        """``(nx, ny) bool`` on the terrain's samples: within ``OBSTACLE_NEAR_M`` of an obstacle footprint
        (``Terrain.obstacle_mask`` dilated by a square); None without obstacles."""
        mask = getattr(self.terrain, "obstacle_mask", None)
        if mask is None or not mask.any():
            return None
        k = int(math.ceil(self.OBSTACLE_NEAR_M / self.terrain.horizontal_scale))
        near = np.asarray(mask, dtype=bool)
        for axis in (0, 1):  # separable max filter of half-width k
            grown = near.copy()
            for shift in range(1, k + 1):
                lo = [slice(None)] * 2
                hi = [slice(None)] * 2
                lo[axis], hi[axis] = slice(shift, None), slice(None, -shift)
                grown[tuple(lo)] |= near[tuple(hi)]
                grown[tuple(hi)] |= near[tuple(lo)]
            near = grown
        return torch.as_tensor(near, device=self.device)

    def _track_obstacles(self) -> None:
        """Mark the envs whose base is near an obstacle this step (``met_obstacle``), and those near one with a
        non-foot body in contact (``hit_obstacle``: a collision with it)."""
        t = self.terrain
        nx, ny = self._near_obstacle.shape
        i = ((self.base_pos[:, 0] - t.origin[0]) / t.horizontal_scale).round().long().clamp(0, nx - 1)
        j = ((self.base_pos[:, 1] - t.origin[1]) / t.horizontal_scale).round().long().clamp(0, ny - 1)
        near = self._near_obstacle[i, j]
        touching = self._in_contact[:, self._non_feet].any(dim=1)
        self.met_obstacle |= near
        self.hit_obstacle |= near & touching
        if self._tall_field is not None:  # the same for tall obstacles alone, by the distance field (Euclidean)
            near_tall = self.tall_obstacle_distance <= self.OBSTACLE_NEAR_M
            self.met_tall_obstacle |= near_tall
            self.hit_tall_obstacle |= near_tall & touching

    def _make_episode_start(self) -> EpisodeStart:
        t, c, L = self.cfg.terrain, self.cfg.commands, self.layout
        return EpisodeStart(
            generator=self.generator,
            directional=self._directional,
            default_q=self.default_joint_pos,
            lower=self.joint_lower,
            upper=self.joint_upper,
            joint_q=self.state.joint_q,
            joint_qd=self.state.joint_qd,
            zeroed=self._step_buffers,
            contact_force=self.contact_sensor.total_force,
            bodies_per_world=L.bodies_per_world,
            episode_length=self._episode_length,
            spawn_pos=self.spawn_pos,
            commands=self.commands,
            rpy=self.base_rpy,
            reset_mask=self._reset_mask_ext[: self.num_envs],
            spread=t.spawn_spread,
            yaw_range=t.spawn_yaw_range,
            directional_yaw_range=t.directional_yaw_range,
            lift=lite3.FOOT_RADIUS + self.cfg.robot.spawn_height_margin,
            thigh=lite3.THIGH_LENGTH,
            shank=lite3.SHANK_LENGTH,
            command_low=(c.lin_vel_x[0], c.lin_vel_y[0], c.ang_vel_yaw[0]),
            command_high=(c.lin_vel_x[1], c.lin_vel_y[1], c.ang_vel_yaw[1]),
            small_threshold=c.small_command_threshold,
            forward_vx=c.forward_lin_vel_x,
            heading_gain=c.heading_gain,
            heading=self.heading_target,
            commanded_disp=self.commanded_disp,
            dt=self.dt,
            heading_range=c.heading_range,
            forward_share=c.forward_share,
            standing_share=c.standing_share,
            heading_command=c.heading_command,
            heading_share=c.heading_share,
            steered=self.heading_steered,
            aim_share=t.aim_share,
            aim_yaw_jitter=t.aim_yaw_jitter,
            aimed=self.aimed_spawn,
        )

    def _make_episode_end(self) -> EpisodeEnd:
        t = self.cfg.termination
        return EpisodeEnd(
            healthy=self.healthy,
            contact_force=self.contact_sensor.total_force,
            rpy=self.base_rpy,
            episode_length=self._episode_length,
            overflow=self._overflow,
            in_contact=self._in_contact,
            terminated=self._terminated,
            time_out=self.time_out_buf,
            reset=self.reset_buf,
            contact_threshold=t.contact_force_threshold,
            base_body=self.layout.base_body,
            terminate_on_base=t.terminate_on_base_contact,
            thighs=tuple(self.layout.thigh_bodies) if t.terminate_on_thigh_contact else (),
            max_roll=t.max_roll,
            max_pitch=t.max_pitch,
            max_episode_length=self.max_episode_length,
            iteration_bits=ITERATION_LIMIT_BITS,
        )

    def _make_sensors(self):
        if self.cfg.sensors is None:
            return None
        from dataclasses import replace

        from sim.newton_env.sensors import SensorSuite

        sensors_cfg = self.cfg.sensors
        shake = sensors_cfg.depth.disturbances.shake
        if self.rand_cfg.enabled and shake.prob > 0:
            # The randomization table owns the camera-shake range; the depth sensor applies it.
            max_deg = max(abs(v) for v in self.rand_cfg.camera_shake_deg)
            dist = replace(sensors_cfg.depth.disturbances, shake=replace(shake, max_deg=max_deg))
            sensors_cfg = replace(sensors_cfg, depth=replace(sensors_cfg.depth, disturbances=dist))
        return SensorSuite(sensors_cfg, self.cfg.terrain, self.terrain, self.num_envs, self.wp_device, self.device)

    # ------------------------------------------------------------------ physics
    def collide(self) -> None:
        """One collision pass into ``self.contacts`` at the current state (``collision="newton"`` only): Newton's
        pipeline, then the closed-form leg contacts (``SimCfg.leg_collider = "analytic"``); with speculative contacts
        the pipeline looks ahead over the ``collision_interval`` substeps to the next pass."""
        sim = self.cfg.sim
        horizon = {} if sim.speculative_gap_max is None else {"dt": sim.physics_dt * sim.collision_interval}
        self.collision_pipeline.collide(self.state, self.contacts, **horizon)
        if self.leg_contacts is not None:
            self.leg_contacts.launch(self.state, self.contacts)

    def _simulate(self) -> None:
        """One policy step of physics: ``decimation`` x ([Newton collision pass every ``collision_interval``
        substeps,] PD law, MuJoCo-Warp step), then contact forces."""
        cfg, L = self.cfg, self.layout
        dec = cfg.sim.decimation
        for k in range(dec):
            if self.collision_pipeline is not None and k % cfg.sim.collision_interval == 0:
                self.collide()
            wp.launch(
                pd_torque_kernel,
                dim=(self.num_envs, 12),
                inputs=[
                    self.state.joint_q,
                    self.state.joint_qd,
                    self._wp_action,
                    self._wp_prev_action,
                    self._wp_default_q,
                    self._wp_kp,
                    self._wp_kd,
                    self._wp_effort,
                    self._wp_delay,
                    cfg.robot.action_scale,
                    k,
                    L.coords_per_world,
                    L.dofs_per_world,
                    7,
                    6,
                ],
                outputs=[self.control.joint_f, self._wp_torque],
                device=self.wp_device,
            )
            self.solver.step(
                self.state,
                self.state,
                self.control,
                self.contacts,
                cfg.sim.physics_dt,
                observables=self.observables if k == dec - 1 else None,
            )
        self.contact_sensor.update(self.state, self.contacts, observables=self.observables)

    def _section(self, name: str):
        return self.profiler.section(name) if self.profiler is not None else nullcontext()

    def _run_physics(self) -> None:
        if self.graph is not None:
            wp.capture_launch(self.graph)
        else:
            with wp.ScopedDevice(self.wp_device):
                self._simulate()

    def _refresh_derived(self, check_health: bool = False) -> torch.Tensor:
        """Base-frame velocities, projected gravity, feet and contact forces from the current state, one Warp
        launch (``sim/newton_env/derived_state.py``). ``check_health``: first test every world (finite, joint
        speeds < ``max_joint_speed``, base speed < ``max_base_speed``: a solver blow-up is not NaN at first but
        joint speeds of 1e3-1e9 rad/s that would poison rewards and value targets) and zero the state of the
        others. Returns :attr:`healthy` ``(N,) bool`` (valid after a ``check_health`` call)."""
        self._derived.update(check_health)
        return self.healthy

    # ------------------------------------------------------------------ VecEnv API
    def get_observations(self) -> TensorDict:
        return self.obs_builder.observations()

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        """Apply ``actions (N, 12)`` for one policy step (``decimation`` physics substeps)."""
        if actions.shape != (self.num_envs, self.num_actions):
            raise ValueError(f"actions must have shape {(self.num_envs, self.num_actions)}, got {tuple(actions.shape)}")
        section = self._section
        with section("actions"):
            clip = self.cfg.robot.action_clip
            actions = torch.nan_to_num(actions.to(self.device), nan=0.0, posinf=clip, neginf=-clip).clamp(-clip, clip)
            self.last_last_actions.copy_(self.last_actions)
            self.last_actions.copy_(self.actions)
            self.actions.copy_(actions)
            self.last_joint_vel.copy_(self.joint_vel)
        with section("physics"):
            self._run_physics()
        with section("state"):
            self.episode_length_buf += 1
            self.common_step_counter += 1
            # Keep NaNs and diverged states out of every downstream tensor: such worlds are zeroed here, terminated
            # and reset below.
            finite = self._refresh_derived(check_health=True)
            self.joint_acc.copy_((self.joint_vel - self.last_joint_vel) / self.dt)
        if self.sensors is not None:
            with section("sensors"):
                self.sensors.update(self.common_step_counter, self.base_pos, self.base_quat, self.foot_pos)
        with section("terminations"):
            # Bodies in contact, terminated / time-out / reset flags and the step's termination counts: one launch.
            counts = self._episode_end.update()
            self.nan_resets += counts[0].long()
        with section("rewards"):
            approach = None
            if self._tall_field is not None:  # world-frame base velocity: the free joint's linear qd
                approach, distance = self._tall_field.approach(self.base_pos[:, :2], self._qd[:, 0:2])
                self.tall_obstacle_distance.copy_(distance)
            rewards = self.reward_manager.compute(
                RewardState(
                    lin_vel_b=self.base_lin_vel,
                    ang_vel_b=self.base_ang_vel,
                    command=self.commands,
                    joint_vel=self.joint_vel,
                    joint_acc=self.joint_acc,
                    torque=self.torques,
                    action=self.actions,
                    prev_action=self.last_actions,
                    prev_prev_action=self.last_last_actions,
                    body_in_contact=self._in_contact[:, self._non_feet],
                    obstacle_approach=approach,
                    heading_error=self.heading_error(),
                )
            )
            rewards = torch.where(finite, rewards, 0.0)
        with section("curriculum_and_log"):
            if self._near_obstacle is not None:
                self._track_obstacles()
            if self.curriculum is not None:
                self._update_curriculum(self.reset_buf)
            extras = {"time_outs": self.time_out_buf.clone(), "log": self._episode_log(counts)}
        with section("resets"):
            self._reset_envs(self.reset_buf, in_step=True)
            self._push_model_changes()
            # new commands where due, heading steering, this step's commanded displacement
            self._resample_commands((self.episode_length_buf % self._resample_steps) == 0, integrate=True)
        with section("observations"):
            obs = self.obs_builder.observations(step=True)
        if self.profiler is not None:
            self.profiler.steps += 1
        return obs, rewards, self.reset_buf.clone(), extras

    @property
    def episode_length_buf(self) -> torch.Tensor:
        """``(N,) long`` policy steps since each env's episode started (the Warp kernels hold views of it)."""
        return self._episode_length

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:
        # In place: rsl-rl's ``learn(init_at_random_ep_len=True)`` assigns a new tensor, which would leave the
        # kernels' views on the old one (every episode would then still end on the same step).
        self._episode_length.copy_(
            torch.as_tensor(value, device=self.device).to(torch.long).expand_as(self._episode_length)
        )

    @property
    def _resample_steps(self) -> int:
        return max(1, int(round(self.cfg.commands.resample_time_s / self.dt)))

    def _episode_log(self, counts: torch.Tensor) -> dict:
        """Logged scalars of this step: episode reward terms of the finished episodes, this step's termination
        and solver counts ``counts`` (``episode_end.COUNT_NAMES``), curriculum levels."""
        log = self.reward_manager.pop_episode_means(self.reset_buf, self.cfg.termination.episode_length_s)
        # MuJoCo-Warp's per-world bitmask mixes capacity overflows (constraint rows, contacts: dropped) with its
        # iteration caps (solver / line search stopped before its tolerance): counted apart.
        log.update({name: counts[k] for k, name in enumerate(END_COUNT_NAMES)})
        if self.sensors is not None:  # envs of the previous step's resets whose depth refill did not fit
            log["Sensors/depth_reset_overflow"] = self.sensors.depth_sensor.reset_overflow.clone()
        if self.curriculum is not None:
            for name, level in self.curriculum.mean_level_per_type().items():
                log[f"Curriculum/terrain_level_{name}"] = level
            log["Curriculum/terrain_level"] = self.curriculum.levels.float().mean()
        if self._near_obstacle is not None:  # shares of this step's finished episodes (their flags restart at reset)
            done = self.reset_buf
            finished = done.sum().clamp(min=1).float()
            log["Obstacles/met_share"] = (self.met_obstacle & done).sum() / finished
            log["Obstacles/collided_share"] = (self.hit_obstacle & done).sum() / finished
            if self._tall_field is not None:
                log["Obstacles/tall_met_share"] = (self.met_tall_obstacle & done).sum() / finished
                log["Obstacles/tall_collided_share"] = (self.hit_tall_obstacle & done).sum() / finished
        return log

    def log_value_ranges(self) -> dict[str, tuple[float, float]]:
        """The closed range every step's value of some ``extras["log"]`` entries lies in, whatever the policy does:
        counts of worlds ``[0, num_envs]``, curriculum levels ``[0, num_rows - 1]``. A value outside means the
        logged tensor's memory was written by something else (:func:`learning.episode_logger.check_log_ranges`)."""
        n = float(self.num_envs)
        ranges = {name: (0.0, n) for name in END_COUNT_NAMES}
        if self.sensors is not None:
            ranges["Sensors/depth_reset_overflow"] = (0.0, n)
        if self.curriculum is not None:
            top = float(self.curriculum.num_rows - 1)
            for name in dict.fromkeys(self.curriculum.type_names):
                ranges[f"Curriculum/terrain_level_{name}"] = (0.0, top)
            ranges["Curriculum/terrain_level"] = (0.0, top)
        if self._near_obstacle is not None:
            ranges["Obstacles/met_share"] = (0.0, 1.0)
            ranges["Obstacles/collided_share"] = (0.0, 1.0)
        if self._tall_field is not None:
            ranges["Obstacles/tall_met_share"] = (0.0, 1.0)
            ranges["Obstacles/tall_collided_share"] = (0.0, 1.0)
        return ranges

    def _update_curriculum(self, done: torch.Tensor) -> None:
        """Move the envs of ``done`` between levels: the distance walked from the spawn point against the length
        of the displacement their commands asked for this episode (``commanded_disp``, integrated every step)."""
        distance = torch.norm(self.base_pos[:, :2] - self.spawn_pos[:, :2], dim=1)
        self.curriculum.update_masked(done, distance, torch.norm(self.commanded_disp, dim=1))

    # ------------------------------------------------------------------ resets
    def reset(self) -> tuple[TensorDict, dict]:
        self.reset_all()
        return self.get_observations(), {}

    def reset_all(self) -> None:
        self._reset_envs(torch.ones(self.num_envs, dtype=torch.bool, device=self.device))
        self._push_model_changes(force=True)
        self._resample_commands(torch.ones(self.num_envs, dtype=torch.bool, device=self.device))
        self.obs_builder.observations(step=True)

    def reset_envs(self, env_ids) -> None:
        """Reset a subset given as indices or a bool mask ``(N,)``; other worlds are left untouched."""
        mask = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        ids = torch.as_tensor(env_ids, device=self.device)
        if ids.dtype == torch.bool:
            mask = ids
        else:
            mask[ids.long()] = True
        self._reset_envs(mask)
        self._resample_commands(mask)
        self.obs_builder.observations(step=True, reset_mask=mask)

    def _reset_envs(self, mask: torch.Tensor, in_step: bool = False) -> None:
        """Masked reset: spawn pose, joint positions x [0.5, 1.5] default, zero velocities, new randomization.

        ``in_step``: the per-step resets of ``step()`` (few envs): depth is refilled for at most
        ``DepthSensor.reset_capacity`` of them (the rest are counted in ``Sensors/depth_reset_overflow``)."""
        section = self._section
        self.met_obstacle &= ~mask
        self.hit_obstacle &= ~mask
        self.met_tall_obstacle &= ~mask
        self.hit_tall_obstacle &= ~mask
        with section("resets/randomize"):
            self.randomizer.sample(mask)
            self._apply_randomization(mask)
        # Spawn pose (spread, heading, joints x factor, feet on the ground), zero velocities, actions, their
        # histories, contact forces and episode length: one launch (sim/newton_env/episode_start.py).
        self._episode_start.reset_pose(
            mask, self._spawn_surface_points(), self.randomizer.init_joint_factor(mask), self._spawn_aims()
        )
        with section("resets/fk_and_solver"):
            newton.eval_fk(self.model, self.state.joint_q, self.state.joint_qd, self.state, mask=self._wp_artic_mask)
            self.solver.reset(self.state, world_mask=self._wp_world_mask, flags=0)
        self._refresh_derived()
        if self.sensors is not None:
            with section("resets/sensors"):
                self.sensors.reset(mask, self.base_pos, self.base_quat, self.foot_pos, compact=in_step)

    def _spawn_surface_points(self) -> torch.Tensor:
        """Spawn points ``(N, 3)`` of every env (tile centre on the surface, z = ground height; the origin on flat
        ground), before ``TerrainSceneCfg.spawn_spread``."""
        if self.curriculum is not None:
            return self.curriculum.spawn_positions()
        return self._fixed_spawn

    def _spawn_aims(self) -> torch.Tensor:
        """World ``(x, y)`` ``(N, 2)`` (m) of the tall obstacle nearest each env's spawn point, NaN where its tile has
        none (``Terrain.aim_points``; the targets of ``TerrainSceneCfg.aim_share``)."""
        if self.curriculum is not None:
            return self.curriculum.spawn_aims()
        return self._fixed_aim

    def _apply_randomization(self, mask: torch.Tensor) -> None:
        """Put the sampled parameters of the envs in ``mask`` into effect.

        Gains and delay act at once. Mass, centre of mass and friction reach the solver only when
        ``_push_model_changes`` hands the model to MuJoCo-Warp, every ``model_update_interval`` policy steps (the
        push recomputes MuJoCo's derived constants for all worlds, hundreds of launches, too costly for every
        step): the envs are marked here and their values written into Newton's model at the push. Every episode
        still runs with a draw from the table.
        """
        p = self.randomizer.params
        m2 = mask[:, None]
        torch.where(m2, self.cfg.robot.kp * p.kp_factor, self.kp, out=self.kp)
        torch.where(m2, self.cfg.robot.kd * p.kd_factor, self.kd, out=self.kd)
        torch.where(mask, p.delay_substeps, self.delay_substeps, out=self.delay_substeps)
        if self.rand_cfg.enabled:
            self._model_pending |= mask
            self._model_dirty = True

    def _write_model_params(self, mask: torch.Tensor) -> None:
        """Write the sampled base mass, inertia, centre of mass, friction and (where drawn) leg-joint armature of
        the envs in ``mask`` into Newton's model arrays."""
        p, L = self.randomizer.params, self.layout
        m2 = mask[:, None]
        b = L.base_body
        mass = self._nominal_base_mass + p.payload
        scale = (mass / self._nominal_base_mass)[:, None, None]
        m3 = mask[:, None, None]
        self._body_mass[:, b] = torch.where(mask, mass, self._body_mass[:, b])
        self._body_inv_mass[:, b] = torch.where(mask, 1.0 / mass, self._body_inv_mass[:, b])
        self._body_com[:, b] = torch.where(m2, self._nominal_base_com + p.com_shift, self._body_com[:, b])
        self._body_inertia[:, b] = torch.where(m3, self._nominal_base_inertia * scale, self._body_inertia[:, b])
        self._body_inv_inertia[:, b] = torch.where(
            m3, self._nominal_base_inv_inertia / scale, self._body_inv_inertia[:, b]
        )
        mu = self.randomizer.applied_friction()[:, None].expand_as(self._robot_shape_mu)
        torch.where(m2, mu, self._robot_shape_mu, out=self._robot_shape_mu)
        if self.randomizer.randomizes_armature:
            armature = self._nominal_joint_armature * torch.exp(p.log_armature_factor)[:, None]
            self._joint_armature.copy_(torch.where(m2, armature, self._joint_armature))

    def _push_model_changes(self, force: bool = False) -> None:
        """Write the marked envs' masses/friction into the model and hand it to the solver (every
        ``model_update_interval`` steps, or now)."""
        interval = self.cfg.sim.model_update_interval
        if self._model_dirty and (force or self.common_step_counter % interval == 0):
            with self._section("resets/model_push"):
                self._write_model_params(self._model_pending)
                self._model_pending.zero_()
                flags = newton.ModelFlags.BODY_INERTIAL_PROPERTIES | newton.ModelFlags.SHAPE_PROPERTIES
                if self.randomizer.randomizes_armature:
                    flags |= newton.ModelFlags.JOINT_DOF_INERTIAL_PROPERTIES
                self.solver.notify_model_changed(flags)
            self._model_dirty = False

    def _resample_commands(self, mask: torch.Tensor, integrate: bool = False) -> None:
        """New commands for the envs in ``mask (N,) bool`` (``CommandsCfg``), the heading-steered yaw rate of every
        heading env (legged_gym's heading command) and, with ``integrate`` (once per step), the commanded
        displacement: one launch; then which new draws hold their heading, and that heading (``heading_hold``)."""
        self._episode_start.resample_commands(mask, integrate=integrate)
        # The draws that are not steered and ask for a zero yaw rate hold the heading of the draw (heading_hold).
        held = mask & ~self.heading_steered & (self.commands[:, 2] == 0.0)
        self.heading_held.copy_(torch.where(mask, held, self.heading_held))
        self.held_heading.copy_(torch.where(held, self.base_rpy[:, 2], self.held_heading))

    def heading_error(self) -> torch.Tensor:
        """``(N,)`` rad: ``|wrap(yaw - held_heading)|`` on the envs whose draw holds its heading, else 0."""
        err = torch.remainder(self.base_rpy[:, 2] - self.held_heading + math.pi, 2.0 * math.pi) - math.pi
        return torch.where(self.heading_held, err.abs(), 0.0)

    def _directional_envs(self) -> torch.Tensor | None:
        """``(N,) bool``: envs on tiles of ``TerrainSceneCfg.directional_types`` (None without a curriculum or
        such types)."""
        return self._directional

    # ------------------------------------------------------------------ checkpointable state
    def state_dict(self) -> dict:
        out = {"common_step_counter": self.common_step_counter}
        if self.curriculum is not None:
            out["curriculum"] = self.curriculum.state_dict()
        return out

    def load_state_dict(self, state: dict) -> None:
        self.common_step_counter = int(state.get("common_step_counter", 0))
        if self.curriculum is not None and "curriculum" in state:
            self.curriculum.load_state_dict(state["curriculum"])
            if self._directional is not None:
                self._directional.copy_(self._make_directional_envs())

"""Evaluation env: ``KiViEnv`` with spawn headings of +x +- a jitter (``TerrainSceneCfg.spawn_yaw_range``, so a
constant forward command walks along the test course), constant commands, no time-outs during a trial, and an
optional per-env depth hook (e.g. tall grass only while the robot is inside a grass stretch).
"""

from __future__ import annotations

import math
from dataclasses import replace

import torch

from sim.newton_env import CommandsCfg, EnvCfg, KiViEnv, RandomizationCfg, SimCfg, TerminationCfg, TerrainSceneCfg
from sim.raycast_depth import DepthDisturbanceCfg
from sim.raycast_depth.disturbances import (
    DropoutCfg,
    FullBlockCfg,
    LatencyCfg,
    NoiseCfg,
    OcclusionCfg,
    ShakeCfg,
    TallGrassCfg,
    apply_disturbances,
)


def corrupted_vision_cfg() -> DepthDisturbanceCfg:
    """Depth corruption beyond ``DepthDisturbanceCfg.eval()`` (and far beyond training):

    Gaussian noise std 0.06 m (eval 0.03, train 0.01), 6 occlusion patches up to 0.5 of the image side on 60 %
    of renders (eval 4 x 0.4 on 30 %), camera jitter +-8 deg per render (eval 5, train 2), 10 % pixel dropout,
    5 % fully blocked frames, up to 3 steps extra latency, tall grass on 30 % of renders.
    """
    return DepthDisturbanceCfg(
        noise=NoiseCfg(prob=1.0, std=0.06),
        shake=ShakeCfg(prob=1.0, max_deg=8.0),
        occlusion=OcclusionCfg(prob=0.6, num_patches=6, max_size=0.5),
        dropout=DropoutCfg(prob=1.0, rate=0.10),
        full_block=FullBlockCfg(prob=0.05),
        latency=LatencyCfg(prob=1.0, max_extra_steps=3),
        tall_grass=TallGrassCfg(prob=0.3, num_blades=12, max_width_px=3),
    )


def tall_grass_cfg() -> TallGrassCfg:
    """The structured tall-grass occluder used inside the grass stretch of the scenario (every render)."""
    return TallGrassCfg(prob=1.0, num_blades=24, max_width_px=4, height_frac=(0.4, 1.0), depth_range=(0.1, 0.5))


class EvalEnv(KiViEnv):
    """``KiViEnv`` with evaluation helpers (headings at reset come from ``cfg.terrain.spawn_yaw_range``).

    ``depth_hook(env, depth_m (N, H, W)) -> depth_m`` (optional) runs on every metric depth render of all envs,
    before the configured disturbances (for position-dependent disturbances such as a grass stretch).
    """

    def __init__(self, cfg: EnvCfg, terrain=None, depth_hook=None):
        self._depth_hook = None
        super().__init__(cfg, terrain)
        if depth_hook is not None:
            self.set_depth_hook(depth_hook)

    def set_depth_hook(self, hook) -> None:
        """Install ``hook`` into the depth sensor (instance attribute; the sensor class is untouched)."""
        if self.sensors is None:
            raise ValueError("EvalEnv.set_depth_hook: this env has no sensors (blind variant)")
        sensor = self.sensors.depth_sensor
        env = self
        original = type(sensor)._disturb_normalise

        def _disturb_normalise(depth, out):
            if depth.shape[0] == env.num_envs:  # full-batch renders (step, masked reset)
                depth = hook(env, depth)
            return original(sensor, depth, out)

        sensor._disturb_normalise = _disturb_normalise
        self._depth_hook = hook

    def reseed(self, seed: int) -> None:
        """Start over as built with ``seed``: the env's, the depth sensor's and the depth hook's generators are
        re-seeded and the step counters (the env's, the depth schedule's) set back to 0, so that every policy run
        on one env (every variant of a test) gets the same trial draws and the same render schedule."""
        self.generator.manual_seed(int(seed))
        self.common_step_counter = 0
        if self.sensors is not None:
            sensor = self.sensors.depth_sensor
            sensor.generator.manual_seed(int(seed) + 1)
            sensor._step = 0  # the 10 Hz capture phase (DepthSensor has no public setter)
        reseed_hook = getattr(self._depth_hook, "reseed", None)
        if callable(reseed_hook):
            reseed_hook()

    @property
    def body_pose(self) -> torch.Tensor:
        """``(N, bodies, 7)`` world poses ``(p, q xyzw)`` of every body (Newton state, zero-copy)."""
        return self._body_q

    @property
    def body_pos(self) -> torch.Tensor:
        """``(N, bodies, 3)`` world positions of every body (Newton state, zero-copy)."""
        return self._body_q[:, :, 0:3]


def make_eval_env(
    variant: str,
    terrain,
    num_envs: int,
    seconds: float,
    command: tuple[float, float, float] = (0.8, 0.0, 0.0),
    disturbances: DepthDisturbanceCfg | None = None,
    device: str = "cpu",
    seed: int = 0,
    spawn_spread: float = 0.0,
    yaw_jitter: float = math.radians(5.0),
    randomize: bool = True,
    depth_hook=None,
    curriculum: bool = False,
    collision: str | None = None,
    collision_interval: int = 1,
    contact_gap: float | None = None,
    foot_contact_gap: float | None = None,
    speculative_gap_max: float | None = None,
    leg_collider: str | None = None,
) -> EvalEnv:
    """An ``EvalEnv`` for ``variant`` (a variant without vision, ``blind``: sensors off) on ``terrain`` (None: flat
    ground).

    Commands are the constant ``command`` (vx, vy, yaw rate; never resampled within ``seconds``), episodes are
    longer than ``seconds`` (no time-out inside a trial), the spawn is ``terrain.tile_origins`` (unless
    ``curriculum``: the training curriculum's tiles);
    thigh contact does not terminate (a fall is base contact / attitude > 1 rad / non-finite state).
    ``randomize``: the training domain randomization (gives every trial its own robot); camera shake follows
    ``disturbances.shake``. ``collision``: ``SimCfg.collision`` ("mujoco" or "newton"; None: its default),
    ``collision_interval``:
    ``SimCfg.collision_interval``, ``contact_gap`` / ``foot_contact_gap`` / ``speculative_gap_max`` /
    ``leg_collider``: the ``SimCfg`` fields of those names (m; None: their defaults).
    """
    from sim.newton_env.sensors import SensorsCfg

    vx, vy, wz = (float(c) for c in command)
    dist = disturbances if disturbances is not None else DepthDisturbanceCfg.none()
    from evaluation.policy_io import uses_vision

    sensors = None
    if uses_vision(variant):
        base = SensorsCfg()
        sensors = replace(base, depth=replace(base.depth, disturbances=dist, seed=seed + 1))
    shake = dist.shake.max_deg
    rand = RandomizationCfg(enabled=randomize, camera_shake_deg=(-shake, shake))
    long = float(seconds) + 10.0
    cfg = EnvCfg(
        sim=SimCfg(
            num_envs=num_envs,
            device=device,
            seed=seed,
            collision_interval=collision_interval,
            contact_gap=contact_gap,
            foot_contact_gap=foot_contact_gap,
            speculative_gap_max=speculative_gap_max,
            **({"collision": collision} if collision else {}),
            **({"leg_collider": leg_collider} if leg_collider else {}),
        ),
        commands=CommandsCfg(
            lin_vel_x=(vx, vx),
            lin_vel_y=(vy, vy),
            ang_vel_yaw=(wz, wz),
            resample_time_s=long,
            small_command_threshold=0.0,
            heading_command=False,
            forward_share=0.0,
            standing_share=0.0,
        ),  # the constant command, never steered
        termination=TerminationCfg(episode_length_s=long, terminate_on_thigh_contact=False),
        terrain=TerrainSceneCfg(kind="flat", spawn_yaw_range=(-yaw_jitter, yaw_jitter))
        if terrain is None
        else TerrainSceneCfg(
            kind="generated",
            curriculum=curriculum,
            spawn_spread=spawn_spread,
            spawn_yaw_range=(-yaw_jitter, yaw_jitter),
            directional_types=(),
            aim_share=0.0,
        ),  # every trial keeps the constant command and the +-yaw_jitter heading (no aimed spawns)
        randomization=rand,
        sensors=sensors,
    )
    return EvalEnv(cfg, terrain, depth_hook=depth_hook)


class RegionTallGrass:
    """A depth hook: tall grass on the renders of envs whose base x lies in ``x_range`` (m, world), drawn from its
    own generator (``seed + 7``; :meth:`reseed` starts it over)."""

    def __init__(self, x_range: tuple[float, float], grass: TallGrassCfg | None = None, seed: int = 0) -> None:
        self.x_range = (float(x_range[0]), float(x_range[1]))
        self.only_grass = DepthDisturbanceCfg(tall_grass=grass or tall_grass_cfg())
        self.seed = int(seed)
        self.generator: torch.Generator | None = None

    def reseed(self) -> None:
        if self.generator is not None:
            self.generator.manual_seed(self.seed + 7)

    def __call__(self, env, depth: torch.Tensor) -> torch.Tensor:
        """``depth (N, H, W)`` m with grass where the env's base is inside the stretch."""
        if self.generator is None:
            self.generator = torch.Generator(device=depth.device)
            self.generator.manual_seed(self.seed + 7)
        x = env.base_pos[:, 0]
        inside = (x >= self.x_range[0]) & (x <= self.x_range[1])
        cam = env.cfg.sensors.depth.camera
        grassy = apply_disturbances(depth.clone(), self.only_grass, self.generator, cam.near, cam.far, cam.near_value)
        return torch.where(inside.view(-1, 1, 1), grassy, depth)


def region_tall_grass_hook(x_range: tuple[float, float], grass: TallGrassCfg | None = None, seed: int = 0):
    """A :class:`RegionTallGrass` depth hook (tall grass while the base is inside ``x_range``, m)."""
    return RegionTallGrass(x_range, grass, seed)

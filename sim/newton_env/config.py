"""Configuration of the Lite3 locomotion env: one small dataclass per concern, validated on creation.

Every invalid value raises ``ValueError`` naming the field (e.g. ``SimCfg.num_envs must be > 0, got 0``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from sim.newton_env.observation_layout import check_config
from terrains.config import check_type_name

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_ROBOT_USD = REPO_ROOT / "robots" / "lite3.usd"


def _require(cond: bool, cls: object, name: str, msg: str, value: object) -> None:
    if not cond:
        raise ValueError(f"{type(cls).__name__}.{name} {msg}, got {value!r}")


def _check_range(cls: object, name: str, rng: tuple[float, float]) -> None:
    _require(len(rng) == 2 and rng[0] <= rng[1], cls, name, "must be a (low, high) pair with low <= high", rng)


@dataclass
class SimCfg:
    """Simulation: worlds, device and rates. PD runs at 1/physics_dt, the policy every ``decimation`` steps."""

    num_envs: int = 16
    device: str = "cpu"
    physics_dt: float = 0.005  # s (200 Hz PD)
    decimation: int = 4  # policy at 50 Hz
    use_graph: bool = True  # capture the physics substeps in one Warp graph
    seed: int = 0
    njmax: int = 256  # MuJoCo constraint rows per world (pyramidal cone: 4 rows per contact + limits)
    nconmax: int | None = None
    """MuJoCo contacts per world; None: 48 with ``collision="mujoco"`` (heightfield contacts come several per geom),
    128 with ``"newton"`` (its heightfield contacts are per triangle: up to ~60 per world with the hind shanks on
    the ground in the soft stance, 24 at most while walking), 256 with ``"newton"`` and a contact gap above 5 mm
    (the feet's too with ``leg_collider="pipeline"``; 76 per world in that stance with every gap at 20 mm).
    Contacts within the gap but not touching take a slot here, no constraint rows (``njmax``)."""
    # Newton-solver / line-search iteration caps of MuJoCo-Warp. 10/10 converges (bitwise equal to 50/50 over 1 s
    # of random actions); 4/6 is 0.05-0.5 mm off after 1 s but no faster on CPU (benchmarks/solver_iterations.py).
    solver_iterations: int = 10
    ls_iterations: int = 10
    model_update_interval: int = 24  # policy steps between pushes of randomized masses/friction to MuJoCo
    contact_gap: float | None = None
    """m, contact gap of every shape but the feet (robot and terrain): contacts are detected this far beyond touching
    and stay inactive until the shapes touch. Newton's pipeline detects a pair within the *sum* of its shapes' gaps
    (a shank-terrain pair within 2 x ``contact_gap``), MuJoCo's own collisions within the larger of the two. None:
    0.01 with ``collision="mujoco"`` (Newton's default 0.1 floods MuJoCo), 0.005 with ``"newton"``: its per-triangle
    heightfield contacts are 64 / 32 / 22 per standing robot at 0.01 / 0.005 / 0.003 m, bare physics 634 / 882 /
    1028 env-steps/s on the 2-core CPU, same stance."""
    foot_contact_gap: float | None = None
    """m, contact gap of the four foot spheres, the shapes that land at speed (a foot-terrain pair is detected within
    ``foot_contact_gap + contact_gap``). None: ``contact_gap + 0.01 x (collision_interval - 1)``, 10 mm more for
    every substep without a collision pass (a foot landing at up to 2 m/s; 0.005 m at k = 1, 0.035 m at k = 4).
    Why (``benchmarks/collision_divergence.py``, the
    2140-iteration policy, 64 envs x 500 steps, CPU): at k = 4 with every gap at 0.005 m the feet on smooth ground
    sink deeper (99th percentile 24.2 mm against 12.1 mm at k = 1); every gap at 0.02 m restores it (12.6 mm) but
    3.5x the triangle pairs make a pass 2.7x dearer (13.0 ms of collision per policy step, 15.7 at k = 1, 4.8 at k =
    4 and 0.005 m); the feet alone at 0.035 m restore it too (12.7 mm) at 6.9 ms."""
    speculative_gap_max: float | None = None
    """m, with ``"newton"``: Newton's speculative contacts, each shape's gap widened by its speed x the
    ``collision_interval`` substeps until the next pass, at most this much (``CollisionPipeline(
    speculative_contact_gap_max=...)``); None: off."""
    collision_interval: int = 1
    """Substeps per collision pass with ``collision="newton"`` (a divisor of ``decimation``): 1 runs Newton's
    ``CollisionPipeline`` before every 5 ms substep; k runs it before every k-th, and the substeps in between reuse
    its contacts, whose separations the solver re-evaluates at the bodies' current poses (contacts that newly form
    in between are found at the next pass; the feet's wider contact gap covers their approach within it)."""
    leg_collider: str = "analytic"
    """``collision="newton"`` on a heightfield terrain: who collides the legs (foot spheres, shank capsules) with it.
    "analytic" (``sim/newton_env/leg_contacts.py``): a closed-form kernel writing into the pipeline's contact buffer
    after its pass; the legs' terrain pairs leave the pipeline's pair list (H100, 4096 envs: stepping 136.9 k ->
    404.4 k env-steps/s at ``collision_interval`` 1). "pipeline": Newton's per-triangle GJK / MPR, as for the other
    shapes (the legs are 98 % of its triangle pairs). Flat ground (a plane) always uses the pipeline."""
    contact_reduction: bool = True
    """``collision="newton"``: reduce each shape pair's heightfield contacts (Newton's ``reduce_contacts``). Off,
    its collision pass is 40 % cheaper on the 2-core CPU (64 standing robots: 31.2 instead of 50.8 ms per policy
    step) but leaves more contacts (43 instead of 32 per standing robot) for MuJoCo-Warp's solver and capacity."""
    collision: str = "newton"
    """Collision detection: "newton" (Newton's ``CollisionPipeline`` before every ``collision_interval``-th substep;
    its contacts are handed to MuJoCo-Warp's constraint solver) or "mujoco" (MuJoCo-Warp's own, inside the solver
    step: 2.3x the stepping rate
    with random actions on an H100, but contacts metres deep where a foot touches a step's side on the large
    heightfield, 2.2 diverged worlds per policy step of 4096 in training; Newton's: none)."""

    def __post_init__(self) -> None:
        _require(
            isinstance(self.num_envs, int) and self.num_envs > 0, self, "num_envs", "must be an int > 0", self.num_envs
        )
        _require(self.physics_dt > 0, self, "physics_dt", "must be > 0", self.physics_dt)
        _require(
            isinstance(self.decimation, int) and self.decimation >= 1,
            self,
            "decimation",
            "must be an int >= 1",
            self.decimation,
        )
        dev = str(self.device)
        _require(
            dev == "cpu" or dev == "cuda" or dev.startswith("cuda:"),
            self,
            "device",
            "must be 'cpu', 'cuda' or 'cuda:N'",
            self.device,
        )
        _require(
            self.model_update_interval >= 1, self, "model_update_interval", "must be >= 1", self.model_update_interval
        )
        _require(
            self.collision in ("mujoco", "newton"), self, "collision", "must be 'mujoco' or 'newton'", self.collision
        )
        _require(
            isinstance(self.collision_interval, int)
            and self.collision_interval >= 1
            and self.decimation % self.collision_interval == 0,
            self,
            "collision_interval",
            f"must be an int >= 1 that divides decimation ({self.decimation})",
            self.collision_interval,
        )
        _require(
            self.leg_collider in ("analytic", "pipeline"),
            self,
            "leg_collider",
            "must be 'analytic' or 'pipeline'",
            self.leg_collider,
        )
        _require(
            self.contact_reduction or self.collision == "newton",
            self,
            "contact_reduction",
            "can be turned off for collision='newton' only",
            self.contact_reduction,
        )
        _require(
            self.collision_interval == 1 or self.collision == "newton",
            self,
            "collision_interval",
            "applies to collision='newton' only (MuJoCo-Warp collides inside every solver step)",
            self.collision_interval,
        )
        if self.contact_gap is None:
            self.contact_gap = 0.01 if self.collision == "mujoco" else 0.005
        if self.foot_contact_gap is None:
            self.foot_contact_gap = (
                self.contact_gap
                if self.collision == "mujoco"
                else round(self.contact_gap + 0.01 * (self.collision_interval - 1), 9)
            )
        if self.nconmax is None:
            # the closed-form leg contacts give a foot 3 at most, whatever its gap
            widest = (
                self.contact_gap if self.leg_collider == "analytic" else max(self.contact_gap, self.foot_contact_gap)
            )
            self.nconmax = 48 if self.collision == "mujoco" else (128 if widest <= 0.005 else 256)
        _require(self.contact_gap >= 0.0, self, "contact_gap", "must be >= 0", self.contact_gap)
        _require(self.foot_contact_gap >= 0.0, self, "foot_contact_gap", "must be >= 0", self.foot_contact_gap)
        _require(
            self.speculative_gap_max is None or (self.collision == "newton" and self.speculative_gap_max >= 0.0),
            self,
            "speculative_gap_max",
            "must be None or >= 0 (m), with collision='newton'",
            self.speculative_gap_max,
        )
        _require(self.njmax > 0 and self.nconmax > 0, self, "njmax/nconmax", "must be > 0", (self.njmax, self.nconmax))

    @property
    def policy_dt(self) -> float:
        return self.physics_dt * self.decimation


@dataclass
class RobotCfg:
    """The robot asset and its explicit PD law tau = Kp (q_default + scale a - q) - Kd qd, clipped to effort limits."""

    usd_path: Path = DEFAULT_ROBOT_USD
    kp: float = 30.0  # N m / rad
    kd: float = 1.0  # N m s / rad
    action_scale: float = 0.25  # rad per unit action
    action_clip: float = 100.0  # |a| bound before scaling
    spawn_height_margin: float = 0.0  # m between the lowest foot of the reset pose and the ground
    friction: float = 1.0  # Coulomb coefficient of the robot's shapes (randomization overrides it per env)

    def __post_init__(self) -> None:
        self.usd_path = Path(self.usd_path)
        if not self.usd_path.is_file():
            raise FileNotFoundError(f"RobotCfg.usd_path: robot file {self.usd_path} does not exist")
        _require(self.kp >= 0 and self.kd >= 0, self, "kp/kd", "must be >= 0", (self.kp, self.kd))
        _require(self.action_scale > 0, self, "action_scale", "must be > 0", self.action_scale)
        _require(self.action_clip > 0, self, "action_clip", "must be > 0", self.action_clip)


@dataclass
class CommandsCfg:
    """Velocity commands (vx, vy in m/s, yaw rate in rad/s in the base frame), resampled per env every
    ``resample_time_s``: the distribution ``sim.newton_env.episode_start.resample_commands_kernel`` draws from.

    The paper gives no command distribution for training (on hardware every test runs the constant command
    ``[1.0, 0, 0]``); the defaults are legged_gym's / Isaac Lab's rough-terrain recipe, biased forward so that a
    robot that tracks its commands crosses a tile and the curriculum can promote it on every terrain type:

    - ``standing_share`` of the draws: zero velocity, the current heading held (Isaac Lab's ``rel_standing_envs``);
    - ``forward_share``: ``(vx, 0)``, ``vx`` uniform in ``forward_lin_vel_x`` (always so on directional tiles);
    - the rest: ``(vx, vy)`` uniform in ``lin_vel_x`` x ``lin_vel_y`` (zeroed below ``small_command_threshold``).

    ``heading_command`` (legged_gym's ``heading_command``): each draw also picks a target heading uniform in
    ``heading_range`` (world frame; +x on directional tiles) and at every step the yaw-rate command is
    ``heading_gain * wrap(heading - yaw)`` clipped to ``ang_vel_yaw``. A robot that meets an obstacle may leave its
    heading to pass it and the command steers it back. Off: the yaw rate is uniform in ``ang_vel_yaw`` (and
    directional tiles still steer to +x). Before these options the defaults were ``heading_command=False``,
    ``forward_share=standing_share=0``: on stairs, platforms, rough and slope a robot that tracked random commands
    perfectly ended fewer than half of its episodes beyond ``tile_size / 2`` from its spawn point and the
    curriculum demoted it there.
    """

    lin_vel_x: tuple[float, float] = (-1.0, 1.0)
    lin_vel_y: tuple[float, float] = (-0.5, 0.5)
    ang_vel_yaw: tuple[float, float] = (-1.0, 1.0)
    resample_time_s: float = 10.0
    small_command_threshold: float = 0.2  # |v_xy| below this is set to zero (stand still)
    heading_command: bool = True
    heading_range: tuple[float, float] = (-math.pi, math.pi)  # rad, world frame
    # Share of the draws that are heading-steered (Isaac Lab's rel_heading_envs); the others keep a constant yaw rate.
    heading_share: float = 0.5
    heading_gain: float = 0.5  # yaw-rate command (rad/s) per rad of heading error, clipped to ang_vel_yaw
    forward_share: float = 0.7  # share of draws with a forward command (vx in forward_lin_vel_x, vy = 0)
    standing_share: float = 0.05  # share of draws with a zero command
    # Forward speeds of the forward draws, and of every draw on directional tiles
    # (TerrainSceneCfg.directional_types: gaps, walls), whose heading is +x (the tile's goal direction).
    forward_lin_vel_x: tuple[float, float] = (0.3, 1.0)  # m/s

    def __post_init__(self) -> None:
        for name in ("lin_vel_x", "lin_vel_y", "ang_vel_yaw", "forward_lin_vel_x", "heading_range"):
            _check_range(self, name, getattr(self, name))
        _require(
            self.forward_lin_vel_x[0] > 0,
            self,
            "forward_lin_vel_x",
            "must be forward (low > 0)",
            self.forward_lin_vel_x,
        )
        _require(self.heading_gain >= 0, self, "heading_gain", "must be >= 0", self.heading_gain)
        _require(self.resample_time_s > 0, self, "resample_time_s", "must be > 0", self.resample_time_s)
        for name in ("forward_share", "standing_share", "heading_share"):
            _require(0.0 <= getattr(self, name) <= 1.0, self, name, "must be in [0, 1]", getattr(self, name))
        _require(
            self.forward_share + self.standing_share <= 1.0,
            self,
            "forward_share + standing_share",
            "must be <= 1",
            self.forward_share + self.standing_share,
        )


@dataclass
class TerminationCfg:
    """Episode end: time-out, illegal contacts, attitude bounds; NaN/inf states always terminate."""

    episode_length_s: float = 20.0
    max_roll: float = 1.0  # rad
    max_pitch: float = 1.0  # rad
    contact_force_threshold: float = 1.0  # N, a body counts as "in contact" above this
    terminate_on_base_contact: bool = True
    terminate_on_thigh_contact: bool = True
    max_joint_speed: float = 100.0  # rad/s; beyond (4x the motors' limit) the solver has diverged: terminate
    max_base_speed: float = 20.0  # m/s, likewise

    def __post_init__(self) -> None:
        _require(self.episode_length_s > 0, self, "episode_length_s", "must be > 0", self.episode_length_s)
        _require(
            0 < self.max_roll <= math.pi and 0 < self.max_pitch <= math.pi,
            self,
            "max_roll/max_pitch",
            "must be in (0, pi]",
            (self.max_roll, self.max_pitch),
        )


@dataclass
class ObservationCfg:
    """Scales, noise and clips of the observation terms, and the history length of o^H. Which term reads which
    field: the table of ``sim/newton_env/observation_layout.py`` (o_t: ``POLICY``)."""

    ang_vel_scale: float = 0.25
    joint_vel_scale: float = 0.05
    command_scale: tuple[float, float, float] = (2.0, 2.0, 0.25)
    history_length: int = 10
    noise: bool = True
    noise_ang_vel: float = 0.2  # rad/s, uniform +-
    noise_gravity: float = 0.05
    noise_joint_pos: float = 0.01  # rad
    noise_joint_vel: float = 1.5  # rad/s
    height_scan_clip: tuple[float, float] = (-1.0, 1.0)  # m, relative heights
    # Foot forces (critic input, estimator target) in units of the robot's weight m g, clipped to this bound:
    # impacts reach tens of m g for a step and would dominate the estimator's loss and the critic's normaliser.
    foot_force_clip: float = 3.0

    def __post_init__(self) -> None:
        _require(self.history_length >= 1, self, "history_length", "must be >= 1", self.history_length)
        _require(self.foot_force_clip > 0, self, "foot_force_clip", "must be > 0 (units of m g)", self.foot_force_clip)
        _check_range(self, "height_scan_clip", self.height_scan_clip)
        check_config(self)  # the layout's fields exist, its scales fit their terms, its noise amplitudes are >= 0


@dataclass
class TerrainSceneCfg:
    """Ground: ``flat`` (a plane) or ``generated`` (the procedural curriculum terrain of ``terrains``)."""

    kind: str = "flat"
    generator: object | None = None  # terrains.TerrainCfg when kind == "generated" (None: its defaults)
    curriculum: bool = True
    max_init_level: int = 4  # initial curriculum levels are uniform in [0, max_init_level] (legged_gym: 5 of 10)
    flat_size: float = 200.0  # m, extent of the flat ground seen by the ray-casters
    spawn_spread: float = 0.0  # m, half-width of random xy offsets around the spawn point
    spawn_yaw_range: tuple[float, float] = (-math.pi, math.pi)  # rad, uniform heading at reset
    friction: float = 0.3  # terrain Coulomb coefficient (MuJoCo combines geoms by max: the robot's value wins)
    directional_types: tuple[str, ...] = ("gaps", "walls")
    """Terrain types whose tiles are laid out along their goal direction (+x: trenches across it, a corridor along
    it). With the curriculum, envs on them spawn heading along +x (``directional_yaw_range``) and get the forward
    commands of ``CommandsCfg.forward_lin_vel_x`` with heading control towards +x; a uniform heading would point most
    commands across the trenches' direction or into a corridor's side wall, a distance the curriculum then reads as
    failure."""
    directional_yaw_range: tuple[float, float] = (-0.3, 0.3)  # rad, heading at reset on directional tiles
    aim_share: float = 0.3
    """Share of the episodes on other tiles with a tall obstacle that spawn facing it (the one nearest the spawn
    point, 1-3.5 m away: ``ObstaclesCfg``) within ``aim_yaw_jitter``, with a forward first command (``[vx, 0, 0]``,
    no standing draw; steered to the spawn heading with ``CommandsCfg.heading_share``): the set-up of the paper's
    obstacle test, whose straight path a uniform heading sends into a tall obstacle in 12 % of such episodes
    (default terrain, 4 m ahead, 0.2 m half-width). The paper says only that obstacles
    appear on every terrain as training gets harder; 0 gives that behaviour."""
    aim_yaw_jitter: float = math.radians(5.0)  # rad, half-width of the uniform heading error of an aimed spawn

    def __post_init__(self) -> None:
        _require(self.kind in ("flat", "generated"), self, "kind", "must be 'flat' or 'generated'", self.kind)
        _require(self.flat_size > 0, self, "flat_size", "must be > 0", self.flat_size)
        _check_range(self, "spawn_yaw_range", self.spawn_yaw_range)
        _check_range(self, "directional_yaw_range", self.directional_yaw_range)
        _require(0.0 <= self.aim_share <= 1.0, self, "aim_share", "must be in [0, 1]", self.aim_share)
        _require(
            0.0 <= self.aim_yaw_jitter <= math.pi, self, "aim_yaw_jitter", "must be in [0, pi]", self.aim_yaw_jitter
        )
        self.directional_types = tuple(self.directional_types)
        for name in self.directional_types:
            check_type_name(name, "TerrainSceneCfg.directional_types")


@dataclass
class EnvCfg:
    """Everything the env needs; sensors, rewards and randomization are filled in by their modules."""

    sim: SimCfg = field(default_factory=SimCfg)
    robot: RobotCfg = field(default_factory=RobotCfg)
    commands: CommandsCfg = field(default_factory=CommandsCfg)
    termination: TerminationCfg = field(default_factory=TerminationCfg)
    observations: ObservationCfg = field(default_factory=ObservationCfg)
    terrain: TerrainSceneCfg = field(default_factory=TerrainSceneCfg)
    rewards: object | None = None  # sim.newton_env.rewards.RewardsCfg (None: the paper's table)
    randomization: object | None = None  # sim.newton_env.randomization.RandomizationCfg (None: the paper's table)
    sensors: object | None = None  # sim.newton_env.sensors.SensorsCfg (None: sensors off)

    @property
    def max_episode_length(self) -> int:
        """Episode length in policy steps."""
        return int(math.ceil(self.termination.episode_length_s / self.sim.policy_dt))

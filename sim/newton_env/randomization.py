"""The paper's domain-randomization table, sampled per env at reset and applied on the device.

| parameter               | range              | applied to                                         |
|-------------------------|--------------------|----------------------------------------------------|
| payload                 | [-1, 3] kg         | base mass (inertia scaled with it)                 |
| kp_factor               | [0.84, 1.04] *     | Kp of the explicit PD law (per env, per joint)     |
| kd_factor               | [0.9, 1.1]         | Kd of the explicit PD law                          |
| com_shift               | [-50, 50] mm       | base centre of mass, x/y/z                         |
| static_friction         | [0.5, 1.25]        | see note                                           |
| dynamic_friction        | [0.3, 1.1]         | Coulomb coefficient of the robot's shapes          |
| init_joint_pos_factor   | [0.5, 1.5]         | x default joint positions at reset                 |
| system_delay            | [0, 20] ms         | action latency, in physics substeps (0..4)         |
| camera_shake            | [-2, 2] deg        | depth camera rotation per render (sensor's shake)  |
| depth noise             | sensor config      | sim.raycast_depth disturbances                     |
| armature_factor         | (1, 1), opt-in     | x the 12 leg joints' armature, log-uniform per env |

* The paper's width (+-0.1) about the motor strength identified by ``scripts/sysid.py`` (median 0.94 over the joints;
the paper: [0.9, 1.1]). ``kd_factor`` stays centred on 1.00, the identified strength + joint damping / Kd (the motor
strength scales both gains; a joint's viscous damping adds to the PD's). docs/SYSID.md, "Fed back into domain
randomization".

Note on friction: MuJoCo has one Coulomb coefficient per contact (no static/dynamic split). Both values
are sampled as in the table (so the table stays the paper's); ``friction_applied`` chooses which one
becomes MuJoCo's coefficient ("dynamic" by default: the one that bounds a slipping foot).

Armature (not in the paper's table): the reflected rotor inertia of the leg joints (0.01 kg m^2 in our description,
0 in DeepRobotics' MJCF) changes the policy's gait in MuJoCo (docs/DEPLOYMENT.md, section 8). A range such as
(0.5, 2.0) draws it per env; the push to MuJoCo-Warp then also carries ``JOINT_DOF_INERTIAL_PROPERTIES``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch


@dataclass
class RandomizationCfg:
    """Ranges of the paper's table; ``enabled=False`` gives the nominal robot."""

    enabled: bool = True
    payload_kg: tuple[float, float] = (-1.0, 3.0)
    kp_factor: tuple[float, float] = (0.84, 1.04)  # centred on the identified motor strength (docs/SYSID.md)
    kd_factor: tuple[float, float] = (0.9, 1.1)  # identified strength + damping / Kd: 1.00 (docs/SYSID.md)
    com_shift_m: tuple[float, float] = (-0.05, 0.05)
    static_friction: tuple[float, float] = (0.5, 1.25)
    dynamic_friction: tuple[float, float] = (0.3, 1.1)
    friction_applied: str = "dynamic"
    init_joint_pos_factor: tuple[float, float] = (0.5, 1.5)
    system_delay_s: tuple[float, float] = (0.0, 0.020)
    camera_shake_deg: tuple[float, float] = (-2.0, 2.0)
    # Factor on the leg joints' reflected rotor inertia (``RobotCfg.armature``), one per env for all 12 joints,
    # drawn log-uniformly; (1, 1) keeps the nominal value. Opt-in: sim-to-sim in MuJoCo (docs/DEPLOYMENT.md,
    # section 8) shows the policy's gait changes with armature; the committed checkpoint trained at (1, 1).
    armature_factor: tuple[float, float] = (1.0, 1.0)

    def __post_init__(self) -> None:
        for name in (
            "payload_kg",
            "kp_factor",
            "kd_factor",
            "com_shift_m",
            "static_friction",
            "dynamic_friction",
            "init_joint_pos_factor",
            "system_delay_s",
            "camera_shake_deg",
            "armature_factor",
        ):
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise ValueError(f"RandomizationCfg.{name} must be (low, high) with low <= high, got {(lo, hi)}")
        if not self.armature_factor[0] > 0:
            raise ValueError(f"RandomizationCfg.armature_factor must be > 0 (log-uniform), got {self.armature_factor}")
        if self.friction_applied not in ("static", "dynamic"):
            raise ValueError(
                f"RandomizationCfg.friction_applied must be 'static' or 'dynamic', got {self.friction_applied!r}"
            )
        if self.system_delay_s[0] < 0:
            raise ValueError(f"RandomizationCfg.system_delay_s must be >= 0, got {self.system_delay_s}")

    @classmethod
    def nominal(cls) -> RandomizationCfg:
        return cls(enabled=False)


def uniform(lo: float, hi: float, shape: tuple[int, ...], generator: torch.Generator, device) -> torch.Tensor:
    """Uniform samples in [lo, hi] on ``device``."""
    return lo + (hi - lo) * torch.rand(shape, generator=generator, device=device)


@dataclass
class RandomizedParams:
    """Per-env samples (``N = num_envs``; float ones are column views of the randomizer's ``(N, 31)`` table); the env
    writes them into the model and the PD law."""

    payload: torch.Tensor  # (N,) kg
    com_shift: torch.Tensor  # (N, 3) m
    kp_factor: torch.Tensor  # (N, 12)
    kd_factor: torch.Tensor  # (N, 12)
    static_friction: torch.Tensor  # (N,)
    dynamic_friction: torch.Tensor  # (N,)
    delay_substeps: torch.Tensor  # (N,) int32
    log_armature_factor: torch.Tensor  # (N,) natural log of the factor on the nominal leg-joint armature

    @property
    def friction(self) -> torch.Tensor:
        return self.dynamic_friction


class DomainRandomizer:
    """Samples the table for the envs being reset (masked, no host sync)."""

    def __init__(self, cfg: RandomizationCfg, num_envs: int, physics_dt: float, decimation: int, device, generator):
        self.cfg = cfg
        self.num_envs = num_envs
        self.device = device
        self.generator = generator
        self.max_delay = decimation
        self.physics_dt = physics_dt
        n = num_envs
        # Per column of one (N, 32) table (and one uniform draw per reset): payload, com shift (3), kp (12), kd (12),
        # static and dynamic friction, delay (in substeps, before rounding), log armature factor; the parameters are
        # views of it.
        delay = (cfg.system_delay_s[0] / physics_dt, cfg.system_delay_s[1] / physics_dt)
        ranges = [
            (cfg.payload_kg, 1),
            (cfg.com_shift_m, 3),
            (cfg.kp_factor, 12),
            (cfg.kd_factor, 12),
            (cfg.static_friction, 1),
            (cfg.dynamic_friction, 1),
            (delay, 1),
            ((math.log(cfg.armature_factor[0]), math.log(cfg.armature_factor[1])), 1),
        ]
        widths = [w for _, w in ranges]
        self._low = torch.tensor([lo for (lo, _), w in ranges for _ in range(w)], device=device)
        self._span = torch.tensor([hi - lo for (lo, hi), w in ranges for _ in range(w)], device=device)
        nominal = [0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0]  # payload, com, kp, kd, frictions, delay, armature
        self._table = torch.tensor([v for v, w in zip(nominal, widths) for _ in range(w)], device=device).repeat(n, 1)
        payload, com, kp, kd, sf, df, _, log_arm = self._table.split(widths, dim=1)
        self._delay_column = sum(widths[:6])
        self.params = RandomizedParams(
            payload=payload[:, 0],
            com_shift=com,
            kp_factor=kp,
            kd_factor=kd,
            static_friction=sf[:, 0],
            dynamic_friction=df[:, 0],
            delay_substeps=torch.zeros(n, dtype=torch.int32, device=device),
            log_armature_factor=log_arm[:, 0],
        )

    def sample(self, mask: torch.Tensor) -> None:
        """Resample every parameter of the envs where ``mask`` (bool (N,)) is set (one uniform draw for all)."""
        if not self.cfg.enabled:
            return
        u = torch.addcmul(
            self._low,
            self._span,
            torch.rand(self.num_envs, self._low.shape[0], generator=self.generator, device=self.device),
        )
        torch.where(mask[:, None], u, self._table, out=self._table)
        delay = torch.round(self._table[:, self._delay_column]).clamp(0, self.max_delay).to(torch.int32)
        torch.where(mask, delay, self.params.delay_substeps, out=self.params.delay_substeps)

    @property
    def randomizes_armature(self) -> bool:
        """True when the armature factor is drawn (a range other than (1, 1)): the env then writes and pushes it."""
        return self.cfg.enabled and self.cfg.armature_factor != (1.0, 1.0)

    def applied_friction(self) -> torch.Tensor:
        p = self.params
        return p.dynamic_friction if self.cfg.friction_applied == "dynamic" else p.static_friction

    def init_joint_factor(self, mask: torch.Tensor) -> torch.Tensor:
        """Factors ``(N, 12)`` on the default joint positions for a reset (1 where randomization is off)."""
        if not self.cfg.enabled:
            return torch.ones(self.num_envs, 12, device=self.device)
        return uniform(*self.cfg.init_joint_pos_factor, (self.num_envs, 12), self.generator, self.device)

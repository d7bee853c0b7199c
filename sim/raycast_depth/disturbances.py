"""Depth-image disturbances for training randomisation and evaluation (torch, on device, no host sync).

Every disturbance has a per-env probability ``prob`` (drawn per render) and a strength; strength 0 (or prob 0)
is the identity. Image-space ones are applied by ``apply_disturbances``; camera shake (a pose perturbation, used
in the ray kernel) and latency (a delivery delay) are sampled by ``sample_shake_quat`` / ``sample_latency`` and
used by ``DepthSensor``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch

BLOCK_VALUES = ("near", "far")
PATCH_FILLS = ("zero", "far")


def _prob(owner: str, p) -> float:
    if isinstance(p, bool) or not isinstance(p, (int, float)) or not math.isfinite(p) or not 0.0 <= p <= 1.0:
        raise ValueError(f"{owner}.prob must lie in [0, 1], got {p!r}")
    return float(p)


def _nonneg(owner: str, name: str, v, integer: bool = False):
    ok = isinstance(v, int) if integer else isinstance(v, (int, float))
    if isinstance(v, bool) or not ok or not math.isfinite(v) or v < 0:
        kind = "an int" if integer else "a finite number"
        raise ValueError(f"{owner}.{name} must be {kind} >= 0, got {v!r}")
    return int(v) if integer else float(v)


@dataclass
class NoiseCfg:
    """Gaussian depth noise: strength ``std`` (m)."""

    prob: float = 0.0
    std: float = 0.0

    def __post_init__(self):
        self.prob = _prob("NoiseCfg", self.prob)
        self.std = _nonneg("NoiseCfg", "std", self.std)


@dataclass
class ShakeCfg:
    """Camera shake: random rotation per render, each camera axis uniform in ``+-max_deg`` (strength)."""

    prob: float = 0.0
    max_deg: float = 0.0

    def __post_init__(self):
        self.prob = _prob("ShakeCfg", self.prob)
        self.max_deg = _nonneg("ShakeCfg", "max_deg", self.max_deg)


@dataclass
class OcclusionCfg:
    """Random rectangles: ``num_patches`` (strength) patches, each side up to ``max_size`` x image side."""

    prob: float = 0.0
    num_patches: int = 0
    max_size: float = 0.3
    fill: str = "zero"

    def __post_init__(self):
        self.prob = _prob("OcclusionCfg", self.prob)
        self.num_patches = _nonneg("OcclusionCfg", "num_patches", self.num_patches, integer=True)
        self.max_size = _nonneg("OcclusionCfg", "max_size", self.max_size)
        if self.max_size > 1.0:
            raise ValueError(f"OcclusionCfg.max_size must be <= 1, got {self.max_size}")
        if self.fill not in PATCH_FILLS:
            raise ValueError(f"OcclusionCfg.fill must be one of {PATCH_FILLS}, got {self.fill!r}")


@dataclass
class DropoutCfg:
    """Random pixels set to far (specular reflections / IR dropouts): pixel ``rate`` (strength) in [0, 1]."""

    prob: float = 0.0
    rate: float = 0.0

    def __post_init__(self):
        self.prob = _prob("DropoutCfg", self.prob)
        self.rate = _nonneg("DropoutCfg", "rate", self.rate)
        if self.rate > 1.0:
            raise ValueError(f"DropoutCfg.rate must be <= 1, got {self.rate}")


@dataclass
class FullBlockCfg:
    """Camera fully blocked: whole image = ``value`` ("near" -> cfg near value, normalises to 0, or "far")."""

    prob: float = 0.0
    value: str = "near"

    def __post_init__(self):
        self.prob = _prob("FullBlockCfg", self.prob)
        if self.value not in BLOCK_VALUES:
            raise ValueError(f"FullBlockCfg.value must be one of {BLOCK_VALUES}, got {self.value!r}")


@dataclass
class LatencyCfg:
    """Extra per-env latency, drawn at reset: uniform in ``[0, max_extra_steps]`` policy steps (strength)."""

    prob: float = 0.0
    max_extra_steps: int = 0

    def __post_init__(self):
        self.prob = _prob("LatencyCfg", self.prob)
        self.max_extra_steps = _nonneg("LatencyCfg", "max_extra_steps", self.max_extra_steps, integer=True)


@dataclass
class TallGrassCfg:
    """Structured occluders: ``num_blades`` (strength) thin vertical stripes rising from the image bottom.

    Each blade: width 1..``max_width_px`` px, top at a fraction in ``height_frac`` of the image height from the
    bottom, depth uniform in ``depth_range`` m (short, wrong depth in front of the scene: ``min(scene, blade)``).
    """

    prob: float = 0.0
    num_blades: int = 0
    max_width_px: int = 2
    height_frac: tuple[float, float] = (0.3, 1.0)
    depth_range: tuple[float, float] = (0.1, 0.4)

    def __post_init__(self):
        self.prob = _prob("TallGrassCfg", self.prob)
        self.num_blades = _nonneg("TallGrassCfg", "num_blades", self.num_blades, integer=True)
        self.max_width_px = _nonneg("TallGrassCfg", "max_width_px", self.max_width_px, integer=True)
        if self.max_width_px < 1:
            raise ValueError(f"TallGrassCfg.max_width_px must be >= 1, got {self.max_width_px}")
        for name in ("height_frac", "depth_range"):
            lo, hi = (float(x) for x in getattr(self, name))
            if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo <= hi):
                raise ValueError(f"TallGrassCfg.{name} must satisfy 0 <= lo <= hi, got {getattr(self, name)!r}")
            setattr(self, name, (lo, hi))
        if self.height_frac[1] > 1.0:
            raise ValueError(f"TallGrassCfg.height_frac must be <= 1, got {self.height_frac}")


@dataclass
class DepthDisturbanceCfg:
    """All depth disturbances; the default is the identity (``none()``)."""

    noise: NoiseCfg = field(default_factory=NoiseCfg)
    shake: ShakeCfg = field(default_factory=ShakeCfg)
    occlusion: OcclusionCfg = field(default_factory=OcclusionCfg)
    dropout: DropoutCfg = field(default_factory=DropoutCfg)
    full_block: FullBlockCfg = field(default_factory=FullBlockCfg)
    latency: LatencyCfg = field(default_factory=LatencyCfg)
    tall_grass: TallGrassCfg = field(default_factory=TallGrassCfg)

    def __post_init__(self):
        for name, typ in (("noise", NoiseCfg), ("shake", ShakeCfg), ("occlusion", OcclusionCfg),
                          ("dropout", DropoutCfg), ("full_block", FullBlockCfg), ("latency", LatencyCfg),
                          ("tall_grass", TallGrassCfg)):
            if not isinstance(getattr(self, name), typ):
                raise ValueError(f"DepthDisturbanceCfg.{name} must be a {typ.__name__}")

    @classmethod
    def none(cls) -> "DepthDisturbanceCfg":
        return cls()

    @classmethod
    def train(cls) -> "DepthDisturbanceCfg":
        """Training randomisation strengths."""
        return cls(
            noise=NoiseCfg(prob=1.0, std=0.01),
            shake=ShakeCfg(prob=1.0, max_deg=2.0),
            occlusion=OcclusionCfg(prob=0.1, num_patches=2, max_size=0.25),
            dropout=DropoutCfg(prob=0.5, rate=0.01),
            full_block=FullBlockCfg(prob=0.01),
            latency=LatencyCfg(prob=0.5, max_extra_steps=1),
            tall_grass=TallGrassCfg(prob=0.05, num_blades=4),
        )

    @classmethod
    def eval(cls) -> "DepthDisturbanceCfg":
        """Evaluation strengths, above training."""
        return cls(
            noise=NoiseCfg(prob=1.0, std=0.03),
            shake=ShakeCfg(prob=1.0, max_deg=5.0),
            occlusion=OcclusionCfg(prob=0.3, num_patches=4, max_size=0.4),
            dropout=DropoutCfg(prob=1.0, rate=0.05),
            full_block=FullBlockCfg(prob=0.05),
            latency=LatencyCfg(prob=1.0, max_extra_steps=3),
            tall_grass=TallGrassCfg(prob=0.5, num_blades=10, max_width_px=3),
        )


def _env_mask(prob: float, n: int, device, generator) -> torch.Tensor:
    """(n,) bool: env draws the disturbance this render."""
    if prob >= 1.0:
        return torch.ones(n, dtype=torch.bool, device=device)
    return torch.rand(n, device=device, generator=generator) < prob


def apply_disturbances(
    depth: torch.Tensor,
    cfg: DepthDisturbanceCfg,
    generator: torch.Generator | None = None,
    near: float = 0.1,
    far: float = 2.0,
    near_value: float | None = None,
) -> torch.Tensor:
    """Apply the image-space disturbances **in place** to ``depth (N, H, W)`` metres and return it.

    Order: tall grass, occlusion patches, Gaussian noise, dropout (-> far), full block. Values are not clipped
    (``preprocess_depth_torch`` clips). ``near_value`` (default ``near``) is the "blocked / too close" value.
    """
    if not isinstance(depth, torch.Tensor) or depth.dim() != 3:
        raise ValueError(f"depth must be a (N, H, W) tensor, got {getattr(depth, 'shape', type(depth))}")
    if not isinstance(cfg, DepthDisturbanceCfg):
        raise ValueError(f"cfg must be a DepthDisturbanceCfg, got {type(cfg).__name__}")
    n, h, w = depth.shape
    dev = depth.device
    g = generator
    near_value = near if near_value is None else near_value

    tg = cfg.tall_grass
    if tg.prob > 0.0 and tg.num_blades > 0:
        s = tg.num_blades
        cols = torch.arange(w, device=dev).view(1, 1, w)
        x0 = torch.randint(0, w, (n, s, 1), device=dev, generator=g)
        bw = torch.randint(1, tg.max_width_px + 1, (n, s, 1), device=dev, generator=g)
        frac = tg.height_frac[0] + (tg.height_frac[1] - tg.height_frac[0]) * torch.rand(n, s, 1, device=dev, generator=g)
        top = (h * (1.0 - frac)).floor()
        bd = tg.depth_range[0] + (tg.depth_range[1] - tg.depth_range[0]) * torch.rand(n, s, 1, device=dev, generator=g)
        cover = (cols >= x0) & (cols < x0 + bw) & _env_mask(tg.prob, n, dev, g).view(n, 1, 1)  # (n, s, w)
        # per column: the nearest covering blade and the highest top among covering blades
        col_depth = torch.where(cover, bd, float("inf")).amin(dim=1)  # (n, w)
        col_top = torch.where(cover, top, float(h)).amin(dim=1)  # (n, w)
        rows = torch.arange(h, device=dev, dtype=col_top.dtype).view(1, h, 1)
        grass = rows >= col_top.view(n, 1, w)
        torch.where(grass, torch.minimum(depth, col_depth.view(n, 1, w)), depth, out=depth)

    oc = cfg.occlusion
    if oc.prob > 0.0 and oc.num_patches > 0 and oc.max_size > 0.0:
        fill = 0.0 if oc.fill == "zero" else far
        active = _env_mask(oc.prob, n, dev, g).view(n, 1, 1)
        rows = torch.arange(h, device=dev).view(1, h, 1)
        cols = torch.arange(w, device=dev).view(1, 1, w)
        for _ in range(oc.num_patches):
            ph = (1.0 + torch.rand(n, 1, 1, device=dev, generator=g) * oc.max_size * h).long()
            pw = (1.0 + torch.rand(n, 1, 1, device=dev, generator=g) * oc.max_size * w).long()
            r0 = (torch.rand(n, 1, 1, device=dev, generator=g) * h).long()
            c0 = (torch.rand(n, 1, 1, device=dev, generator=g) * w).long()
            m = (rows >= r0) & (rows < r0 + ph) & (cols >= c0) & (cols < c0 + pw) & active
            depth.masked_fill_(m, fill)

    nz = cfg.noise
    if nz.prob > 0.0 and nz.std > 0.0:
        scale = nz.std * _env_mask(nz.prob, n, dev, g).to(depth.dtype).view(n, 1, 1)
        depth.add_(torch.randn(depth.shape, device=dev, generator=g, dtype=depth.dtype) * scale)

    do = cfg.dropout
    if do.prob > 0.0 and do.rate > 0.0:
        m = (torch.rand(depth.shape, device=dev, generator=g) < do.rate) & _env_mask(do.prob, n, dev, g).view(n, 1, 1)
        depth.masked_fill_(m, far)

    fb = cfg.full_block
    if fb.prob > 0.0:
        value = near_value if fb.value == "near" else far
        depth.masked_fill_(_env_mask(fb.prob, n, dev, g).view(n, 1, 1), value)
    return depth


def sample_shake_quat(
    cfg: ShakeCfg, out: torch.Tensor, generator: torch.Generator | None = None
) -> torch.Tensor:
    """Write per-env camera-shake rotations into ``out (N, 4)`` xyzw (identity where inactive) and return it.

    Rotation vector: each camera axis uniform in ``[-max_deg, max_deg]``.
    """
    n = out.shape[0]
    if cfg.prob <= 0.0 or cfg.max_deg <= 0.0:
        out.zero_()
        out[:, 3] = 1.0
        return out
    r = (2.0 * torch.rand(n, 3, device=out.device, generator=generator) - 1.0) * math.radians(cfg.max_deg)
    r = r * _env_mask(cfg.prob, n, out.device, generator).to(r.dtype).view(n, 1)
    angle = r.norm(dim=1, keepdim=True)
    half = 0.5 * angle
    # sin(a/2)/a, with its limit 1/2 at a -> 0
    k = torch.where(angle > 1e-8, torch.sin(half) / angle.clamp_min(1e-8), torch.full_like(angle, 0.5))
    out[:, :3] = r * k
    out[:, 3:] = torch.cos(half)
    return out


def sample_latency(
    cfg: LatencyCfg, base_latency: int, env_ids: torch.Tensor, out: torch.Tensor,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Set ``out[env_ids]`` (long, policy steps) to ``base_latency`` + random extra latency; returns ``out``."""
    m = env_ids.shape[0]
    if cfg.prob <= 0.0 or cfg.max_extra_steps <= 0:
        out[env_ids] = base_latency
        return out
    extra = torch.randint(0, cfg.max_extra_steps + 1, (m,), device=out.device, generator=generator)
    extra = extra * _env_mask(cfg.prob, m, out.device, generator).long()
    out[env_ids] = base_latency + extra
    return out

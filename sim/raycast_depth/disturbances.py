"""Depth-image disturbances for training randomisation and evaluation (on device, no host sync).

Every disturbance has a per-env probability ``prob`` (drawn per render) and a strength; strength 0 (or prob 0)
is the identity. Image-space ones are applied by ``apply_disturbances`` (two Warp kernels); camera shake (a pose
perturbation, used
in the ray kernel) and latency (a delivery delay) are sampled by ``sample_shake_quat`` / ``sample_latency`` and
used by ``DepthSensor``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
import warp as wp

from .depth_camera import warp_stream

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
    """Camera fully blocked: whole image = ``value`` ("near" -> cfg near value, normalises to 0, or "far").

    ``prob``: chance per render (one frame). ``episode_share``: chance per episode, drawn at each env's reset by
    ``DepthSensor``, that every frame of the episode is blocked (the paper's blocked-camera test: depth occluded for
    the whole walk; single blocked frames do not teach a policy to walk on without vision).
    """

    prob: float = 0.0
    value: str = "near"
    episode_share: float = 0.0

    def __post_init__(self):
        self.prob = _prob("FullBlockCfg", self.prob)
        self.episode_share = _prob("FullBlockCfg.episode_share", self.episode_share)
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
        for name, typ in (
            ("noise", NoiseCfg),
            ("shake", ShakeCfg),
            ("occlusion", OcclusionCfg),
            ("dropout", DropoutCfg),
            ("full_block", FullBlockCfg),
            ("latency", LatencyCfg),
            ("tall_grass", TallGrassCfg),
        ):
            if not isinstance(getattr(self, name), typ):
                raise ValueError(f"DepthDisturbanceCfg.{name} must be a {typ.__name__}")

    @classmethod
    def none(cls) -> DepthDisturbanceCfg:
        return cls()

    @classmethod
    def train(cls) -> DepthDisturbanceCfg:
        """Training randomisation strengths."""
        return cls(
            noise=NoiseCfg(prob=1.0, std=0.01),
            shake=ShakeCfg(prob=1.0, max_deg=2.0),
            occlusion=OcclusionCfg(prob=0.1, num_patches=2, max_size=0.25),
            dropout=DropoutCfg(prob=0.5, rate=0.01),
            full_block=FullBlockCfg(prob=0.01, episode_share=0.05),
            latency=LatencyCfg(prob=0.5, max_extra_steps=1),
            tall_grass=TallGrassCfg(prob=0.05, num_blades=4),
        )

    @classmethod
    def eval(cls) -> DepthDisturbanceCfg:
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


# Per-env draws of one render, a row of ``(N, 5 + 4 * (blades + patches))`` floats: the grass, occlusion, noise,
# dropout and full-block flags (1 = active), then per blade (x0, width, top row, depth), then per patch (r0, c0,
# height, width) in pixels.
_GRASS = wp.constant(0)
_OCCLUSION = wp.constant(1)
_NOISE = wp.constant(2)
_DROPOUT = wp.constant(3)
_BLOCK = wp.constant(4)
_FIRST_ITEM = wp.constant(5)


@wp.func
def _active(prob: float, state: wp.uint32) -> float:
    """1.0 with probability ``prob`` (always at prob >= 1), else 0.0."""
    u = wp.randf(state)
    if prob >= 1.0 or u < prob:
        return 1.0
    return 0.0


@wp.kernel
def disturbance_draws_kernel(
    seed: wp.array(dtype=wp.int32),
    h: int,
    w: int,
    grass_prob: float,
    num_blades: int,
    max_width_px: int,
    height_lo: float,
    height_hi: float,
    blade_depth_lo: float,
    blade_depth_hi: float,
    occlusion_prob: float,
    num_patches: int,
    max_size: float,
    noise_prob: float,
    dropout_prob: float,
    block_prob: float,
    draws: wp.array2d(dtype=float),
):
    """One thread per env: its flags, blades and patches for this render (``draws`` row layout above)."""
    e = wp.tid()
    state = wp.rand_init(seed[0], e)
    draws[e, _GRASS] = _active(grass_prob, state)
    draws[e, _OCCLUSION] = _active(occlusion_prob, state)
    draws[e, _NOISE] = _active(noise_prob, state)
    draws[e, _DROPOUT] = _active(dropout_prob, state)
    draws[e, _BLOCK] = _active(block_prob, state)
    k = int(_FIRST_ITEM)
    for _b in range(num_blades):
        draws[e, k + 0] = float(wp.min(int(wp.randf(state) * float(w)), w - 1))  # x0 in [0, w)
        draws[e, k + 1] = float(1 + wp.min(int(wp.randf(state) * float(max_width_px)), max_width_px - 1))
        frac = height_lo + (height_hi - height_lo) * wp.randf(state)
        draws[e, k + 2] = wp.floor(float(h) * (1.0 - frac))  # top row
        draws[e, k + 3] = blade_depth_lo + (blade_depth_hi - blade_depth_lo) * wp.randf(state)
        k += 4
    for _p in range(num_patches):
        draws[e, k + 2] = float(int(1.0 + wp.randf(state) * max_size * float(h)))  # patch height, px
        draws[e, k + 3] = float(int(1.0 + wp.randf(state) * max_size * float(w)))  # patch width, px
        draws[e, k + 0] = float(int(wp.randf(state) * float(h)))  # r0
        draws[e, k + 1] = float(int(wp.randf(state) * float(w)))  # c0
        k += 4


@wp.kernel
def apply_disturbances_kernel(
    seed: wp.array(dtype=wp.int32),
    draws: wp.array2d(dtype=float),
    num_blades: int,
    num_patches: int,
    patch_fill: float,
    noise_std: float,
    dropout_rate: float,
    far: float,
    block_value: float,
    depth: wp.array3d(dtype=float),
):
    """One thread per pixel ``(env, row, col)``: tall grass, occlusion patches, noise, dropout, full block."""
    e, r, c = wp.tid()
    n = depth.shape[0]
    h = depth.shape[1]
    w = depth.shape[2]
    d = float(depth[e, r, c])
    k = int(_FIRST_ITEM)
    if draws[e, _GRASS] > 0.0:  # per column: the nearest covering blade, from the highest top among them down
        col_depth = float(1.0e30)
        col_top = float(h)
        for _b in range(num_blades):
            x0 = draws[e, k + 0]
            if float(c) >= x0 and float(c) < x0 + draws[e, k + 1]:
                col_top = wp.min(col_top, draws[e, k + 2])
                col_depth = wp.min(col_depth, draws[e, k + 3])
            k += 4
        if float(r) >= col_top:
            d = wp.min(d, col_depth)
    k = _FIRST_ITEM + 4 * num_blades
    if draws[e, _OCCLUSION] > 0.0:
        for _p in range(num_patches):
            r0 = draws[e, k + 0]
            c0 = draws[e, k + 1]
            if (
                float(r) >= r0
                and float(r) < r0 + draws[e, k + 2]
                and float(c) >= c0
                and float(c) < c0 + draws[e, k + 3]
            ):
                d = patch_fill
            k += 4
    state = wp.rand_init(seed[0], n + (e * h + r) * w + c)
    if draws[e, _NOISE] > 0.0:
        d += noise_std * wp.randn(state)
    if draws[e, _DROPOUT] > 0.0 and wp.randf(state) < dropout_rate:
        d = far
    if draws[e, _BLOCK] > 0.0:
        d = block_value
    depth[e, r, c] = d


def warp_seed(device: torch.device, generator: torch.Generator | None) -> wp.array:
    """A ``(1,)`` int32 seed for a Warp launch, drawn from ``generator`` on ``device`` (no host sync)."""
    wp.init()  # (a no-op once Warp runs)
    return wp.from_torch(torch.randint(0, 2**31 - 1, (1,), device=device, generator=generator, dtype=torch.int32))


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
    Two Warp launches (per-env draws, then per pixel) whatever is enabled, seeded by one draw from ``generator``;
    nothing runs when every disturbance is off.
    """
    if not isinstance(depth, torch.Tensor) or depth.dim() != 3:
        raise ValueError(f"depth must be a (N, H, W) tensor, got {getattr(depth, 'shape', type(depth))}")
    if not isinstance(cfg, DepthDisturbanceCfg):
        raise ValueError(f"cfg must be a DepthDisturbanceCfg, got {type(cfg).__name__}")
    if depth.dtype != torch.float32 or not depth.is_contiguous():
        raise ValueError(
            f"depth must be a contiguous float32 tensor, got {depth.dtype}"
            f"{'' if depth.is_contiguous() else ' (not contiguous)'}"
        )
    n, h, w = depth.shape
    near_value = near if near_value is None else near_value
    tg, oc, nz, do, fb = cfg.tall_grass, cfg.occlusion, cfg.noise, cfg.dropout, cfg.full_block
    blades = tg.num_blades if tg.prob > 0.0 else 0
    patches = oc.num_patches if oc.prob > 0.0 and oc.max_size > 0.0 else 0
    noise_prob = nz.prob if nz.std > 0.0 else 0.0
    dropout_prob = do.prob if do.rate > 0.0 else 0.0
    if n == 0 or not (blades or patches or noise_prob > 0.0 or dropout_prob > 0.0 or fb.prob > 0.0):
        return depth
    dev = depth.device
    wp_seed = warp_seed(dev, generator)
    draws = torch.empty(n, _FIRST_ITEM + 4 * (blades + patches), device=dev)
    wp_draws = wp.from_torch(draws)
    wp_dev, stream = wp.device_from_torch(dev), warp_stream(dev)
    wp.launch(
        disturbance_draws_kernel,
        dim=n,
        device=wp_dev,
        stream=stream,
        inputs=[
            wp_seed,
            h,
            w,
            tg.prob if blades else 0.0,
            blades,
            tg.max_width_px,
            tg.height_frac[0],
            tg.height_frac[1],
            tg.depth_range[0],
            tg.depth_range[1],
            oc.prob if patches else 0.0,
            patches,
            oc.max_size,
            noise_prob,
            dropout_prob,
            fb.prob,
            wp_draws,
        ],
    )
    wp.launch(
        apply_disturbances_kernel,
        dim=(n, h, w),
        device=wp_dev,
        stream=stream,
        inputs=[
            wp_seed,
            wp_draws,
            blades,
            patches,
            0.0 if oc.fill == "zero" else far,
            nz.std,
            do.rate,
            far,
            near_value if fb.value == "near" else far,
            wp.from_torch(depth),
        ],
    )
    return depth


@wp.kernel
def shake_quat_kernel(seed: wp.array(dtype=wp.int32), prob: float, max_rad: float, out: wp.array2d(dtype=float)):
    """One thread per env: a rotation vector uniform in ``+-max_rad`` per axis (identity where inactive) as xyzw."""
    e = wp.tid()
    state = wp.rand_init(seed[0], e)
    v = wp.vec3(2.0 * wp.randf(state) - 1.0, 2.0 * wp.randf(state) - 1.0, 2.0 * wp.randf(state) - 1.0) * max_rad
    v = v * _active(prob, state)
    angle = wp.length(v)
    k = 0.5  # sin(a/2)/a, with its limit 1/2 at a -> 0
    if angle > 1.0e-8:
        k = wp.sin(0.5 * angle) / angle
    out[e, 0] = v[0] * k
    out[e, 1] = v[1] * k
    out[e, 2] = v[2] * k
    out[e, 3] = wp.cos(0.5 * angle)


def sample_shake_quat(cfg: ShakeCfg, out: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """Write per-env camera-shake rotations into ``out (N, 4)`` xyzw (identity where inactive) and return it.

    Rotation vector: each camera axis uniform in ``[-max_deg, max_deg]`` (one Warp launch, seeded from ``generator``).
    """
    if out.dim() != 2 or out.shape[1] != 4 or out.dtype != torch.float32 or not out.is_contiguous():
        raise ValueError(f"out must be a contiguous float32 (N, 4) tensor, got {out.dtype} {tuple(out.shape)}")
    n = out.shape[0]
    if cfg.prob <= 0.0 or cfg.max_deg <= 0.0:
        out.zero_()
        out[:, 3] = 1.0
        return out
    wp.launch(
        shake_quat_kernel,
        dim=n,
        device=wp.device_from_torch(out.device),
        stream=warp_stream(out.device),
        inputs=[warp_seed(out.device, generator), cfg.prob, math.radians(cfg.max_deg), wp.from_torch(out)],
    )
    return out


def sample_latency(
    cfg: LatencyCfg,
    base_latency: int,
    env_ids: torch.Tensor,
    out: torch.Tensor,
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

"""Configuration dataclasses of the estimator and the observation dimensions it is built for."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields

import torch
from tensordict import TensorDict

#: Observation sets (keys of rsl-rl's ``obs_groups``) the estimator reads, each mapped to exactly one env group.
ESTIMATOR_SETS_VISION = (
    "estimator_history",
    "estimator_depth",
    "estimator_explicit",
    "estimator_height_scan",
    "estimator_foot_scan",
    "estimator_next_obs",
)
ESTIMATOR_SETS_BLIND = ("estimator_history", "estimator_explicit", "estimator_next_obs")

#: Default mapping of estimator sets to the env groups of docs/ARCHITECTURE.md.
DEFAULT_ESTIMATOR_GROUPS = {
    "estimator_history": "proprio_history",
    "estimator_depth": "depth",
    "estimator_explicit": "est_explicit",
    "estimator_height_scan": "est_height_scan",
    "estimator_foot_scan": "est_foot_scan",
    "estimator_next_obs": "policy",
}

MEMORY_KINDS = ("tokens", "none", "gru")


@dataclass
class EstimatorCfg:
    """Architecture of the estimator; the variants of ``learning.variants`` differ only in these fields."""

    use_vision: bool = True
    """False: proprioceptive-only estimator (``blind``), no depth, no height/foot-scan heads."""
    memory: str = "tokens"
    """"tokens": memory transformer with carried memory tokens; "none": plain transformer; "gru": plain
    transformer followed by a GRU whose hidden state is the recurrent state."""
    fused_kinesthetic: bool = False
    """True (``no_kin``): e_hat, z and o_hat_{t+1} come from the fused visual-proprioceptive representation."""
    explicit_dim: int = 11
    """Leading entries of the explicit target group that are estimated (11: velocity + foot forces, 3: velocity)."""
    latent_dim: int = 20
    kin_hidden_dims: tuple[int, ...] = (256, 128)
    fused_kin_hidden_dims: tuple[int, ...] = (128,)
    decoder_hidden_dims: tuple[int, ...] = (64,)
    token_dim: int = 32
    proprio_token_hidden_dims: tuple[int, ...] = (128,)
    cnn_channels: tuple[int, ...] = (16, 32, 32)
    visual_grid: tuple[int, int] = (4, 4)
    """Spatial map (rows, cols) the CNN output is pooled to; rows * cols visual tokens."""
    num_memory_tokens: int = 3
    transformer_layers: int = 2
    transformer_heads: int = 1
    transformer_ff_dim: int = 128
    gru_hidden_dim: int = 64
    head_hidden_dim: int = 64
    height_latent_dim: int = 12
    foot_latent_dim: int = 8

    def __post_init__(self) -> None:
        if self.memory not in MEMORY_KINDS:
            raise ValueError(f"EstimatorCfg.memory must be one of {MEMORY_KINDS}, got '{self.memory}'")
        if not self.use_vision and (self.memory != "none" or self.fused_kinesthetic):
            raise ValueError("EstimatorCfg: use_vision=False requires memory='none' and fused_kinesthetic=False")
        for name in (
            "kin_hidden_dims",
            "fused_kin_hidden_dims",
            "decoder_hidden_dims",
            "proprio_token_hidden_dims",
            "cnn_channels",
            "visual_grid",
        ):
            setattr(self, name, tuple(getattr(self, name)))

    @property
    def num_visual_tokens(self) -> int:
        return self.visual_grid[0] * self.visual_grid[1]

    @property
    def feature_dim(self) -> int:
        """Width of the estimator features fed to the actor: [e_hat, z] (+ [z_s, z_F] with vision)."""
        dim = self.explicit_dim + self.latent_dim
        if self.use_vision:
            dim += self.height_latent_dim + self.foot_latent_dim
        return dim

    @property
    def required_sets(self) -> tuple[str, ...]:
        return ESTIMATOR_SETS_VISION if self.use_vision else ESTIMATOR_SETS_BLIND

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> EstimatorCfg:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise KeyError(f"EstimatorCfg: unknown field(s) {sorted(unknown)}")
        return cls(**d)


@dataclass
class EstimatorLossCfg:
    """Relative weights of the estimator loss terms (each term is a mean over its elements)."""

    kl: float = 1.0
    explicit: float = 1.0
    next_obs: float = 1.0
    height_scan: float = 1.0
    foot_scan: float = 1.0


PRECISIONS = {"float32": None, "bfloat16": torch.bfloat16}
"""``EstimatorTrainCfg.precision`` -> autocast dtype (None: no autocast)."""

COMPILE_SCOPES = ("none", "step", "sequence")
"""Values of ``EstimatorTrainCfg.compile_scope``."""


@dataclass
class EstimatorTrainCfg:
    """Estimator optimisation (separate optimizer, truncated BPTT over each rollout segment).

    The schedule (``num_learning_epochs`` x ``num_mini_batches`` gradient steps per rollout) is part of the method:
    every acceleration preset (:mod:`learning.acceleration.config`) trains with the same one. Its default is chosen
    by learning per wall-clock second (estimator losses and terrain levels at equal training time,
    ``scripts/benchmark_parity.py schedule``), not by speed alone: docs/TRAINING.md, "Speed".
    """

    learning_rate: float = 1e-3
    num_learning_epochs: int = 1
    """Passes over each rollout. 1 x 4 mini-batches = 4 gradient steps per iteration: the schedule of the fastest
    measured training runs (docs/PERFORMANCE.md), the default since the fast path became the default; the earlier
    default 5 x 4 (PPO's schedule) and other candidates are compared in docs/TRAINING.md, "Speed"."""
    num_mini_batches: int = 4
    """Mini-batches over environments; each mini-batch runs whole segments (num_steps_per_env steps)."""
    max_grad_norm: float = 1.0
    depth_dtype: str = "float16"
    """Storage dtype of depth in the estimator rollout: "float16" (default, 2 B/px) or "uint8" (1 B/px, 1/255
    quantisation of the [0, 1] depth) or "float32"."""
    loss: EstimatorLossCfg = field(default_factory=EstimatorLossCfg)
    compile_scope: str = "none"
    """What of the update ``torch.compile`` takes (the rollout's inference path stays eager): "none"; "step": the
    visuospatial step (memory transformer) that the truncated BPTT runs once per rollout step, fewer and fused
    kernels within a step (about 24 s of compilation on an H100 at the first update); "sequence": the whole segment
    after the depth CNN (``Estimator.forward_tokens``: proprio tokens, the T steps unrolled, heads, kinesthetic
    module) as one graph, fused across steps and with one backward graph (about 130 s of compilation on an H100;
    4096-env update 0.45 s instead of 0.49 s with "step")."""
    precision: str = "float32"
    """Compute dtype of the update's forward pass: "float32" or "bfloat16" (``torch.autocast``: matmuls,
    convolutions and attention in bfloat16; parameters, gradients, Adam state and the loss stay float32, so no loss
    scaling is needed). The rollout's inference path stays float32."""
    cuda_graph: bool = False
    """Run each gradient step (forward over the segments, loss, backward, clipping, Adam) through static buffers
    and, on CUDA, as one captured CUDA graph (:class:`learning.acceleration.graphed_step.GraphedGradStep`): the
    eager step is bound by thousands of small kernel launches. Single process; not with ``compile_scope``. On a
    CPU device the same static-buffer step runs eagerly."""
    overlap: bool = False
    """Run the update in the background while the env collects the next rollout
    (:class:`learning.acceleration.overlap.OverlappedEstimatorUpdate`): a learner copy trains on rollout i during
    rollout i+1, so the policy acts with estimator weights one update behind; a second rollout buffer is allocated.
    Single process only."""
    overlap_priority: bool = False
    """With ``overlap`` on CUDA: the main thread's torch and Warp work (the rollout) moves to a high-priority CUDA
    stream, so the GPU's block scheduler runs the rollout's kernels ahead of the background update's instead of
    queueing them behind (off by default until a GPU run has measured it)."""

    def __post_init__(self) -> None:
        if isinstance(self.loss, dict):
            self.loss = EstimatorLossCfg(**self.loss)
        if self.depth_dtype not in ("float16", "uint8", "float32"):
            raise ValueError(f"EstimatorTrainCfg.depth_dtype must be float16/uint8/float32, got '{self.depth_dtype}'")
        if self.compile_scope not in COMPILE_SCOPES:
            raise ValueError(
                f"EstimatorTrainCfg.compile_scope must be one of {COMPILE_SCOPES}, got '{self.compile_scope}'"
            )
        if self.precision not in PRECISIONS:
            raise ValueError(f"EstimatorTrainCfg.precision must be one of {sorted(PRECISIONS)}, got '{self.precision}'")
        for name in ("cuda_graph", "overlap", "overlap_priority"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"EstimatorTrainCfg.{name} must be a bool, got {getattr(self, name)!r}")
        if self.cuda_graph and self.compile_scope != "none":
            raise ValueError(
                "EstimatorTrainCfg.cuda_graph and compile_scope are exclusive (got compile_scope="
                f"'{self.compile_scope}')"
            )
        for name in ("num_learning_epochs", "num_mini_batches"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"EstimatorTrainCfg.{name} must be an int >= 1, got {value!r}")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class EstimatorDims:
    """Observation dimensions the estimator is built for (read from the env's observations)."""

    obs_dim: int
    history_len: int
    explicit_group_dim: int
    depth_shape: tuple[int, int, int] | None = None
    height_scan_dim: int = 0
    foot_scan_dim: int = 0

    @classmethod
    def from_obs(cls, obs: TensorDict, obs_groups: dict[str, list[str]], cfg: EstimatorCfg) -> EstimatorDims:
        """Read the dims from ``obs`` through the estimator sets of ``obs_groups``.

        Raises:
            KeyError: a required estimator set is missing from ``obs_groups``.
            ValueError: a set does not map to exactly one group or a group has the wrong rank.
        """
        groups = {}
        for set_name in cfg.required_sets:
            if set_name not in obs_groups:
                raise KeyError(
                    f"obs_groups is missing the estimator set '{set_name}' (e.g. "
                    f"['{DEFAULT_ESTIMATOR_GROUPS[set_name]}'])"
                )
            if len(obs_groups[set_name]) != 1:
                raise ValueError(f"obs_groups['{set_name}'] must name exactly one group, got {obs_groups[set_name]}")
            groups[set_name] = obs_groups[set_name][0]

        def shape(set_name: str, rank: int) -> tuple[int, ...]:
            s = tuple(obs[groups[set_name]].shape[1:])
            if len(s) != rank:
                raise ValueError(
                    f"obs group '{groups[set_name]}' (set '{set_name}') must have {rank} non-batch dims, got shape {s}"
                )
            return s

        hist_len, obs_dim = shape("estimator_history", 2)
        (next_dim,) = shape("estimator_next_obs", 1)
        if next_dim != obs_dim:
            raise ValueError(
                f"obs group '{groups['estimator_next_obs']}' width {next_dim} != history step width "
                f"{obs_dim} of '{groups['estimator_history']}'"
            )
        (explicit_dim,) = shape("estimator_explicit", 1)
        if cfg.explicit_dim > explicit_dim:
            raise ValueError(
                f"EstimatorCfg.explicit_dim {cfg.explicit_dim} > width {explicit_dim} of obs group "
                f"'{groups['estimator_explicit']}'"
            )
        dims = cls(obs_dim=obs_dim, history_len=hist_len, explicit_group_dim=explicit_dim)
        if cfg.use_vision:
            dims.depth_shape = shape("estimator_depth", 3)  # type: ignore[assignment]
            (dims.height_scan_dim,) = shape("estimator_height_scan", 1)
            (dims.foot_scan_dim,) = shape("estimator_foot_scan", 1)
        return dims

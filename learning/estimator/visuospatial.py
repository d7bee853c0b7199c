"""Visuospatial module: proprio + depth tokens, memory transformer (or plain transformer / + GRU), scan heads."""

from __future__ import annotations

import torch
import torch.nn as nn
from rsl_rl.modules import MLP

from learning.estimator.config import EstimatorCfg, EstimatorDims
from learning.estimator.memory_transformer import MemoryTransformer


class DepthTokenizer(nn.Module):
    """CNN ``depth (B, C, H, W) -> visual tokens (B, rows * cols, d)``.

    Three stride-2 convolutions followed by adaptive average pooling to a ``rows x cols`` map, so any resolution
    (64x48, 87x58, ...) gives the same number of tokens; each map cell is projected to one token.
    """

    def __init__(self, in_channels: int, channels: tuple[int, ...], grid: tuple[int, int], d: int) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c_in = in_channels
        for i, c in enumerate(channels):
            k = 5 if i == 0 else 3
            layers += [nn.Conv2d(c_in, c, k, stride=2, padding=k // 2), nn.ELU()]
            c_in = c
        layers.append(nn.AdaptiveAvgPool2d(grid))
        self.conv = nn.Sequential(*layers)
        self.proj = nn.Linear(c_in, d)

    def forward(self, depth: torch.Tensor) -> torch.Tensor:
        return self.proj(self.conv(depth).flatten(2).transpose(1, 2))


class VisuospatialModule(nn.Module):
    """Tokenise (normalised o^H, depth), run the transformer step and the height/foot-scan bottleneck heads.

    The fused representation is ``[proprio_out (d), mean(visual_out) (d)]`` (2d), or the GRU output for
    ``memory == "gru"``. Recurrent state: memory tokens ``(B, M, d)`` ("tokens"), GRU hidden ``(B, H)`` ("gru"),
    ``None`` ("none").
    """

    def __init__(self, cfg: EstimatorCfg, dims: EstimatorDims) -> None:
        super().__init__()
        if dims.depth_shape is None:
            raise ValueError("VisuospatialModule needs EstimatorDims.depth_shape")
        d = cfg.token_dim
        self.memory_kind = cfg.memory
        self.proprio_encoder = MLP(dims.history_len * dims.obs_dim, d, cfg.proprio_token_hidden_dims, "elu")
        self.depth_encoder = DepthTokenizer(dims.depth_shape[0], cfg.cnn_channels, cfg.visual_grid, d)
        num_memory = cfg.num_memory_tokens if cfg.memory == "tokens" else 0
        self.transformer = MemoryTransformer(
            d, cfg.num_visual_tokens, num_memory, cfg.transformer_layers, cfg.transformer_heads, cfg.transformer_ff_dim
        )
        if cfg.memory == "gru":
            self.gru = nn.GRU(2 * d, cfg.gru_hidden_dim)
            self.fused_dim = cfg.gru_hidden_dim
        else:
            self.fused_dim = 2 * d
        h = [cfg.head_hidden_dim]
        self.height_encoder = MLP(self.fused_dim, cfg.height_latent_dim, h, "elu")
        self.height_decoder = MLP(cfg.height_latent_dim, dims.height_scan_dim, h, "elu")
        self.foot_encoder = MLP(self.fused_dim, cfg.foot_latent_dim, h, "elu")
        self.foot_decoder = MLP(cfg.foot_latent_dim, dims.foot_scan_dim, h, "elu")
        self._state_shape: tuple[int, ...] | None = {
            "tokens": (num_memory, d),
            "gru": (cfg.gru_hidden_dim,),
            "none": None,
        }[cfg.memory]

    @property
    def state_shape(self) -> tuple[int, ...] | None:
        return self._state_shape

    def initial_state(self, batch: int) -> torch.Tensor | None:
        """State at episode start: learned memory tokens (B, M, d), zero GRU hidden (B, H) or None."""
        if self.memory_kind == "tokens":
            return self.transformer.initial_memory.expand(batch, -1, -1).clone()
        if self.memory_kind == "gru":
            return self.gru.weight_hh_l0.new_zeros(batch, self.gru.hidden_size)
        return None

    def reset_state(self, state: torch.Tensor | None, dones: torch.Tensor) -> torch.Tensor | None:
        """Replace the state of envs with ``dones (B,)`` != 0 by the initial state (no host sync)."""
        if state is None:
            return None
        mask = (dones != 0).view(-1, *([1] * (state.dim() - 1)))
        if self.memory_kind == "tokens":
            return torch.where(mask, self.transformer.initial_memory.to(state.dtype), state)
        return torch.where(mask, torch.zeros_like(state), state)

    def step(
        self, proprio: torch.Tensor, visual: torch.Tensor, state: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """One time step: ``(proprio (B, d), visual (B, V, d), state)`` -> ``(fused (B, fused_dim), new_state)``."""
        memory = state if self.memory_kind == "tokens" else None
        p_out, v_out, m_out = self.transformer(proprio, visual, memory)
        fused = torch.cat([p_out, v_out.mean(dim=1)], dim=-1)
        if self.memory_kind == "tokens":
            return fused, m_out
        if self.memory_kind == "gru":
            out, h = self.gru(fused.unsqueeze(0), state.unsqueeze(0))  # type: ignore[union-attr]
            return out[0], h[0]
        return fused, None

    def encode_heads(self, fused: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``fused (B, F)`` -> bottleneck latents ``(z_s (B, 12), z_F (B, 8))``."""
        return self.height_encoder(fused), self.foot_encoder(fused)

    def decode_heads(self, z_s: torch.Tensor, z_f: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Latents -> ``(s_hat (B, P), F_hat (B, 4K))``."""
        return self.height_decoder(z_s), self.foot_decoder(z_f)

"""Memory transformer over [proprio token, visual tokens, memory tokens]."""

from __future__ import annotations

import torch
import torch.nn as nn


class MemoryTransformer(nn.Module):
    """Pre-norm transformer encoder over ``1 + V + M`` tokens of width ``d``.

    Learned position/type embeddings are added to the input tokens. With ``num_memory > 0`` the last ``M`` output
    tokens are the updated memory (layer-normalised so that carrying them for many steps stays bounded) and
    ``initial_memory`` holds the learned tokens used at episode start.
    """

    def __init__(self, d: int, num_visual: int, num_memory: int, num_layers: int, num_heads: int, ff_dim: int) -> None:
        super().__init__()
        self.num_visual = num_visual
        self.num_memory = num_memory
        n_tokens = 1 + num_visual + num_memory
        self.pos_embedding = nn.Parameter(torch.randn(1, n_tokens, d) * 0.02)
        layer = nn.TransformerEncoderLayer(
            d, num_heads, dim_feedforward=ff_dim, dropout=0.0, activation="gelu", batch_first=True, norm_first=True
        )
        self.encoder = nn.TransformerEncoder(layer, num_layers, enable_nested_tensor=False)
        self.out_norm = nn.LayerNorm(d)
        if num_memory > 0:
            self.initial_memory = nn.Parameter(torch.randn(1, num_memory, d) * 0.1)
            self.memory_norm = nn.LayerNorm(d)

    def forward(
        self, proprio: torch.Tensor, visual: torch.Tensor, memory: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """``proprio (B, d)``, ``visual (B, V, d)``, ``memory (B, M, d)`` ->
        ``(proprio_out (B, d), visual_out (B, V, d), memory_out (B, M, d) | None)``."""
        tokens = [proprio.unsqueeze(1), visual]
        if self.num_memory > 0:
            if memory is None:
                raise ValueError("MemoryTransformer: memory tokens (B, M, d) are required when num_memory > 0")
            tokens.append(memory)
        x = self.encoder(torch.cat(tokens, dim=1) + self.pos_embedding)
        proprio_out = self.out_norm(x[:, 0])
        visual_out = self.out_norm(x[:, 1 : 1 + self.num_visual])
        memory_out = self.memory_norm(x[:, 1 + self.num_visual :]) if self.num_memory > 0 else None
        return proprio_out, visual_out, memory_out

"""Memory transformer over [proprio token, visual tokens, memory tokens]."""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F


def pre_norm_layer(layer: nn.TransformerEncoderLayer, x: torch.Tensor) -> torch.Tensor:
    """``layer(x)`` for a pre-norm, GELU, dropout-free ``batch_first`` layer, ``x (B, S, d)``, in a dozen ops.

    Same parameters and result as ``nn.TransformerEncoderLayer.forward``, without its per-call checks and the
    generic multi-head-attention path: the estimator's update runs it 24 steps x 2 layers per mini-batch, so every
    op it saves is saved 48 times (and again in the backward pass).
    """
    B, S, d = x.shape
    attn = layer.self_attn
    heads = attn.num_heads
    h = F.layer_norm(x, (d,), layer.norm1.weight, layer.norm1.bias, layer.norm1.eps)
    q, k, v = (
        F.linear(h, attn.in_proj_weight, attn.in_proj_bias).view(B, S, 3, heads, d // heads).permute(2, 0, 3, 1, 4)
    )
    a = F.scaled_dot_product_attention(q, k, v).transpose(1, 2).reshape(B, S, d)
    x = x + F.linear(a, attn.out_proj.weight, attn.out_proj.bias)
    h = F.layer_norm(x, (d,), layer.norm2.weight, layer.norm2.bias, layer.norm2.eps)
    return x + layer.linear2(F.gelu(layer.linear1(h)))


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
        x = torch.cat(tokens, dim=1) + self.pos_embedding
        for layer in self.encoder.layers:
            x = pre_norm_layer(layer, x)
        proprio_out = self.out_norm(x[:, 0])
        visual_out = self.out_norm(x[:, 1 : 1 + self.num_visual])
        memory_out = self.memory_norm(x[:, 1 + self.num_visual :]) if self.num_memory > 0 else None
        return proprio_out, visual_out, memory_out

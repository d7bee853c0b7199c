"""Kinesthetic module: explicit state estimate and a VAE latent whose decoder predicts the next observation."""

from __future__ import annotations

import torch
import torch.nn as nn
from rsl_rl.modules import MLP


class KinestheticModule(nn.Module):
    """MLP encoder ``x (B, in_dim) -> e_hat (B, E), z_mu (B, Z), z_logvar (B, Z)`` and decoder ``z -> o_hat_{t+1}``.

    In the ``kivi`` variant ``x`` is the flattened normalised history o^H (B, 10 * 45); in ``no_kin`` it is the fused
    visual-proprioceptive representation.
    """

    def __init__(
        self,
        in_dim: int,
        hidden_dims: tuple[int, ...],
        explicit_dim: int,
        latent_dim: int,
        decoder_hidden_dims: tuple[int, ...],
        next_obs_dim: int,
        activation: str = "elu",
    ) -> None:
        super().__init__()
        self.explicit_dim = explicit_dim
        self.latent_dim = latent_dim
        self.encoder = MLP(in_dim, explicit_dim + 2 * latent_dim, hidden_dims, activation)
        self.decoder = MLP(latent_dim, next_obs_dim, decoder_hidden_dims, activation)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``x (B, in_dim)`` -> ``(e_hat (B, E), z_mu (B, Z), z_logvar (B, Z))``; log-variance clamped to [-10, 5]."""
        e_hat, mu, logvar = self.encoder(x).split([self.explicit_dim, self.latent_dim, self.latent_dim], dim=-1)
        return e_hat, mu, logvar.clamp(-10.0, 5.0)

    def decode(self, mu: torch.Tensor, logvar: torch.Tensor, sample: bool) -> torch.Tensor:
        """Predict o_{t+1} (B, D) from the reparameterised sample (``sample``) or from the mean."""
        z = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar) if sample else mu
        return self.decoder(z)

"""Estimator loss: KL + MSE(e_hat, e) + masked MSE(o_hat_{t+1}, o_{t+1}) + L1(s_hat, s) + L1(F_hat, F)."""

from __future__ import annotations

import torch

from learning.estimator.config import EstimatorLossCfg
from sim.newton_env.observation_layout import EXPLICIT

_VELOCITY = EXPLICIT.slice("lin_vel")  # the base velocity's columns of the explicit target e_t


def kl_standard_normal(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """KL(N(mu, exp(logvar)) || N(0, I)) per element ``(..., Z)`` (mean over latent dims gives the loss term)."""
    return 0.5 * (mu.square() + logvar.exp() - 1.0 - logvar)


def estimator_loss(
    out: dict[str, torch.Tensor], targets: dict[str, torch.Tensor], weights: EstimatorLossCfg
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Weighted estimator loss.

    Args:
        out: estimator outputs ``(T, B, ...)`` (see :class:`learning.estimator.estimator.Estimator`).
        targets: ``explicit (T, B, E)``, ``next_obs (T, B, D)``, ``next_valid (T, B)`` (0 where the step ended the
            episode, so o_{t+1} is a reset observation), and with vision ``height_scan (T, B, P)``,
            ``foot_scan (T, B, 4K)``.
        weights: relative weights.

    Returns:
        ``(total, terms)``; ``terms`` holds the unweighted ``kl``, ``explicit``, ``next_obs``, ``height_scan``,
        ``foot_scan`` (vision only) and the diagnostic ``velocity_mse`` (the ``lin_vel`` entries of e_t,
        ``sim.newton_env.observation_layout.EXPLICIT``).
    """
    e = targets["explicit"][..., : out["e_hat"].shape[-1]]
    terms = {
        "kl": kl_standard_normal(out["z_mu"], out["z_logvar"]).mean(),
        "explicit": (out["e_hat"] - e).square().mean(),
    }
    valid = targets["next_valid"].to(out["o_next_hat"].dtype)
    per_step = (out["o_next_hat"] - targets["next_obs"]).square().mean(dim=-1)
    terms["next_obs"] = (per_step * valid).sum() / valid.sum().clamp_min(1.0)
    total = weights.kl * terms["kl"] + weights.explicit * terms["explicit"] + weights.next_obs * terms["next_obs"]
    if "s_hat" in out:
        terms["height_scan"] = (out["s_hat"] - targets["height_scan"]).abs().mean()
        terms["foot_scan"] = (out["f_hat"] - targets["foot_scan"]).abs().mean()
        total = total + weights.height_scan * terms["height_scan"] + weights.foot_scan * terms["foot_scan"]
    with torch.no_grad():
        terms["velocity_mse"] = (out["e_hat"][..., _VELOCITY] - e[..., _VELOCITY]).square().mean()
    return total, terms

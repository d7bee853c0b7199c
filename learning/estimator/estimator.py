"""The estimator: kinesthetic + visuospatial modules, run over sequences with a per-env recurrent state."""

from __future__ import annotations

import torch
import torch.nn as nn

from learning.acceleration.in_place_normalization import InPlaceEmpiricalNormalization
from learning.estimator.config import EstimatorCfg, EstimatorDims
from learning.estimator.kinesthetic import KinestheticModule
from learning.estimator.visuospatial import VisuospatialModule


def new_frame_mask(depth: torch.Tensor) -> torch.Tensor:
    """``(T, B)`` bool: where a segment's depth input ``(T, B, C, H, W)`` differs from the step before (every env's
    step 0 counts as new)."""
    T, B = depth.shape[:2]
    new = torch.ones(T, B, dtype=torch.bool, device=depth.device)
    new[1:] = (depth[1:] != depth[:-1]).flatten(2).any(dim=2)
    return new


def frame_sources(new: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``new (T, B)`` (:func:`new_frame_mask`) -> ``(distinct (K,), source (T * B,))`` flat ``t * B + b`` indices:
    the K steps whose frames are new, and for every step the distinct step it repeats."""
    T, B = new.shape
    steps = torch.arange(T, device=new.device).view(T, 1).expand(T, B)
    last_new = torch.where(new, steps, 0).cummax(dim=0).values  # latest t' <= t whose frame was new
    source = (last_new * B + torch.arange(B, device=new.device)).flatten()
    return new.flatten().nonzero().squeeze(1), source


def distinct_frame_index(new: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``new (T, B)`` -> ``(distinct (K,), index (T * B,))``: the flat steps whose frames are new, and for every step
    the row of its frame among those K (``encoded[index]`` spreads K encoded frames over the T * B steps)."""
    distinct, source = frame_sources(new)
    position = torch.empty(new.numel(), dtype=torch.long, device=new.device)
    position[distinct] = torch.arange(distinct.numel(), device=new.device)
    return distinct, position[source]


def encode_distinct_frames(encoder: nn.Module, depth: torch.Tensor) -> torch.Tensor:
    """``encoder`` over ``depth (T, B, C, H, W)`` evaluated once per distinct frame, gathered back to ``(T * B, ...)``.

    Equal to ``encoder(depth.reshape(T * B, C, H, W))`` (the gather's backward sums the gradients of the repeats);
    at 10 Hz depth and a 50 Hz policy it runs the CNN on about a fifth of the frames.
    """
    T, B = depth.shape[:2]
    distinct, index = distinct_frame_index(new_frame_mask(depth))
    return encoder(depth.reshape(T * B, *depth.shape[2:])[distinct])[index]


class Estimator(nn.Module):
    """Maps ``o^H (.., L, D)`` (+ ``depth (.., C, H, W)`` and a recurrent state) to the actor features.

    Outputs of :meth:`forward_sequence` (all ``(T, B, ...)``):
      ``e_hat (E)``, ``z_mu (Z)``, ``z_logvar (Z)``, ``o_next_hat (D)`` (decoded from a reparameterised sample in
      train mode, from the mean in eval mode) and with vision ``z_s (12)``, ``z_f (8)``, ``s_hat (P)``, ``f_hat (4K)``.
    Actor features: ``[e_hat, z_mu]`` (+ ``[z_s, z_f]``), width ``cfg.feature_dim`` (96 - 45 = 51 for kivi).
    The history is normalised by a running normaliser (updated by the algorithm from rollout data).
    """

    def __init__(self, cfg: EstimatorCfg, dims: EstimatorDims) -> None:
        super().__init__()
        self.cfg = cfg
        self.dims = dims
        self.history_normalizer = InPlaceEmpiricalNormalization(dims.obs_dim)  # read in place by captured graphs
        hist_dim = dims.history_len * dims.obs_dim
        self.visuospatial = VisuospatialModule(cfg, dims) if cfg.use_vision else None
        if cfg.fused_kinesthetic:
            kin_in, kin_hidden = self.visuospatial.fused_dim, cfg.fused_kin_hidden_dims  # type: ignore[union-attr]
        else:
            kin_in, kin_hidden = hist_dim, cfg.kin_hidden_dims
        self.kinesthetic = KinestheticModule(
            kin_in, kin_hidden, cfg.explicit_dim, cfg.latent_dim, cfg.decoder_hidden_dims, dims.obs_dim
        )

    @property
    def feature_dim(self) -> int:
        return self.cfg.feature_dim

    @property
    def state_shape(self) -> tuple[int, ...] | None:
        """Per-env recurrent state shape (memory tokens (3, 32), GRU hidden (64,)) or None if stateless."""
        return self.visuospatial.state_shape if self.visuospatial is not None else None

    def initial_state(self, batch: int) -> torch.Tensor | None:
        return self.visuospatial.initial_state(batch) if self.visuospatial is not None else None

    def reset_state(self, state: torch.Tensor | None, dones: torch.Tensor) -> torch.Tensor | None:
        """Reset the state of envs with ``dones (B,)`` != 0 to the (learned) initial state."""
        return self.visuospatial.reset_state(state, dones) if self.visuospatial is not None else None

    def forward_sequence(
        self,
        history: torch.Tensor,
        depth: torch.Tensor | None,
        state: torch.Tensor | None,
        dones: torch.Tensor | None = None,
        decode: bool = True,
        step_fn=None,
        tokens_fn=None,
    ) -> tuple[dict[str, torch.Tensor], torch.Tensor | None]:
        """Run ``T`` steps for ``B`` envs.

        Args:
            history: ``(T, B, L, D)`` raw o^H.
            depth: ``(T, B, C, H, W)`` depth in [0, 1] (float), None for blind.
            state: ``(B, *state_shape)`` state before step 0, None if stateless.
            dones: ``(T, B)``; where ``dones[t]`` != 0 the state is reset after step ``t``.
            decode: also compute the decoder outputs (o_next_hat, s_hat, f_hat) needed for the loss.
            step_fn: replaces ``visuospatial.step`` in the loop over steps (e.g. its ``torch.compile``-d version).
            tokens_fn: replaces :meth:`forward_tokens` (e.g. its ``torch.compile``-d version).

        Returns:
            ``(outputs, state after the last step)``; outputs are ``(T, B, ...)``.
        """
        T, B = history.shape[:2]
        h = self.history_normalizer(history).reshape(T * B, -1)
        visual = None
        if self.visuospatial is not None:
            if depth is None:
                raise ValueError("Estimator with use_vision=True needs depth (T, B, C, H, W)")
            encoder = self.visuospatial.depth_encoder
            if T > 1:  # a segment: encode each distinct frame once (depth arrives at 10 Hz, the policy runs at 50)
                visual = encode_distinct_frames(encoder, depth)
            else:
                visual = encoder(depth.reshape(T * B, *depth.shape[2:]))
        return (tokens_fn or self.forward_tokens)(h, visual, state, dones, T, decode, step_fn)

    def forward_tokens(
        self,
        h: torch.Tensor,
        visual: torch.Tensor | None,
        state: torch.Tensor | None,
        dones: torch.Tensor | None,
        T: int,
        decode: bool = True,
        step_fn=None,
    ) -> tuple[dict[str, torch.Tensor], torch.Tensor | None]:
        """Everything of :meth:`forward_sequence` after the depth CNN: ``h (T * B, L * D)`` normalised history,
        ``visual (T * B, V, d)`` visual tokens (None for blind) -> ``(outputs (T, B, ...), state)``.

        Free of data-dependent shapes, so ``torch.compile`` takes the whole segment as one graph (the ``T``
        transformer steps unrolled).
        """
        B = h.shape[0] // T
        out: dict[str, torch.Tensor] = {}
        kin_in = h
        if self.visuospatial is not None:
            vs = self.visuospatial
            proprio = vs.proprio_encoder(h)
            if vs.state_shape is None:  # stateless transformer: all steps at once
                fused, _ = vs.step(proprio, visual, None)
            else:
                proprio = proprio.view(T, B, *proprio.shape[1:])
                visual = visual.view(T, B, *visual.shape[1:])
                steps = []
                step = step_fn or vs.step
                for t in range(T):
                    fused_t, state = step(proprio[t], visual[t], state)
                    steps.append(fused_t)
                    if dones is not None:
                        state = vs.reset_state(state, dones[t])
                fused = torch.stack(steps).flatten(0, 1)
            out["z_s"], out["z_f"] = vs.encode_heads(fused)
            if decode:
                out["s_hat"], out["f_hat"] = vs.decode_heads(out["z_s"], out["z_f"])
            if self.cfg.fused_kinesthetic:
                kin_in = fused
        out["e_hat"], out["z_mu"], out["z_logvar"] = self.kinesthetic(kin_in)
        if decode:
            out["o_next_hat"] = self.kinesthetic.decode(out["z_mu"], out["z_logvar"], sample=self.training)
        return {k: v.view(T, B, *v.shape[1:]) for k, v in out.items()}, state

    def features(self, out: dict[str, torch.Tensor]) -> torch.Tensor:
        """Actor features ``(..., feature_dim)`` = [e_hat, z_mu(, z_s, z_f)] (z mean, never the sample)."""
        parts = [out["e_hat"], out["z_mu"]]
        if self.visuospatial is not None:
            parts += [out["z_s"], out["z_f"]]
        return torch.cat(parts, dim=-1)

    def step(
        self, history: torch.Tensor, depth: torch.Tensor | None, state: torch.Tensor | None
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """One step for the policy: ``history (B, L, D)``, ``depth (B, C, H, W)`` -> ``(features (B, F), state)``."""
        out, state = self.forward_sequence(
            history.unsqueeze(0), depth.unsqueeze(0) if depth is not None else None, state, decode=False
        )
        return self.features(out)[0], state

    def update_normalization(self, history: torch.Tensor) -> None:
        """Update the history normaliser from ``history (..., D)`` (no-op in eval mode)."""
        self.history_normalizer.update(history.reshape(-1, history.shape[-1]))

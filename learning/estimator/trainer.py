"""Estimator optimisation: separate optimizer, truncated BPTT over whole rollout segments."""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING

import torch
import torch.nn as nn

from learning.estimator.config import PRECISIONS, EstimatorTrainCfg
from learning.estimator.estimator import Estimator
from learning.estimator.losses import estimator_loss
from learning.estimator.rollout import EstimatorRollout

if TYPE_CHECKING:
    from learning.acceleration.graphed_step import GraphedGradStep


class EstimatorTrainer:
    """Trains an :class:`Estimator` on :class:`EstimatorRollout` data.

    Each mini-batch is a set of envs; the estimator is re-run over their full ``T``-step segments from the stored
    segment-start state, resetting the state where an episode ended, so a loss at step t+1 back-propagates into the
    memory written at step t (truncated at the segment start). With ``cfg.cuda_graph`` every gradient step runs
    through :class:`learning.acceleration.graphed_step.GraphedGradStep` (static buffers, one captured CUDA graph).
    """

    def __init__(
        self, estimator: Estimator, cfg: EstimatorTrainCfg, world_size: int = 1, grad_reduce_bucket_mb: float = 25
    ) -> None:
        self.estimator = estimator
        self.cfg = cfg
        self.world_size = world_size
        self.grad_reduce_bucket_mb = grad_reduce_bucket_mb
        if cfg.cuda_graph and world_size > 1:
            raise ValueError(
                "EstimatorTrainCfg.cuda_graph needs a single process (the gradient all-reduce of "
                "several processes is not captured)"
            )
        self.capturable = cfg.cuda_graph and next(estimator.parameters()).device.type == "cuda"
        self.optimizer = torch.optim.Adam(estimator.parameters(), lr=cfg.learning_rate, capturable=self.capturable)
        self.graphed: GraphedGradStep | None = None
        self.capture_lock = threading.Lock()
        """Held while a CUDA graph of the gradient step is captured. A capture flags torch's default CUDA generator
        as capturing for the whole process, so any draw from it on another thread (PPO's action sampling beside an
        overlapped update) fails with "Offset increment outside graph capture"; those draws hold this lock."""
        vs = estimator.visuospatial
        recurrent = vs is not None and vs.state_shape is not None
        self.step_fn = torch.compile(vs.step) if cfg.compile_scope == "step" and recurrent else None
        self.tokens_fn = torch.compile(estimator.forward_tokens) if cfg.compile_scope == "sequence" else None
        self.autocast_dtype = PRECISIONS[cfg.precision]

    def loss_on(self, batch: dict) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Forward one mini-batch of segments and return ``(total loss, terms)``; the loss is computed in float32
        (outputs of an autocast forward pass are cast back)."""
        return self.loss_of(
            lambda: self.estimator.forward_sequence(
                batch["history"],
                batch["depth"],
                batch["initial_state"],
                batch["dones"],
                decode=True,
                step_fn=self.step_fn,
                tokens_fn=self.tokens_fn,
            )[0],
            batch,
            batch["history"].device.type,
        )

    def loss_of(
        self, forward, targets: dict, device_type: str, cache_casts: bool = True
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """``(total loss, terms)`` of the outputs ``forward()`` returns, run under this trainer's autocast
        (``cache_casts=False`` inside a CUDA graph capture), cast back to float32 for the loss."""
        with torch.autocast(
            device_type,
            dtype=self.autocast_dtype or torch.float32,
            enabled=self.autocast_dtype is not None,
            cache_enabled=cache_casts,
        ):
            out = forward()
        if self.autocast_dtype is not None:
            out = {k: v.float() for k, v in out.items()}
        return estimator_loss(out, targets, self.cfg.loss)

    def update(self, rollout: EstimatorRollout) -> dict[str, float]:
        """Run ``num_learning_epochs`` x ``num_mini_batches`` gradient steps; return the mean loss terms."""
        n = rollout.num_envs
        num_mb = max(1, min(self.cfg.num_mini_batches, n))
        mb = n // num_mb
        device = rollout.history.device
        if self.cfg.cuda_graph:
            g = self.graphed
            if g is None or (g.T, g.N, g.B) != (rollout.num_steps, n, mb):
                # Imported here: learning.acceleration.graphed_step imports this package's modules (no import cycle).
                from learning.acceleration.graphed_step import GraphedGradStep

                self.graphed = g = GraphedGradStep(self, rollout, mb)
            g.begin_update(rollout)
        sums: dict[str, torch.Tensor] = {}
        count = 0
        for _ in range(self.cfg.num_learning_epochs):
            perm = torch.randperm(n, device=device)
            for i in range(num_mb):
                terms = self.grad_step(rollout, perm[i * mb : (i + 1) * mb])
                for k, v in terms.items():
                    sums[k] = sums.get(k, 0.0) + v
                count += 1
        return {k: float(v) / count for k, v in sums.items()}

    def grad_step(self, rollout: EstimatorRollout, env_ids: torch.Tensor) -> dict[str, torch.Tensor]:
        """One gradient step on the segments of ``env_ids (B,)``; returns the loss terms (detached, ``total`` too)."""
        if self.graphed is not None:
            return self.graphed.run(rollout, env_ids)
        total, terms = self.loss_on(rollout.mini_batch(env_ids))
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        if self.world_size > 1:
            from rsl_rl.utils import reduce_gradients_in_buckets

            reduce_gradients_in_buckets(self.estimator.parameters(), self.world_size, self.grad_reduce_bucket_mb)
        nn.utils.clip_grad_norm_(self.estimator.parameters(), self.cfg.max_grad_norm)
        self.optimizer.step()
        # Leave no stale gradients behind (PPO's grad-norm clipping iterates over the actor's parameters).
        self.optimizer.zero_grad(set_to_none=True)
        terms["total"] = total
        return {k: v.detach() for k, v in terms.items()}

    def load_optimizer_state(self, state_dict: dict) -> None:
        """Load a saved estimator optimizer state (from either kind of trainer: eager or ``cuda_graph``).

        Adam's ``capturable`` flag follows this trainer, not the checkpoint, and a captured gradient step is
        dropped (it refers to the replaced state tensors; the next update captures it again)."""
        self.optimizer.load_state_dict(state_dict)
        for group in self.optimizer.param_groups:
            group["capturable"] = self.capturable
            for p in group["params"]:
                st = self.optimizer.state.get(p)
                if st and "step" in st:  # capturable: a float32 tensor on the parameter's device; else on the CPU
                    st["step"] = st["step"].to(device=p.device if self.capturable else "cpu", dtype=torch.float32)
        self.graphed = None

"""The estimator's gradient step on static buffers, captured as one CUDA graph (``EstimatorTrainCfg.cuda_graph``).

The eager update is bound by kernel launches, not by arithmetic: the truncated BPTT runs the memory transformer
``T`` steps x 2 layers per mini-batch on small ``(B, 20, 32)`` token tensors, some thousands of kernels forward and
backward, each dispatched from Python. :class:`GraphedGradStep` copies a mini-batch into fixed buffers
(normalised history, targets, the segment's distinct depth frames padded to a fixed capacity and the index that
spreads them over the steps) and replays one captured CUDA graph for the forward pass, the loss, the backward
pass, gradient clipping and Adam. Captured once, after ``warmup_steps`` eager steps through the same buffers
(they initialise Adam's state, cuBLAS and the allocator); captured again, bigger, when a mini-batch brings more
distinct frames than the capacity holds. On a CPU device nothing is captured: the same buffers run eagerly (what
the CPU tests check against :meth:`EstimatorTrainer.update`'s plain path).
"""

from __future__ import annotations

import torch
import torch.nn as nn

from learning.acceleration.graph_reads import GraphReads
from learning.acceleration.graphed_call import capture_cuda_graph, off_the_legacy_stream
from learning.estimator.estimator import distinct_frame_index, new_frame_mask
from learning.estimator.rollout import EstimatorRollout

NAME = "the estimator's gradient step (EstimatorTrainCfg.cuda_graph; train without --estimator-cuda-graph)"

FRAME_CAPACITY_QUANTUM = 256
"""Distinct-frame capacity is rounded up to a multiple of this (and 10 % of headroom is added)."""


def frame_capacity_for(count: int, limit: int) -> int:
    """Capacity for ``count`` distinct frames: +10 %, rounded up to :data:`FRAME_CAPACITY_QUANTUM`, at most
    ``limit``."""
    want = int(count * 1.1) + 1
    return min(limit, -(-want // FRAME_CAPACITY_QUANTUM) * FRAME_CAPACITY_QUANTUM)


class GraphedGradStep:
    """One estimator gradient step over a mini-batch of ``batch_size`` whole segments, on static buffers.

    Args:
        trainer: the :class:`learning.estimator.trainer.EstimatorTrainer` (estimator, optimizer, cfg, autocast).
        rollout: a rollout of the shapes all later ones have (``T`` steps, ``N`` envs).
        batch_size: envs per mini-batch ``B``.
        warmup_steps: eager steps before the capture (CUDA only).

    Attributes:
        frame_capacity: distinct depth frames one step holds (0 for a blind estimator).
        captures: CUDA graphs captured so far (1 + the recaptures for a larger capacity).
    """

    def __init__(self, trainer, rollout: EstimatorRollout, batch_size: int, warmup_steps: int = 3) -> None:
        self.trainer = trainer
        est = trainer.estimator
        self.device = rollout.history.device
        self.use_graph = self.device.type == "cuda"
        self.warmup_steps = warmup_steps
        self.T, self.N, self.B = rollout.num_steps, rollout.num_envs, batch_size
        T, B = self.T, batch_size
        z = lambda *s, dtype=torch.float32: torch.zeros(*s, dtype=dtype, device=self.device)  # noqa: E731
        self.h = z(T * B, rollout.history.shape[2] * rollout.history.shape[3])
        self.batch: dict[str, torch.Tensor] = {
            "explicit": z(T, B, rollout.explicit.shape[-1]),
            "next_obs": z(T, B, rollout.next_obs.shape[-1]),
            "next_valid": z(T, B, dtype=torch.bool),
        }
        self.dones = z(T, B, dtype=torch.bool)
        self.state = z(B, *rollout.initial_state.shape[1:]) if rollout.initial_state is not None else None
        self.vision = est.visuospatial is not None
        if self.vision:
            self.batch["height_scan"] = z(T, B, rollout.height_scan.shape[-1])  # type: ignore[union-attr]
            self.batch["foot_scan"] = z(T, B, rollout.foot_scan.shape[-1])  # type: ignore[union-attr]
            self.frame_index = z(T * B, dtype=torch.long)
        self.frame_shape = tuple(rollout.depth.shape[2:]) if rollout.depth is not None else ()
        self.frame_capacity = 0
        self.frames: torch.Tensor | None = None
        self.steps = 0
        self.captures = 0
        self._graph: torch.cuda.CUDAGraph | None = None
        self._outputs: tuple[torch.Tensor, dict[str, torch.Tensor]] | None = None
        self._graph_grads: list[torch.Tensor] = []
        self._new: torch.Tensor | None = None
        self.reads = GraphReads({"optimizer": trainer.optimizer}, estimator=est)
        """The estimator's and its Adam's tensors the step uses in place, checked before each step past the warm-up."""

    # --- staging (eager, outside the graph) ----------------------------------------------------------------------
    def begin_update(self, rollout: EstimatorRollout) -> None:
        """Per update: where each env's depth input is new ``(T, N)`` (the same for all epochs)."""
        self._new = new_frame_mask(rollout.depth) if self.vision else None

    def _stage(self, rollout: EstimatorRollout, env_ids: torch.Tensor) -> None:
        T, B, N = self.T, self.B, self.N
        est = self.trainer.estimator
        with torch.no_grad():
            self.h.copy_(est.history_normalizer(rollout.history[:, env_ids]).reshape(T * B, -1))
            self.batch["explicit"].copy_(rollout.explicit[:, env_ids])
            self.batch["next_obs"].copy_(rollout.next_obs[:, env_ids])
            self.dones.copy_(rollout.dones[:, env_ids])
            torch.logical_not(self.dones, out=self.batch["next_valid"])
            if self.state is not None:
                self.state.copy_(rollout.initial_state[env_ids])  # type: ignore[index]
            if not self.vision:
                return
            self.batch["height_scan"].copy_(rollout.height_scan[:, env_ids])  # type: ignore[index]
            self.batch["foot_scan"].copy_(rollout.foot_scan[:, env_ids])  # type: ignore[index]
            distinct, index = distinct_frame_index(self._new[:, env_ids])  # type: ignore[index]
            count = distinct.numel()  # (the nonzero inside synchronises: one host sync per gradient step)
            if count > self.frame_capacity:
                self._grow(frame_capacity_for(count, T * B))
            t, b = distinct // B, distinct % B
            source = t * N + env_ids[b]  # rows of the rollout's (T * N, C, H, W) depth
            frames = rollout.depth.reshape(T * N, *self.frame_shape)[source]  # type: ignore[union-attr]
            frames = frames.float() / 255.0 if frames.dtype == torch.uint8 else frames
            self.frames[:count].copy_(frames)  # type: ignore[index]  (rows past count: unused, finite)
            self.frame_index.copy_(index)

    def _grow(self, capacity: int) -> None:
        """Reallocate the frame buffer for ``capacity`` frames; a graph captured for the old one is dropped."""
        self.frames = torch.zeros(capacity, *self.frame_shape, device=self.device)
        self.frame_capacity = capacity
        self._graph, self._outputs, self._graph_grads = None, None, []
        self.reads.clear()

    # --- the step ----------------------------------------------------------------------------------------------
    def _body(self) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Forward, loss, backward, clip, Adam over the static buffers (what the graph captures)."""
        tr = self.trainer
        est = tr.estimator

        def forward() -> dict[str, torch.Tensor]:
            # index_select: its backward is an index_add_ (capturable), where ``encoded[index]``'s sorts the index
            visual = (
                torch.index_select(est.visuospatial.depth_encoder(self.frames), 0, self.frame_index)
                if self.vision
                else None
            )
            return est.forward_tokens(self.h, visual, self.state, self.dones, self.T, decode=True)[0]

        total, terms = tr.loss_of(forward, self.batch, self.device.type, cache_casts=False)
        total.backward()
        nn.utils.clip_grad_norm_(est.parameters(), tr.cfg.max_grad_norm)
        tr.optimizer.step()
        terms["total"] = total
        return total, {k: v.detach() for k, v in terms.items()}

    def _capture(self) -> None:
        tr = self.trainer
        tr.optimizer.zero_grad(set_to_none=True)  # the backward pass allocates the gradients in the graph's pool
        # the env's rollout may run on the main thread meanwhile (EstimatorTrainCfg.overlap); capture_lock: no draw
        # from the default CUDA generator may run beside the capture (see the trainer)
        self._graph, self._outputs = capture_cuda_graph(self._body, NAME, lock=tr.capture_lock)
        self._graph_grads = [p.grad for p in tr.estimator.parameters() if p.grad is not None]
        self.captures += 1

    def run(self, rollout: EstimatorRollout, env_ids: torch.Tensor) -> dict[str, torch.Tensor]:
        """Stage ``env_ids (B,)`` of ``rollout`` and take one gradient step; returns the loss terms (device
        tensors, valid until the next call)."""
        if env_ids.shape != (self.B,):
            raise ValueError(f"GraphedGradStep: expected {self.B} env ids, got {tuple(env_ids.shape)}")
        self._stage(rollout, env_ids)
        tr = self.trainer
        if self.steps >= self.warmup_steps:
            self.reads.check(NAME)  # (on a CPU too: the graph's contract, though the step runs eagerly)
        if not self.use_graph or self.steps < self.warmup_steps:
            with off_the_legacy_stream(self.device):
                tr.optimizer.zero_grad(set_to_none=True)
                _, terms = self._body()
        else:
            if self._graph is None:
                self._capture()
            self._graph.replay()  # type: ignore[union-attr]
            terms = self._outputs[1]  # type: ignore[index]
        # PPO's gradient clipping iterates over the actor's parameters (the acting estimator's among them): no
        # estimator gradient stays attached (the graph keeps writing its own, held in _graph_grads).
        tr.optimizer.zero_grad(set_to_none=True)
        self.steps += 1
        return terms

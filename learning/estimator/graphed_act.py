"""The acting estimator's step replayed as a captured CUDA graph (``KiViPPO(cuda_graph_act=True)``).

At every policy step the rollout runs :meth:`learning.estimator.estimator.Estimator.step` for all envs: the history
normaliser, the proprio encoder, the depth CNN, two memory-transformer layers and the bottleneck heads, about 70
small kernels (CPU count), each dispatched from Python. :class:`GraphedEstimatorStep` copies the step's inputs
(history, depth, recurrent state) into static buffers and replays one graph captured per input shape; the outputs
are returned as fresh tensors. The step draws no random numbers (the decoder, the only sampling, is not run when
acting) and reads the estimator's parameters and normaliser in place, so the graph follows every in-place weight
copy (the overlapped update's, a checkpoint load). On a CPU nothing is captured: the same static buffers run
eagerly (what the CPU tests check against ``Estimator.step``).
"""

from __future__ import annotations

import torch

from learning.estimator.estimator import Estimator


class GraphedEstimatorStep:
    """``Estimator.step(history, depth, state) -> (features, state)`` through one CUDA graph per input shape.

    Args:
        estimator: the acting estimator.
        warmup_steps: eager steps per input shape before its capture (cuDNN / cuBLAS choose their kernels).

    Attributes:
        captures: CUDA graphs captured so far (none on a CPU).
    """

    def __init__(self, estimator: Estimator, warmup_steps: int = 2) -> None:
        self.estimator = estimator
        self.warmup_steps = warmup_steps
        self.captures = 0
        self._seen: dict[tuple, int] = {}
        self._graphs: dict[tuple, tuple[torch.cuda.CUDAGraph | None, tuple, tuple | None]] = {}

    @property
    def static_shapes(self) -> int:
        """Input shapes that have their static buffers (and, on CUDA, their captured graph)."""
        return len(self._graphs)

    @staticmethod
    def _key(*tensors: torch.Tensor | None) -> tuple:
        return tuple(None if t is None else (tuple(t.shape), t.dtype, t.device) for t in tensors)

    def will_capture(self, history: torch.Tensor, depth: torch.Tensor | None, state: torch.Tensor | None) -> bool:
        """Whether :meth:`run` on these inputs would capture (nothing may draw from or replay with torch's default
        CUDA generator on another thread meanwhile)."""
        key = self._key(history, depth, state)
        return key not in self._graphs and self._seen.get(key, 0) >= self.warmup_steps

    def run(self, history: torch.Tensor, depth: torch.Tensor | None, state: torch.Tensor | None,
            may_capture: bool = True) -> tuple[torch.Tensor, torch.Tensor | None]:
        """One acting step: ``history (N, L, D)``, ``depth (N, C, H, W)`` or None, ``state (N, ...)`` or None ->
        ``(features (N, F), new state)``, both new tensors. ``may_capture=False``: run eagerly rather than capture."""
        est = self.estimator
        key = self._key(history, depth, state)
        entry = self._graphs.get(key)
        if entry is None:
            seen = self._seen.get(key, 0)
            if seen < self.warmup_steps or not may_capture:
                self._seen[key] = seen + 1
                return est.step(history, depth, state)
            entry = self._capture(key, history, depth, state)
        graph, inputs, outputs = entry
        for dst, src in zip(inputs, (history, depth, state)):
            if dst is not None:
                dst.copy_(src)
        if graph is not None:
            graph.replay()
        else:  # CPU: the same buffers, eagerly
            outputs = est.step(*inputs)
        features, new_state = outputs  # type: ignore[misc]
        return features.clone(), (new_state.clone() if new_state is not None else None)

    def _capture(self, key: tuple, history: torch.Tensor, depth: torch.Tensor | None,
                 state: torch.Tensor | None) -> tuple[torch.cuda.CUDAGraph, tuple, tuple]:
        inputs = tuple(None if t is None else t.clone() for t in (history, depth, state))
        if not history.is_cuda:
            self._graphs[key] = entry = (None, inputs, None)
            return entry
        graph = torch.cuda.CUDAGraph()
        try:
            with torch.cuda.graph(graph, capture_error_mode="thread_local"):
                outputs = self.estimator.step(*inputs)
        except Exception as err:
            raise RuntimeError("capturing the acting estimator's step as a CUDA graph failed (KiViPPO "
                               "cuda_graph_act; train without --act-cuda-graph)") from err
        entry = (graph, inputs, outputs)
        self._graphs[key] = entry
        self.captures += 1
        return entry

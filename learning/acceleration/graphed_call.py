"""A pure function of tensors replayed as one captured CUDA graph per input shape (``KiViPPO(cuda_graph_act=True)``).

The policy step of the rollout (``KiViPPO.act``: the acting estimator's step, the actor's and critic's forward
passes, the action sample and its log-probability) is about 90 small kernels (CPU count), each dispatched from
Python. :class:`GraphedCall` copies a call's input tensors into static buffers and replays the graph captured for
their shapes; the outputs are returned as fresh tensors. The function must read everything else (parameters,
normaliser statistics) in place, so the graph follows every in-place weight copy (the overlapped estimator update's,
a checkpoint load, an optimizer step), and must have no data-dependent control flow. Random draws inside it come
from the graph's Philox offsets on CUDA, so they differ from an eager call's, not in distribution. On a CPU nothing
is captured: the function runs eagerly on the same static buffers (what the CPU tests check against the plain call).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Any

import torch

from learning.acceleration.graph_reads import GraphReads

Tensors = tuple[torch.Tensor | None, ...]


@contextlib.contextmanager
def off_the_legacy_stream(device: torch.device):
    """Run the block (the eager warm-up steps before a capture) on a side stream if the caller is on CUDA's legacy
    default stream, else where it is; the caller's stream waits for the block's work afterwards.

    torch's recipe for capturing a backward pass: autograd nodes made in the warm-up and still referenced at the
    capture (rsl-rl's distribution keeps the last forward pass's graph) keep the stream they ran on, and the capture
    may not make the legacy stream wait on it (CUDA error "operation would make the legacy stream depend on a
    capturing blocking stream", seen on an H100 when PPO's update ran on the default stream; pytorch/pytorch#180090
    names the same fix).
    """
    if device.type != "cuda" or torch.cuda.current_stream(device) != torch.cuda.default_stream(device):
        yield
        return
    caller = torch.cuda.current_stream(device)
    side = torch.cuda.Stream(device)
    side.wait_stream(caller)
    with torch.cuda.stream(side):
        yield
    caller.wait_stream(side)


def capture_cuda_graph(fn: Callable[[], Any], what: str, lock: Any = None) -> tuple[torch.cuda.CUDAGraph, Any]:
    """Capture ``fn()`` as a CUDA graph; returns ``(graph, fn's outputs)`` (static tensors every replay rewrites).

    The capture is thread-local (another thread may run eager CUDA work meanwhile, e.g. the rollout beside the
    overlapped estimator update) and holds ``lock`` if given (``EstimatorTrainer.capture_lock``: a capture flags
    torch's default CUDA generator for the whole process). ``fn`` runs once, inside the capture, so its work is not
    done until the first replay. Raises RuntimeError naming ``what`` (and how to train without it) if it fails.
    """
    graph = torch.cuda.CUDAGraph()
    try:
        with (
            lock if lock is not None else contextlib.nullcontext(),
            torch.cuda.graph(graph, capture_error_mode="thread_local"),
        ):
            outputs = fn()
    except Exception as err:
        raise RuntimeError(f"capturing {what} as a CUDA graph failed") from err
    return graph, outputs


class GraphedCall:
    """``fn(*inputs) -> tuple of tensors`` through static buffers, one CUDA graph per input signature.

    Args:
        fn: the function (of tensors or None; returns a tuple of tensors or None).
        name: what it is, for the error message of a failed capture.
        warmup_steps: eager calls per input signature before its capture (cuDNN / cuBLAS choose their kernels).
        reads: the module tensors ``fn`` reads in place, checked before every call through the static buffers (on a
            CPU too): a rebound one raises instead of being read stale.

    Attributes:
        captures: CUDA graphs captured so far (none on a CPU).
    """

    def __init__(
        self, fn: Callable[..., Tensors], name: str, warmup_steps: int = 2, reads: GraphReads | None = None
    ) -> None:
        self.fn = fn
        self.name = name
        self.warmup_steps = warmup_steps
        self.reads = reads
        self.captures = 0
        self._seen: dict[tuple, int] = {}
        self._entries: dict[tuple, tuple[torch.cuda.CUDAGraph | None, Tensors, Tensors | None]] = {}

    @property
    def static_shapes(self) -> int:
        """Input signatures that have their static buffers (and, on CUDA, their captured graph)."""
        return len(self._entries)

    @staticmethod
    def _key(inputs: Tensors) -> tuple:
        return tuple(None if t is None else (tuple(t.shape), t.dtype, t.device) for t in inputs)

    def will_capture(self, *inputs: torch.Tensor | None) -> bool:
        """Whether a call on these inputs would capture (nothing may draw from torch's default CUDA generator or
        replay a graph on another thread meanwhile: a capture flags that generator for the whole process)."""
        key = self._key(inputs)
        return key not in self._entries and self._seen.get(key, 0) >= self.warmup_steps

    def __call__(self, *inputs: torch.Tensor | None, may_capture: bool = True) -> Tensors:
        """``fn(*inputs)``; the outputs are new tensors. ``may_capture=False``: run eagerly rather than capture."""
        key = self._key(inputs)
        entry = self._entries.get(key)
        if entry is None:
            seen = self._seen.get(key, 0)
            if seen < self.warmup_steps or not may_capture:
                self._seen[key] = seen + 1
                return self.fn(*inputs)
        if self.reads is not None:  # (records at the first capture, checks before every later call)
            self.reads.check(self.name)
        if entry is None:
            entry = self._capture(key, inputs)
        graph, static, outputs = entry
        for dst, src in zip(static, inputs):
            if dst is not None:
                dst.copy_(src)  # type: ignore[arg-type]
        if graph is not None:
            graph.replay()
        else:  # CPU: the same buffers, eagerly
            outputs = self.fn(*static)
        return tuple(None if t is None else t.clone() for t in outputs)  # type: ignore[union-attr]

    def _capture(self, key: tuple, inputs: Tensors) -> tuple[torch.cuda.CUDAGraph | None, Tensors, Tensors | None]:
        static = tuple(None if t is None else t.clone() for t in inputs)
        device = next((t.device for t in inputs if t is not None), torch.device("cpu"))
        if device.type != "cuda":
            entry: tuple = (None, static, None)
        else:
            graph, outputs = capture_cuda_graph(lambda: self.fn(*static), self.name)
            entry = (graph, static, outputs)
            self.captures += 1
        self._entries[key] = entry
        return entry

"""rsl-rl's observation normaliser with its statistics updated in place, for models inside captured CUDA graphs.

A captured CUDA graph reads every tensor by the address it had at the capture. rsl-rl's
``EmpiricalNormalization.update`` updates ``_mean`` and ``_var`` in place but rebinds ``_std`` to a new tensor
(``self._std = torch.sqrt(self._var)``). A graph that holds the model's forward pass (``--act-cuda-graph``'s policy
step, ``--ppo-cuda-graph``'s mini-batch step) then keeps reading the memory of the first ``_std``, which the caching
allocator hands out again once it is freed: the graph normalises with garbage. On an H100 on 2026-12-15, a
training run resumed with ``--act-cuda-graph`` had its learning rate pinned at the 1e-5 floor and its value loss at
1e7 within 200 iterations, and rsl-rl's own update no longer matched the graphed twin (value loss 3033 vs 52).
:class:`InPlaceEmpiricalNormalization` runs rsl-rl's update unchanged and then writes the new ``_std`` into the
tensor it had before, so every buffer keeps its storage.
"""

from __future__ import annotations

import torch
from rsl_rl.modules import EmpiricalNormalization


class InPlaceEmpiricalNormalization(EmpiricalNormalization):
    """``EmpiricalNormalization`` whose ``update`` leaves ``_mean``, ``_var`` and ``_std`` in the same tensors
    (``(1, D)`` each); the statistics are rsl-rl's to the bit, and so are the state-dict keys."""

    @torch.jit.unused
    def update(self, x: torch.Tensor) -> None:
        std = self._std
        super().update(x)
        if self._std is not std:
            std.copy_(self._std)
            self._std = std


def keep_normalizers_in_place(*modules: torch.nn.Module) -> int:
    """Make every ``EmpiricalNormalization`` inside ``modules`` an :class:`InPlaceEmpiricalNormalization` (the
    instance's class is swapped, as ``torch.nn.utils.parametrize`` does; its state is untouched). Returns how many."""
    swapped = 0
    for module in modules:
        for m in module.modules():
            if type(m) is EmpiricalNormalization:
                m.__class__ = InPlaceEmpiricalNormalization
                swapped += 1
    return swapped

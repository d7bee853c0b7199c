"""The module tensors a captured CUDA graph reads by address, checked before every replay.

A graph replays its kernels on the addresses it saw at the capture. A parameter or buffer rebound to a new tensor
afterwards (``module.buf = new``, ``param.data = new``; rsl-rl's normaliser did it, see
``learning/in_place_normalization.py``) is not seen by the replay, which reads the old, possibly freed and reused,
memory: a silently corrupted training run. :class:`GraphReads` records where every parameter and buffer of some
modules lives when the graph is captured and raises, naming them, when one has moved before a replay. The static
buffer paths check it on a CPU too (where nothing is captured), so CPU tests catch a rebinding before a GPU run does.
"""

from __future__ import annotations

import torch


class GraphReads:
    """Parameters and buffers of named modules, as bound at the first :meth:`check` after construction or
    :meth:`clear` (the capture); later checks raise ``RuntimeError`` if any was rebound to other storage.

    Args:
        modules: ``name=module`` pairs; names prefix the tensor names in the error.
    """

    def __init__(self, **modules: torch.nn.Module) -> None:
        self.modules = modules
        self._bound: list[tuple[dict, str, str, int]] | None = None

    def clear(self) -> None:
        """Forget the recorded bindings (the graph was dropped); the next :meth:`check` records them again."""
        self._bound = None

    def _record(self) -> list[tuple[dict, str, str, int]]:
        bound = []
        for prefix, module in self.modules.items():
            for path, m in module.named_modules(prefix=prefix):
                for table in (m._parameters, m._buffers):
                    for attr, t in table.items():
                        if t is not None:
                            bound.append((table, attr, f"{path}.{attr}", t.data_ptr()))
        return bound

    def moved(self) -> list[str]:
        """Names of the tensors rebound since the recording (empty before it)."""
        if self._bound is None:
            return []
        return [name for table, attr, name, ptr in self._bound
                if table.get(attr) is None or table[attr].data_ptr() != ptr]

    def check(self, what: str) -> None:
        """Record the bindings if none are recorded, else raise if any moved; ``what`` names the graph."""
        if self._bound is None:
            self._bound = self._record()
            return
        moved = self.moved()
        if moved:
            raise RuntimeError(
                f"{what}: {len(moved)} tensor(s) it reads were rebound to new storage since its capture "
                f"({', '.join(moved[:6])}{', ...' if len(moved) > 6 else ''}); a replay would read their old memory. "
                "Update parameters and buffers in place (tensor.copy_), or train without the flag")

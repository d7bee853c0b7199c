"""The module and optimizer tensors a captured CUDA graph uses by address, checked before every replay.

A graph replays its kernels on the addresses it saw at the capture. A parameter or buffer rebound to a new tensor
afterwards (``module.buf = new``, ``param.data = new``; rsl-rl's normaliser did it, see
``learning/acceleration/in_place_normalization.py``) is not seen by the replay, which reads the old, possibly freed
and reused, memory: a silently corrupted training run. The same holds for an optimizer's state (Adam's moments and
step counters, which a captured ``optimizer.step()`` also writes: a checkpoint save once rebound the step counters,
fixed in a202fe6).
:class:`GraphReads` records where every parameter and buffer of some modules, and every tensor in some optimizers'
state and parameter groups, lives when the graph is captured and raises, naming them, when one has moved before a
replay. The static buffer paths check it on a CPU too (where nothing is captured), so CPU tests catch a rebinding
before a GPU run does.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import torch


class GraphReads:
    """Parameters and buffers of named modules, and the state and parameter-group tensors of named optimizers, as
    bound at the first :meth:`check` after construction or :meth:`clear` (the capture); later checks raise
    ``RuntimeError`` if any was rebound to other storage.

    Args:
        modules: ``name=module`` pairs; names prefix the tensor names in the error.
        optimizers: ``{name: optimizer}``: their ``state[p][key]`` and ``param_groups[i][key]`` tensors (e.g. a
            tensor learning rate), looked up afresh at every check (``load_state_dict`` replaces those dicts).
    """

    def __init__(self, optimizers: dict[str, torch.optim.Optimizer] | None = None, **modules: torch.nn.Module) -> None:
        self.modules = modules
        self.optimizers = dict(optimizers or {})
        self._bound: list[tuple[Callable[[], object], str, int]] | None = None

    def clear(self) -> None:
        """Forget the recorded bindings (the graph was dropped); the next :meth:`check` records them again."""
        self._bound = None

    def _record(self) -> list[tuple[Callable[[], object], str, int]]:
        """``(lookup of the tensor now bound there, its name, its data_ptr at the recording)`` for every tensor."""
        bound = []
        for prefix, module in self.modules.items():
            for path, m in module.named_modules(prefix=prefix):
                for table in (m._parameters, m._buffers):
                    for attr, t in table.items():
                        if t is not None:
                            bound.append((partial(table.get, attr), f"{path}.{attr}", t.data_ptr()))
        for name, opt in self.optimizers.items():
            index = 0
            for g, group in enumerate(opt.param_groups):
                for key, v in group.items():
                    if isinstance(v, torch.Tensor):
                        bound.append(
                            (partial(_group_entry, opt, g, key), f"{name}.param_groups[{g}].{key}", v.data_ptr())
                        )
                for p in group["params"]:
                    for key, v in opt.state.get(p, {}).items():
                        if isinstance(v, torch.Tensor):
                            bound.append(
                                (partial(_state_entry, opt, p, key), f"{name}.state[{index}].{key}", v.data_ptr())
                            )
                    index += 1
        return bound

    def moved(self) -> list[str]:
        """Names of the tensors rebound since the recording (empty before it)."""
        if self._bound is None:
            return []
        moved = []
        for lookup, name, ptr in self._bound:
            t = lookup()
            if not isinstance(t, torch.Tensor) or t.data_ptr() != ptr:
                moved.append(name)
        return moved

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
                "Update parameters, buffers and optimizer state in place (tensor.copy_), or train without the flag"
            )


def _group_entry(opt: torch.optim.Optimizer, g: int, key: str) -> object:
    groups = opt.param_groups
    return groups[g].get(key) if g < len(groups) else None


def _state_entry(opt: torch.optim.Optimizer, p: torch.Tensor, key: str) -> object:
    return opt.state.get(p, {}).get(key)

"""Export wrapper of a KiViActor with the estimator state as explicit input/output (ONNX / TorchScript trace)."""

from __future__ import annotations

import copy

import torch
import torch.nn as nn


class KiViPolicyExport(nn.Module):
    """Deterministic policy ``(inputs...) -> actions (B, 12)[, new_state]``.

    Inputs, in order: ``policy (B, 45)``, ``history (B, L, 45)``, then with vision ``depth (B, C, H, W)``, then for
    recurrent variants ``state (B, *state_shape)`` and ``reset (B,)`` (1.0 at an episode's first step: the state is
    replaced by the learned initial state before use). Recurrent variants also return the new state.
    """

    def __init__(self, actor) -> None:
        super().__init__()
        self.obs_normalizer = copy.deepcopy(actor.obs_normalizer)
        self.mlp = copy.deepcopy(actor.mlp)
        self.estimator = copy.deepcopy(actor.estimator).eval()
        self.deterministic_output = (
            actor.distribution.as_deterministic_output_module() if actor.distribution is not None else nn.Identity()
        )
        self.use_vision = self.estimator.visuospatial is not None
        self.state_shape = self.estimator.state_shape
        dims = self.estimator.dims
        self._dummy = [torch.zeros(1, dims.obs_dim), torch.zeros(1, dims.history_len, dims.obs_dim)]
        self.input_names = ["obs", "history"]
        if self.use_vision:
            self._dummy.append(torch.zeros(1, *dims.depth_shape))
            self.input_names.append("depth")
        if self.state_shape is not None:
            self._dummy += [torch.zeros(1, *self.state_shape), torch.ones(1)]
            self.input_names += ["state", "reset"]
        self.output_names = ["actions"] + (["state_out"] if self.state_shape is not None else [])
        self.is_recurrent = self.state_shape is not None

    def forward(self, *inputs: torch.Tensor):
        policy, history = inputs[0], inputs[1]
        depth = inputs[2] if self.use_vision else None
        state = None
        if self.state_shape is not None:
            state = self.estimator.reset_state(inputs[3], inputs[4])
        features, new_state = self.estimator.step(history, depth, state)
        actions = self.deterministic_output(self.mlp(torch.cat([self.obs_normalizer(policy), features], dim=-1)))
        return (actions, new_state) if self.state_shape is not None else actions

    def get_dummy_inputs(self) -> tuple[torch.Tensor, ...]:
        return tuple(t.clone() for t in self._dummy)

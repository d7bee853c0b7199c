"""Side buffer of one rollout with everything the estimator's truncated-BPTT update needs."""

from __future__ import annotations

import torch
from tensordict import TensorDict

from learning.estimator.config import EstimatorDims

_DTYPES = {"float16": torch.float16, "uint8": torch.uint8, "float32": torch.float32}


class EstimatorRollout:
    """Estimator inputs/targets of a ``T``-step rollout of ``N`` envs, time-major ``(T, N, ...)``.

    Filled by the algorithm: :meth:`record_obs` in ``act`` (inputs and targets at step t, the recurrent state at the
    segment start), :meth:`record_next` in ``process_env_step`` (o_{t+1} and the done flag). Depth is stored as
    ``depth_dtype`` (float16 by default: 4096 envs x 24 steps x 2 x 48 x 64 = 1.2 GB instead of 2.4 GB in float32;
    uint8 halves that again at 1/255 quantisation) and returned as float32 by :meth:`mini_batch`.
    """

    def __init__(
        self,
        num_envs: int,
        num_steps: int,
        dims: EstimatorDims,
        groups: dict[str, str],
        state_shape: tuple[int, ...] | None,
        depth_dtype: str = "float16",
        device: str | torch.device = "cpu",
    ) -> None:
        T, N = num_steps, num_envs
        self._args = (num_envs, num_steps, dims, groups, state_shape, depth_dtype, device)
        self.num_steps, self.num_envs, self.groups = T, N, groups
        self.depth_dtype = _DTYPES[depth_dtype]
        z = lambda *s, dtype=torch.float32: torch.zeros(*s, dtype=dtype, device=device)  # noqa: E731
        self.history = z(T, N, dims.history_len, dims.obs_dim)
        self.explicit = z(T, N, dims.explicit_group_dim)
        self.next_obs = z(T, N, dims.obs_dim)
        self.dones = z(T, N, dtype=torch.bool)
        self.depth = z(T, N, *dims.depth_shape, dtype=self.depth_dtype) if dims.depth_shape is not None else None
        self.height_scan = z(T, N, dims.height_scan_dim) if dims.depth_shape is not None else None
        self.foot_scan = z(T, N, dims.foot_scan_dim) if dims.depth_shape is not None else None
        self.initial_state = z(N, *state_shape) if state_shape is not None else None

    def empty_like(self) -> EstimatorRollout:
        """A second buffer of the same sizes, dtypes and device (zeros)."""
        return EstimatorRollout(*self._args)

    def record_obs(self, step: int, obs: TensorDict, state: torch.Tensor | None) -> None:
        """Store the inputs/targets of step ``step``; ``state`` (N, ...) is the recurrent state before step 0."""
        g = self.groups
        self.history[step].copy_(obs[g["estimator_history"]])
        self.explicit[step].copy_(obs[g["estimator_explicit"]])
        if self.depth is not None:
            depth = obs[g["estimator_depth"]]
            if self.depth_dtype == torch.uint8:
                depth = (depth.clamp(0.0, 1.0) * 255.0).round()
            self.depth[step].copy_(depth)
            self.height_scan[step].copy_(obs[g["estimator_height_scan"]])  # type: ignore[index]
            self.foot_scan[step].copy_(obs[g["estimator_foot_scan"]])  # type: ignore[index]
        if step == 0 and self.initial_state is not None and state is not None:
            self.initial_state.copy_(state)

    def record_next(self, step: int, next_obs: TensorDict, dones: torch.Tensor) -> None:
        """Store o_{t+1} (the next ``policy`` group) and ``dones (N,)`` of step ``step``."""
        self.next_obs[step].copy_(next_obs[self.groups["estimator_next_obs"]])
        self.dones[step].copy_(dones.view(-1) != 0)

    def mini_batch(self, env_ids: torch.Tensor) -> dict[str, torch.Tensor | None]:
        """Whole segments of the envs ``env_ids (B,)``: ``(T, B, ...)`` tensors, depth as float32 in [0, 1]."""
        batch: dict[str, torch.Tensor | None] = {
            "history": self.history[:, env_ids],
            "explicit": self.explicit[:, env_ids],
            "next_obs": self.next_obs[:, env_ids],
            "dones": self.dones[:, env_ids],
            "next_valid": ~self.dones[:, env_ids],
            "initial_state": self.initial_state[env_ids] if self.initial_state is not None else None,
            "depth": None,
        }
        if self.depth is not None:
            depth = self.depth[:, env_ids].float()
            batch["depth"] = depth / 255.0 if self.depth_dtype == torch.uint8 else depth
            batch["height_scan"] = self.height_scan[:, env_ids]  # type: ignore[index]
            batch["foot_scan"] = self.foot_scan[:, env_ids]  # type: ignore[index]
        return batch

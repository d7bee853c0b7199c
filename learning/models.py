"""Actor model that runs the estimator (no grad) and feeds [o_t, estimator features] to the policy MLP."""

from __future__ import annotations

import torch
from rsl_rl.models import MLPModel
from rsl_rl.modules import HiddenState
from tensordict import TensorDict

from learning.estimator.config import EstimatorDims
from learning.estimator.estimator import Estimator
from learning.variants import DEFAULT_VARIANT, get_variant

#: Key under which the algorithm caches the (detached) estimator features in the rollout observations.
FEATURE_KEY = "kivi_features"


class KiViActor(MLPModel):
    """Actor ``[normalised o_t (45), features (51)] (96) -> MLP -> action distribution``.

    The estimator is a sub-module (saved with the actor, used at inference) but is never trained by PPO: features
    are computed under ``no_grad`` and enter the MLP detached, and :meth:`policy_parameters` (what the PPO optimizer
    gets) excludes it. Its recurrent state (memory tokens / GRU hidden) lives in :attr:`estimator_state` ``(N, ...)``,
    advanced by :meth:`estimate` and reset on dones by :meth:`reset`, like an RNN hidden state. For rsl-rl the model
    is feed-forward (``is_recurrent = False``): during the PPO update the features cached at rollout time
    (``obs[FEATURE_KEY]``) are used, so PPO uses flat shuffled mini-batches.

    Inference: ``actions = actor(obs)`` (env observations, no cached features) runs the estimator one step;
    call ``actor.reset(dones)`` after each env step.
    """

    is_recurrent: bool = False

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        hidden_dims: tuple[int, ...] | list[int] = (512, 256, 128),
        activation: str = "elu",
        obs_normalization: bool = True,
        distribution_cfg: dict | None = None,
        variant: str = DEFAULT_VARIANT,
        estimator_cfg: dict | None = None,
    ) -> None:
        est_cfg = get_variant(variant, estimator_cfg)
        self._feature_dim = est_cfg.feature_dim
        super().__init__(
            obs, obs_groups, obs_set, output_dim, hidden_dims, activation, obs_normalization, distribution_cfg
        )
        self.variant = variant
        self.estimator_groups = {s: obs_groups[s][0] for s in est_cfg.required_sets if s in obs_groups}
        self.estimator = Estimator(est_cfg, EstimatorDims.from_obs(obs, obs_groups, est_cfg))
        self.estimator_state: torch.Tensor | None = None

    # --- estimator ---------------------------------------------------------------------------------------------
    def policy_parameters(self) -> list[torch.nn.Parameter]:
        """Parameters trained by PPO (everything but the estimator)."""
        return [p for n, p in self.named_parameters() if not n.startswith("estimator.")]

    def state_for(self, batch: int) -> torch.Tensor | None:
        """Current estimator state ``(batch, ...)``, (re)initialised if absent or of another batch size."""
        if self.estimator.state_shape is None:
            return None
        if self.estimator_state is None or self.estimator_state.shape[0] != batch:
            with torch.no_grad():
                self.estimator_state = self.estimator.initial_state(batch)
        return self.estimator_state

    def estimator_inputs(self, obs: TensorDict) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The estimator's step inputs in ``obs``: ``(history (N, L, D), depth (N, C, H, W) or None)``."""
        g = self.estimator_groups
        return obs[g["estimator_history"]], (obs[g["estimator_depth"]] if "estimator_depth" in g else None)

    @torch.no_grad()
    def estimate(self, obs: TensorDict) -> torch.Tensor:
        """Run the estimator one step on env observations and advance its state -> features ``(N, F)``."""
        history, depth = self.estimator_inputs(obs)
        features, self.estimator_state = self.estimator.step(history, depth, self.state_for(history.shape[0]))
        return features

    # --- MLPModel overrides --------------------------------------------------------------------------------------
    def get_latent(
        self, obs: TensorDict, masks: torch.Tensor | None = None, hidden_state: HiddenState = None
    ) -> torch.Tensor:
        """``[normalised actor groups, detached features]``; cached features are used when present."""
        latent = super().get_latent(obs)
        features = obs[FEATURE_KEY] if FEATURE_KEY in obs.keys() else self.estimate(obs)
        return torch.cat([latent, features.detach()], dim=-1)

    def _get_latent_dim(self) -> int:
        return self.obs_dim + self._feature_dim

    def reset(self, dones: torch.Tensor | None = None, hidden_state: HiddenState = None) -> None:
        """Reset the estimator state: all envs (``dones=None``; ``hidden_state`` replaces it) or where ``dones``."""
        if dones is None:
            self.estimator_state = hidden_state  # type: ignore[assignment]
        elif self.estimator_state is not None:
            with torch.no_grad():
                self.estimator_state = self.estimator.reset_state(self.estimator_state, dones)

    def get_hidden_state(self) -> HiddenState:
        """None for rsl-rl (the estimator state is handled by KiViPPO, not by rsl-rl's recurrent storage)."""
        return None

    def as_jit(self) -> torch.nn.Module:
        """TorchScript (traced on CPU) of the deployable :class:`learning.deploy.PolicyGraph` of this actor."""
        from learning.deploy.policy_graph import PolicyGraph

        graph = PolicyGraph(self)
        return torch.jit.trace(graph, graph.get_dummy_inputs(), check_trace=False)

    def as_onnx(self, verbose: bool = False) -> torch.nn.Module:
        """The deployable :class:`learning.deploy.PolicyGraph` (inputs obs, history[, depth][, memory], is_first)."""
        from learning.deploy.policy_graph import PolicyGraph

        return PolicyGraph(self)

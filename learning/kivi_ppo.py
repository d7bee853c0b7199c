"""PPO + estimator: rsl-rl's PPO with the estimator update, its rollout side buffer and its optimizer."""

from __future__ import annotations

from contextlib import AbstractContextManager, nullcontext
from itertools import chain

import torch
from rsl_rl.algorithms import PPO
from rsl_rl.env import VecEnv
from rsl_rl.storage import RolloutStorage
from rsl_rl.utils import resolve_class, resolve_obs_groups, resolve_optimizer
from tensordict import TensorDict

from learning.acceleration.graph_reads import GraphReads
from learning.acceleration.graphed_call import GraphedCall
from learning.acceleration.graphed_ppo_update import GraphedPPOUpdate
from learning.acceleration.in_place_normalization import keep_normalizers_in_place
from learning.acceleration.overlap import OverlappedEstimatorUpdate
from learning.estimator.config import EstimatorTrainCfg
from learning.estimator.rollout import EstimatorRollout
from learning.estimator.trainer import EstimatorTrainer
from learning.models import FEATURE_KEY, KiViActor


class KiViPPO(PPO):
    """PPO whose actor is a :class:`KiViActor`; the estimator is trained after each PPO update.

    - ``act``: runs the estimator (no grad, advances its state), records estimator inputs/targets (and the segment
      start state) into :class:`EstimatorRollout`, caches the detached features in the stored observations
      (``FEATURE_KEY``) so the PPO update uses exactly what the policy saw.
    - ``process_env_step``: records o_{t+1} and dones; the actor resets its estimator state on dones.
    - ``update``: PPO (optimizer over actor-without-estimator + critic), then :class:`EstimatorTrainer` (own Adam,
      truncated BPTT over the rollout segments), then the estimator's history normaliser. Estimator loss terms
      are returned as ``estimator_*`` (logged by rsl-rl as ``Loss/estimator_*``). With
      ``EstimatorTrainCfg.overlap`` the estimator part starts first and runs in the background beside PPO's update
      and the next rollout (:class:`OverlappedEstimatorUpdate`); its losses are logged one iteration later.

    rsl-rl's RolloutStorage only keeps the actor/critic groups + cached features; depth and the estimator targets
    live in the side buffer (depth as ``estimator_cfg['depth_dtype']``, float16 by default).
    """

    actor: KiViActor

    def __init__(
        self,
        actor: KiViActor,
        critic,
        storage: RolloutStorage,
        estimator_rollout: EstimatorRollout,
        estimator_cfg: dict | EstimatorTrainCfg | None = None,
        optimizer: str = "adam",
        learning_rate: float = 1e-3,
        check_for_nan: bool = True,
        cuda_graph_update: bool = False,
        cuda_graph_act: bool = False,
        **kwargs,
    ) -> None:
        if kwargs.get("rnd_cfg") or kwargs.get("symmetry_cfg"):
            raise ValueError("KiViPPO does not support rnd_cfg / symmetry_cfg")
        super().__init__(actor, critic, storage, optimizer=optimizer, learning_rate=learning_rate, **kwargs)
        # Captured graphs (cuda_graph_act / cuda_graph_update) read the normalisers' statistics by address;
        # rsl-rl's update would rebind ``_std`` to a new tensor (learning/acceleration/in_place_normalization.py).
        keep_normalizers_in_place(actor, critic)
        # PPO optimises everything but the estimator (no shared gradients, separate optimizer below).
        ppo_params = chain(self._raw_actor.policy_parameters(), self._raw_critic.parameters())
        for name, value in (("cuda_graph_update", cuda_graph_update), ("cuda_graph_act", cuda_graph_act)):
            if not isinstance(value, bool):
                raise ValueError(f"KiViPPO {name} must be a bool, got {value!r}")
        self.graphed_update: GraphedPPOUpdate | None = None
        if cuda_graph_update:
            self.graphed_update = GraphedPPOUpdate(self, list(ppo_params), optimizer)
            self.optimizer = self.graphed_update.optimizer
        else:
            self.optimizer = resolve_optimizer(optimizer)(ppo_params, lr=learning_rate)  # type: ignore
        if not isinstance(estimator_cfg, EstimatorTrainCfg):
            estimator_cfg = EstimatorTrainCfg(**(estimator_cfg or {}))
        self.estimator_cfg = estimator_cfg
        self.overlap: OverlappedEstimatorUpdate | None = None
        if estimator_cfg.overlap:
            self.overlap = OverlappedEstimatorUpdate(
                self._raw_actor.estimator, estimator_rollout, estimator_cfg, self.gpu_world_size
            )
            self.est_trainer = self.overlap.trainer  # trains the learner copy; its optimizer is the one saved
        else:
            self._est_rollout = estimator_rollout
            self.est_trainer = EstimatorTrainer(
                self._raw_actor.estimator, estimator_cfg, self.gpu_world_size, self.grad_reduce_bucket_mb
            )
        # Draws from torch's default CUDA generator (action sampling, PPO's mini-batch permutation) and replays of
        # captured graphs (PPO's, the acting estimator's) must not run beside a background capture of the
        # estimator's gradient step (EstimatorTrainer.capture_lock).
        self._rng_guard: AbstractContextManager = (
            self.est_trainer.capture_lock if estimator_cfg.overlap and estimator_cfg.cuda_graph else nullcontext()
        )
        self.graphed_act = (
            GraphedCall(
                self._policy_step,
                "the policy step (KiViPPO cuda_graph_act; train without --act-cuda-graph)",
                reads=GraphReads(actor=self._raw_actor, critic=self._raw_critic),
            )
            if cuda_graph_act
            else None
        )
        """The policy step (:meth:`_policy_step`) as captured CUDA graphs (``cuda_graph_act``), else None."""
        self.storage_keys = [k for k in storage.observations.keys() if k != FEATURE_KEY]
        g = self._raw_actor.estimator_groups
        self._act_keys = sorted(
            set(self.storage_keys) | {g[s] for s in ("estimator_history", "estimator_depth") if s in g}
        )
        """The observation groups :meth:`_policy_step` reads (the stored ones and the estimator's step inputs)."""
        self.completed_iterations = 0
        """Number of finished ``update()`` calls (saved as the checkpoint's ``iter``)."""
        self.check_for_nan = check_for_nan
        self._nan_seen: torch.Tensor | None = None
        self._nan_sources: list[str] = []

    @property
    def est_rollout(self) -> EstimatorRollout:
        """The estimator buffer the current rollout writes into (with ``overlap``, one of two in turn)."""
        return self.overlap.rollout if self.overlap is not None else self._est_rollout

    # --- rollout ---------------------------------------------------------------------------------------------
    def act(self, obs: TensorDict) -> torch.Tensor:
        actor = self._raw_actor
        state = actor.state_for(obs.batch_size[0])
        self.est_rollout.record_obs(self.storage.step, obs, state)
        with self._rng_guard:  # (the action sample and, with cuda_graph_act, the graph's replay)
            if self.graphed_act is None:
                return super().act(self._stored(obs, actor.estimate(obs)))
            # No capture beside a background estimator update (one default CUDA generator for the process).
            may_capture = self.overlap is None or not self.overlap.running
            actions, values, log_prob, features, actor.estimator_state, *params = self.graphed_act(
                state, *(obs[k] for k in self._act_keys), may_capture=may_capture
            )
        # What rsl-rl 5.5's PPO.act records, from the graph's outputs.
        t = self.transition
        t.hidden_states = (self.actor.get_hidden_state(), self.critic.get_hidden_state())
        t.actions, t.values, t.actions_log_prob = actions, values, log_prob
        t.distribution_params = tuple(params)
        t.observations = self._stored(obs, features)
        return actions

    def _stored(self, obs: TensorDict, features: torch.Tensor) -> TensorDict:
        """What the PPO storage keeps of a step: the actor / critic groups and the estimator features."""
        stored = obs.select(*self.storage_keys)
        stored[FEATURE_KEY] = features
        return stored

    def _policy_step(self, state: torch.Tensor | None, *groups: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        """The policy step of ``act`` as a pure function of tensors (what ``cuda_graph_act`` captures): the estimator
        ``state (N, ...)`` and the observation groups of :attr:`_act_keys` -> ``(actions, values, log_prob,
        features, new state, *distribution params)``, computed as ``actor.estimate`` and rsl-rl's ``PPO.act`` do."""
        actor = self._raw_actor
        obs = TensorDict(
            dict(zip(self._act_keys, groups)),
            batch_size=[groups[0].shape[0]],  # type: ignore[arg-type]
            device=groups[0].device,
        )
        with torch.no_grad():
            features, new_state = actor.estimator.step(*actor.estimator_inputs(obs), state)
        stored = self._stored(obs, features)
        actions = self.actor(stored, stochastic_output=True).detach()
        values = self.critic(stored).detach()
        log_prob = self.actor.get_output_log_prob(actions).detach()  # type: ignore[operator]
        params = tuple(p.detach() for p in self.actor.output_distribution_params)  # type: ignore[union-attr]
        return (actions, values, log_prob, features, new_state, *params)

    def process_env_step(
        self, obs: TensorDict, rewards: torch.Tensor, dones: torch.Tensor, extras: dict[str, torch.Tensor]
    ) -> None:
        if self.check_for_nan:
            self._record_nan(obs, rewards)
        self.est_rollout.record_next(self.storage.step, obs, dones)
        super().process_env_step(obs, rewards, dones, extras)

    def _record_nan(self, obs: TensorDict, rewards: torch.Tensor) -> None:
        """Accumulate, on the device, whether each observation group and the rewards held a NaN this rollout
        (rsl-rl's ``check_for_nan`` tests them at every step with a host sync each; :meth:`update` checks once)."""
        # One norm per tensor (one multi-tensor launch on CUDA): NaN exactly where the tensor holds a NaN (an inf or
        # an overflowing square gives inf, not NaN).
        tensors = [t if t.is_floating_point() else t.float() for t in list(obs.values()) + [rewards]]
        flags = torch.isnan(torch.stack(torch._foreach_norm(tensors)))
        if self._nan_seen is None:
            self._nan_sources = [f"observation group '{k}'" for k in obs.keys()] + ["rewards"]
            self._nan_seen = flags
        else:
            self._nan_seen |= flags

    def _raise_on_nan(self) -> None:
        """Raise ``ValueError`` naming what held NaNs during the rollout (one host sync per iteration)."""
        if self._nan_seen is None:
            return
        seen, self._nan_seen = self._nan_seen.tolist(), None
        bad = [name for name, flag in zip(self._nan_sources, seen) if flag]
        if bad:
            raise ValueError(
                f"the env returned NaN values in its {', '.join(bad)} during the last rollout; the update "
                "was not run (this usually indicates a bug in the env's step() or reset())"
            )

    # --- update ----------------------------------------------------------------------------------------------
    def update(self) -> dict[str, float]:
        self._raise_on_nan()
        capturing = self.graphed_update is not None and self.graphed_update.will_capture
        if self.overlap is not None and not capturing:
            # The estimator's update of this rollout starts first and runs in the background beside PPO's (they
            # share no data: PPO's mini-batches hold the features cached at rollout time).
            est_losses = self.update_estimator()
            with self._rng_guard:
                loss_dict = self._ppo_update()
        else:
            if self.overlap is not None:  # PPO's update captures its graph: nothing may run beside the capture
                self.overlap.finish()
            loss_dict = self._ppo_update()
            est_losses = self.update_estimator()
        loss_dict.update({f"estimator_{k}": v for k, v in est_losses.items()})
        self.completed_iterations += 1
        return loss_dict

    def _ppo_update(self) -> dict[str, float]:
        """rsl-rl's PPO update, or the same through captured mini-batch steps (``cuda_graph_update``)."""
        if self.graphed_update is not None:
            return self.graphed_update.update()
        return super().update()

    def update_estimator(self) -> dict[str, float]:
        """Estimator epochs on the current rollout, then its history normaliser update.

        With ``overlap``: waits for the update of the previous rollout (its weights go to the acting estimator) and
        starts the one of this rollout in the background; returns the finished update's losses (none at the first
        iteration).
        """
        if self.overlap is not None:
            self.overlap.finish()
            losses = self.overlap.take_losses() or {}
            self.overlap.start()
            return losses
        losses = self.est_trainer.update(self.est_rollout)
        self._raw_actor.estimator.update_normalization(self.est_rollout.history)
        return losses

    # --- persistence -----------------------------------------------------------------------------------------
    def save(self) -> dict:
        if self.overlap is not None:
            self.overlap.finish()  # the checkpoint holds the newest estimator (its losses are logged next update)
        saved = super().save()
        if self.graphed_update is not None:  # float lr, not capturable: what an eager PPO loads
            saved["optimizer_state_dict"] = self.graphed_update.portable_state_dict()
        saved["estimator_optimizer_state_dict"] = self.est_trainer.optimizer.state_dict()
        saved["completed_iterations"] = self.completed_iterations
        return saved

    def load(self, loaded_dict: dict, load_cfg: dict | None, strict: bool) -> bool:
        if self.overlap is not None:
            self.overlap.finish()
        load_iteration = super().load(loaded_dict, load_cfg, strict)
        if self.graphed_update is not None and (load_cfg is None or load_cfg.get("optimizer")):
            self.graphed_update.bind_learning_rate()  # Adam reads the device learning rate again
        if self.overlap is not None:
            self.overlap.load_from_acting()
        if load_cfg is None or load_cfg.get("optimizer"):
            self.est_trainer.load_optimizer_state(loaded_dict["estimator_optimizer_state_dict"])
        if load_iteration:
            self.completed_iterations = int(loaded_dict.get("completed_iterations", loaded_dict["iter"]))
        return load_iteration

    # --- construction ----------------------------------------------------------------------------------------
    @staticmethod
    def construct_algorithm(obs: TensorDict, env: VecEnv, cfg: dict, device: str) -> KiViPPO:
        """Build actor, critic, RolloutStorage (actor/critic groups + features), the estimator side buffer, KiViPPO."""
        alg_class, alg_cfg = resolve_class(cfg["algorithm"])
        actor_class, actor_cfg = resolve_class(cfg["actor"])
        critic_class, critic_cfg = resolve_class(cfg["critic"])
        cfg["obs_groups"] = resolve_obs_groups(obs, cfg["obs_groups"], ["actor", "critic"])
        obs_groups = cfg["obs_groups"]

        actor: KiViActor = actor_class(obs, obs_groups, "actor", env.num_actions, **actor_cfg).to(device)
        if not isinstance(actor, KiViActor):
            raise TypeError(f"KiViPPO needs a KiViActor actor, got {type(actor).__name__}")
        critic = critic_class(obs, obs_groups, "critic", 1, **critic_cfg).to(device)
        print(f"Actor Model: {actor}\nCritic Model: {critic}")

        n, steps = env.num_envs, cfg["num_steps_per_env"]
        keys = list(dict.fromkeys(obs_groups["actor"] + obs_groups["critic"]))
        template = TensorDict({k: obs[k] for k in keys}, batch_size=[n], device=obs.device)
        template[FEATURE_KEY] = torch.zeros(n, actor.estimator.feature_dim, device=obs.device)
        storage = RolloutStorage("rl", n, steps, template, [env.num_actions], device)

        est_cfg = EstimatorTrainCfg(**alg_cfg.pop("estimator_cfg", None) or {})
        rollout = EstimatorRollout(
            n,
            steps,
            actor.estimator.dims,
            actor.estimator_groups,
            actor.estimator.state_shape,
            est_cfg.depth_dtype,
            device,
        )
        alg: KiViPPO = alg_class(
            actor,
            critic,
            storage,
            estimator_rollout=rollout,
            estimator_cfg=est_cfg,
            device=device,
            **alg_cfg,
            multi_gpu_cfg=cfg["multi_gpu"],
        )
        alg.compile(cfg.get("torch_compile_mode"))
        return alg

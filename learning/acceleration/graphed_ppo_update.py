"""PPO's update with each mini-batch step one captured CUDA graph (``KiViPPO(cuda_graph_update=True)``).

rsl-rl's ``PPO.update`` is bound by Python dispatch at 4096 envs, not by arithmetic: every mini-batch is about 345
ATen ops (the actor's and critic's forward, the clipped losses, backward, two gradient clips, Adam), each launched
from Python, and five host synchronisations (the adaptive learning-rate test reads the KL twice, three ``.item()``
loss reads); 5 epochs x 4 mini-batches took 0.18 s on an H100 beside a 0.36 s rollout (2026-12-15).

:class:`GraphedPPOUpdate` computes the same update as rsl-rl 5.5's ``PPO.update`` for a feed-forward actor and
critic (no RND, no symmetry, one process, float32) on static buffers: per update the rollout storage is copied into
flat buffers and permuted with the same ``torch.randperm`` call; per mini-batch its indices are copied into a static
index and one captured graph replays the gather, the forward pass, the losses, the backward pass, both clips and
Adam. The adaptive schedule's rule runs on the device: the learning rate is a device tensor that Adam reads and the
graph updates from the mini-batch's KL (``/1.5`` above ``2 x desired_kl``, ``x1.5`` below ``desired_kl / 2``,
clamped to ``[1e-5, 1e-2]``). The loss sums stay on the device and are read once per update. The action sample that
rsl-rl draws in the actor's forward pass (and does not use) is not drawn. Each step ends by detaching the action
distribution from its forward pass, so no autograd graph outlives the step: a graph kept alive into the capture would
have torch reuse the warm-up's gradient-accumulation nodes, on the warm-up's stream, inside the capture (torch 2.11
warns "The AccumulateGrad node's stream does not match ..."). On a CPU device nothing is captured: the same buffers
run eagerly, which is what the CPU tests compare with rsl-rl's update; on CUDA, ``capture = False`` runs them eagerly
too (the CUDA test's reference for the replayed graph).
"""

from __future__ import annotations

import torch
import torch.nn as nn
from rsl_rl.algorithms import PPO

from learning.acceleration.graph_reads import GraphReads
from learning.acceleration.graphed_call import capture_cuda_graph, off_the_legacy_stream

NAME = "PPO's mini-batch step (KiViPPO cuda_graph_update; train without --ppo-cuda-graph)"


class GraphedPPOUpdate:
    """The mini-batch loop of ``ppo``'s update through static buffers and (on CUDA) one captured graph.

    Args:
        ppo: the algorithm (its actor, critic, storage and hyperparameters; its optimizer is replaced by
            :attr:`optimizer`).
        warmup_steps: eager mini-batch steps before the capture (CUDA only; they create Adam's state).

    Attributes:
        optimizer: Adam over ``params`` with the device learning rate :attr:`lr` (capturable on CUDA).
        lr: ``()`` float32 device tensor, the learning rate the graph's schedule updates.
        capture: whether the step is captured and replayed (True on CUDA; False runs the same buffers and the same
            capturable Adam eagerly, step by step).
        captures: CUDA graphs captured so far.

    Raises:
        ValueError: naming what rsl-rl's update would do that this one does not (recurrent models, RND, symmetry,
            several processes, mixed precision, an optimizer other than Adam).
    """

    def __init__(self, ppo: PPO, params, optimizer: str = "adam", warmup_steps: int = 3) -> None:
        unsupported = {
            "a recurrent actor or critic": ppo.actor.is_recurrent or ppo.critic.is_recurrent,
            "rnd_cfg": bool(ppo.rnd),
            "symmetry_cfg": bool(ppo.symmetry),
            "several processes (multi_gpu_cfg)": ppo.is_multi_gpu,
            "use_mixed_precision": ppo.use_mixed_precision,
            f"optimizer {optimizer!r} (only 'adam')": optimizer.lower() != "adam",
            "an action distribution without detach_graph() (learning.action_distribution)": not callable(
                getattr(ppo.actor.distribution, "detach_graph", None)
            ),
        }
        bad = [name for name, on in unsupported.items() if on]
        if bad:
            raise ValueError(f"cuda_graph_update does not support {', '.join(bad)}")
        self.ppo = ppo
        st = ppo.storage
        self.device = torch.device(ppo.device)
        self.use_graph = self.device.type == "cuda"
        self.capture = self.use_graph
        self.warmup_steps = warmup_steps
        self.n = st.num_envs * st.num_transitions_per_env
        self.mb = self.n // ppo.num_mini_batches
        self.lr = torch.tensor(float(ppo.learning_rate), dtype=torch.float32, device=self.device)
        self.optimizer = torch.optim.Adam(params, lr=self.lr, capturable=self.use_graph)
        flat = lambda t: torch.zeros_like(t.flatten(0, 1))  # noqa: E731
        self.obs = st.observations.flatten(0, 1).clone().zero_()
        self.actions, self.values, self.returns = flat(st.actions), flat(st.values), flat(st.returns)
        self.old_log_prob, self.advantages = flat(st.actions_log_prob), flat(st.values)
        self.old_params: tuple[torch.Tensor, ...] | None = None  # shapes known after the first rollout
        self.idx = torch.zeros(self.mb, dtype=torch.long, device=self.device)
        self.sums = torch.zeros(3, device=self.device)  # value, surrogate, entropy over the update's mini-batches
        self.steps = 0
        self.captures = 0
        self._graph: torch.cuda.CUDAGraph | None = None
        self.reads = GraphReads({"optimizer": self.optimizer}, actor=ppo._raw_actor, critic=ppo._raw_critic)
        """The actor's, the critic's and Adam's tensors the step uses in place, checked before each step past the
        warm-up."""

    @property
    def will_capture(self) -> bool:
        """Whether the next update captures the graph (nothing may draw from torch's default CUDA generator on
        another thread meanwhile: a capture flags it for the whole process)."""
        return self.capture and self._graph is None

    def reset(self) -> None:
        """Drop the captured graph (after the optimizer's state was replaced); the next update captures again."""
        self._graph = None
        self.reads.clear()
        self.steps = 0

    def bind_learning_rate(self) -> None:
        """After ``optimizer.load_state_dict``: the loaded (float) learning rate goes into :attr:`lr`, Adam reads
        :attr:`lr` again, its ``capturable`` flag and step counters follow this device; the graph is dropped."""
        for group in self.optimizer.param_groups:
            self.lr.fill_(float(group["lr"]))
            group["lr"] = self.lr
            group["capturable"] = self.use_graph
            for p in group["params"]:
                state = self.optimizer.state.get(p)
                if state and "step" in state:
                    state["step"] = state["step"].to(device=p.device if self.use_graph else "cpu", dtype=torch.float32)
        self.ppo.learning_rate = float(self.lr)
        self.reset()

    def portable_state_dict(self) -> dict:
        """The optimizer's state as an eager rsl-rl Adam saves it (float ``lr``, not capturable, CPU step counters),
        so any trainer loads the checkpoint; the live optimizer is left as it is. ``Optimizer.state_dict()`` returns
        the live per-parameter state dicts: setting their ``step`` would rebind the live Adam's step counters while
        the captured graph went on adding 1 per replay at the old, freed addresses (an H100 run of 2026-12-21,
        CHANGELOG.md). So they are copied first."""
        state = self.optimizer.state_dict()
        state["state"] = {k: dict(v) for k, v in state["state"].items()}
        for group in state["param_groups"]:
            group["lr"] = float(group["lr"])
            group["capturable"] = False
        for s in state["state"].values():
            if "step" in s:
                s["step"] = s["step"].detach().to("cpu", torch.float32)
        return state

    # --- the update ----------------------------------------------------------------------------------------------
    def _stage(self) -> torch.Tensor:
        """Copy the rollout storage into the flat buffers; returns the permutation (rsl-rl's ``randperm`` call)."""
        st = self.ppo.storage
        with torch.no_grad():
            self.obs.update_(st.observations.flatten(0, 1))
            for dst, src in (
                (self.actions, st.actions),
                (self.values, st.values),
                (self.returns, st.returns),
                (self.old_log_prob, st.actions_log_prob),
                (self.advantages, st.advantages),
            ):
                dst.copy_(src.flatten(0, 1))
            params = tuple(p.flatten(0, 1) for p in st.distribution_params)
            if self.old_params is None or any(a.shape != b.shape for a, b in zip(self.old_params, params)):
                self.old_params = tuple(torch.empty_like(p) for p in params)
                self.reset()
            for dst, src in zip(self.old_params, params):
                dst.copy_(src)
        return torch.randperm(self.ppo.num_mini_batches * self.mb, requires_grad=False, device=self.device)

    def _body(self) -> None:
        """One mini-batch step of rsl-rl's PPO update over the static buffers (what the graph captures)."""
        p = self.ppo
        actor, critic, i = p.actor, p.critic, self.idx
        obs = self.obs[i]
        actions, old_values, returns = self.actions[i], self.values[i], self.returns[i]
        old_log_prob, advantages = self.old_log_prob[i], self.advantages[i]
        old_params = tuple(t[i] for t in self.old_params)  # type: ignore[union-attr]
        if p.normalize_advantage_per_mini_batch:
            with torch.no_grad():
                advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
        actor.distribution.update(actor.mlp(actor.get_latent(obs)))  # the actor's forward pass, without a sample
        log_prob = actor.get_output_log_prob(actions)
        values = critic(obs)
        entropy = actor.output_entropy
        if p.desired_kl is not None and p.schedule == "adaptive":
            with torch.no_grad():
                kl_mean = torch.mean(actor.get_kl_divergence(old_params, actor.output_distribution_params))
                lr = self.lr
                lowered = torch.clamp(lr / 1.5, min=1e-5)
                raised = torch.clamp(lr * 1.5, max=1e-2)
                lr.copy_(
                    torch.where(
                        kl_mean > p.desired_kl * 2.0,
                        lowered,
                        torch.where((kl_mean < p.desired_kl / 2.0) & (kl_mean > 0.0), raised, lr),
                    )
                )
        ratio = torch.exp(log_prob - torch.squeeze(old_log_prob))
        surrogate = -torch.squeeze(advantages) * ratio
        surrogate_clipped = -torch.squeeze(advantages) * torch.clamp(ratio, 1.0 - p.clip_param, 1.0 + p.clip_param)
        surrogate_loss = torch.max(surrogate, surrogate_clipped).mean()
        if p.use_clipped_value_loss:
            value_clipped = old_values + (values - old_values).clamp(-p.clip_param, p.clip_param)
            value_loss = torch.max((values - returns).pow(2), (value_clipped - returns).pow(2)).mean()
        else:
            value_loss = (returns - values).pow(2).mean()
        loss = surrogate_loss + p.value_loss_coef * value_loss - p.entropy_coef * entropy.mean()
        loss.backward()
        nn.utils.clip_grad_norm_(actor.parameters(), p.max_grad_norm)
        nn.utils.clip_grad_norm_(critic.parameters(), p.max_grad_norm)
        self.optimizer.step()
        with torch.no_grad():
            self.sums += torch.stack([value_loss.detach(), surrogate_loss.detach(), entropy.mean().detach()])
        actor.distribution.detach_graph()  # no autograd graph outlives the step (module docstring)

    def _capture(self) -> None:
        self.optimizer.zero_grad(set_to_none=True)  # the backward pass allocates the gradients in the graph's pool
        self._graph, _ = capture_cuda_graph(self._body, NAME)
        self.captures += 1

    def _step(self) -> None:
        if self.steps >= self.warmup_steps:
            self.reads.check(NAME)  # (on a CPU too: the graph's contract, though the step runs eagerly)
        if not self.capture or self.steps < self.warmup_steps:
            with off_the_legacy_stream(self.device):
                self.optimizer.zero_grad(set_to_none=True)
                self._body()
        else:
            if self._graph is None:
                self._capture()  # the capture does not run the step: replay it
            self._graph.replay()  # type: ignore[union-attr]
        self.steps += 1

    def update(self) -> dict[str, float]:
        """rsl-rl's ``PPO.update``: the epochs x mini-batches, the normaliser update, the mean losses; clears the
        storage. One host synchronisation (the loss means and the learning rate)."""
        p = self.ppo
        perm = self._stage()
        self.lr.fill_(float(p.learning_rate))  # whoever set ppo.learning_rate (a checkpoint load) is followed
        self.sums.zero_()
        for _epoch in range(p.num_learning_epochs):
            for i in range(p.num_mini_batches):
                self.idx.copy_(perm[i * self.mb : (i + 1) * self.mb])
                self._step()
        obs = p.storage.observations.flatten(0, 1)
        p.actor.update_normalization(obs)
        p.critic.update_normalization(obs)
        num_updates = p.num_learning_epochs * p.num_mini_batches
        *means, lr = torch.cat([self.sums / num_updates, self.lr.view(1)]).tolist()  # the one host sync
        p.learning_rate = lr
        p.storage.clear()
        return {"value": means[0], "surrogate": means[1], "entropy": means[2]}

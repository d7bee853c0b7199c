"""The deployable policy graph: actor + Kinesthetic + Visuospatial modules with the recurrent state as explicit I/O.

A checkpoint saved by :class:`learning.runner_cfg.KiViRunner` is loaded **without the physics env**: the actor is
rebuilt from ``checkpoint["kivi"]`` (variant, obs_shapes, config) on zero observations of the saved shapes and its
weights (MLP, estimator, observation and history normalisers) are loaded strictly.

Graph signature (``B`` = batch, 1 on the robot; names are the ONNX input/output names)::

    inputs : obs (B, D), history (B, L, D) [, depth (B, C, H, W)] [, memory (B, *state)] , is_first (B,)
    outputs: actions (B, A) [, memory_out (B, *state)], history_out (B, L, D)

- ``obs`` is o_t (raw, unnormalised; the rsl-rl empirical normalisers are constants inside the graph), in the
  layout of ``sim.newton_env.observation_layout.POLICY`` (a checkpoint of another width is refused).
- ``history`` is the previous call's ``history_out`` (o_{t-L..t-1}); the graph appends ``obs`` (drops the oldest)
  and returns the result as ``history_out`` = o^H_t, which is what the estimator saw. Where ``is_first`` != 0 the
  history is refilled with ``obs`` (the env's reset rule) and ``memory`` is replaced by the learned initial state,
  so on the first call both may hold anything (zeros).
- ``depth``: the 2-frame buffer in [0, 1], older first (vision variants only).
- ``memory``: memory tokens ``(B, 3, 32)`` (kivi, no_kin) or GRU hidden ``(B, 64)`` (gru); absent for the
  stateless variants (no_memory, blind). Feed ``memory_out`` back on the next call.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
import torch.nn as nn
from tensordict import TensorDict

from learning.checkpoint import CHECKPOINT_FORMAT, META_KEY, CheckpointMismatchError, load_checkpoint
from learning.variants import VARIANTS, get_variant
from sim.newton_env.observation_layout import POLICY

ACTOR_CLASS = "learning.models:KiViActor"


class PolicyGraph(nn.Module):
    """Deterministic one-step policy with explicit state; see the module docstring for the signature."""

    def __init__(self, actor) -> None:
        super().__init__()
        actor = copy.deepcopy(actor).to("cpu").eval()
        self.obs_normalizer = actor.obs_normalizer
        self.mlp = actor.mlp
        self.estimator = actor.estimator
        self.deterministic_output = (
            actor.distribution.as_deterministic_output_module() if actor.distribution is not None else nn.Identity()
        )
        for p in self.parameters():
            p.requires_grad_(False)
        self.eval()
        dims = self.estimator.dims
        self.obs_dim = dims.obs_dim
        self.history_len = dims.history_len
        self.depth_shape = tuple(dims.depth_shape) if self.estimator.visuospatial is not None else None
        self.state_shape = self.estimator.state_shape
        self.memory_kind = self.estimator.cfg.memory if self.depth_shape is not None else "none"
        self.num_actions = self._num_actions()
        self.use_vision = self.depth_shape is not None
        self.is_recurrent = self.state_shape is not None

        self.input_names = ["obs", "history"]
        self.input_shapes: dict[str, tuple[int, ...]] = {
            "obs": (self.obs_dim,),
            "history": (self.history_len, self.obs_dim),
        }
        if self.use_vision:
            self.input_names.append("depth")
            self.input_shapes["depth"] = self.depth_shape  # type: ignore[assignment]
        if self.is_recurrent:
            self.input_names.append("memory")
            self.input_shapes["memory"] = tuple(self.state_shape)  # type: ignore[arg-type]
        self.input_names.append("is_first")
        self.input_shapes["is_first"] = ()
        self.output_names = ["actions"] + (["memory_out"] if self.is_recurrent else []) + ["history_out"]
        self.output_shapes = {"actions": (self.num_actions,), "history_out": self.input_shapes["history"]}
        if self.is_recurrent:
            self.output_shapes["memory_out"] = self.input_shapes["memory"]

    def _num_actions(self) -> int:
        with torch.no_grad():
            latent = torch.zeros(1, self.mlp[0].in_features)
            return int(self.deterministic_output(self.mlp(latent)).shape[-1])

    def forward(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, ...]:
        named = dict(zip(self.input_names, inputs))
        obs, history, is_first = named["obs"], named["history"], named["is_first"]
        first = (is_first.reshape(-1) != 0).view(-1, 1, 1)
        new = obs.unsqueeze(1)
        history_out = torch.cat([history[:, 1:], new], dim=1)
        history_out = torch.where(first, new.expand_as(history_out), history_out)
        state = self.estimator.reset_state(named["memory"], is_first.reshape(-1)) if self.is_recurrent else None
        features, new_state = self.estimator.step(history_out, named.get("depth"), state)
        actions = self.deterministic_output(self.mlp(torch.cat([self.obs_normalizer(obs), features], dim=-1)))
        if self.is_recurrent:
            return actions, new_state, history_out
        return actions, history_out

    def dummy_inputs(self, batch: int = 2, seed: int | None = None) -> tuple[torch.Tensor, ...]:
        """Inputs of the right shapes (random with ``seed``, else zeros; ``is_first`` = 1 at even rows)."""
        g = torch.Generator().manual_seed(seed) if seed is not None else None
        out = []
        for name in self.input_names:
            shape = (batch, *self.input_shapes[name])
            if name == "is_first":
                out.append((torch.arange(batch) % 2 == 0).float())
            elif g is None:
                out.append(torch.zeros(shape))
            elif name == "depth":
                out.append(torch.rand(shape, generator=g))
            else:
                out.append(torch.randn(shape, generator=g))
        return tuple(out)

    def get_dummy_inputs(self) -> tuple[torch.Tensor, ...]:
        """rsl-rl's export hook (``runner.export_policy_to_onnx/jit``): zero inputs of batch 1."""
        return self.dummy_inputs(batch=1)

    def initial_memory(self, batch: int = 1) -> torch.Tensor | None:
        """The learned initial state (what ``is_first`` substitutes), ``None`` for stateless variants."""
        with torch.no_grad():
            return self.estimator.initial_state(batch)


# --- checkpoint loading -----------------------------------------------------------------------------------------
@dataclass
class LoadedPolicy:
    actor: nn.Module
    variant: str
    meta: dict
    iteration: int | None
    path: str


def _fail(path: str, msg: str) -> CheckpointMismatchError:
    return CheckpointMismatchError(f"checkpoint {path}: {msg}")


def _num_actions_from_state(state: dict, path: str) -> int:
    for key in ("distribution.std_param", "distribution.log_std_param"):
        if key in state:
            return int(state[key].shape[-1])
    weights = sorted(k for k in state if k.startswith("mlp.") and k.endswith(".weight"))
    if not weights:
        raise _fail(path, "actor_state_dict has no 'mlp.*.weight' entries (not a KiViActor checkpoint)")
    last = max(weights, key=lambda k: int(k.split(".")[1]))
    return int(state[last].shape[0])


def load_policy(path: str, map_location: str = "cpu", trust: bool | None = None) -> LoadedPolicy:
    """Rebuild the trained :class:`learning.models.KiViActor` of a KiViRunner checkpoint on the CPU, no env needed.

    The file is read by :func:`learning.checkpoint.load_checkpoint` (weights only; ``trust``: full pickle, default
    the :func:`learning.checkpoint.trusted_checkpoints` setting).

    Raises:
        FileNotFoundError: ``path`` does not exist.
        CheckpointLoadError / UnsafeCheckpointError: unreadable (empty, truncated, not a torch file, not a dict) or
            refused by the safe loader.
        CheckpointMismatchError: not a KiVi checkpoint (no ``'kivi'`` metadata, other format, unknown variant,
            not a KiViActor, weights that do not fit the rebuilt model).
    """
    import os

    from rsl_rl.utils import resolve_class

    path = str(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    ckpt = load_checkpoint(path, map_location, trust=trust)
    meta = ckpt.get(META_KEY)
    if not isinstance(meta, dict):
        raise _fail(path, f"has no '{META_KEY}' metadata (not saved by KiViRunner)")
    if meta.get("format") != CHECKPOINT_FORMAT:
        raise _fail(path, f"metadata format {meta.get('format')!r} != supported {CHECKPOINT_FORMAT}")
    for key in ("variant", "obs_shapes", "config"):
        if key not in meta:
            raise _fail(path, f"'{META_KEY}' metadata lacks '{key}'")
    variant = meta["variant"]
    if variant not in VARIANTS:
        raise _fail(path, f"unknown variant {variant!r}; known variants: {list(VARIANTS)}")
    if "actor_state_dict" not in ckpt:
        raise _fail(path, "has no 'actor_state_dict'")
    cfg = meta["config"]
    if (
        not isinstance(cfg, dict)
        or not isinstance(cfg.get("obs_groups"), dict)
        or not isinstance(meta["obs_shapes"], dict)
    ):
        raise _fail(path, f"'{META_KEY}' metadata has no usable 'config.obs_groups' / 'obs_shapes'")
    actor_cfg = dict(cfg.get("actor", {}))
    if actor_cfg.get("class_name") != ACTOR_CLASS:
        raise _fail(path, f"actor class {actor_cfg.get('class_name')!r} != {ACTOR_CLASS!r}")
    if actor_cfg.get("variant", variant) != variant:
        raise _fail(path, f"actor variant {actor_cfg.get('variant')!r} != metadata variant {variant!r}")
    try:
        est_cfg = get_variant(variant, actor_cfg.get("estimator_cfg") or None)
    except (KeyError, TypeError, ValueError) as e:
        raise _fail(path, f"its estimator config does not fit variant '{variant}': {e}") from e
    obs_groups = {k: list(v) for k, v in cfg["obs_groups"].items()}
    shapes = {g: tuple(int(s) for s in v) for g, v in meta["obs_shapes"].items()}
    needed = ["actor", *est_cfg.required_sets]
    for s in needed:
        if s not in obs_groups:
            raise _fail(path, f"config obs_groups lacks the set '{s}' needed by variant '{variant}'")
        for g in obs_groups[s]:
            if g not in shapes:
                raise _fail(path, f"obs group '{g}' (set '{s}') has no saved shape in '{META_KEY}.obs_shapes'")
    hist_shape = shapes[obs_groups["estimator_history"][0]]
    actor_groups = obs_groups["actor"]
    if len(actor_groups) != 1 or shapes[actor_groups[0]] != hist_shape[-1:]:
        raise _fail(
            path,
            f"the deploy graph needs the actor to read exactly the history step o_t {hist_shape[-1:]}, "
            f"got actor groups {actor_groups} with shapes {[shapes[g] for g in actor_groups]}",
        )
    if hist_shape[-1:] != (POLICY.dim(),):
        raise _fail(
            path,
            f"its o_t has {hist_shape[-1]} entries, the observation layout of the env and the deploy contract "
            f"(sim/newton_env/observation_layout.py) {POLICY.dim()}",
        )
    obs = TensorDict({g: torch.zeros(1, *s) for g, s in shapes.items()}, batch_size=[1])
    state = ckpt["actor_state_dict"]
    actor_class, kwargs = resolve_class(actor_cfg)
    try:
        actor = actor_class(obs, obs_groups, "actor", _num_actions_from_state(state, path), **kwargs)
        actor.load_state_dict(state, strict=True)
    except CheckpointMismatchError:
        raise
    except (RuntimeError, KeyError, ValueError, TypeError) as e:
        raise _fail(path, f"weights do not fit the {variant} actor rebuilt from its metadata: {e}") from e
    actor.eval()
    return LoadedPolicy(actor=actor, variant=variant, meta=meta, iteration=ckpt.get("iter"), path=path)


# --- export -----------------------------------------------------------------------------------------------------
def _dynamic_shapes(graph: PolicyGraph):
    batch = torch.export.Dim("batch", min=1, max=4096)
    return (tuple({0: batch} for _ in graph.input_names),)  # one entry: the *inputs varargs


def export_onnx(graph: PolicyGraph, path: str, opset: int = 18) -> None:
    """ONNX (dynamo exporter, dynamic batch) with the names of :attr:`PolicyGraph.input_names` / output_names."""
    graph = graph.eval()
    with torch.no_grad():
        program = torch.onnx.export(
            graph,
            graph.dummy_inputs(batch=2),
            None,
            input_names=graph.input_names,
            output_names=graph.output_names,
            opset_version=opset,
            dynamo=True,
            dynamic_shapes=_dynamic_shapes(graph),
            external_data=False,
            verbose=False,
        )
    program.save(str(path), external_data=False)


def export_torchscript(graph: PolicyGraph, path: str) -> torch.jit.ScriptModule:
    """TorchScript (``torch.jit.trace`` on CPU; any batch size), positional inputs in :attr:`input_names` order."""
    graph = graph.eval()
    with torch.no_grad():
        traced = torch.jit.trace(graph, graph.dummy_inputs(batch=2), check_trace=False)
    traced.save(str(path))
    return traced

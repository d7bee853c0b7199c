"""Deployment export: checkpoint -> ONNX / TorchScript policy graph with explicit state + JSON contract.

Usage::

    from learning.deploy import export_policy
    result = export_policy("logs/kivi/model_1500.pt", onnx_path="deploy/policy.onnx",
                           torchscript_path="deploy/policy.pt", json_path="deploy/policy.json")

See docs/DEPLOYMENT.md for the graph signature and the robot-side loop.
"""

from __future__ import annotations

import json
import logging
import os
import warnings
from dataclasses import dataclass, field

import numpy as np
import torch

from learning.deploy.contract import CONTRACT_FORMAT, build_contract
from learning.deploy.policy_graph import (
    LoadedPolicy,
    PolicyGraph,
    export_onnx,
    export_torchscript,
    load_policy,
)


@dataclass
class ExportResult:
    graph: PolicyGraph
    contract: dict
    paths: dict[str, str] = field(default_factory=dict)
    max_abs_error: dict[str, float] = field(default_factory=dict)


def _quiet_loggers() -> None:
    """Silence the dynamo/ONNX exporter chatter (deprecation and registration messages)."""
    for name in ("torch.onnx", "torch._dynamo", "torch.export", "torch._export", "onnxscript"):
        logging.getLogger(name).setLevel(logging.ERROR)


def rollout_inputs(
    graph: PolicyGraph, steps: int = 5, batch: int = 2, seed: int = 0, reset_at: tuple[int, ...] = (0, 3)
) -> list[dict[str, np.ndarray]]:
    """Random per-step inputs ``obs``, ``depth``, ``is_first`` (float32) for a ``steps``-long closed-loop check;
    ``is_first`` = 1 at ``reset_at`` for every row (row 1 also at step 2 when batch > 1)."""
    g = torch.Generator().manual_seed(seed)
    out = []
    for t in range(steps):
        step = {"obs": torch.randn(batch, graph.obs_dim, generator=g)}
        if graph.use_vision:
            step["depth"] = torch.rand(batch, *graph.depth_shape, generator=g)
        first = torch.full((batch,), 1.0 if t in reset_at else 0.0)
        if batch > 1 and t == 2:
            first[1] = 1.0
        step["is_first"] = first
        out.append({k: v.numpy() for k, v in step.items()})
    return out


def run_closed_loop(
    call, graph: PolicyGraph, steps_inputs: list[dict[str, np.ndarray]], seed: int = 1
) -> list[dict[str, np.ndarray]]:
    """Run ``call(feeds: dict[name, ndarray]) -> list[ndarray]`` (outputs in ``graph.output_names`` order) for the
    given steps, feeding ``memory_out`` / ``history_out`` back; step 0 starts from random memory and history."""
    g = torch.Generator().manual_seed(seed)
    batch = steps_inputs[0]["obs"].shape[0]
    history = torch.randn(batch, *graph.input_shapes["history"], generator=g).numpy()
    memory = torch.randn(batch, *graph.input_shapes["memory"], generator=g).numpy() if graph.is_recurrent else None
    outs = []
    for step in steps_inputs:
        feeds = {"obs": step["obs"], "history": history, "is_first": step["is_first"]}
        if graph.use_vision:
            feeds["depth"] = step["depth"]
        if graph.is_recurrent:
            feeds["memory"] = memory
        result = dict(zip(graph.output_names, call({n: feeds[n] for n in graph.input_names})))
        history = result["history_out"]
        memory = result.get("memory_out")
        outs.append(result)
    return outs


def torch_call(module):
    """Adapter of a torch / TorchScript graph to :func:`run_closed_loop`'s ``call``."""

    def call(feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        with torch.no_grad():
            res = module(*[torch.from_numpy(np.ascontiguousarray(v)) for v in feeds.values()])
        return [r.numpy() for r in res]

    return call


def onnx_call(path: str):
    """Adapter of an onnxruntime InferenceSession (CPU) to :func:`run_closed_loop`'s ``call``."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    names = [o.name for o in sess.get_outputs()]

    def call(feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        return sess.run(names, feeds)

    return call


def max_closed_loop_error(graph: PolicyGraph, call, steps: int = 5) -> float:
    """Max abs difference of ``call`` from the torch graph over a ``steps``-long closed loop (with resets)."""
    inputs = rollout_inputs(graph, steps)
    ref = run_closed_loop(torch_call(graph), graph, inputs)
    got = run_closed_loop(call, graph, inputs)
    return float(max(np.abs(r[k] - o[k]).max() for r, o in zip(ref, got) for k in graph.output_names))


def export_policy(
    checkpoint: str,
    onnx_path: str | None = None,
    torchscript_path: str | None = None,
    json_path: str | None = None,
    verify: bool = True,
    opset: int = 18,
) -> ExportResult:
    """Load ``checkpoint`` (no env), export the graph to the given paths and write the JSON contract.

    With ``verify`` the exported files are run for 5 closed-loop steps (memory/history fed back, resets in between)
    against the torch graph; the max abs errors are in ``result.max_abs_error``.

    Raises:
        FileNotFoundError / CheckpointMismatchError: see :func:`load_policy`.
        ValueError: an output path is the checkpoint itself.
    """
    for p in (onnx_path, torchscript_path, json_path):
        if p is not None and os.path.exists(p) and os.path.samefile(p, checkpoint):
            raise ValueError(f"output path {p} would overwrite the checkpoint")
    loaded: LoadedPolicy = load_policy(checkpoint)
    graph = PolicyGraph(loaded.actor)
    result = ExportResult(graph=graph, contract={})
    for p in (onnx_path, torchscript_path, json_path):
        if p is not None:
            os.makedirs(os.path.dirname(os.path.abspath(p)), exist_ok=True)
    _quiet_loggers()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if onnx_path is not None:
            export_onnx(graph, onnx_path, opset)
            result.paths["onnx"] = str(onnx_path)
        if torchscript_path is not None:
            export_torchscript(graph, torchscript_path)
            result.paths["torchscript"] = str(torchscript_path)
    if verify:
        if onnx_path is not None:
            result.max_abs_error["onnx"] = max_closed_loop_error(graph, onnx_call(onnx_path))
        if torchscript_path is not None:
            result.max_abs_error["torchscript"] = max_closed_loop_error(
                graph, torch_call(torch.jit.load(str(torchscript_path)))
            )
    files = {k: os.path.basename(v) for k, v in result.paths.items()}
    result.contract = build_contract(
        graph, loaded.variant, files=files, checkpoint=os.path.abspath(checkpoint), iteration=loaded.iteration
    )
    if result.max_abs_error:
        result.contract["verification"] = {"closed_loop_steps": 5, "max_abs_error_vs_torch": result.max_abs_error}
    if json_path is not None:
        with open(json_path, "w") as f:
            json.dump(result.contract, f, indent=2)
            f.write("\n")
        result.paths["json"] = str(json_path)
    return result


__all__ = [
    "CONTRACT_FORMAT",
    "ExportResult",
    "LoadedPolicy",
    "PolicyGraph",
    "build_contract",
    "export_onnx",
    "export_policy",
    "export_torchscript",
    "load_policy",
    "max_closed_loop_error",
    "onnx_call",
    "rollout_inputs",
    "run_closed_loop",
    "torch_call",
]

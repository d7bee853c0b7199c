"""Deployment export: ONNX / TorchScript graph == torch graph == KiViActor over a closed loop with resets."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from synthetic_vec_env import SyntheticVecEnv
from tensordict import TensorDict

from learning import make_runner
from learning.deploy import export_policy, load_policy, onnx_call, rollout_inputs, run_closed_loop, torch_call

ort = pytest.importorskip("onnxruntime")
onnx = pytest.importorskip("onnx")
pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.load` is deprecated:DeprecationWarning")
torch.set_num_threads(2)
ROOT = Path(__file__).resolve().parents[1]
HW = (24, 32)
STEPS = 5
VARIANTS = ["kivi", "gru", "blind", "no_kin", "no_memory"]
EXPECTED_IO = {  # (inputs, outputs) without the batch dim
    "kivi": (
        {"obs": (45,), "history": (10, 45), "depth": (2, *HW), "memory": (3, 32), "is_first": ()},
        {"actions": (12,), "memory_out": (3, 32), "history_out": (10, 45)},
    ),
    "no_kin": (
        {"obs": (45,), "history": (10, 45), "depth": (2, *HW), "memory": (3, 32), "is_first": ()},
        {"actions": (12,), "memory_out": (3, 32), "history_out": (10, 45)},
    ),
    "gru": (
        {"obs": (45,), "history": (10, 45), "depth": (2, *HW), "memory": (64,), "is_first": ()},
        {"actions": (12,), "memory_out": (64,), "history_out": (10, 45)},
    ),
    "no_memory": (
        {"obs": (45,), "history": (10, 45), "depth": (2, *HW), "is_first": ()},
        {"actions": (12,), "history_out": (10, 45)},
    ),
    "blind": ({"obs": (45,), "history": (10, 45), "is_first": ()}, {"actions": (12,), "history_out": (10, 45)}),
}


def _make_checkpoint(variant: str, path: Path) -> str:
    """A small untrained runner with non-trivial normaliser statistics (so baking them in is checked)."""
    torch.manual_seed(0)
    runner = make_runner(SyntheticVecEnv(num_envs=4, depth_hw=HW, seed=1), variant, log_dir=None)
    g = torch.Generator().manual_seed(7)
    actor = runner.alg.actor
    for norm in (actor.obs_normalizer, actor.estimator.history_normalizer):
        norm._mean.copy_(torch.randn(norm._mean.shape, generator=g))
        norm._std.copy_(0.5 + torch.rand(norm._std.shape, generator=g))
        norm._var.copy_(norm._std.square())
    runner.save(str(path))
    return str(path)


@pytest.fixture(scope="module", params=VARIANTS)
def exported(request, tmp_path_factory):
    variant = request.param
    d = tmp_path_factory.mktemp(variant)
    ckpt = _make_checkpoint(variant, d / "model_0.pt")
    res = export_policy(
        ckpt,
        onnx_path=str(d / "policy.onnx"),
        torchscript_path=str(d / "policy.pt"),
        json_path=str(d / "policy.json"),
        verify=False,
    )
    return variant, ckpt, res


def _max_err(a: list[dict], b: list[dict]) -> dict[str, float]:
    return {k: float(max(np.abs(x[k] - y[k]).max() for x, y in zip(a, b))) for k in a[0]}


def test_io_names_and_shapes(exported):
    variant, _, res = exported
    inputs, outputs = EXPECTED_IO[variant]
    onnx.checker.check_model(onnx.load(res.paths["onnx"]))  # self-contained, valid
    sess = ort.InferenceSession(res.paths["onnx"], providers=["CPUExecutionProvider"])
    assert [i.name for i in sess.get_inputs()] == list(inputs)
    assert [o.name for o in sess.get_outputs()] == list(outputs)
    for i in sess.get_inputs():
        assert tuple(i.shape[1:]) == inputs[i.name] and isinstance(i.shape[0], str), (i.name, i.shape)  # dynamic B
    for o in sess.get_outputs():
        assert tuple(o.shape[1:]) == outputs[o.name], (o.name, o.shape)
    contract = json.loads(Path(res.paths["json"]).read_text())
    assert [(i["name"], tuple(i["shape"][1:])) for i in contract["inputs"]] == list(inputs.items())
    assert [(o["name"], tuple(o["shape"][1:])) for o in contract["outputs"]] == list(outputs.items())


def test_onnx_and_torchscript_match_torch_closed_loop(exported):
    """5 steps feeding memory_out / history_out back, resets at steps 0 and 3 (and row 1 at step 2)."""
    _, _, res = exported
    graph = res.graph
    inputs = rollout_inputs(graph, STEPS, batch=2)
    ref = run_closed_loop(torch_call(graph), graph, inputs)
    got = run_closed_loop(onnx_call(res.paths["onnx"]), graph, inputs)
    errors = _max_err(ref, got)
    assert all(e <= 1e-5 for e in errors.values()), errors
    ts = run_closed_loop(torch_call(torch.jit.load(res.paths["torchscript"])), graph, inputs)
    errors_ts = _max_err(ref, ts)
    assert all(e <= 1e-6 for e in errors_ts.values()), errors_ts
    # The memory really is carried (not constant), and batch 1 (the robot) runs too.
    if graph.is_recurrent:
        assert np.abs(ref[1]["memory_out"] - ref[2]["memory_out"])[0].max() > 1e-4
    one = [{k: v[:1] for k, v in step.items()} for step in inputs]
    errors_one = _max_err(
        run_closed_loop(torch_call(graph), graph, one), run_closed_loop(onnx_call(res.paths["onnx"]), graph, one)
    )
    assert all(e <= 1e-5 for e in errors_one.values()), errors_one


def test_graph_equals_actor_with_env_semantics(exported):
    """The torch graph reproduces KiViActor inference (normalisers, history rule, reset rule) step by step."""
    _, ckpt, res = exported
    graph = res.graph
    actor = load_policy(ckpt).actor
    groups = actor.estimator_groups
    inputs = rollout_inputs(graph, STEPS, batch=2)
    outs = run_closed_loop(torch_call(graph), graph, inputs)
    history = None
    for t, (step, out) in enumerate(zip(inputs, outs)):
        obs, first = torch.from_numpy(step["obs"]), torch.from_numpy(step["is_first"])
        fresh = obs.unsqueeze(1).expand(-1, graph.history_len, -1)
        history = (
            fresh
            if history is None
            else torch.where(first.view(-1, 1, 1) != 0, fresh, torch.cat([history[:, 1:], obs.unsqueeze(1)], dim=1))
        )
        td = {"policy": obs, groups["estimator_history"]: history}
        if graph.use_vision:
            td[groups["estimator_depth"]] = torch.from_numpy(step["depth"])
        if t == 0:
            actor.reset()  # fresh state: learned initial memory / zero GRU hidden
        else:
            actor.reset(first)
        with torch.no_grad():
            actions = actor(TensorDict(td, batch_size=[obs.shape[0]]))
        np.testing.assert_allclose(out["history_out"], history.numpy(), atol=0)
        np.testing.assert_allclose(out["actions"], actions.numpy(), atol=1e-5)
        if graph.is_recurrent:
            np.testing.assert_allclose(out["memory_out"], actor.estimator_state.numpy(), atol=1e-5)


def test_contract_sidecar(exported):
    variant, _, res = exported
    c = json.loads(Path(res.paths["json"]).read_text())
    assert c["variant"] == variant and c["files"] == {"onnx": "policy.onnx", "torchscript": "policy.pt"}
    assert c["rates"]["policy_hz"] == 50 and c["rates"]["pd_hz"] == 200
    assert (c["control"]["kp"], c["control"]["kd"], c["control"]["action_scale"]) == (30.0, 1.0, 0.25)
    assert c["joints"]["names"][:3] == ["FL_HipX", "FL_HipY", "FL_Knee"] and c["joints"]["names"][-1] == "HR_Knee"
    assert c["joints"]["default_pos"] == [0.0, -0.8, 1.6] * 4
    assert [x["slice"] for x in c["observation"]["layout"]] == [[0, 3], [3, 6], [6, 9], [9, 21], [21, 33], [33, 45]]
    assert c["feedback"]["history_out"] == "history"
    if variant == "blind":
        assert "depth" not in c and c["rates"]["depth_hz"] is None and c["memory"]["kind"] == "none"
    else:
        assert c["rates"]["depth_hz"] == 10
        assert (c["depth"]["near_m"], c["depth"]["far_m"], c["depth"]["height"], c["depth"]["width"]) == (0.1, 2.0, *HW)
        assert c["depth"]["preprocess"]["kwargs"]["width"] == HW[1]


def _cli(argv):
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import export_policy as cli
    finally:
        sys.path.remove(str(ROOT / "scripts"))
    return cli.main(argv)


def test_cli_exports_next_to_each_other(tmp_path, capsys):
    ckpt = _make_checkpoint("blind", tmp_path / "model_0.pt")  # blind: the fastest export
    assert _cli(["--checkpoint", ckpt, "--out", str(tmp_path / "dep" / "policy.onnx")]) == 0
    assert {p.name for p in (tmp_path / "dep").iterdir()} == {"policy.onnx", "policy.pt", "policy.json"}
    out = capsys.readouterr().out
    assert "inputs : obs (B,45), history (B,10,45), is_first (B,)" in out and "max abs error" in out
    c = json.loads((tmp_path / "dep" / "policy.json").read_text())
    assert c["verification"]["max_abs_error_vs_torch"]["onnx"] <= 1e-5


def test_cli_refuses_bad_checkpoints(tmp_path, capsys):
    plain = tmp_path / "plain.pt"
    torch.save({"actor_state_dict": {}}, plain)
    assert _cli(["--checkpoint", str(plain), "--out", str(tmp_path / "a.onnx")]) == 1
    assert "no 'kivi' metadata" in capsys.readouterr().err
    ckpt = torch.load(_make_checkpoint("blind", tmp_path / "blind.pt"), weights_only=False)
    ckpt["kivi"]["variant"] = "warp_drive"
    torch.save(ckpt, tmp_path / "unknown.pt")
    assert _cli(["--checkpoint", str(tmp_path / "unknown.pt"), "--out", str(tmp_path / "b.onnx")]) == 1
    assert "unknown variant 'warp_drive'" in capsys.readouterr().err
    assert _cli(["--checkpoint", str(tmp_path / "missing.pt")]) == 1
    assert "does not exist" in capsys.readouterr().err
    assert not list(tmp_path.glob("*.onnx")) and not list(tmp_path.glob("*.json"))

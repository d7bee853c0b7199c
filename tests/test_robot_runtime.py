"""robot_runtime: contract and graph checks, observation, PD, depth buffer schedule and the policy runner's state.

Policies here are tiny ONNX graphs built with ``onnx.helper`` (the contract's I/O, no training code): a *probe*
graph whose actions read back what it was fed (depth slots, is_first, memory, history, obs) and a *zero* graph.
"""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from robot_runtime import (
    ContractError,
    DepthBuffer,
    OnnxPolicy,
    PDController,
    PolicyRunner,
    RobotState,
    build_observation,
    load_contract,
    parse_contract,
    projected_gravity,
)

ROOT = Path(__file__).resolve().parents[1]
JOINTS = [f"{leg}_{kind}" for leg in ("FL", "FR", "HL", "HR") for kind in ("HipX", "HipY", "Knee")]
DEFAULT_POS = [0.0, -0.8, 1.6] * 4
DEPTH_HW = (48, 64)


def tiny_contract(vision: bool = True, memory: bool = True, depth_hw: tuple[int, int] = DEPTH_HW) -> dict:
    """A contract of the exported format (``learning/deploy/contract.py``) for the tiny graphs."""
    h, w = depth_hw
    io = [("obs", [45]), ("history", [10, 45])]
    if vision:
        io.append(("depth", [2, h, w]))
    if memory:
        io.append(("memory", [3, 32]))
    io.append(("is_first", []))
    outs = [("actions", [12])] + ([("memory_out", [3, 32])] if memory else []) + [("history_out", [10, 45])]

    def entries(items):
        return [{"name": n, "shape": ["B", *s], "dtype": "float32", "description": n} for n, s in items]

    layout = []
    pos = 0
    for name, width, scale in (
        ("ang_vel", 3, 0.25),
        ("projected_gravity", 3, 1.0),
        ("command", 3, None),
        ("joint_pos", 12, 1.0),
        ("joint_vel", 12, 0.05),
        ("last_action", 12, 1.0),
    ):
        layout.append(
            {"name": name, "slice": [pos, pos + width], "scale": [2.0, 2.0, 0.25] if scale is None else [scale] * width}
        )
        pos += width
    c = {
        "format": "kivi-deploy/1",
        "variant": "kivi" if vision and memory else "test",
        "iteration": 0,
        "inputs": entries(io),
        "outputs": entries(outs),
        "feedback": ({"memory_out": "memory"} if memory else {}) | {"history_out": "history"},
        "rates": {"policy_hz": 50.0, "depth_hz": 10.0, "depth_update_period_steps": 5, "pd_hz": 200.0, "decimation": 4},
        "control": {
            "kp": 30.0,
            "kd": 1.0,
            "action_scale": 0.25,
            "action_clip": 100.0,
            "effort_limit": [24.0, 24.0, 36.0] * 4,
            "position_limits": [[-0.523, 0.523], [-2.67, 0.314], [0.524, 2.792]] * 4,
        },
        "joints": {"names": list(JOINTS), "default_pos": list(DEFAULT_POS)},
        "observation": {"dim": 45, "history_length": 10, "layout": layout},
    }
    if vision:
        c["depth"] = {
            "frames": 2,
            "height": h,
            "width": w,
            "near_m": 0.1,
            "far_m": 2.0,
            "raw": {"width": 848, "height": 480},
            "preprocess": {
                "kwargs": {
                    "near": 0.1,
                    "far": 2.0,
                    "width": w,
                    "height": h,
                    "hole_fill": "nearest",
                    "interpolation": "area",
                }
            },
            "update_period_steps": 5,
            "camera": {"hfov_deg": 87.0, "vfov_deg": 58.0, "pos_offset_m": [0.29, 0.0, 0.04], "pitch_down_deg": 30.0},
        }
    return c


def _const(name: str, value) -> onnx.NodeProto:
    arr = np.asarray(value)
    dtype = TensorProto.INT64 if arr.dtype.kind == "i" else TensorProto.FLOAT
    t = helper.make_tensor(name, dtype, arr.shape, arr.ravel().tolist())
    return helper.make_node("Constant", [], [name], value=t)


def tiny_graph(contract: dict, mode: str = "probe") -> onnx.ModelProto:
    """ONNX graph with the contract's I/O.

    ``zero``: actions = 0. ``probe``: actions = (mean older depth, mean newer depth, is_first, mean memory,
    mean of the last history row, obs[0], 0, ...). Always: history_out = history[:, 1:] ++ obs, memory_out = memory + 1.
    """
    ins = {e["name"]: e["shape"][1:] for e in contract["inputs"]}
    nodes = [
        _const("one", [1.0]),
        _const("zeros_w12", np.zeros((45, 12), np.float32)),
        _const("zeros_w6", np.zeros((45, 6), np.float32)),
        _const("s1", np.array([1], np.int64)),
        _const("e10", np.array([10], np.int64)),
        _const("ax1", np.array([1], np.int64)),
        helper.make_node("Slice", ["history", "s1", "e10", "ax1"], ["hist_tail"]),
        helper.make_node("Unsqueeze", ["obs", "ax1"], ["obs_row"]),
        helper.make_node("Concat", ["hist_tail", "obs_row"], ["history_out"], axis=1),
    ]
    if "memory" in ins:
        nodes.append(helper.make_node("Add", ["memory", "one"], ["memory_out"]))
    if mode == "zero":
        nodes.append(helper.make_node("MatMul", ["obs", "zeros_w12"], ["actions"]))
    else:
        feats = []
        b = helper.make_node

        def col(src: str, out: str, axes: list[int]) -> None:
            nodes.append(_const(out + "_axes", np.array(axes, np.int64)))
            nodes.append(b("ReduceMean", [src, out + "_axes"], [out], keepdims=0))
            nodes.append(b("Unsqueeze", [out, "ax1"], [out + "_c"]))
            feats.append(out + "_c")

        zero_b = "zero_b"
        nodes.append(b("MatMul", ["obs", "zeros_w6"], ["zeros6"]))
        nodes.append(_const("zcol_axes", np.array([1], np.int64)))
        nodes.append(b("ReduceMean", ["zeros6", "zcol_axes"], [zero_b], keepdims=0))  # (B,) zeros
        if "depth" in ins:
            nodes += [_const("s0", np.array([0], np.int64)), _const("e1", np.array([1], np.int64))]
            nodes += [_const("e2", np.array([2], np.int64))]
            nodes.append(b("Slice", ["depth", "s0", "e1", "ax1"], ["d_old"]))
            nodes.append(b("Slice", ["depth", "e1", "e2", "ax1"], ["d_new"]))
            col("d_old", "f_old", [1, 2, 3])
            col("d_new", "f_new", [1, 2, 3])
        else:
            for name in ("f_old", "f_new"):
                nodes.append(b("Unsqueeze", [zero_b, "ax1"], [name + "_c"]))
                feats.append(name + "_c")
        nodes.append(b("Add", ["is_first", zero_b], ["isf"]))
        nodes.append(b("Unsqueeze", ["isf", "ax1"], ["isf_c"]))
        feats.append("isf_c")
        if "memory" in ins:
            col("memory", "f_mem", [1, 2])
        else:
            nodes.append(b("Unsqueeze", [zero_b, "ax1"], ["f_mem_c"]))
            feats.append("f_mem_c")
        nodes.append(_const("s9", np.array([9], np.int64)))
        nodes.append(b("Slice", ["history", "s9", "e10", "ax1"], ["hist_last"]))
        col("hist_last", "f_hist", [1, 2])
        nodes.append(_const("s0b", np.array([0], np.int64)))
        nodes.append(_const("e1b", np.array([1], np.int64)))
        nodes.append(b("Slice", ["obs", "s0b", "e1b", "ax1"], ["f_obs_c"]))
        feats.append("f_obs_c")
        nodes.append(b("Concat", [*feats, "zeros6"], ["actions"], axis=1))
    graph = helper.make_graph(
        nodes,
        "tiny",
        [helper.make_tensor_value_info(e["name"], TensorProto.FLOAT, e["shape"]) for e in contract["inputs"]],
        [helper.make_tensor_value_info(e["name"], TensorProto.FLOAT, e["shape"]) for e in contract["outputs"]],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    model.ir_version = 9
    onnx.checker.check_model(model)
    return model


def write_tiny_policy(folder: Path, mode: str = "probe", contract: dict | None = None, **kw) -> Path:
    """Write ``policy.onnx`` + ``policy.json`` into ``folder``; returns the ONNX path."""
    contract = tiny_contract(**kw) if contract is None else contract
    folder.mkdir(parents=True, exist_ok=True)
    onnx.save(tiny_graph(contract, mode), folder / "policy.onnx")
    (folder / "policy.json").write_text(json.dumps(contract))
    return folder / "policy.onnx"


def _state(q=None) -> RobotState:
    return RobotState(np.zeros(3), np.array([0.0, 0.0, -1.0]), np.array(DEFAULT_POS if q is None else q), np.zeros(12))


def test_import_needs_no_torch_warp_or_training_code():
    code = (
        "import sys, robot_runtime, robot_runtime.runner; "
        "print(sorted(m for m in ('torch', 'warp', 'sim', 'learning', 'mujoco') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_sim_reexports_the_moved_preprocessing():
    import robot_runtime.depth as rd
    import sim.raycast_depth as srd
    import sim.raycast_depth.preprocess as sp

    for name in ("fill_holes", "preprocess_depth_cv", "depth_to_mm"):
        assert getattr(sp, name) is getattr(rd, name) is getattr(srd, name)


def _mutated(fn) -> dict:
    c = copy.deepcopy(tiny_contract())
    fn(c)
    return c


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda c: c.pop("rates"), "'rates' is missing"),
        (lambda c: c.update(format="other/2"), "format"),
        (lambda c: c["observation"]["layout"][1].update(slice=[3, 7]), r"observation.layout\[1\].*projected_gravity"),
        (lambda c: c["observation"]["layout"][0].update(name="lin_vel"), r"layout\[0\].name.*lin_vel"),
        (lambda c: c["observation"]["layout"][2].update(scale=[2.0, 2.0]), r"layout\[2\].scale"),
        (lambda c: c["observation"].update(dim=48), "observation.dim"),
        (lambda c: c["depth"].update(height=24), "'depth' says 2x24x64"),
        (lambda c: c["depth"]["preprocess"]["kwargs"].update(hole_fill="magic"), "hole_fill"),
        (lambda c: c["feedback"].update(memory_out="obs"), "feedback"),
        (lambda c: c["joints"]["names"].pop(), "position_limits|actions"),
        (lambda c: c["control"].update(kp=float("nan")), "control.kp"),
        (lambda c: c["rates"].update(decimation=5), "decimation"),
    ],
)
def test_contract_errors_name_the_field(mutate, match):
    with pytest.raises(ContractError, match=match):
        parse_contract(_mutated(mutate))


def test_contract_files(tmp_path):
    with pytest.raises(ContractError, match="does not exist"):
        load_contract(tmp_path / "nope.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ContractError, match="not readable JSON"):
        load_contract(bad)
    c = parse_contract(tiny_contract())
    assert c.uses_vision and c.is_recurrent and c.depth.update_period_steps == 5
    assert [t.name for t in c.layout][0] == "ang_vel" and c.layout[2].scale == (2.0, 2.0, 0.25)


def test_graph_io_must_match_the_contract(tmp_path):
    onnx_path = write_tiny_policy(tmp_path / "a", depth_hw=(24, 32))
    (tmp_path / "a" / "policy.json").write_text(json.dumps(tiny_contract()))  # says 48 x 64
    with pytest.raises(ContractError, match=r"input 'depth' has shape \(B, 2, 24, 32\).*\(B, 2, 48, 64\)"):
        OnnxPolicy(onnx_path)
    onnx_path = write_tiny_policy(tmp_path / "b", memory=False)
    with pytest.raises(ContractError, match=r"missing \['memory'\]"):
        OnnxPolicy(onnx_path, contract=tmp_path / "a" / "policy.json")
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "policy.onnx").write_bytes(b"not onnx")
    (tmp_path / "c" / "policy.json").write_text(json.dumps(tiny_contract()))
    with pytest.raises(ContractError, match="not a loadable ONNX graph"):
        OnnxPolicy(tmp_path / "c" / "policy.onnx")
    with pytest.raises(ContractError, match="does not exist"):
        OnnxPolicy(tmp_path / "nope.onnx")


def test_runner_carries_history_memory_is_first_and_last_action(tmp_path):
    runner = PolicyRunner(OnnxPolicy(write_tiny_policy(tmp_path)))
    frame = np.full(DEPTH_HW, 0.5, np.float32)
    q = np.array(DEFAULT_POS) + 0.1
    obs_seen = []
    prev = np.zeros(12, np.float32)
    for k in range(4):
        out = runner.step(_state(q), np.array([0.5, 0.0, 0.0]), depth_frame=frame if runner.depth_due else None)
        obs_seen.append(out.obs)
        assert out.actions[2] == (1.0 if k == 0 else 0.0)  # is_first only on the first call
        assert out.actions[3] == pytest.approx(float(k))  # memory_out = memory + 1 fed back, zeros at start
        np.testing.assert_allclose(runner.history[0, -1], out.obs)  # history_out fed back
        np.testing.assert_allclose(out.joint_targets, np.array(DEFAULT_POS) + 0.25 * out.actions, atol=1e-6)
        if k > 0:  # the previous action, clipped, is in o_t
            np.testing.assert_allclose(out.obs[33:45], prev, atol=1e-6)
            assert out.actions[4] == pytest.approx(obs_seen[k - 1].mean(), abs=1e-6)  # last history row = o_{t-1}
        prev = runner.last_action.copy()
    np.testing.assert_allclose(obs_seen[0][9:21], 0.1, atol=1e-6)  # q - default
    np.testing.assert_allclose(obs_seen[0][6:9], [1.0, 0.0, 0.0])  # command x (2, 2, 0.25)
    runner.reset()
    assert runner.is_first and runner.step_count == 0 and runner.depth_buffer.empty
    assert not runner.last_action.any() and not runner.memory.any()


def test_runner_depth_schedule(tmp_path):
    runner = PolicyRunner(OnnxPolicy(write_tiny_policy(tmp_path)))
    seen = []
    for k in range(12):
        assert runner.depth_due == (k % 5 == 0)
        frame = np.full(DEPTH_HW, 0.1 * (k // 5 + 1), np.float32) if runner.depth_due else None
        out = runner.step(_state(), np.zeros(3), depth_frame=frame)
        seen.append((round(float(out.actions[0]), 4), round(float(out.actions[1]), 4)))
    assert seen[:5] == [(0.1, 0.1)] * 5  # both slots hold the first frame
    assert seen[5:10] == [(0.1, 0.2)] * 5  # [older, newer]
    assert seen[10:] == [(0.2, 0.3)] * 2
    with pytest.raises(ValueError, match="not a depth step"):
        runner.step(_state(), np.zeros(3), depth_frame=np.zeros(DEPTH_HW, np.float32))
    runner.reset()
    with pytest.raises(ValueError, match="a new frame is due"):
        runner.step(_state(), np.zeros(3))
    raw = np.full((480, 848), 1050, np.uint16)  # 1.05 m -> (1.05 - 0.1) / 1.9 = 0.5 after the contract's resize
    out = runner.step(_state(), np.zeros(3), depth_raw_mm=raw)
    assert out.actions[0] == pytest.approx(0.5, abs=1e-5) and out.actions[1] == pytest.approx(0.5, abs=1e-5)


def test_blind_contract_runs_without_depth(tmp_path):
    runner = PolicyRunner(OnnxPolicy(write_tiny_policy(tmp_path, vision=False, memory=False)))
    assert not runner.depth_due and runner.memory is None
    assert runner.step(_state(), np.zeros(3)).actions.shape == (12,)


def test_observation_scales_gravity_and_bad_values():
    c = parse_contract(tiny_contract())
    state = RobotState(np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.0, -1.0]), np.array(DEFAULT_POS), np.ones(12))
    obs = build_observation(c, state, np.array([0.5, -0.25, 1.0]), np.full(12, 3.0))
    np.testing.assert_allclose(obs[0:3], [0.25, 0.5, 0.75])
    np.testing.assert_allclose(obs[6:9], [1.0, -0.5, 0.25])
    np.testing.assert_allclose(obs[9:21], 0.0)
    np.testing.assert_allclose(obs[21:33], 0.05)
    np.testing.assert_allclose(obs[33:45], 3.0)
    np.testing.assert_allclose(projected_gravity(np.array([1.0, 0, 0, 0])), [0, 0, -1], atol=1e-12)
    a = 0.3  # nose down (about +y): gravity leans towards +x in the base frame
    np.testing.assert_allclose(
        projected_gravity(np.array([np.cos(a / 2), 0, np.sin(a / 2), 0])), [np.sin(a), 0, -np.cos(a)]
    )
    state.joint_vel = np.full(12, np.nan)
    with pytest.raises(ValueError, match="joint_vel"):
        build_observation(c, state, np.zeros(3), np.zeros(12))
    with pytest.raises(ValueError, match="command"):
        build_observation(c, _state(), np.zeros(2), np.zeros(12))


def test_pd_law_clips_to_the_effort_limits():
    pd = PDController.from_contract(parse_contract(tiny_contract()))
    q = np.zeros(12)
    tau, sat = pd.torque(np.full(12, 1.0), q, np.zeros(12))  # 30 N m wanted everywhere
    np.testing.assert_allclose(tau, [24.0, 24.0, 30.0] * 4)
    assert sat.tolist() == [True, True, False] * 4
    tau, sat = pd.torque(np.zeros(12), q, np.full(12, 2.0))
    np.testing.assert_allclose(tau, -2.0)
    assert not sat.any()


def test_depth_buffer_checks_frames():
    buf = DepthBuffer(4, 6)
    with pytest.raises(RuntimeError, match="empty"):
        buf.array()
    with pytest.raises(ValueError, match="shape"):
        buf.push(np.zeros((6, 4)))
    with pytest.raises(ValueError, match="normalised"):
        buf.push(np.full((4, 6), 1.5))
    with pytest.raises(ValueError, match="non-finite"):
        buf.push(np.full((4, 6), np.nan))

"""benchmarks/step_op_count.py at a tiny size: ops per env step by part and per policy step, parts summing up."""

import json

from tests.conftest import load_script


def test_step_op_count(tmp_path, capsys):
    mod = load_script("step_op_count", "benchmarks")
    out = tmp_path / "ops.json"
    assert mod.main(["--device", "cpu", "--num-envs", "4", "--steps", "3", "--out", str(out)]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result == json.loads(out.read_text())
    parts = result["env_step_ops_by_part"]
    for name in (
        "actions",
        "state",
        "terminations",
        "rewards",
        "curriculum_and_log",
        "resets",
        "observations",
        "sensors",
    ):
        assert parts[name] > 0, name  # every part of the step runs torch ops; the physics graph runs none
    assert "physics" not in parts
    assert abs(sum(parts.values()) - result["env_step_ops"]) < 0.5
    assert result["policy_step_ops_by_part"]["policy/act"] > 20 and result["other_ops"] == 0
    assert result["policy_graphed_ops"] == 0 and result["act_cuda_graph"] is False


def test_step_op_count_with_the_graphed_policy_step(tmp_path, capsys):
    """--act-cuda-graph: the captured function's ops are counted apart; what stays outside is far less."""
    mod = load_script("step_op_count", "benchmarks")
    assert mod.main(["--device", "cpu", "--num-envs", "4", "--steps", "3", "--act-cuda-graph"]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["act_cuda_graph"] is True and result["policy_graphed_ops"] > 60
    assert result["policy_step_ops_by_part"]["policy/act"] < 30

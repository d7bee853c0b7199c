"""scripts/train.py end to end on the real env (CPU, tiny): train, checkpoint, resume, refuse a mismatch."""

import pytest
import torch

from tests.conftest import load_script

train = load_script("train")


def _args(tmp_path, *extra):
    return ["--device", "cpu", "--num-envs", "4", "--terrain", "small", "--log-dir", str(tmp_path), *extra]


def test_train_resume_and_refuse_other_variant(tmp_path, capsys):
    assert train.main(_args(tmp_path, "--max-iterations", "2", "--save-interval", "1")) == 0
    ckpts = sorted((tmp_path / "kivi").glob("model_*.pt"))
    assert ckpts, "a checkpoint is written"
    last = max(ckpts, key=lambda p: torch.load(p, weights_only=False)["iter"])
    saved = torch.load(last, weights_only=False)
    assert saved["iter"] == 2 and saved["kivi"]["variant"] == "kivi"
    assert "curriculum" in saved["env_state"], "curriculum state travels with the checkpoint"
    for name, value in saved["actor_state_dict"].items():
        assert torch.isfinite(value).all(), name

    # The resumed run collides once per policy step (--collision-interval 4 -> SimCfg.collision_interval) and
    # updates the estimator in the background (--estimator-overlap priority; the priority stream is CUDA-only, a
    # no-op here) through the static-buffer step (--estimator-cuda-graph: eager on CPU; it loads the eager run's
    # estimator optimizer state) and PPO's static-buffer update (--ppo-cuda-graph: eager on CPU, from the eager
    # run's Adam state): its checkpoint holds the finished update.
    assert (
        train.main(
            _args(
                tmp_path / "resumed",
                "--max-iterations",
                "1",
                "--resume",
                str(last),
                "--collision-interval",
                "4",
                "--estimator-overlap",
                "priority",
                "--estimator-cuda-graph",
                "--ppo-cuda-graph",
            )
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "resumed" in out and "1 iterations" not in out
    assert (
        "collision=newton every 4 substeps (contact gap 0.005 m, feet 0.035 m, analytic)" in out
    )  # feet: by the interval
    resumed = [torch.load(p, weights_only=False) for p in (tmp_path / "resumed" / "kivi").glob("model_*.pt")]
    newest = max(resumed, key=lambda s: s["iter"])
    assert newest["iter"] == 3 and newest["kivi"]["config"]["algorithm"]["estimator_cfg"]["overlap"] is True
    assert newest["kivi"]["config"]["algorithm"]["estimator_cfg"]["overlap_priority"] is True
    assert newest["kivi"]["config"]["algorithm"]["estimator_cfg"]["cuda_graph"] is True
    assert newest["kivi"]["config"]["algorithm"]["cuda_graph_update"] is True
    assert all(isinstance(g["lr"], float) for g in newest["optimizer_state_dict"]["param_groups"])
    assert not any(
        torch.equal(saved["actor_state_dict"][k], newest["actor_state_dict"][k])
        for k in saved["actor_state_dict"]
        if k.startswith("mlp.")
    ), "PPO's update changed the actor"
    est_keys = [k for k in saved["actor_state_dict"] if k.startswith("estimator.") and "normalizer" not in k]
    assert est_keys and any(
        not torch.equal(saved["actor_state_dict"][k], newest["actor_state_dict"][k]) for k in est_keys
    ), "the background update finished before the save"

    # refused from its metadata before the env is built, as one line (tests/test_bad_input.py has the other cases)
    with pytest.raises(SystemExit, match="--resume: checkpoint variant 'kivi' != requested 'no_memory'"):
        train.main(_args(tmp_path / "bad", "--variant", "no_memory", "--max-iterations", "1", "--resume", str(last)))


def test_bad_arguments_are_named(tmp_path):
    with pytest.raises(SystemExit, match="--resume checkpoint .* does not exist"):
        train.main(_args(tmp_path, "--resume", str(tmp_path / "missing.pt")))
    with pytest.raises(SystemExit, match="--collision-interval must be > 0"):
        train.main(_args(tmp_path, "--collision-interval", "0"))
    with pytest.raises(SystemExit, match="--contact-gap must be >= 0"):
        train.main(_args(tmp_path, "--contact-gap", "-0.01"))
    with pytest.raises(SystemExit, match="--speculative-gap-max must be >= 0"):
        train.main(_args(tmp_path, "--speculative-gap-max", "nan"))
    with pytest.raises(SystemExit, match="--num-envs must be > 0"):
        train.main(["--device", "cpu", "--num-envs", "0"])
    with pytest.raises(SystemExit, match="--estimator-overlap runs in one process only"):
        train.main(_args(tmp_path, "--distributed", "--estimator-overlap"))
    with pytest.raises(SystemExit, match="--estimator-cuda-graph runs in one process only"):
        train.main(_args(tmp_path, "--distributed", "--estimator-cuda-graph"))
    with pytest.raises(SystemExit, match="--ppo-cuda-graph runs in one process only"):
        train.main(_args(tmp_path, "--distributed", "--ppo-cuda-graph"))


def test_time_budget_stops_after_a_saved_chunk(tmp_path, capsys):
    """--max-minutes: the first chunk always runs; a budget it overruns stops the run there, checkpoint saved;
    --estimator-epochs/--estimator-mini-batches/--estimator-compile/--estimator-bf16 reach the algorithm and the
    checkpoint's config (the chunk trains through the torch.compile-d transformer step under bfloat16 autocast);
    --collision mujoco reaches the env (MuJoCo-Warp's own collisions, not the default)."""
    args = _args(
        tmp_path,
        "--max-iterations",
        "6",
        "--save-interval",
        "2",
        "--max-minutes",
        "0.0001",
        "--estimator-epochs",
        "1",
        "--estimator-mini-batches",
        "2",
        "--estimator-compile",
        "--estimator-bf16",
        "--collision",
        "mujoco",
    )
    assert train.main(args) == 0
    out = capsys.readouterr().out
    assert "time budget" in out and "collision=mujoco" in out
    saved = [torch.load(p, weights_only=False) for p in (tmp_path / "kivi").glob("model_*.pt")]
    assert max(s["iter"] for s in saved) == 2, "stopped after the first chunk of --save-interval iterations"
    est = saved[0]["kivi"]["config"]["algorithm"]["estimator_cfg"]
    assert est["num_learning_epochs"] == 1 and est["num_mini_batches"] == 2 and est["compile_scope"] == "step"
    assert est["precision"] == "bfloat16"
    with pytest.raises(SystemExit, match="--max-minutes must be > 0"):
        train.main(_args(tmp_path, "--max-minutes", "0"))
    with pytest.raises(SystemExit, match="--estimator-epochs must be > 0"):
        train.main(_args(tmp_path, "--estimator-epochs", "0"))

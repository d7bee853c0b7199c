"""Training runs per variant, checkpoint save/resume, refusal of incompatible checkpoints, logging, export."""

from __future__ import annotations

import math
import os

import pytest
import torch
from synthetic_vec_env import SyntheticVecEnv

from learning import CheckpointMismatchError, make_runner, make_train_cfg

torch.set_num_threads(2)
VARIANTS = ["kivi", "no_kin", "no_memory", "gru", "blind"]
FAST = {"estimator_train": {"num_learning_epochs": 2}, "save_interval": 100}
EST_TERMS = {"kl", "explicit", "next_obs", "total", "velocity_mse"}


def _env(depth_hw=(48, 64), seed=0, n=8):
    return SyntheticVecEnv(num_envs=n, depth_hw=depth_hw, max_episode_length=16, seed=seed)


def _record_losses(runner) -> list[dict]:
    losses: list[dict] = []
    update = runner.alg.update

    def wrapped():
        losses.append(update())
        return losses[-1]

    runner.alg.update = wrapped
    return losses


@pytest.mark.parametrize("variant", VARIANTS)
def test_train_save_resume(variant, tmp_path):
    hw = (48, 64) if variant in ("kivi", "blind") else (24, 32)
    env = _env(hw)
    runner = make_runner(env, variant, log_dir=str(tmp_path / "run"), **FAST)
    losses = _record_losses(runner)
    runner.learn(2)
    assert runner.alg.completed_iterations == 2 and len(losses) == 2
    terms = EST_TERMS | ({"height_scan", "foot_scan"} if variant != "blind" else set())
    for ld in losses:
        assert {f"estimator_{t}" for t in terms} <= set(ld)
        assert all(math.isfinite(v) for v in ld.values()), ld

    ckpt = tmp_path / "run" / "model_1.pt"
    assert ckpt.is_file()
    assert not [f for f in os.listdir(tmp_path / "run") if ".tmp" in f]
    saved = torch.load(ckpt, weights_only=False)
    assert saved["iter"] == 2 and saved["kivi"]["variant"] == variant
    assert saved["kivi"]["obs_shapes"]["policy"] == [45]
    assert saved["env_state"]["level"].shape == (8,)
    assert "estimator_optimizer_state_dict" in saved

    env2 = _env(hw, seed=3)
    runner2 = make_runner(env2, variant, log_dir=str(tmp_path / "resume"), resume=str(ckpt), **FAST)
    assert runner2.current_learning_iteration == 2
    a, b = runner.alg, runner2.alg
    for k, v in a.actor.state_dict().items():  # weights + obs/history normalisers
        assert torch.equal(v, b.actor.state_dict()[k]), k
    for k, v in a.critic.state_dict().items():
        assert torch.equal(v, b.critic.state_dict()[k]), k
    est_state = lambda alg: alg.est_trainer.optimizer.state_dict()["state"]  # noqa: E731
    assert est_state(b) and all(torch.equal(est_state(a)[i]["step"], est_state(b)[i]["step"]) for i in est_state(a))
    assert b.optimizer.state_dict()["state"] and b.learning_rate == a.learning_rate
    assert torch.equal(env2.level, env.level) and env2.num_resets == env.num_resets
    runner2.learn(2)
    assert runner2.current_learning_iteration == 3 and runner2.alg.completed_iterations == 4


@pytest.fixture(scope="module")
def kivi_checkpoint(tmp_path_factory):
    d = tmp_path_factory.mktemp("kivi")
    env = _env((48, 64))
    runner = make_runner(env, "kivi", log_dir=str(d), **FAST)
    runner.learn(1)
    return d, str(d / "model_0.pt")


def test_refuses_other_variant_and_shapes(kivi_checkpoint, tmp_path):
    _, ckpt = kivi_checkpoint
    with pytest.raises(CheckpointMismatchError, match=r"checkpoint variant 'kivi' != requested 'gru'"):
        make_runner(_env((48, 64)), "gru", log_dir=None, resume=ckpt)
    with pytest.raises(CheckpointMismatchError, match=r"obs group 'depth' shape \(2,48,64\) != \(2,24,32\)"):
        make_runner(_env((24, 32)), "kivi", log_dir=None, resume=ckpt)
    plain = tmp_path / "plain.pt"
    torch.save({"actor_state_dict": {}}, plain)
    with pytest.raises(CheckpointMismatchError, match="no 'kivi' metadata"):
        make_runner(_env((48, 64)), "kivi", log_dir=None, resume=str(plain))


def test_estimator_losses_logged_to_tensorboard(kivi_checkpoint):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    log_dir, _ = kivi_checkpoint
    acc = EventAccumulator(str(log_dir))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    for t in ("kl", "explicit", "next_obs", "height_scan", "foot_scan", "total"):
        assert f"Loss/estimator_{t}" in tags, sorted(tags)
    assert "Loss/surrogate" in tags


def test_train_cfg_defaults():
    cfg = make_train_cfg("kivi")
    alg = cfg["algorithm"]
    assert cfg["num_steps_per_env"] == 24 and alg["num_learning_epochs"] == 5 and alg["num_mini_batches"] == 4
    assert alg["learning_rate"] == 1e-3 and alg["desired_kl"] == 0.01 and alg["schedule"] == "adaptive"
    assert (alg["gamma"], alg["lam"], alg["clip_param"], alg["entropy_coef"], alg["max_grad_norm"]) == (
        0.99,
        0.95,
        0.2,
        0.01,
        1.0,
    )
    assert cfg["actor"]["distribution_cfg"]["init_std"] == 1.0 and cfg["actor"]["obs_normalization"]
    assert cfg["actor"]["hidden_dims"] == [512, 256, 128] and cfg["critic"]["hidden_dims"] == [512, 256, 128]
    assert alg["estimator_cfg"]["learning_rate"] == 1e-3 and alg["estimator_cfg"]["depth_dtype"] == "float16"
    assert cfg["obs_groups"]["critic"] == ["critic"] and "estimator_depth" not in make_train_cfg("blind")["obs_groups"]
    with pytest.raises(KeyError):
        make_train_cfg("nope")
    with pytest.raises(ValueError, match="num_mini_batches must be an int >= 1"):
        make_train_cfg("kivi", estimator_train={"num_mini_batches": 0})


def test_inference_and_export_match_actor(tmp_path):
    env = _env((24, 32), n=4)
    runner = make_runner(env, "kivi", log_dir=None)
    policy = runner.get_inference_policy()
    obs = env.get_observations()
    policy.reset()
    with torch.inference_mode():
        actions = policy(obs)
        policy.reset(torch.ones(4))
        again = policy(obs)
    assert actions.shape == (4, 12) and torch.allclose(actions, again)

    # rsl-rl's export hooks give the deployable graph (learning.deploy; compared step by step with the actor in
    # tests/test_export_policy.py): here, the files load with the graph's I/O and reproduce its outputs.
    from learning.deploy.policy_graph import PolicyGraph

    graph = PolicyGraph(runner.alg.get_policy())
    inputs = graph.dummy_inputs(batch=1, seed=0)
    with torch.no_grad():
        expected = graph(*inputs)
    runner.export_policy_to_jit(str(tmp_path))
    jit = torch.jit.load(str(tmp_path / "policy.pt"))
    for got, want in zip(jit(*inputs), expected):
        assert torch.allclose(got, want, atol=1e-6)

    ort = pytest.importorskip("onnxruntime")
    runner.export_policy_to_onnx(str(tmp_path))
    sess = ort.InferenceSession(str(tmp_path / "policy.onnx"))
    assert [i.name for i in sess.get_inputs()] == ["obs", "history", "depth", "memory", "is_first"]
    assert [o.name for o in sess.get_outputs()] == ["actions", "memory_out", "history_out"]
    outs = sess.run(None, {name: x.numpy() for name, x in zip(graph.input_names, inputs)})
    for got, want in zip(outs, expected):
        assert torch.allclose(torch.from_numpy(got), want, atol=1e-4)


class _RangedEnv(SyntheticVecEnv):
    """The synthetic env with a guaranteed range for its one log entry (as ``KiViEnv.log_value_ranges`` gives)."""

    def __init__(self, hi: float, **kwargs) -> None:
        super().__init__(**kwargs)
        self.hi = hi

    def log_value_ranges(self) -> dict[str, tuple[float, float]]:
        return {"/synthetic/terrain_abs": (0.0, self.hi)}


def test_a_logged_value_outside_the_envs_range_stops_the_run(tmp_path):
    """Each iteration's log checks the env's entries against the ranges it guarantees (on an H100 before a202fe6, a
    captured graph incrementing freed memory made a count of worlds 1e8); outside, the run stops and names the entry."""
    from learning.episode_logger import LoggedValueOutOfRange

    ok = make_runner(
        _RangedEnv(1e6, num_envs=8, depth_hw=(48, 64), max_episode_length=16, seed=0),
        "kivi",
        log_dir=str(tmp_path / "ok"),
        device="cpu",
        **FAST,
    )
    assert ok.logger.log_ranges == {"/synthetic/terrain_abs": (0.0, 1e6)}
    ok.learn(num_learning_iterations=1)
    bad = make_runner(
        _RangedEnv(-1.0, num_envs=8, depth_hw=(48, 64), max_episode_length=16, seed=0),
        "kivi",
        log_dir=str(tmp_path / "bad"),
        device="cpu",
        **FAST,
    )
    with pytest.raises(
        LoggedValueOutOfRange,
        match=r"the env logged /synthetic/terrain_abs = [0-9.e+-]+ at rollout "
        r"step 0, outside \[0, -1\]",
    ):
        bad.learn(num_learning_iterations=1)

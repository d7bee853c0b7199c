"""The rollout's bookkeeping without per-step host syncs: :class:`DeferredEpisodeLogger` logs what rsl-rl's Logger
logs, and KiViPPO's once-per-iteration NaN check stops a run before an update on NaN data, naming the source."""

from __future__ import annotations

import pytest
import torch
from rsl_rl.utils.logger import Logger
from synthetic_vec_env import SyntheticVecEnv

from learning import make_runner, make_train_cfg
from learning.episode_logger import DeferredEpisodeLogger

torch.set_num_threads(2)


def _logger(cls, n: int):
    logger = cls(
        log_dir=None,
        cfg=make_train_cfg("kivi"),
        env_cfg={},
        num_envs=n,
        is_distributed=False,
        gpu_world_size=1,
        gpu_global_rank=0,
        device="cpu",
    )
    logger.writer = object()  # process_env_step records only with a writer; the steps below never write
    return logger


def test_deferred_logger_matches_rsl_rl_logger():
    n, g = 16, torch.Generator().manual_seed(0)
    ref, deferred = _logger(Logger, n), _logger(DeferredEpisodeLogger, n)
    for _ in range(3):
        flushed = list(deferred.rewbuffer)
        for step in range(24):
            rewards = torch.randn(n, generator=g)
            dones = torch.rand(n, generator=g) < 0.15
            extras = {"log": {"x": torch.tensor(float(step))}}
            ref.process_env_step(rewards, dones, extras)
            deferred.process_env_step(rewards, dones, extras)
            assert list(deferred.rewbuffer) == flushed  # nothing moves to the host during the rollout
        deferred.flush_episodes()  # what log() does first
        assert list(deferred.rewbuffer) != flushed
        assert list(deferred.rewbuffer) == pytest.approx(list(ref.rewbuffer))
        assert list(deferred.lenbuffer) == list(ref.lenbuffer)
        assert torch.allclose(deferred.cur_reward_sum, ref.cur_reward_sum)
        assert torch.equal(deferred.cur_episode_length, ref.cur_episode_length)
        assert len(deferred.ep_extras) == len(ref.ep_extras)
    assert len(ref.rewbuffer) == 100  # the deque's window was exercised


def test_deferred_logger_touches_no_buffer_during_the_rollout():
    logger = _logger(DeferredEpisodeLogger, 4)
    for _ in range(5):
        logger.process_env_step(torch.ones(4), torch.ones(4, dtype=torch.bool), {})
    assert len(logger.rewbuffer) == 0 and torch.equal(logger.cur_reward_sum, torch.zeros(4))
    logger.flush_episodes()
    assert list(logger.rewbuffer) == [1.0] * 20 and list(logger.lenbuffer) == [1.0] * 20


class NaNAfter(SyntheticVecEnv):
    """Puts a NaN into one entry of observation group ``group`` at step ``at``."""

    def __init__(self, group: str, at: int, **kw) -> None:
        super().__init__(**kw)
        self.group, self.at, self.steps = group, at, 0

    def step(self, actions):
        obs, rewards, dones, extras = super().step(actions)
        self.steps += 1
        if self.steps == self.at:
            obs[self.group][1].view(-1)[0] = float("nan")
        return obs, rewards, dones, extras


def test_nan_from_the_env_stops_the_run_before_the_update(tmp_path):
    env = NaNAfter("critic", at=30, num_envs=8, max_episode_length=16)
    runner = make_runner(env, "kivi", log_dir=None, estimator_train={"num_learning_epochs": 1})
    assert runner.cfg["check_for_nan"] is False and runner.alg.check_for_nan  # rsl-rl's per-step check is off
    runner.learn(1)  # steps 1-24: clean
    params = [p.detach().clone() for p in runner.alg.actor.parameters()]
    with pytest.raises(ValueError, match="NaN values in its observation group 'critic'"):
        runner.learn(1)  # step 30 held a NaN: refused before PPO or the estimator touched it
    assert all(torch.equal(p, q) for p, q in zip(params, runner.alg.actor.parameters()))
    assert runner.alg.completed_iterations == 1


@pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA's sync debug mode needs a GPU")
def test_rollout_bookkeeping_does_not_sync_on_cuda():
    env = SyntheticVecEnv(num_envs=64, max_episode_length=16, device="cuda")  # the test env itself syncs: not checked
    runner = make_runner(env, "kivi", log_dir=None, device="cuda")
    alg, logger = runner.alg, runner.logger
    logger.writer = object()  # record episodes as in a logged run
    obs = env.get_observations()
    alg.train_mode()
    with torch.inference_mode():
        for _ in range(8):
            torch.cuda.set_sync_debug_mode("error")
            try:
                actions = alg.act(obs)
            finally:
                torch.cuda.set_sync_debug_mode(0)
            obs, rewards, dones, extras = env.step(actions)
            torch.cuda.set_sync_debug_mode("error")
            try:
                alg.process_env_step(obs, rewards, dones, extras)
                logger.process_env_step(rewards, dones, extras)
            finally:
                torch.cuda.set_sync_debug_mode(0)
    logger.flush_episodes()
    assert len(logger.rewbuffer) > 0


def test_nan_flags_name_each_source_and_ignore_infinities():
    """The per-step flags (one norm per tensor): a NaN anywhere in a group or the rewards is named, an inf or a
    huge finite value (whose square overflows) is not a NaN, and flags accumulate over steps until the check."""
    env = SyntheticVecEnv(num_envs=8, max_episode_length=16)
    alg = make_runner(env, "kivi", log_dir=None, estimator_train={"num_learning_epochs": 1}).alg
    obs = env.get_observations()
    rewards = torch.zeros(8)
    clean = obs.clone()
    clean["policy"][0, 0] = float("inf")
    clean["critic"][1, 2] = 3e38  # squares to inf in float32
    alg._record_nan(clean, rewards)
    alg._raise_on_nan()  # nothing to report
    bad = obs.clone()
    bad["depth"][3].view(-1)[100] = float("nan")
    alg._record_nan(bad, rewards)
    alg._record_nan(obs, torch.tensor([0.0] * 7 + [float("nan")]))  # a later step: the rewards
    with pytest.raises(ValueError, match=r"in its observation group 'depth', rewards during"):
        alg._raise_on_nan()
    alg._raise_on_nan()  # reset after the report


def test_log_range_check_names_the_entry_and_step():
    from learning.episode_logger import LoggedValueOutOfRange, check_log_ranges

    counts = torch.tensor([0.0, 3.0, 1.0])
    ranges = {"Count/a": (0.0, 4.0), "Count/b": (0.0, 4.0), "Level": (0.0, 9.0)}
    steps = [
        {"Count/a": counts[0], "Count/b": counts[1], "Level": torch.tensor(2.5), "Other": torch.tensor(1e9)},
        {"Count/a": counts[2], "Count/b": torch.tensor(4, dtype=torch.long), "Level": 9.0},
    ]
    check_log_ranges(steps, ranges)  # in range (unranged entries are not checked)
    check_log_ranges([], ranges)
    overflow = torch.tensor(1101004800, dtype=torch.long)  # float 20.0's bits read as int64 (an H100 run's log)
    with pytest.raises(LoggedValueOutOfRange, match=r"Count/b = 1\.101e\+09 at rollout step 2, outside \[0, 4\]"):
        check_log_ranges(steps + [{"Count/b": overflow}], ranges)
    with pytest.raises(LoggedValueOutOfRange, match=r"Level = nan at rollout step 0"):
        check_log_ranges([{"Level": torch.tensor(float("nan"))}], ranges)
    with pytest.raises(LoggedValueOutOfRange, match=r"Level = -0\.5 at rollout step 1"):
        check_log_ranges([{"Level": 1.0}, {"Level": torch.tensor([1.0, -0.5])}], ranges)

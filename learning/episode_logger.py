"""rsl-rl's :class:`Logger` without its host synchronisation at every rollout step.

rsl-rl's ``Logger.process_env_step`` moves the returns and lengths of the episodes that just ended to the host at
every step (``nonzero()`` and ``.cpu()``), which makes the CPU wait for the GPU to finish that step before it can
queue the next one. :class:`DeferredEpisodeLogger` keeps them on the device for the rollout and moves them in one
transfer per iteration, at :meth:`log`; the logged statistics are the same.
"""

from __future__ import annotations

import torch
from rsl_rl.utils.logger import Logger


class DeferredEpisodeLogger(Logger):
    """rsl-rl's logger; ``rewbuffer`` / ``lenbuffer`` (the last 100 finished episodes' returns and lengths) get the
    same values in the same order (step by step, envs in index order), filled at :meth:`flush_episodes` (called by
    :meth:`log`) instead of at every step."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._steps: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []
        """Per rollout step: ``(done (N,) bool, return (N,), length (N,))`` before the finished envs were zeroed."""

    def process_env_step(self, rewards, dones, extras, intrinsic_rewards=None) -> None:
        if self.writer is None or intrinsic_rewards is not None:  # nothing is recorded, or RND's extra buffers
            super().process_env_step(rewards, dones, extras, intrinsic_rewards)
            return
        if "episode" in extras:
            self.ep_extras.append(extras["episode"])
        elif "log" in extras:
            self.ep_extras.append(extras["log"])
        self.cur_reward_sum += rewards
        self.cur_episode_length += 1
        done = dones.reshape(-1) > 0
        self._steps.append((done, self.cur_reward_sum.clone(), self.cur_episode_length.clone()))
        self.cur_reward_sum.masked_fill_(done, 0.0)
        self.cur_episode_length.masked_fill_(done, 0.0)

    def flush_episodes(self) -> None:
        """Move the finished episodes of the recorded steps into ``rewbuffer`` / ``lenbuffer`` (one host transfer)."""
        if not self._steps:
            return
        done, returns, lengths = (torch.stack(parts) for parts in zip(*self._steps))
        self._steps = []
        finished = torch.stack([returns[done], lengths[done]]).cpu()  # (2, K), step-major, envs in index order
        self.rewbuffer.extend(finished[0].tolist())
        self.lenbuffer.extend(finished[1].tolist())

    def log(self, *args, **kwargs) -> None:
        self.flush_episodes()
        super().log(*args, **kwargs)

"""rsl-rl's :class:`Logger` without its host synchronisation at every rollout step.

rsl-rl's ``Logger.process_env_step`` moves the returns and lengths of the episodes that just ended to the host at
every step (``nonzero()`` and ``.cpu()``), which makes the CPU wait for the GPU to finish that step before it can
queue the next one. :class:`DeferredEpisodeLogger` keeps them on the device for the rollout and moves them in one
transfer per iteration, at :meth:`log`; the logged statistics are the same.

It also checks, at :meth:`log`, the env's log entries that have a known range (:func:`check_log_ranges`): a value no
env can produce (a count of worlds above the number of envs) means that memory was written by something else, as a
captured CUDA graph writing at a stale (freed and reused) address does, and the run stops instead of training on.
"""

from __future__ import annotations

import torch
from rsl_rl.utils.logger import Logger


class LoggedValueOutOfRange(RuntimeError):
    """A logged env value lies outside the range the env guarantees for it."""


def check_log_ranges(ep_extras: list[dict], ranges: dict[str, tuple[float, float]]) -> None:
    """Raise :class:`LoggedValueOutOfRange` naming the first entry of the steps' log dicts ``ep_extras`` (scalars or
    tensors, one dict per rollout step) whose name is in ``ranges`` and whose value is outside ``[lo, hi]`` (or NaN).
    One host transfer for all of them."""
    found = [(key, step, value) for step, ep in enumerate(ep_extras) for key, value in ep.items() if key in ranges]
    if not found:
        return
    device = next((v.device for _, _, v in found if isinstance(v, torch.Tensor)), torch.device("cpu"))
    flat = [torch.as_tensor(v, device=device).float().reshape(-1) for _, _, v in found]
    owners = [(key, step) for (key, step, _), part in zip(found, flat) for _ in range(part.numel())]
    for (key, step), value in zip(owners, torch.cat(flat).tolist()):
        lo, hi = ranges[key]
        if not lo <= value <= hi:
            raise LoggedValueOutOfRange(
                f"the env logged {key} = {value:.6g} at rollout step {step}, outside [{lo:g}, {hi:g}] where every "
                "value it can produce lies: that tensor's memory was written by something else (e.g. a captured "
                "CUDA graph writing at a stale, freed address); stopping rather than training on"
            )


class DeferredEpisodeLogger(Logger):
    """rsl-rl's logger; ``rewbuffer`` / ``lenbuffer`` (the last 100 finished episodes' returns and lengths) get the
    same values in the same order (step by step, envs in index order), filled at :meth:`flush_episodes` (called by
    :meth:`log`) instead of at every step.

    Args:
        log_ranges: ``{log key: (lo, hi)}`` checked at :meth:`log` (:func:`check_log_ranges`; e.g. the env's
            ``log_value_ranges()``); the other arguments are rsl-rl's ``Logger``'s.
    """

    def __init__(self, *args, log_ranges: dict[str, tuple[float, float]] | None = None, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.log_ranges = dict(log_ranges or {})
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
        if self.writer is not None and self.log_ranges:
            check_log_ranges(self.ep_extras, self.log_ranges)
        super().log(*args, **kwargs)

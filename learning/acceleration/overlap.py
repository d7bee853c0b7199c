"""The estimator update overlapped with the next rollout (``EstimatorTrainCfg.overlap``).

A learner copy of the estimator trains on rollout i in a worker thread (on its own CUDA stream) while the env
collects rollout i+1 with the acting estimator into the other of two rollout buffers. At the next update the
acting estimator takes the learner's weights and history normaliser, so the policy acts with estimator weights one
update behind those of the synchronous update. Why: the estimator's update is about 40 % of an iteration at 4096
envs and the rollout's kernels do not fill every GPU all the time. Measured on an H100 with a collision pass every
substep, Newton's contact kernel keeps the GPU busy, so only about 0.1 s of the update's 0.5 s was hidden (+7 %). With
``EstimatorTrainCfg.overlap_priority`` the rollout runs on a high-priority stream (:func:`use_priority_stream`).
"""

from __future__ import annotations

import copy
import threading
from contextlib import nullcontext

import torch

from learning.estimator.config import EstimatorTrainCfg
from learning.estimator.estimator import Estimator
from learning.estimator.rollout import EstimatorRollout
from learning.estimator.trainer import EstimatorTrainer


def use_priority_stream(device: torch.device) -> torch.cuda.Stream:
    """Move this thread's torch work and Warp's launches on ``device`` to one new highest-priority CUDA stream
    (after the work queued so far); returns it. The env's captured physics graph then launches on it too."""
    import warp as wp

    wp.init()  # (idempotent) Warp's runtime may not be up yet when no env was built first
    stream = torch.cuda.Stream(device, priority=-100)  # lower is higher; torch clamps to the highest there is
    wp.synchronize_device(str(device))
    stream.wait_stream(torch.cuda.current_stream(device))
    torch.cuda.set_stream(stream)
    wp.set_stream(wp.stream_from_torch(stream), device=str(device))
    return stream


def _copy_state(dst: torch.nn.Module, src: torch.nn.Module) -> None:
    """``dst``'s parameters and buffers take ``src``'s values in place (same architecture)."""
    with torch.no_grad():
        for d, s in zip(dst.state_dict().values(), src.state_dict().values()):
            d.copy_(s)


class OverlappedEstimatorUpdate:
    """Double-buffered rollouts, a learner estimator and one background update at a time.

    Protocol (driven by :class:`learning.kivi_ppo.KiViPPO`): the rollout writes into :attr:`rollout`;
    :meth:`start` waits for the previous update (:meth:`finish`), then trains the learner on the rollout just
    collected in the background and switches :attr:`rollout` to the other buffer; :meth:`finish` waits for the
    running update and copies the learner's state (parameters and normaliser buffers) into the acting estimator;
    :meth:`take_losses` returns the loss terms of the last finished update once.
    """

    def __init__(
        self, acting: Estimator, rollout: EstimatorRollout, cfg: EstimatorTrainCfg, world_size: int = 1
    ) -> None:
        if world_size > 1:
            raise ValueError(
                "EstimatorTrainCfg.overlap needs a single process: a background update's gradient "
                "all-reduce would interleave with the main thread's collectives"
            )
        self.acting = acting
        self.learner = copy.deepcopy(acting)
        self.learner.train()
        self.trainer = EstimatorTrainer(self.learner, cfg)
        self.rollouts = (rollout, rollout.empty_like())
        self._collecting = 0
        device = next(acting.parameters()).device
        self.stream = torch.cuda.Stream(device) if device.type == "cuda" else None
        self.rollout_stream = None
        if self.stream is not None and cfg.overlap_priority:
            self.rollout_stream = use_priority_stream(device)
        self._thread: threading.Thread | None = None
        self._result: dict[str, float] | None = None
        self._error: BaseException | None = None
        self._losses: dict[str, float] | None = None

    @property
    def rollout(self) -> EstimatorRollout:
        """The buffer the current rollout writes into."""
        return self.rollouts[self._collecting]

    @property
    def running(self) -> bool:
        return self._thread is not None

    def start(self) -> None:
        """Train the learner on the rollout just collected, in the background; the next rollout fills the other
        buffer (whose update, if one ran, has finished: :meth:`finish` is called first)."""
        self.finish()
        data = self.rollouts[self._collecting]
        if self.stream is not None:  # the update reads what the main stream wrote into the buffer
            self.stream.wait_stream(torch.cuda.current_stream(self.stream.device))
        self._thread = threading.Thread(target=self._work, args=(data,), name="estimator-update", daemon=True)
        self._thread.start()
        self._collecting ^= 1

    def _work(self, data: EstimatorRollout) -> None:
        try:
            with torch.cuda.stream(self.stream) if self.stream is not None else nullcontext():
                losses = self.trainer.update(data)
                self.learner.update_normalization(data.history)
            self._result = losses
        except BaseException as err:  # re-raised in the main thread by finish()
            self._error = err

    def finish(self) -> None:
        """Wait for the running update (if any) and give its weights to the acting estimator.

        Raises:
            RuntimeError: the background update failed (its exception is the cause).
        """
        if self._thread is None:
            return
        self._thread.join()
        self._thread = None
        if self._error is not None:
            err, self._error = self._error, None
            raise RuntimeError("the background estimator update failed") from err
        if self.stream is not None:
            torch.cuda.current_stream(self.stream.device).wait_stream(self.stream)
        self.sync_acting()
        self._losses, self._result = self._result, None

    def sync_acting(self) -> None:
        """Copy the learner's parameters and buffers into the acting estimator (in place)."""
        _copy_state(self.acting, self.learner)

    def load_from_acting(self) -> None:
        """After the acting estimator was loaded from a checkpoint: the learner takes its state (nothing may run)."""
        if self.running:
            raise RuntimeError("load_from_acting while a background estimator update runs")
        _copy_state(self.learner, self.acting)

    def take_losses(self) -> dict[str, float] | None:
        """Loss terms of the last finished update (None if none finished since the last call)."""
        losses, self._losses = self._losses, None
        return losses

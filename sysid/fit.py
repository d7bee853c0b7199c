"""Fit the joint parameters to a log by Adam through ``wp.Tape``, with multi-segment shooting.

The log is cut into ``W`` consecutive segments of ``segment_steps`` control steps; each starts from the measured
state at its first sample and is simulated open loop through the logged targets, all segments at once (one world
each). Short segments keep the rollouts close to the measurement (no drift, no chaotic sensitivity over long
horizons), so a long log only adds worlds, not sequential steps. The loss is the mean over segments and steps of
``sum_j (e_q,j / std(q_j))^2 + (e_qd,j / std(qd_j))^2 / J``: each joint's position and velocity errors in units of
that joint's spread in the log.

Adam runs on ``log(p)`` (every parameter is positive and they span three decades), with the learning rate decayed
by cosine from ``lr`` to ``lr * lr_final_fraction``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sim.newton_env.config import DEFAULT_ROBOT_USD
from sysid.hanging import build_hanging_robot
from sysid.log import JointLog
from sysid.params import PARAM_NAMES, JointParams, initial_guess
from sysid.rollout import SegmentRollout, Segments


@dataclass
class FitConfig:
    """Settings of a fit (times in control steps of 5 ms)."""

    segment_steps: int = 20  # 0.1 s per shooting segment
    substeps: int = 10  # physics steps per control step (0.5 ms)
    iterations: int = 300
    lr: float = 0.1  # Adam step on log(p)
    lr_final_fraction: float = 0.02
    friction_eps: float = 0.01  # rad/s, tanh smoothing of the Coulomb friction
    fit: tuple[str, ...] = PARAM_NAMES  # the parameters that move; the others stay at the initial values
    kp: float = 30.0  # N m/rad (RobotCfg.kp)
    kd: float = 1.0  # N m s/rad (RobotCfg.kd)

    def __post_init__(self) -> None:
        unknown = [name for name in self.fit if name not in PARAM_NAMES]
        if unknown or not self.fit:
            raise ValueError(f"fit must name some of {list(PARAM_NAMES)}, got {list(self.fit)}")
        if self.segment_steps < 2 or self.substeps < 1 or self.iterations < 0:
            raise ValueError(
                f"need segment_steps >= 2, substeps >= 1, iterations >= 0; got {self.segment_steps}, "
                f"{self.substeps}, {self.iterations}"
            )
        if not (self.lr > 0 and 0 < self.lr_final_fraction <= 1 and self.friction_eps > 0):
            raise ValueError(
                f"need lr > 0, 0 < lr_final_fraction <= 1, friction_eps > 0; got {self.lr}, "
                f"{self.lr_final_fraction}, {self.friction_eps}"
            )


@dataclass
class FitResult:
    """The fitted parameters, the loss before and after, and the segment trajectories for plotting.

    ``history`` holds ``(iteration, loss)`` of every iteration; ``before``/``after`` are the simulated
    ``(q, qd)`` of each segment, shape (S, W, J), at the initial and the fitted parameters.
    """

    params: JointParams
    initial: JointParams
    loss_before: float
    loss_after: float
    history: list[tuple[int, float]]
    segments: Segments
    segment_start: np.ndarray  # (W,) sample index of each segment's start
    before: tuple[np.ndarray, np.ndarray]
    after: tuple[np.ndarray, np.ndarray]
    seconds: float
    config: FitConfig = field(default_factory=FitConfig)


def cut_segments(log: JointLog, segment_steps: int) -> tuple[Segments, np.ndarray]:
    """Consecutive shooting segments of ``segment_steps`` control steps and each one's start sample.

    Raises:
        ValueError: the log is shorter than one segment.
    """
    count = (log.num_samples - 1) // segment_steps
    if count < 1:
        raise ValueError(f"the log has {log.num_samples} samples, fewer than one segment of {segment_steps} steps + 1")
    start = np.arange(count) * segment_steps
    steps = np.arange(segment_steps)
    idx = start[None, :] + steps[:, None]  # (S, W) sample of each control step
    seg = Segments(
        q0=log.q[start],
        qd0=log.qd[start],
        target=log.q_target[idx],
        q=log.q[idx + 1],
        qd=log.qd[idx + 1],
    )
    return seg, start


def loss_weights(log: JointLog) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint weights ``1 / (J var)`` of position and velocity (1/rad^2, s^2/rad^2), floors at 1e-6 var."""
    J = log.num_joints
    return 1.0 / (J * np.maximum(log.q.var(axis=0), 1e-6)), 1.0 / (J * np.maximum(log.qd.var(axis=0), 1e-6))


class _Adam:
    def __init__(self, x: np.ndarray, lr: float, beta1: float = 0.9, beta2: float = 0.999, eps: float = 1e-8):
        self.x, self.lr, self.b1, self.b2, self.eps = x.copy(), lr, beta1, beta2, eps
        self.m = np.zeros_like(x)
        self.v = np.zeros_like(x)
        self.t = 0

    def step(self, grad: np.ndarray, lr: float) -> np.ndarray:
        self.t += 1
        self.m = self.b1 * self.m + (1 - self.b1) * grad
        self.v = self.b2 * self.v + (1 - self.b2) * grad * grad
        m_hat = self.m / (1 - self.b1**self.t)
        v_hat = self.v / (1 - self.b2**self.t)
        self.x = self.x - lr * m_hat / (np.sqrt(v_hat) + self.eps)
        return self.x


def fit_log(
    log: JointLog,
    cfg: FitConfig | None = None,
    *,
    initial: JointParams | None = None,
    progress: Callable[[int, float], None] | None = None,
    usd_path: str | Path | None = None,
    device: str = "cpu",
) -> FitResult:
    """Fit ``cfg.fit`` of the parameters to ``log`` (its ``true`` values, if any, are not read).

    Args:
        initial: the starting point (default :func:`sysid.params.initial_guess`); parameters not in ``cfg.fit``
            stay at it.
        progress: called as ``progress(iteration, loss)`` after every iteration.
        usd_path: the robot file (default ``robots/lite3.usd``, the env's).
    """
    cfg = cfg or FitConfig()
    t0 = time.perf_counter()
    init = initial if initial is not None else initial_guess(log.num_joints)
    if init.num_joints != log.num_joints:
        raise ValueError(f"initial parameters have {init.num_joints} joints, the log {log.num_joints}")
    seg, start = cut_segments(log, cfg.segment_steps)
    robot = build_hanging_robot(log.joint_names, len(start), usd_path=usd_path or DEFAULT_ROBOT_USD, device=device)
    w_q, w_qd = loss_weights(log)
    rollout = SegmentRollout(
        robot,
        cfg.segment_steps,
        substeps=cfg.substeps,
        kp=log.kp if log.kp is not None else cfg.kp,
        kd=log.kd if log.kd is not None else cfg.kd,
        friction_eps=cfg.friction_eps,
        weight_q=w_q,
        weight_qd=w_qd,
    )
    rollout.set_segments(seg)
    free = list(cfg.fit)
    J = log.num_joints
    base = init.as_dict()
    theta = np.concatenate([np.log(base[name]) for name in free])

    def params_of(x: np.ndarray) -> JointParams:
        values = dict(base)
        for i, name in enumerate(free):
            values[name] = np.exp(x[i * J : (i + 1) * J])
        return JointParams.from_dict(values)

    loss_before = rollout.loss_value(init)
    before = rollout.trajectories()
    adam = _Adam(theta, cfg.lr)
    history: list[tuple[int, float]] = []
    best = (loss_before, theta.copy())
    x = theta
    for it in range(cfg.iterations):
        p = params_of(x)
        loss, grads = rollout.loss_and_grad(p)
        if not np.isfinite(loss):
            raise FloatingPointError(f"the loss became {loss} at iteration {it}; lower --lr or raise --substeps")
        if loss < best[0]:
            best = (loss, x.copy())
        history.append((it, loss))
        if progress is not None:
            progress(it, loss)
        g = np.concatenate([grads[name] * p.as_dict()[name] for name in free])  # d loss / d log p
        frac = it / max(cfg.iterations - 1, 1)
        lr = cfg.lr * (cfg.lr_final_fraction + (1 - cfg.lr_final_fraction) * 0.5 * (1 + np.cos(np.pi * frac)))
        x = adam.step(g, lr)
    final_loss = rollout.loss_value(params_of(x))
    if final_loss < best[0]:
        best = (final_loss, x.copy())
    fitted = params_of(best[1])
    loss_after = rollout.loss_value(fitted)
    after = rollout.trajectories()
    return FitResult(
        params=fitted,
        initial=init,
        loss_before=loss_before,
        loss_after=loss_after,
        history=history,
        segments=seg,
        segment_start=start,
        before=before,
        after=after,
        seconds=time.perf_counter() - t0,
        config=cfg,
    )

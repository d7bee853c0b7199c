"""The paper's reward table: one small function per term, weights (times dt = 0.02 s) in one table.

| term                | r_i                              | weight      |
|---------------------|----------------------------------|-------------|
| tracking_lin_vel    | phi(v_xy - v_xy^cmd)             | 3 dt        |
| tracking_ang_vel    | phi(w_yaw - w_yaw^cmd)           | 1.5 dt      |
| lin_vel_z           | v_z^2                            | -0.1 dt     |
| ang_vel_xy          | ||w_xy||^2                       | -0.05 dt    |
| joint_acc           | ||qdd||^2                        | -2.5e-7 dt  |
| joint_power         | sum |tau| |qd|                   | -2e-5 dt    |
| joint_torque        | ||tau||^2                        | -1e-5 dt    |
| power_distribution  | var(|tau qd|) over joints        | -2e-7 dt    |
| collision           | # non-foot bodies in contact     | -1 dt       |
| action_rate         | ||a_t - a_{t-1}||^2              | -0.01 dt    |
| smoothness          | ||a_t - 2 a_{t-1} + a_{t-2}||^2  | -0.01 dt    |

phi(x) = exp(-||x||^2 / sigma). Every function takes a :class:`RewardState` and returns ``(num_envs,)``.

Not in the paper (``REWARD_WEIGHTS`` adds it to the table; ``RewardsCfg.paper()`` leaves it out):

| term                | r_i                                        | weight |
|---------------------|--------------------------------------------|--------|
| obstacle_approach   | max(0, -v_xy . g) max(0, 1 - d / radius)   | -5 dt  |
| heading_hold        | |wrap(yaw - yaw_draw)| on held draws        | -1 dt  |

d (m) and g: the distance to the nearest tall obstacle and the unit vector away from it
(``sim.newton_env.obstacle_field``); v_xy the base's world velocity. The paper's collision term only counts the
step of a contact (with a tall obstacle, the base's contact ends the episode); this one costs every step of walking
into one within ``radius`` (1 m), and nothing for walking past it: a dense signal towards leaving the commanded
heading for a tall obstacle (``docs/TRAINING.md``, "Obstacles").

heading_hold: on the command draws that are not heading-steered and ask for a zero yaw rate (forward, standing; the
paper's test command ``[vx, 0, 0]``), the base's yaw error (rad) from its yaw at the draw. The tracking kernel
barely sees a steady yaw-rate bias (3 deg/s costs 1 % of tracking_ang_vel), while under a constant command the
bias adds up to a heading error that walks the robot off a test field; this term grows with that error, and brings
the robot back to its heading after it left it for an obstacle (``docs/TRAINING.md``, "Heading hold").
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch


@dataclass
class RewardState:
    """Per-step quantities the reward terms read (all torch, ``N = num_envs``)."""

    lin_vel_b: torch.Tensor  # (N, 3) m/s, base frame
    ang_vel_b: torch.Tensor  # (N, 3) rad/s, base frame
    command: torch.Tensor  # (N, 3) vx, vy (m/s), yaw rate (rad/s)
    joint_vel: torch.Tensor  # (N, 12) rad/s
    joint_acc: torch.Tensor  # (N, 12) rad/s^2
    torque: torch.Tensor  # (N, 12) N m
    action: torch.Tensor  # (N, 12) a_t
    prev_action: torch.Tensor  # (N, 12) a_{t-1}
    prev_prev_action: torch.Tensor  # (N, 12) a_{t-2}
    body_in_contact: torch.Tensor  # (N, num_non_foot_bodies) bool
    obstacle_approach: torch.Tensor | None = None  # (N,) m/s, closing speed on a tall obstacle x proximity; None: 0
    heading_error: torch.Tensor | None = None  # (N,) rad, |yaw - yaw at the draw| on held draws, else 0; None: 0
    tracking_sigma: float = 0.25


def tracking_lin_vel(s: RewardState) -> torch.Tensor:
    err = torch.sum((s.lin_vel_b[:, :2] - s.command[:, :2]) ** 2, dim=1)
    return torch.exp(-err / s.tracking_sigma)


def tracking_ang_vel(s: RewardState) -> torch.Tensor:
    err = (s.ang_vel_b[:, 2] - s.command[:, 2]) ** 2
    return torch.exp(-err / s.tracking_sigma)


def lin_vel_z(s: RewardState) -> torch.Tensor:
    return s.lin_vel_b[:, 2] ** 2


def ang_vel_xy(s: RewardState) -> torch.Tensor:
    return torch.sum(s.ang_vel_b[:, :2] ** 2, dim=1)


def joint_acc(s: RewardState) -> torch.Tensor:
    return torch.sum(s.joint_acc**2, dim=1)


def joint_power(s: RewardState) -> torch.Tensor:
    return torch.sum(torch.abs(s.torque) * torch.abs(s.joint_vel), dim=1)


def joint_torque(s: RewardState) -> torch.Tensor:
    return torch.sum(s.torque**2, dim=1)


def power_distribution(s: RewardState) -> torch.Tensor:
    return torch.var(torch.abs(s.torque * s.joint_vel), dim=1, unbiased=False)


def collision(s: RewardState) -> torch.Tensor:
    return torch.sum(s.body_in_contact.float(), dim=1)


def obstacle_approach(s: RewardState) -> torch.Tensor:
    if s.obstacle_approach is None:
        return torch.zeros_like(s.lin_vel_b[:, 0])
    return s.obstacle_approach


def heading_hold(s: RewardState) -> torch.Tensor:
    if s.heading_error is None:
        return torch.zeros_like(s.lin_vel_b[:, 0])
    return s.heading_error


def action_rate(s: RewardState) -> torch.Tensor:
    return torch.sum((s.action - s.prev_action) ** 2, dim=1)


def smoothness(s: RewardState) -> torch.Tensor:
    return torch.sum((s.action - 2.0 * s.prev_action + s.prev_prev_action) ** 2, dim=1)


REWARD_FUNCTIONS: dict[str, Callable[[RewardState], torch.Tensor]] = {
    "tracking_lin_vel": tracking_lin_vel,
    "tracking_ang_vel": tracking_ang_vel,
    "lin_vel_z": lin_vel_z,
    "ang_vel_xy": ang_vel_xy,
    "joint_acc": joint_acc,
    "joint_power": joint_power,
    "joint_torque": joint_torque,
    "power_distribution": power_distribution,
    "collision": collision,
    "obstacle_approach": obstacle_approach,
    "heading_hold": heading_hold,
    "action_rate": action_rate,
    "smoothness": smoothness,
}

# Weights before multiplying by dt: the paper's table.
PAPER_REWARD_WEIGHTS: dict[str, float] = {
    "tracking_lin_vel": 3.0,
    "tracking_ang_vel": 1.5,
    "lin_vel_z": -0.1,
    "ang_vel_xy": -0.05,
    "joint_acc": -2.5e-7,
    "joint_power": -2e-5,
    "joint_torque": -1e-5,
    "power_distribution": -2e-7,
    "collision": -1.0,
    "action_rate": -0.01,
    "smoothness": -0.01,
}

# The defaults: the paper's table plus the terms this project adds (module docstring).
REWARD_WEIGHTS: dict[str, float] = {**PAPER_REWARD_WEIGHTS, "obstacle_approach": -5.0, "heading_hold": -1.0}


@dataclass
class RewardsCfg:
    """Reward weights (per second; multiplied by the policy dt), the tracking kernel width sigma and the radius
    (m) of ``obstacle_approach``. ``paper()``: the paper's table alone."""

    weights: dict[str, float] = field(default_factory=lambda: dict(REWARD_WEIGHTS))
    tracking_sigma: float = 0.25
    obstacle_radius: float = 1.0
    only_positive_total: bool = False  # clip the summed reward at 0 (legged_gym option; off in the paper)

    def __post_init__(self) -> None:
        unknown = sorted(set(self.weights) - set(REWARD_FUNCTIONS))
        if unknown:
            raise ValueError(
                f"RewardsCfg.weights: unknown reward terms {unknown}; known terms are {sorted(REWARD_FUNCTIONS)}"
            )
        if self.tracking_sigma <= 0:
            raise ValueError(f"RewardsCfg.tracking_sigma must be > 0, got {self.tracking_sigma}")
        if not self.obstacle_radius > 0:
            raise ValueError(f"RewardsCfg.obstacle_radius must be > 0 m, got {self.obstacle_radius}")

    @classmethod
    def paper(cls) -> RewardsCfg:
        """The paper's reward table, without the terms this project adds."""
        return cls(weights=dict(PAPER_REWARD_WEIGHTS))


class RewardManager:
    """Evaluates the weighted terms, sums them and keeps per-episode sums of every term for logging."""

    def __init__(self, cfg: RewardsCfg, num_envs: int, dt: float, device: torch.device | str):
        self.cfg = cfg
        self.dt = dt
        self.terms = {name: w * dt for name, w in cfg.weights.items() if w != 0.0}
        # One (N, terms) buffer; ``episode_sums[name]`` are column views of it (one reduction logs all terms).
        self._sums = torch.zeros(num_envs, len(self.terms), device=device)
        self._weights = torch.tensor(list(self.terms.values()), dtype=torch.float32, device=device)
        self.episode_sums = {name: self._sums[:, k] for k, name in enumerate(self.terms)}

    def compute(self, state: RewardState) -> torch.Tensor:
        """Total reward ``(num_envs,)`` of this step; adds each weighted term to its episode sum."""
        state.tracking_sigma = self.cfg.tracking_sigma
        if not self.terms:
            return torch.zeros_like(state.lin_vel_b[:, 0])
        weighted = torch.stack([REWARD_FUNCTIONS[name](state) for name in self.terms], dim=1) * self._weights
        self._sums += weighted
        total = weighted.sum(dim=1)
        if self.cfg.only_positive_total:
            total = torch.clamp(total, min=0.0)
        return total

    def pop_episode_means(self, done: torch.Tensor, episode_length_s: float) -> dict[str, torch.Tensor]:
        """Mean per-second episode sums of the envs in ``done`` (bool (N,)), then zero their sums.

        Returns device scalars (no host sync); envs not done do not contribute.
        """
        n = torch.clamp(done.sum(), min=1)
        means = torch.sum(torch.where(done[:, None], self._sums, 0.0), dim=0) / n / episode_length_s
        self._sums.masked_fill_(done[:, None], 0.0)
        return {f"Episode_Reward/{name}": means[k] for k, name in enumerate(self.terms)}

"""Policy rollouts with per-trial bookkeeping (one trial = one env, from its first reset to its first fall).

A *fall* is an env termination that is not a time-out: base contact, ``|roll|`` or ``|pitch|`` > 1 rad, or a
non-finite state (``TerminationCfg``; evaluation envs keep ``terminate_on_thigh_contact=False`` so a thigh
brushing a platform edge is not a fall). After its first fall a trial is over: the env auto-resets but its
samples are masked out.
"""

from __future__ import annotations

import torch


class TrialTracker:
    """Per-env state of the running trials (torch, on the env device)."""

    def __init__(self, env):
        n, dev = env.num_envs, env.device
        self.env = env
        self.alive = torch.ones(n, dtype=torch.bool, device=dev)
        self.fell_step = torch.full((n,), -1, dtype=torch.long, device=dev)
        self.start_pos = env.base_pos.clone()
        self.last_pos = env.base_pos.clone()
        self.max_x = env.base_pos[:, 0].clone()
        self.max_abs_dy = torch.zeros(n, device=dev)  # m: largest lateral excursion |y - y_spawn| of the trial
        self.yaw_change = torch.zeros(n, device=dev)  # rad: accumulated (unwrapped) heading change of the trial
        self._yaw = env.base_rpy[:, 2].clone()
        self.goal_step = torch.full((n,), -1, dtype=torch.long, device=dev)  # first step at the goal, -1: never
        self.steps = 0

    def before_step(self) -> None:
        self._prev = self.env.base_pos.clone()

    def after_step(self, dones: torch.Tensor, extras: dict) -> torch.Tensor:
        """Update with a step's ``dones``; returns the bool mask of trials still running after it."""
        time_outs = extras.get("time_outs", torch.zeros_like(dones))
        fell = dones.bool() & ~time_outs.bool()
        new_fall = fell & self.alive
        ok = self.alive & ~fell
        self.last_pos = torch.where(
            ok[:, None], self.env.base_pos, torch.where(new_fall[:, None], self._prev, self.last_pos)
        )
        self.max_x = torch.where(ok, torch.maximum(self.max_x, self.env.base_pos[:, 0]), self.max_x)
        dy = (self.env.base_pos[:, 1] - self.start_pos[:, 1]).abs()
        self.max_abs_dy = torch.where(ok, torch.maximum(self.max_abs_dy, dy), self.max_abs_dy)
        yaw = self.env.base_rpy[:, 2]
        turn = torch.atan2(torch.sin(yaw - self._yaw), torch.cos(yaw - self._yaw))
        self.yaw_change = torch.where(ok, self.yaw_change + turn, self.yaw_change)
        self._yaw = yaw.clone()
        self.fell_step = torch.where(new_fall, torch.full_like(self.fell_step, self.steps), self.fell_step)
        self.alive = ok
        self.steps += 1
        return ok

    def mark_goal(self, at_goal: torch.Tensor) -> None:
        """Latch the goal of the trials that are at it now (``at_goal (N,) bool``) and have not fallen: the step of
        the first such call is kept in ``goal_step`` (call after :meth:`after_step`; a trial that fell never
        reaches it later)."""
        new = at_goal & self.alive & (self.goal_step < 0)
        self.goal_step = torch.where(new, torch.full_like(self.goal_step, self.steps - 1), self.goal_step)

    @property
    def reached_goal(self) -> torch.Tensor:
        """``(N,) bool``: the trial was at its goal (:meth:`mark_goal`) before any fall."""
        return self.goal_step >= 0

    @property
    def fallen(self) -> torch.Tensor:
        return ~self.alive

    def seconds_alive(self, dt: float) -> torch.Tensor:
        """``(N,)`` s each trial ran: to its fall, else every step so far."""
        steps = torch.where(self.fell_step >= 0, self.fell_step + 1, torch.full_like(self.fell_step, self.steps))
        return steps.float() * dt

    def distance(self) -> torch.Tensor:
        """``(N,)`` xy distance from the spawn to the last pose of the trial (m)."""
        return torch.norm(self.last_pos[:, :2] - self.start_pos[:, :2], dim=1)


def run_policy(env, policy, steps: int, on_step=None, progress=None) -> TrialTracker:
    """Roll ``policy`` for ``steps`` policy steps from a fresh ``env.reset()``.

    ``on_step(k, tracker, alive)`` is called after every step (``alive`` = trials still running);
    ``progress()`` (no arguments, e.g. :meth:`evaluation.progress.ProgressBar.step`) after every step too.
    """
    env.reset()
    policy.reset(torch.ones(env.num_envs, dtype=torch.bool, device=env.device))
    obs = env.get_observations()
    tracker = TrialTracker(env)
    with torch.no_grad():
        for k in range(steps):
            tracker.before_step()
            actions = policy(obs)
            obs, _, dones, extras = env.step(actions)
            policy.reset(dones)
            alive = tracker.after_step(dones, extras)
            if on_step is not None:
                on_step(k, tracker, alive)
            if progress is not None:
                progress()
    return tracker

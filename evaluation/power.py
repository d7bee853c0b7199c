"""Joint power under clean and corrupted depth (the paper's power figure).

Protocol: a terrain of only the ``rough`` type at mid/high difficulty (noise amplitude 0.05..0.08 m; the
generator's rows go from 0.05 at the first row to 0.08 at the last), robots spawned at the first row facing +x
(+-5 deg, +-0.5 m) with a constant forward command (vx, default 0.8 m/s, vy = yaw rate = 0, never resampled), each
with its own draw of the training domain randomization, ``N`` envs (default 256) for ``T`` s (default 10 s) per depth
condition (``evaluation.depth_conditions``: clean, noise, shake, occlusion, latency, tall grass, full block and all
at once). Every variant of a condition runs on the same env, re-seeded, so all see the same robots and spawns.
Blind variants have no camera: they run once and their numbers stand for every condition (``condition_applies``
false).

Per policy step and env: joint power ``p_j = |tau_j * qd_j|`` (W; tau = applied PD torque of the last physics
substep, qd = joint velocity), total power ``P = sum_j p_j`` and the variance of power across the 12 joints
``V = var_j(p_j)`` (W^2, population variance). Samples of an env stop at its first fall (a termination: base
contact, |roll| or |pitch| > 1 rad, non-finite state); falls are counted per condition. Summary over all (env, step)
samples after a warm-up (default 1 s, at most half the run: the spawn drop and the PD pull from the randomized
initial joint angles would otherwise set the peak):

- ``power_mean_w``, ``power_peak_w``, ``power_p95_w``: mean, max, 95th percentile of P;
- ``power_env_std_w``: standard deviation over envs of each env's mean P (how much robots differ);
- ``power_time_var_w2``: each env's variance of P over time (W^2, population), averaged over envs (how much the
  power fluctuates while walking);
- ``power_var_mean``, ``power_var_peak``, ``power_var_p95``: mean, max, 95th percentile of V;

and the time series (mean over the running envs per step). Samples stay on the device during the run (one copy to
the host at its end, no per-step synchronisation).
"""

from __future__ import annotations

import gc
from dataclasses import dataclass

import numpy as np
import torch

from evaluation.depth_conditions import condition_cfg, condition_description
from evaluation.eval_env import corrupted_vision_cfg, make_eval_env
from evaluation.policy_io import load_policy, uses_vision
from evaluation.rollout import run_policy

NO_CAMERA = "no_camera"
"""The job name of a blind variant's single run (its numbers stand for every depth condition)."""


@dataclass
class PowerCfg:
    """Settings of a power evaluation (every job of it)."""

    num_envs: int = 256
    seconds: float = 10.0
    vx: float = 0.8
    warmup_s: float = 1.0
    seed: int = 0
    device: str = "cpu"


def power_terrain(seed: int = 0, rows: int = 4, cols: int = 2, tile_size: float = 6.0):
    """Rough-only terrain (mid/high difficulty), spawns restricted to the first row (robots walk +x through
    the rows)."""
    from terrains import TerrainCfg, generate_terrain

    cfg = TerrainCfg(
        num_rows=rows,
        num_cols=cols,
        tile_size=tile_size,
        border_size=2.0,
        types=("rough",),
        obstacle_types=(),
        params={"rough": {"amplitude": (0.05, 0.08)}},
        seed=seed,
    )
    terrain = generate_terrain(cfg)
    terrain.tile_origins = terrain.tile_origins[:1].copy()  # spawn at row 0 (first row of each column)
    return terrain


def joint_power(env) -> tuple[torch.Tensor, torch.Tensor]:
    """``(P (N,), V (N,))``: total joint power and its variance across joints (W, W^2)."""
    p = torch.abs(env.torques * env.joint_vel)
    return p.sum(dim=1), p.var(dim=1, unbiased=False)


def power_env(cfg: PowerCfg, terrain, disturbances, vision: bool):
    """The evaluation env of one depth condition (``vision=False``: no sensors, for blind variants)."""
    return make_eval_env(
        "kivi" if vision else "blind",
        terrain,
        cfg.num_envs,
        cfg.seconds,
        command=(cfg.vx, 0.0, 0.0),
        disturbances=disturbances,
        device=cfg.device,
        seed=cfg.seed,
        spawn_spread=0.5,
    )


def summarize_power(
    power: np.ndarray, var: np.ndarray, alive: np.ndarray, warm: int
) -> dict[str, float | int | list[float]]:
    """Summary statistics (module docstring) of ``power``, ``var`` (W, W^2) and ``alive`` (bool), each
    ``(steps, N)``, counting steps ``>= warm``; plus the per-step series ``power_w`` / ``power_var`` (means over
    the alive envs, NaN where none is)."""
    nan = float("nan")
    m = alive[warm:]
    P, V = power[warm:], var[warm:]
    samples = P[m]
    count = m.sum(axis=0)
    out: dict = dict(samples=int(samples.size))
    if samples.size:
        out.update(
            power_mean_w=float(samples.mean()),
            power_peak_w=float(samples.max()),
            power_p95_w=float(np.percentile(samples, 95)),
            power_var_mean=float(V[m].mean()),
            power_var_peak=float(V[m].max()),
            power_var_p95=float(np.percentile(V[m], 95)),
        )
        env_mean = np.where(count > 0, (P * m).sum(axis=0) / np.maximum(count, 1), nan)
        out["power_env_std_w"] = float(np.nanstd(env_mean))
        dev = np.where(m, P - env_mean[None, :], 0.0)
        env_var = np.where(count >= 2, (dev * dev).sum(axis=0) / np.maximum(count, 1), nan)
        out["power_time_var_w2"] = float(np.nanmean(env_var)) if np.isfinite(env_var).any() else nan
    else:
        for k in (
            "power_mean_w",
            "power_peak_w",
            "power_p95_w",
            "power_var_mean",
            "power_var_peak",
            "power_var_p95",
            "power_env_std_w",
            "power_time_var_w2",
        ):
            out[k] = nan
    n_alive = alive.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        out["power_w"] = np.where(n_alive > 0, (power * alive).sum(axis=1) / np.maximum(n_alive, 1), nan).tolist()
        out["power_var"] = np.where(n_alive > 0, (var * alive).sum(axis=1) / np.maximum(n_alive, 1), nan).tolist()
    return out


def measure_power(env, policy, seconds: float, warmup_s: float, progress=None) -> dict:
    """Roll ``policy`` on ``env`` for ``seconds`` and summarise its joint power (module docstring)."""
    steps = max(1, int(round(seconds / env.dt)))
    warm = min(int(round(max(warmup_s, 0.0) / env.dt)), steps // 2)
    n, dev = env.num_envs, env.device
    power = torch.zeros(steps, n, device=dev)
    var = torch.zeros(steps, n, device=dev)
    alive_hist = torch.zeros(steps, n, dtype=torch.bool, device=dev)

    def on_step(k, tracker, alive):
        P, V = joint_power(env)
        power[k] = P
        var[k] = V
        alive_hist[k] = alive

    tracker = run_policy(env, policy, steps, on_step, progress)
    P, V, A = power.cpu().numpy(), var.cpu().numpy(), alive_hist.cpu().numpy()
    A &= np.isfinite(P) & np.isfinite(V)
    stats = summarize_power(P, V, A, warm)
    falls = int(tracker.fallen.sum())
    series = dict(
        time_s=[(k + 1) * env.dt for k in range(steps)], power_w=stats.pop("power_w"), power_var=stats.pop("power_var")
    )
    return dict(
        num_envs=n,
        seconds=steps * env.dt,
        steps=steps,
        warmup_s=warm * env.dt,
        falls=falls,
        fall_share=falls / n,
        mean_distance_m=float(tracker.distance().mean()),
        **stats,
        series=series,
    )


def power_job(env, variant: str, path, cfg: PowerCfg, condition: str, progress=None) -> dict:
    """One variant on one condition's env (re-seeded first); the result row of that (condition, variant)."""
    env.reseed(cfg.seed)
    policy = load_policy(env, variant, path, cfg.device)
    try:
        measured = measure_power(env, policy, cfg.seconds, cfg.warmup_s, progress)
    finally:
        iteration = policy.iteration
        del policy
    return dict(
        variant=variant,
        condition=condition,
        status="ok",
        condition_applies=condition != NO_CAMERA,
        checkpoint=str(path),
        iteration=iteration,
        **measured,
    )


def not_trained(variant: str, condition: str | None = None) -> dict:
    row = dict(variant=variant, status="not trained", checkpoint=None)
    if condition is not None:
        row["condition"] = condition
    return row


def evaluate_power_variant(
    variant: str,
    path,
    num_envs: int,
    seconds: float,
    vx: float,
    device: str,
    seed: int = 0,
    terrain=None,
    warmup_s: float = 1.0,
    disturbances=None,
) -> dict:
    """One variant under one set of disturbances (default: ``corrupted_vision_cfg()``) on its own env."""
    cfg = PowerCfg(num_envs=num_envs, seconds=seconds, vx=vx, warmup_s=warmup_s, seed=seed, device=device)
    terrain = terrain if terrain is not None else power_terrain(seed)
    dist = disturbances if disturbances is not None else corrupted_vision_cfg()
    env = power_env(cfg, terrain, dist, uses_vision(variant))
    return power_job(env, variant, path, cfg, "custom")


def free_device_memory() -> None:
    """Collect the env (and policy) just dropped and hand the GPU's cached blocks back (before the next env)."""
    gc.collect()
    if torch.cuda.is_available():
        torch.cuda.empty_cache()


def run_power_evaluation(
    selections: dict,
    conditions: list[str],
    cfg: PowerCfg,
    store,
    bar=None,
    key_base: dict | None = None,
    log=print,
) -> list[dict]:
    """Every (condition, variant) row of the power evaluation.

    Args:
        selections: ``{variant: evaluation.policy_io.Selection or None}`` (None: not trained), in table order.
        conditions: names of ``evaluation.depth_conditions.DEPTH_CONDITIONS``.
        store: an :class:`evaluation.cells.CellStore` (finished jobs; reused with ``--resume``).
        bar: an :class:`evaluation.progress.ProgressBar` over the jobs (or None).
        key_base: what every job's cell key holds besides the job (settings, commit, device).
        log: where the one-line job summaries go.
    """
    from evaluation.cells import file_digest

    terrain = power_terrain(cfg.seed)
    trained = [v for v, s in selections.items() if s is not None]
    blind = [v for v in trained if not uses_vision(v)]
    visual = [v for v in trained if uses_vision(v)]
    jobs = [(NO_CAMERA, v) for v in blind] + [(c, v) for c in conditions for v in visual]
    digests = {v: file_digest(selections[v].path) for v in trained}
    done: dict[tuple[str, str], dict] = {}
    env, env_condition = None, None
    for condition, v in jobs:
        sel = selections[v]
        name = f"power__{condition}__{v}"
        key = dict(
            key_base or {},
            job=name,
            condition=condition,
            variant=v,
            checkpoint=str(sel.path),
            checkpoint_sha256=digests[v],
            **vars(cfg),
        )
        label = f"{condition} x {v}"
        cached = store.load(name, key)
        if cached is not None:
            done[(condition, v)] = cached
            if bar is not None:
                bar.skip_job(label, "from an earlier run (--resume)")
            continue
        if env_condition != condition:
            if env is not None:
                env = None
                free_device_memory()
            disturbances = condition_cfg("clean" if condition == NO_CAMERA else condition)
            env = power_env(cfg, terrain, disturbances, vision=condition != NO_CAMERA)
            env_condition = condition
        if bar is not None:
            bar.start_job(label)
        r = power_job(env, v, sel.path, cfg, condition, progress=bar.step if bar is not None else None)
        store.save(name, key, r)
        done[(condition, v)] = r
        note = (
            f"P mean {r['power_mean_w']:.4g} W, time var {r['power_time_var_w2']:.4g} W^2, "
            f"joint var {r['power_var_mean']:.4g} W^2, falls {r['falls']}/{r['num_envs']}"
        )
        if bar is not None:
            bar.end_job(note)
        else:
            log(f"[power] {label}: {note}")
    if env is not None:
        env = None
        free_device_memory()
    rows = []
    for condition in conditions:
        for v, sel in selections.items():
            if sel is None:
                rows.append(not_trained(v, condition))
            elif v in blind:
                rows.append(dict(done[(NO_CAMERA, v)], condition=condition, condition_applies=False))
            else:
                rows.append(done[(condition, v)])
    for row in rows:
        row["condition_description"] = condition_description(row["condition"])
    return rows

"""Joint power under corrupted vision.

Protocol: a terrain of only the ``rough`` type at mid/high difficulty (noise amplitude 0.05..0.08 m; the
generator's rows go from 0.05 at the first row to 0.08 at the last), robots spawned at the first row facing +x
with a constant forward command (vx, default 0.8 m/s, vy = yaw rate = 0, never resampled), depth corrupted
beyond training and beyond ``DepthDisturbanceCfg.eval()`` (``corrupted_vision_cfg``), ``N`` envs for ``T`` s.

Per policy step and env: joint power ``p_j = |tau_j * qd_j|`` (W; tau = applied PD torque of the last physics
substep, qd = joint velocity), total power ``P = sum_j p_j`` and the variance of power across the 12 joints
``V = var_j(p_j)`` (W^2, population variance). Samples of an env stop at its first fall. Summary over all
(env, step) samples after a warm-up (default 1 s, at most half the run: the spawn drop and the PD pull from the
randomized initial joint angles would otherwise set the peak): mean, peak (max), 95th percentile of P and V;
the time series (plotted in full, warm-up shaded) are the means over the running envs.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import torch

from evaluation.eval_env import corrupted_vision_cfg, make_eval_env
from evaluation.policy_io import load_policy
from evaluation.rollout import run_policy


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


def _stats(x: np.ndarray) -> dict:
    if x.size == 0:
        return dict(mean=float("nan"), peak=float("nan"), p95=float("nan"))
    return dict(mean=float(x.mean()), peak=float(x.max()), p95=float(np.percentile(x, 95)))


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
) -> dict:
    """Run one variant; returns its summary and time series (``time_s``, ``power_w``, ``power_var``)."""
    terrain = terrain if terrain is not None else power_terrain(seed)
    env = make_eval_env(
        variant,
        terrain,
        num_envs,
        seconds,
        command=(vx, 0.0, 0.0),
        disturbances=corrupted_vision_cfg(),
        device=device,
        seed=seed,
        spawn_spread=0.5,
    )
    policy = load_policy(env, variant, path, device)
    steps = max(1, int(round(seconds / env.dt)))
    warm = min(int(round(max(warmup_s, 0.0) / env.dt)), steps // 2)
    p_series, v_series, p_all, v_all = [], [], [], []

    def on_step(k, tracker, alive):
        P, V = joint_power(env)
        m = alive
        cnt = m.sum().clamp_min(1)
        p_series.append(float((P * m).sum() / cnt) if bool(m.any()) else float("nan"))
        v_series.append(float((V * m).sum() / cnt) if bool(m.any()) else float("nan"))
        if k >= warm:
            p_all.append(P[m].cpu().numpy())
            v_all.append(V[m].cpu().numpy())

    tracker = run_policy(env, policy, steps, on_step)
    P = np.concatenate(p_all) if p_all else np.zeros(0)
    V = np.concatenate(v_all) if v_all else np.zeros(0)
    dist = tracker.distance().cpu().numpy()
    ps, vs = _stats(P), _stats(V)
    return dict(
        variant=variant,
        status="ok",
        checkpoint=str(path),
        iteration=policy.iteration,
        num_envs=num_envs,
        seconds=steps * env.dt,
        steps=steps,
        warmup_s=warm * env.dt,
        falls=int(tracker.fallen.sum()),
        mean_distance_m=float(dist.mean()),
        power_mean_w=ps["mean"],
        power_peak_w=ps["peak"],
        power_p95_w=ps["p95"],
        power_var_mean=vs["mean"],
        power_var_peak=vs["peak"],
        power_var_p95=vs["p95"],
        series=dict(time_s=[(k + 1) * env.dt for k in range(steps)], power_w=p_series, power_var=v_series),
    )


SUMMARY_FIELDS = (
    "variant",
    "status",
    "checkpoint",
    "iteration",
    "num_envs",
    "seconds",
    "warmup_s",
    "falls",
    "mean_distance_m",
    "power_mean_w",
    "power_peak_w",
    "power_p95_w",
    "power_var_mean",
    "power_var_peak",
    "power_var_p95",
)


def not_trained(variant: str) -> dict:
    return dict(variant=variant, status="not trained", checkpoint=None)


def write_power_outputs(results: list[dict], out_dir: Path, meta: dict) -> dict[str, Path]:
    """``power.png`` (P and V vs time, one line per evaluated variant), ``power_summary.csv``, ``power.json``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = dict(png=out_dir / "power.png", csv=out_dir / "power_summary.csv", json=out_dir / "power.json")
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for r in results:
        if r["status"] != "ok":
            continue
        s = r["series"]
        a1.plot(s["time_s"], s["power_w"], label=r["variant"])
        a2.plot(s["time_s"], s["power_var"], label=r["variant"])
    warm = next((r["warmup_s"] for r in results if r["status"] == "ok"), 0.0)
    if warm > 0:
        for a in (a1, a2):
            a.axvspan(0.0, warm, color="grey", alpha=0.15, lw=0)
        a2.text(warm, 0.95, " warm-up (not in summary)", transform=a2.get_xaxis_transform(), fontsize=7, va="top")
    a1.set_ylabel("total joint power sum|tau qd| (W)")
    a2.set_ylabel("variance of power across joints (W$^2$)")
    a2.set_xlabel("time (s)")
    missing = [r["variant"] for r in results if r["status"] != "ok"]
    title = f"rough terrain, vx={meta.get('vx')} m/s, corrupted depth, {meta.get('num_envs')} envs"
    if missing:
        title += f"\nnot trained: {', '.join(missing)}"
    a1.set_title(title, fontsize=9)
    if any(r["status"] == "ok" for r in results):
        a1.legend(fontsize=8)
    for a in (a1, a2):
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(paths["png"], dpi=100)
    plt.close(fig)
    with open(paths["csv"], "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=SUMMARY_FIELDS)
        w.writeheader()
        for r in results:
            w.writerow({k: r.get(k, "") if r.get(k) is not None else "" for k in SUMMARY_FIELDS})

    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list):
            return [clean(x) for x in v]
        return v

    with open(paths["json"], "w") as f:
        json.dump(clean(dict(meta=meta, results=results)), f, indent=1)
    return paths

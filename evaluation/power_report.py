"""The power figure and its tables: ``power.png``, ``power_summary.csv``, ``power.json``.

- ``power.png``: four panels over the depth conditions (x) with one bar per variant: mean total joint power (W,
  error bar: the standard deviation over envs of each env's mean), its variance over time (W^2, mean over envs),
  the variance of power across the 12 joints (W^2, mean) and the share of envs that fell (count on the bar).
  Blind variants are hatched: they have no camera and one run stands for every condition.
- ``power_summary.csv``: one row per (condition, variant) with every statistic of ``evaluation.power``.
- ``power.json``: ``meta`` (argv, commit, device, date and the settings), ``conditions`` (name -> description) and
  ``results`` (every row with its time series).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

from evaluation.cells import json_safe
from evaluation.depth_conditions import condition_description

SUMMARY_FIELDS = (
    "condition",
    "condition_description",
    "variant",
    "status",
    "condition_applies",
    "checkpoint",
    "iteration",
    "num_envs",
    "seconds",
    "warmup_s",
    "falls",
    "fall_share",
    "mean_distance_m",
    "power_mean_w",
    "power_env_std_w",
    "power_peak_w",
    "power_p95_w",
    "power_time_var_w2",
    "power_var_mean",
    "power_var_peak",
    "power_var_p95",
    "samples",
)

PANELS = (
    ("power_mean_w", "mean joint power sum|tau qd| (W)", "power_env_std_w"),
    ("power_time_var_w2", "variance of power over time (W$^2$)", None),
    ("power_var_mean", "variance of power across joints (W$^2$)", None),
    ("fall_share", "envs fallen (share)", None),
)


def _finite(x) -> float:
    return float(x) if isinstance(x, (int, float)) and x == x else 0.0


def write_power_png(rows: list[dict], conditions: list[str], variants: list[str], path: Path, meta: dict) -> None:
    """The four-panel bar figure (module docstring)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by = {(r["condition"], r["variant"]): r for r in rows}
    shown = [v for v in variants if any(by.get((c, v), {}).get("status") == "ok" for c in conditions)]
    missing = [v for v in variants if v not in shown]
    fig, axes = plt.subplots(2, 2, figsize=(max(9.0, 1.3 * len(conditions) + 4), 7.5), sharex=True)
    width = 0.8 / max(len(shown), 1)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    xs = list(range(len(conditions)))
    for ax, (key, label, err_key) in zip(axes.flat, PANELS):
        for i, v in enumerate(shown):
            pos = [x - 0.4 + (i + 0.5) * width for x in xs]
            cells = [by.get((c, v), {}) for c in conditions]
            vals = [_finite(r.get(key)) for r in cells]
            err = [_finite(r.get(err_key)) for r in cells] if err_key else None
            blind = any(r.get("condition_applies") is False for r in cells)
            bars = ax.bar(
                pos,
                vals,
                width,
                yerr=err,
                capsize=2 if err else 0,
                color=colors[i % len(colors)],
                hatch="//" if blind else None,
                edgecolor="white" if blind else None,
                label=v + (" (no camera)" if blind else ""),
            )
            if key == "fall_share":
                for b, r in zip(bars, cells):
                    if r.get("status") == "ok":
                        x = b.get_x() + b.get_width() / 2
                        ax.text(x, b.get_height(), str(r["falls"]), ha="center", va="bottom", fontsize=6)
        ax.set_ylabel(label, fontsize=8)
        ax.grid(axis="y", alpha=0.3)
        ax.set_xticks(xs)
        ax.set_xticklabels(conditions, rotation=30, ha="right", fontsize=8)
    axes.flat[0].set_title("error bars: std over envs of each env's mean", fontsize=7)
    axes.flat[3].set_ylim(0, 1.05)
    if shown:
        axes.flat[0].legend(fontsize=7, ncol=2)
    title = (
        f"joint power on rough terrain, vx = {meta.get('vx')} m/s, {meta.get('num_envs')} envs x "
        f"{meta.get('seconds')} s per condition (first {meta.get('warmup_s')} s excluded); "
        f"{meta.get('date', '')[:10]}, {meta.get('commit')}, {meta.get('device_name')}"
    )
    if missing:
        title += f"\nnot trained: {', '.join(missing)}"
    fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_power_outputs(
    rows: list[dict], conditions: list[str], variants: list[str], out_dir: Path, meta: dict
) -> dict[str, Path]:
    """Write ``power.png``, ``power_summary.csv`` and ``power.json`` into ``out_dir``; returns their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = dict(png=out_dir / "power.png", csv=out_dir / "power_summary.csv", json=out_dir / "power.json")
    write_power_png(rows, conditions, variants, paths["png"], meta)
    with open(paths["csv"], "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=SUMMARY_FIELDS)
        w.writeheader()
        for r in rows:
            w.writerow({k: "" if r.get(k) is None else r.get(k) for k in SUMMARY_FIELDS})
    with open(paths["json"], "w") as f:
        json.dump(
            json_safe(dict(meta=meta, conditions={c: condition_description(c) for c in conditions}, results=rows)),
            f,
            indent=1,
            allow_nan=False,
        )
    return paths

"""PNG of measured vs simulated joint trajectories, before and after a fit.

One row per joint: the measured position with the fitted simulation over it, then the position error (mrad) and the
velocity error (rad/s) of the shooting segments at the initial (red) and the fitted (blue) parameters.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sysid.fit import FitResult
from sysid.log import JointLog


def plot_fit(log: JointLog, result: FitResult, path: str | Path, *, title: str = "") -> Path:
    """Write ``path`` (each segment is simulated from the measured state at its start, as the loss sees it)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    S, W, J = result.segments.shape
    t = log.t - log.t[0]
    idx = result.segment_start[None, :] + np.arange(1, S + 1)[:, None]  # (S, W) sample of each simulated state
    tt = t[idx]
    fig, axes = plt.subplots(J, 3, figsize=(16, 1.45 * J + 1.2), sharex=True, squeeze=False)
    for j, name in enumerate(log.joint_names):
        ax = axes[j, 0]
        ax.plot(t, log.q[:, j], color="k", lw=0.9, label="measured")
        ax.plot(tt, result.after[0][:, :, j], color="tab:blue", lw=0.7, alpha=0.8)
        ax.set_ylabel(f"{name}\nq (rad)", fontsize=7)
        for col, (k, measured, scale, unit) in enumerate(((0, log.q, 1e3, "mrad"), (1, log.qd, 1.0, "rad/s")), start=1):
            ax = axes[j, col]
            for sim, color, label in ((result.before, "tab:red", "initial"), (result.after, "tab:blue", "fitted")):
                err = scale * (sim[k][:, :, j] - measured[idx, j])
                ax.plot(tt, err, color=color, lw=0.6, alpha=0.85)
                ax.plot([], [], color=color, label=label)
            ax.axhline(0.0, color="k", lw=0.4)
            ax.set_ylabel(f"{'q' if k == 0 else 'qd'} error ({unit})", fontsize=7)
        for ax in axes[j]:
            ax.tick_params(labelsize=6)
    axes[0, 0].plot([], [], color="tab:blue", label="fitted (segments)")
    axes[0, 0].legend(fontsize=7, loc="upper right", ncol=2)
    axes[0, 1].legend(fontsize=7, loc="upper right", ncol=2)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)", fontsize=8)
    axes[0, 0].set_title("measured q and fitted simulation", fontsize=8)
    axes[0, 1].set_title("position error of the shooting segments", fontsize=8)
    axes[0, 2].set_title("velocity error of the shooting segments", fontsize=8)
    fig.suptitle(title or "measured vs simulated", fontsize=9)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.975))
    path = Path(path)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path

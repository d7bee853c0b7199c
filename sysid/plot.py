"""PNG of measured vs simulated joint trajectories, before and after a fit (one row per joint: q and qd)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sysid.fit import FitResult
from sysid.log import JointLog


def plot_fit(log: JointLog, result: FitResult, path: str | Path, *, title: str = "") -> Path:
    """Write ``path``: per joint, the measured ``q`` and ``qd`` (black) and the shooting segments simulated with
    the initial (red) and the fitted (blue) parameters, each segment started from the measured state."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    S, W, J = result.segments.shape
    t = log.t - log.t[0]
    fig, axes = plt.subplots(J, 2, figsize=(15, 1.5 * J + 1.2), sharex=True, squeeze=False)
    steps = np.arange(1, S + 1)
    for j, name in enumerate(log.joint_names):
        for col, (measured, label, unit) in enumerate(((log.q, "q", "rad"), (log.qd, "qd", "rad/s"))):
            ax = axes[j, col]
            ax.plot(t, measured[:, j], color="k", lw=0.8, label="measured")
            for w, start in enumerate(result.segment_start):
                tt = t[start + steps]
                for (q, qd), color, lab in (
                    (result.before, "tab:red", "initial"),
                    (result.after, "tab:blue", "fitted"),
                ):
                    ax.plot(
                        tt,
                        (q if col == 0 else qd)[:, w, j],
                        color=color,
                        lw=0.8,
                        alpha=0.8,
                        label=lab if w == 0 else None,
                    )
            ax.set_ylabel(f"{name}\n{label} ({unit})", fontsize=7)
            ax.tick_params(labelsize=6)
    axes[0, 0].legend(fontsize=7, loc="upper right", ncol=3)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)", fontsize=8)
    fig.suptitle(title or "measured vs simulated (shooting segments from the measured state)", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path

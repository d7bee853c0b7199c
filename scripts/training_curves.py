"""Training curves from TensorBoard logs: one CSV (every scalar, one row per iteration) and one PNG.

    python scripts/training_curves.py --log-dir logs/kivi --out checkpoints/kivi_curves

Writes ``<out>.csv`` and ``<out>.png`` (mean reward, episode length, terrain level per type, estimator losses).
Several event files in ``--log-dir`` (a run resumed several times) are merged by iteration; a later file wins
where two cover the same iteration. ``--prior-csv`` (a CSV this script wrote earlier, e.g. the committed
``checkpoints/kivi_curves.csv``) supplies the iterations whose event files are not kept; the event files win where
both cover an iteration.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

PANELS = {
    "mean reward": ["Train/mean_reward"],
    "episode length (steps)": ["Train/mean_episode_length"],
    "terrain level": ["Curriculum/terrain_level"],
    "estimator losses": [
        "Loss/estimator_explicit",
        "Loss/estimator_next_obs",
        "Loss/estimator_height_scan",
        "Loss/estimator_foot_scan",
        "Loss/estimator_kl",
        "Loss/estimator_velocity_mse",
    ],
}


def read_scalars(log_dir: Path) -> dict[str, dict[int, float]]:
    """``{tag: {iteration: value}}`` of every scalar in the event files under ``log_dir`` (oldest file first)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    files = sorted(log_dir.glob("**/events.out.tfevents.*"), key=lambda p: p.stat().st_mtime)
    if not files:
        raise FileNotFoundError(f"no TensorBoard event files under {log_dir}")
    out: dict[str, dict[int, float]] = {}
    for f in files:
        acc = EventAccumulator(str(f), size_guidance={"scalars": 0})
        acc.Reload()
        for tag in acc.Tags()["scalars"]:
            if tag.endswith("/time"):
                continue
            series = out.setdefault(tag, {})
            for ev in acc.Scalars(tag):
                series[int(ev.step)] = float(ev.value)
    return out


def read_csv(path: Path) -> dict[str, dict[int, float]]:
    """``{tag: {iteration: value}}`` of a CSV written by :func:`write_csv` (empty cells skipped)."""
    out: dict[str, dict[int, float]] = {}
    with path.open(newline="") as fh:
        rows = csv.reader(fh)
        header = next(rows, None)
        if not header or header[0] != "iteration":
            raise ValueError(f"{path} is not a training-curves CSV (first column must be 'iteration')")
        for row in rows:
            step = int(row[0])
            for tag, cell in zip(header[1:], row[1:]):
                if cell != "":
                    out.setdefault(tag, {})[step] = float(cell)
    return out


def merge(prior: dict[str, dict[int, float]], later: dict[str, dict[int, float]]) -> dict[str, dict[int, float]]:
    """``prior`` updated by ``later`` (later wins per tag and iteration)."""
    out = {tag: dict(series) for tag, series in prior.items()}
    for tag, series in later.items():
        out.setdefault(tag, {}).update(series)
    return out


def write_csv(scalars: dict[str, dict[int, float]], path: Path) -> int:
    tags = sorted(scalars)
    steps = sorted({s for series in scalars.values() for s in series})
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["iteration", *tags])
        for s in steps:
            w.writerow([s, *[scalars[t].get(s, "") for t in tags]])
    return len(steps)


def write_png(scalars: dict[str, dict[int, float]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = dict(PANELS)
    panels["terrain level"] = sorted(t for t in scalars if t.startswith("Curriculum/terrain_level"))
    fig, axes = plt.subplots(2, 2, figsize=(12, 8))
    for ax, (title, tags) in zip(axes.flat, panels.items()):
        for tag in tags:
            if tag in scalars and scalars[tag]:
                xs = sorted(scalars[tag])
                ax.plot(xs, [scalars[tag][x] for x in xs], label=tag.split("/", 1)[1])
        ax.set_title(title)
        ax.set_xlabel("iteration")
        if title == "estimator losses":
            ax.set_yscale("log")
        if ax.lines:
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--log-dir", type=Path, required=True)
    p.add_argument("--out", type=Path, required=True, help="output path without extension")
    p.add_argument("--prior-csv", type=Path, default=None, help="earlier curves CSV to prepend (events win)")
    p.add_argument(
        "--until",
        type=int,
        default=None,
        help="drop iterations after this one (e.g. the checkpoint's: a run cut "
        "between saves logged iterations its checkpoint does not hold)",
    )
    args = p.parse_args(argv)
    try:
        scalars = read_scalars(args.log_dir)
        if args.prior_csv is not None:
            if not args.prior_csv.is_file():
                raise FileNotFoundError(f"--prior-csv {args.prior_csv} does not exist")
            scalars = merge(read_csv(args.prior_csv), scalars)
        if args.until is not None:
            scalars = {tag: {k: v for k, v in series.items() if k <= args.until} for tag, series in scalars.items()}
    except (FileNotFoundError, ValueError) as err:
        print(f"training_curves.py: {err}", file=sys.stderr)
        return 2
    args.out.parent.mkdir(parents=True, exist_ok=True)
    rows = write_csv(scalars, args.out.with_suffix(".csv"))
    write_png(scalars, args.out.with_suffix(".png"))
    print(
        f"wrote {args.out.with_suffix('.csv')} ({rows} iterations, {len(scalars)} series) and "
        f"{args.out.with_suffix('.png')}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

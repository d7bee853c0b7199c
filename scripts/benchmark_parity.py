"""Learning parity of the fast training path with the eager one, and the estimator-schedule A/B (GPU benchmarks).

Parity: the ``fast`` acceleration preset (the CUDA default) must learn what the ``eager`` path learns. Three arms of
``scripts/train.py`` at the same settings: ``eager`` seed 0, ``fast`` seed 0, and ``eager`` seed 1 for the
seed-to-seed spread; then ``compare`` judges the curves::

    python scripts/benchmark_parity.py arm --arm eager --seed 0      # 300 iterations x 4096 envs by default
    python scripts/benchmark_parity.py arm --arm fast --seed 0
    python scripts/benchmark_parity.py arm --arm eager --seed 1
    python scripts/benchmark_parity.py compare                       # benchmarks/results/<date>_<device>_parity.json

Schedule A/B: candidates (epochs x mini-batches) of the estimator, each trained with the fast preset for the same
training time, compared at equal wall time::

    python scripts/benchmark_parity.py arm --arm fast --estimator-epochs 1 --estimator-mini-batches 4 \\
        --train-minutes 4 --work-dir runs/schedule_ab                 # one call per candidate
    python scripts/benchmark_parity.py schedule --work-dir runs/schedule_ab   # <date>_<device>_estimator_schedule.json

``arm`` trains one arm in the folder ``--work-dir/<name>`` (name: ``<arm>_s<seed>``, plus ``_e<E>m<M>`` with a
schedule) through ``scripts/train.py`` in chunks of ``--chunk`` iterations, each ending with a checkpoint. Run again
with the same arguments, it resumes from the newest checkpoint at a chunk boundary, so an arm fits 10-minute calls
(``--max-minutes``: stop after the last chunk that fits; ``--until N``: stop at iteration N). A resume starts new
episodes and empties rsl-rl's episode statistics for a few dozen iterations, so the three arms of a parity check
should be resumed at the same iterations (best: none, one call per arm; else the same ``--until`` for every arm);
``compare`` records each arm's resume points and warns when they differ. After every call
the folder holds ``curves.csv`` (every logged scalar, one row per iteration, from the TensorBoard files) and
``arm.json`` (settings, the knobs the checkpoint says it ran with, each call's argv, commit, device and date).
``compare`` and ``schedule`` read only those two files (they run on a CPU too).

Parity statistic (``compare``): per metric (``Train/mean_reward``, ``Curriculum/terrain_level``,
``Train/mean_episode_length`` and every ``Loss/estimator_*`` the eager arm logs), the curves are averaged over
consecutive windows of ``--window`` iterations (default 25: 12 windows in 300 iterations). ``D`` is the RMS over the
windows of |fast - eager| (same seed), ``S`` the RMS of |eager seed 1 - eager| (the seed-to-seed spread). The metric
passes when ``D <= k * S + floor_rel * scale`` (``scale``: the RMS of the eager window means). If the fast path
learns the same, fast vs eager is one more pair of runs like the two eager seeds (their random streams part at the
first step: the PPO graph draws no unused action sample, the overlapped policy acts with estimator weights one
update behind), so ``D^2 / S^2`` follows an F(nu, nu) distribution with nu the number of independent windows.
Neighbouring windows are correlated, so nu is taken as low as 3; ``k = 3`` then fails a same-learning fast path with
probability 5.2 % per metric (2.8 % at nu = 4, 0.9 % at nu = 6), while a broken one (a diverged policy, a stale
normaliser) moves the curves by far more than 3 seed spreads. The floor (2 % of the scale) keeps a metric that two
seeds happen to track closely from failing on noise. A bias smaller than about 3 seed spreads is not detectable
with two eager seeds. The estimator losses of an overlapped arm are logged one iteration after their update; they
are compared at the update's iteration.

A/B (``schedule``): each candidate's training time is the sum of its iterations' collection and learning times (the
env build and checkpoint saves left out); at ``t*``, the shortest candidate's total, every metric is the mean over
the iterations that end in the last ``--window-frac`` of ``t*``. The estimator losses compared are measured on
fresh data: with ``arm --fresh-loss`` (the default with ``--train-minutes``) every update first evaluates the loss
on the first 512 envs of the new rollout before any gradient step (logged as ``Loss/estimator_fresh_*``); the
logged training losses of several epochs include passes over data already trained on. The recommendation is the
highest terrain level at ``t*``; candidates within ``--tie`` levels of it are ranked by the fresh total loss.

Bad input (unknown arm, a work folder whose arms do not fit together, an arm not finished, malformed files) gets one
line on stderr and exit 2; ``compare`` exits 0 on "pass" and 3 on "fail", having written the verdict either way.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import math
import os
import re
import sys
import time
from collections.abc import Iterator
from pathlib import Path

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from learning.acceleration.config import PRESETS, knobs_of_train_cfg  # noqa: E402
from learning.safe_load import OneLineArgumentParser  # noqa: E402

PROG = "benchmark_parity.py"
DEFAULT_WORK_DIR = ROOT / "runs" / "parity"
RESULTS = ROOT / "benchmarks" / "results"
CORE_METRICS = ("Train/mean_reward", "Curriculum/terrain_level", "Train/mean_episode_length")
"""Metrics every parity comparison includes (besides each ``Loss/estimator_*`` the eager arm logs)."""
ESTIMATOR_LOSS_PREFIX = "Loss/estimator_"
FRESH_PREFIX = "Loss/estimator_fresh_"
TIME_TAGS = ("Perf/collection_time", "Perf/learning_time")
FRESH_LOSS_ENVS = 512
"""Envs of each rollout the fresh estimator loss is evaluated on (the first ones)."""
SPEC_KEYS = ("arm", "seed", "num_envs", "terrain", "variant", "device", "epochs", "mini_batches", "chunk", "fresh_loss")
"""Settings an arm keeps over its calls (a resumed call must repeat them; its target, ``--iterations`` or
``--train-minutes``, may grow)."""

Curve = dict[int, float]
"""One logged series: iteration -> value."""


class ParityInputError(ValueError):
    """Bad input for this script; the message is one line."""


# --- small helpers ---------------------------------------------------------------------------------------------------


def device_slug(name: str) -> str:
    """Short device tag for file names: ``"NVIDIA H100 80GB HBM3"`` -> ``"h100"``, a CPU -> ``"cpu"``."""
    low = name.lower()
    if low.startswith("cpu"):
        return "cpu"
    m = re.search(r"\b(gh200|gb200|[abhlv]\d{2,3}|rtx ?\d{4})\b", low)
    if m:
        return m.group(1).replace(" ", "")
    return re.sub(r"[^a-z0-9]+", "-", low).strip("-")[:24] or "device"


def arm_name(arm: str, seed: int, epochs: int | None, mini_batches: int | None) -> str:
    """Default folder name of an arm: ``<arm>_s<seed>`` (+ ``_e<E>m<M>`` when a schedule is given)."""
    name = f"{arm}_s{seed}"
    if epochs is not None or mini_batches is not None:
        name += f"_e{epochs if epochs is not None else 'd'}m{mini_batches if mini_batches is not None else 'd'}"
    return name


def read_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except OSError as e:
        raise ParityInputError(f"{path}: cannot be read: {e.strerror or e}") from None
    except json.JSONDecodeError as e:
        raise ParityInputError(f"{path}: not valid JSON ({e.msg} at line {e.lineno})") from None
    if not isinstance(data, dict):
        raise ParityInputError(f"{path}: not a JSON object")
    return data


def write_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    os.replace(tmp, path)


def write_curves_csv(scalars: dict[str, Curve], path: Path, last_iteration: int | None = None) -> int:
    """``iteration`` + one column per tag (empty where a tag has no value); rows up to ``last_iteration``."""
    tags = sorted(scalars)
    steps = sorted({s for series in scalars.values() for s in series if last_iteration is None or s <= last_iteration})
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["iteration", *tags])
        for s in steps:
            w.writerow([s, *[repr(scalars[t][s]) if s in scalars[t] else "" for t in tags]])
    os.replace(tmp, path)
    return len(steps)


def read_curves_csv(path: Path) -> dict[str, Curve]:
    """Inverse of :func:`write_curves_csv`.

    Raises:
        ParityInputError: missing file, no ``iteration`` column, a value that is not a number.
    """
    try:
        with path.open(newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as e:
        raise ParityInputError(f"{path}: cannot be read: {e.strerror or e}") from None
    if not rows or rows[0][:1] != ["iteration"]:
        raise ParityInputError(f"{path}: not a curves CSV (the first column must be 'iteration')")
    tags = rows[0][1:]
    out: dict[str, Curve] = {t: {} for t in tags}
    for line_no, row in enumerate(rows[1:], start=2):
        try:
            it = int(row[0])
            for tag, cell in zip(tags, row[1:]):
                if cell != "":
                    out[tag][it] = float(cell)
        except (ValueError, IndexError):
            raise ParityInputError(f"{path}: line {line_no} is not a row of numbers") from None
    return out


# --- statistics --------------------------------------------------------------------------------------------------


def window_means(curve: Curve, iterations: int, window: int, only: set[int] | None = None) -> list[float | None]:
    """Means of ``curve`` over the windows ``[0, window), [window, 2 window), ...`` below ``iterations`` (the last
    one may be shorter), over the iterations in ``only`` where given; None for a window without values."""
    out: list[float | None] = []
    for start in range(0, iterations, window):
        its = range(start, min(start + window, iterations))
        values = [curve[i] for i in its if i in curve and (only is None or i in only)]
        out.append(sum(values) / len(values) if values else None)
    return out


def _rms(values: list[float]) -> float:
    return math.sqrt(sum(v * v for v in values) / len(values)) if values else float("nan")


def compare_metric(
    fast: Curve | None,
    eager: Curve | None,
    eager_seed2: Curve | None,
    iterations: int,
    window: int,
    k: float,
    floor_rel: float,
) -> dict:
    """The parity test of one metric (see the module docstring): window means of the three curves (over the
    iterations all three logged), ``D`` (RMS of |fast - eager|), ``S`` (RMS of |eager_seed2 - eager|),
    ``tolerance = k * S + floor_rel * scale`` and ``pass``.

    A curve that is missing, has no window in common with the others, or holds a non-finite value fails the metric,
    naming why (``reason``)."""
    result: dict = {"pass": False}
    missing = [name for name, c in (("fast", fast), ("eager", eager), ("eager_seed2", eager_seed2)) if not c]
    if missing:
        result["reason"] = f"not logged by the {', '.join(missing)} arm(s)"
        return result
    logged_by_all = set(fast) & set(eager) & set(eager_seed2)  # type: ignore[arg-type]
    means = {
        name: window_means(c, iterations, window, only=logged_by_all)  # type: ignore[arg-type]
        for name, c in zip(("fast", "eager", "eager_seed2"), (fast, eager, eager_seed2))
    }
    starts = list(range(0, iterations, window))
    result["windows"] = {"start_iteration": starts, **means}
    common = [i for i in range(len(starts)) if all(means[n][i] is not None for n in means)]
    if len(common) < 2:
        result["reason"] = f"fewer than 2 windows with values in every arm ({len(common)})"
        return result
    bad = [n for n in means if any(not math.isfinite(means[n][i]) for i in common)]  # type: ignore[arg-type]
    if bad:
        result["reason"] = f"non-finite values in the {', '.join(bad)} arm(s)"
        return result
    f_w = [means["fast"][i] for i in common]
    e_w = [means["eager"][i] for i in common]
    e2_w = [means["eager_seed2"][i] for i in common]
    d = _rms([a - b for a, b in zip(f_w, e_w)])  # type: ignore[operator]
    s = _rms([a - b for a, b in zip(e2_w, e_w)])  # type: ignore[operator]
    scale = _rms(e_w)  # type: ignore[arg-type]
    tolerance = k * s + floor_rel * scale
    result.update(
        {
            "pass": d <= tolerance,
            "difference_rms": d,
            "spread_rms": s,
            "scale_rms": scale,
            "tolerance": tolerance,
            "ratio_to_spread": d / s if s > 0 else None,
            "windows_compared": len(common),
        }
    )
    return result


def shift_iterations(curve: Curve, by: int) -> Curve:
    """``curve`` with every iteration moved by ``by`` (e.g. -1: values logged one iteration after their update)."""
    return {i + by: v for i, v in curve.items() if i + by >= 0}


def parity_metrics(eager: dict[str, Curve]) -> list[str]:
    """The metrics compared: :data:`CORE_METRICS` and every ``Loss/estimator_*`` of the eager arm (fresh-data losses
    of the A/B left out)."""
    losses = sorted(t for t in eager if t.startswith(ESTIMATOR_LOSS_PREFIX) and not t.startswith(FRESH_PREFIX))
    return [*CORE_METRICS, *losses]


def judge_parity(
    curves: dict[str, dict[str, Curve]],
    iterations: int,
    window: int,
    k: float,
    floor_rel: float,
    loss_shift: dict[str, int] | None = None,
) -> dict:
    """Verdict of the arms ``curves["fast"]``, ``curves["eager"]``, ``curves["eager_seed2"]`` (tag -> curve).

    Args:
        loss_shift: per arm, iterations to move its ``Loss/estimator_*`` curves by (-1 for an overlapped arm).

    Returns:
        ``{"verdict": "pass" | "fail", "metrics": {tag: compare_metric(...)}, "tolerances", "differences",
        "spreads", "failed", "skipped"}``; a core metric no arm logs (e.g. no terrain level on flat ground) is
        skipped, not failed.
    """
    if window < 1 or iterations < 2 * window:
        raise ParityInputError(
            f"--window {window} must be >= 1 and leave at least 2 windows in {iterations} iterations"
        )
    loss_shift = loss_shift or {}
    metrics, skipped = {}, []
    for tag in parity_metrics(curves["eager"]):
        if tag in CORE_METRICS and not any(curves[arm].get(tag) for arm in curves):
            skipped.append(tag)
            continue
        series = []
        for arm in ("fast", "eager", "eager_seed2"):
            c = curves[arm].get(tag)
            if c and tag.startswith(ESTIMATOR_LOSS_PREFIX) and loss_shift.get(arm):
                c = shift_iterations(c, loss_shift[arm])
            series.append(c)
        metrics[tag] = compare_metric(*series, iterations, window, k, floor_rel)
    failed = [t for t, m in metrics.items() if not m["pass"]]
    return {
        "verdict": "pass" if metrics and not failed else "fail",
        "metrics": metrics,
        "tolerances": {t: m.get("tolerance") for t, m in metrics.items()},
        "differences": {t: m.get("difference_rms") for t, m in metrics.items()},
        "spreads": {t: m.get("spread_rms") for t, m in metrics.items()},
        "failed": failed,
        "skipped": skipped,
    }


def cumulative_train_time(curves: dict[str, Curve]) -> Curve:
    """Iteration -> training seconds at its end (sum of the collection and learning times logged so far)."""
    collect, learn = (curves.get(t, {}) for t in TIME_TAGS)
    total, out = 0.0, {}
    for it in sorted(set(collect) & set(learn)):
        total += collect[it] + learn[it]
        out[it] = total
    return out


def value_at_time(curve: Curve, times: Curve, t_end: float, span: float) -> float | None:
    """Mean of ``curve`` over the iterations whose end time lies in ``(t_end - span, t_end]``."""
    values = [v for it, v in curve.items() if it in times and t_end - span < times[it] <= t_end]
    return sum(values) / len(values) if values else None


# --- the arm -----------------------------------------------------------------------------------------------------


def _load_script(name: str):
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"_kivi_parity_{name}", ROOT / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    return mod


def resumable_checkpoint(log_dir: Path, chunk: int, target: int | None) -> tuple[Path | None, int, dict | None]:
    """The newest ``model_<N>.pt`` under ``log_dir`` whose completed-iteration count is a multiple of ``chunk`` (or
    ``target``): ``(path, iterations, config)``; ``(None, 0, None)`` if there is none."""
    from learning.checkpoint import CheckpointError, checkpoint_iteration, load_checkpoint

    best: tuple[Path | None, int, dict | None] = (None, 0, None)
    for path in sorted(log_dir.glob("**/model_*.pt"), key=lambda p: checkpoint_iteration(p) or -1, reverse=True):
        if checkpoint_iteration(path) is None:
            continue
        try:
            ckpt = load_checkpoint(path, "cpu")
        except CheckpointError:
            continue
        done = int(ckpt.get("iter", 0))
        if done > best[1] and (done % chunk == 0 or done == target):
            best = (path, done, ckpt.get("kivi", {}).get("config"))
    return best


def prune_checkpoints(log_dir: Path, keep: Path | None) -> None:
    """Delete every ``model_*.pt`` under ``log_dir`` but ``keep`` (an arm resumes only from chunk boundaries)."""
    for path in log_dir.glob("**/model_*.pt"):
        if keep is None or path.resolve() != keep.resolve():
            path.unlink()


@contextlib.contextmanager
def fresh_estimator_loss(num_envs: int = FRESH_LOSS_ENVS) -> Iterator[None]:
    """Within the block every :meth:`EstimatorTrainer.update` first evaluates the estimator's loss terms on the
    first ``num_envs`` envs of the rollout it is given, before any gradient step, without gradients, in eval mode
    (the o_{t+1} decoder from the latent mean: no random draw) and returns them too as ``fresh_<term>`` (logged as
    ``Loss/estimator_fresh_<term>``). Training is unchanged; the evaluation costs one forward pass per update."""
    import torch

    from learning.estimator.trainer import EstimatorTrainer

    original = EstimatorTrainer.update

    def update(self, rollout):
        ids = torch.arange(min(num_envs, rollout.num_envs), device=rollout.history.device)
        was_training = self.estimator.training
        self.estimator.train(False)
        try:
            with torch.no_grad():
                total, terms = self.loss_on(rollout.mini_batch(ids))
        finally:
            self.estimator.train(was_training)
        fresh = {f"fresh_{k}": float(v) for k, v in {**terms, "total": total}.items()}
        out = original(self, rollout)
        out.update(fresh)
        return out

    EstimatorTrainer.update = update  # type: ignore[method-assign]
    try:
        yield
    finally:
        EstimatorTrainer.update = original  # type: ignore[method-assign]


def _spec(args: argparse.Namespace, device: str) -> dict:
    return {
        "arm": args.arm,
        "seed": args.seed,
        "num_envs": args.num_envs,
        "terrain": args.terrain,
        "variant": args.variant,
        "device": device,
        "epochs": args.estimator_epochs,
        "mini_batches": args.estimator_mini_batches,
        "chunk": args.chunk,
        "iterations": args.iterations,
        "train_minutes": args.train_minutes,
        "fresh_loss": args.fresh_loss,
    }


def run_arm(args: argparse.Namespace) -> int:
    """One call of an arm: resume, train the next chunks, write ``curves.csv`` and ``arm.json`` (module docstring)."""
    from learning.checkpoint import load_checkpoint
    from sim.runtime import device_name, provenance, resolve_device

    try:
        device = resolve_device(args.device)
    except ValueError as err:
        raise ParityInputError(str(err)) from None
    name = args.name or arm_name(args.arm, args.seed, args.estimator_epochs, args.estimator_mini_batches)
    folder = args.work_dir / name
    log_dir = folder / "log"
    log_dir.mkdir(parents=True, exist_ok=True)
    record_path = folder / "arm.json"
    spec = _spec(args, device)
    record = read_json(record_path) if record_path.is_file() else {"name": name, "spec": spec, "calls": []}
    old = record.get("spec", {})
    diff = [k for k in SPEC_KEYS if old.get(k) != spec.get(k)]
    if diff:
        raise ParityInputError(
            f"{folder} holds arm '{name}' trained with other settings ({', '.join(diff)}); repeat its arguments or "
            "use another --work-dir / --name"
        )
    record["spec"] = spec
    target = args.iterations if args.train_minutes is None else None
    ckpt, done, _ = resumable_checkpoint(log_dir, args.chunk, target)
    curves_path = folder / "curves.csv"
    train_s = 0.0
    if curves_path.is_file() and done:
        times = cumulative_train_time(read_curves_csv(curves_path))
        train_s = times.get(done - 1, 0.0)
    finished = (done >= args.iterations) if target is not None else (train_s >= args.train_minutes * 60.0)
    stop = args.iterations if args.until is None else min(args.iterations, args.until)
    call: dict = {
        **provenance(),
        "argv": args.command,
        "device": device_name(device),
        "from_iteration": done,
        "status": "already finished",
    }
    record["calls"].append(call)
    rc: int | str = 0
    if not finished and (target is None or done < stop):
        train = _load_script("train")
        budget = args.max_minutes
        if args.train_minutes is not None:
            left = args.train_minutes - train_s / 60.0
            budget = left if budget is None else min(budget, left)
        train_argv = [
            "--device", device, "--num-envs", str(args.num_envs), "--terrain", args.terrain,
            "--variant", args.variant, "--seed", str(args.seed), "--log-dir", str(log_dir),
            "--max-iterations", str((stop - done) if target is not None else 10**7),
            "--save-interval", str(args.chunk), "--acceleration", args.arm,
        ]  # fmt: skip
        if args.estimator_epochs is not None:
            train_argv += ["--estimator-epochs", str(args.estimator_epochs)]
        if args.estimator_mini_batches is not None:
            train_argv += ["--estimator-mini-batches", str(args.estimator_mini_batches)]
        # Always a budget: train.py then trains in chunks of --save-interval iterations, each ending with a save at a
        # chunk boundary (its periodic saves inside a chunk fall one iteration after one).
        train_argv += ["--max-minutes", f"{budget if budget is not None else 1e6:.6g}"]
        if ckpt is not None:
            train_argv += ["--resume", str(ckpt)]
        call["train_argv"] = ["scripts/train.py", *train_argv]
        call["status"] = "running"
        write_json(record_path, record)
        print(f"[parity] arm {name}: from iteration {done}: python {' '.join(call['train_argv'])}", flush=True)
        t0 = time.perf_counter()
        rc = 1
        try:
            with fresh_estimator_loss() if args.fresh_loss else contextlib.nullcontext():
                rc = train.main(train_argv)
        except SystemExit as e:  # train.py's one-line refusals
            rc = e.code if isinstance(e.code, int) else str(e.code)
            raise
        finally:
            call["wall_s"] = round(time.perf_counter() - t0, 1)
            call["status"] = "train.py exit " + str(rc)
            write_json(record_path, record)
        ckpt, done, _ = resumable_checkpoint(log_dir, args.chunk, target)
    prune_checkpoints(log_dir, ckpt)
    if ckpt is not None:
        write_curves_csv(_load_script("training_curves").read_scalars(log_dir), curves_path, last_iteration=done - 1)
        config = load_checkpoint(ckpt, "cpu")["kivi"]["config"]
        est = config["algorithm"]["estimator_cfg"]
        record["knobs"] = knobs_of_train_cfg(config)
        record["acceleration"] = config.get("acceleration")
        record["estimator_schedule"] = {k: est[k] for k in ("num_learning_epochs", "num_mini_batches")}
        record["checkpoint"] = str(ckpt.relative_to(folder))
    times = cumulative_train_time(read_curves_csv(curves_path)) if curves_path.is_file() else {}
    record["completed_iterations"] = done
    record["train_s"] = round(times.get(done - 1, 0.0), 2)
    record["finished"] = (
        (done >= args.iterations) if target is not None else record["train_s"] >= args.train_minutes * 60
    )
    call["to_iteration"] = done
    write_json(record_path, record)
    goal = f"{args.iterations} iterations" if target is not None else f"{args.train_minutes:g} training minutes"
    if record["finished"]:
        state = "finished"
    elif target is not None and done >= stop:
        state = f"stopped at --until {args.until}: resume with a later --until or none"
    else:
        state = "not finished: run the same command again to resume"
    print(f"[parity] arm {name}: {done} iterations, {record['train_s']:.0f} s of training of {goal} ({state})")
    return rc if isinstance(rc, int) else 1


# --- loading the arms --------------------------------------------------------------------------------------------


def load_arm(folder: Path) -> tuple[dict, dict[str, Curve]]:
    """``(arm.json, curves)`` of an arm folder.

    Raises:
        ParityInputError: no such arm, malformed files.
    """
    record_path, curves_path = folder / "arm.json", folder / "curves.csv"
    if not record_path.is_file():
        raise ParityInputError(f"{folder}: no arm here (no arm.json); run '{PROG} arm' first")
    record = read_json(record_path)
    for key in ("spec", "calls", "completed_iterations"):
        if key not in record:
            raise ParityInputError(f"{record_path}: lacks '{key}' (not written by '{PROG} arm')")
    if not curves_path.is_file():
        raise ParityInputError(f"{folder}: no curves.csv (the arm has not finished a chunk)")
    return record, read_curves_csv(curves_path)


def arm_devices(record: dict) -> list[str]:
    """The device names of an arm's calls, in order, without repeats."""
    return list(dict.fromkeys(c["device"] for c in record["calls"] if c.get("device")))


def resume_points(record: dict) -> list[int]:
    """The iterations at which a call of the arm resumed training (a resume starts new episodes and empties rsl-rl's
    episode statistics, so arms compare best when resumed at the same iterations)."""
    trained = [c for c in record["calls"] if c.get("train_argv") and c.get("from_iteration", 0) > 0]
    return sorted({int(c["from_iteration"]) for c in trained})


def _summary_of_arm(record: dict, curves: dict[str, Curve]) -> dict:
    fps = sorted(curves.get("Perf/total_fps", {}).values())
    return {
        "name": record.get("name"),
        "seed": record["spec"].get("seed"),
        "preset": record["spec"].get("arm"),
        "knobs": record.get("knobs"),
        "acceleration": record.get("acceleration"),
        "estimator_schedule": record.get("estimator_schedule"),
        "completed_iterations": record["completed_iterations"],
        "resume_points": resume_points(record),
        "train_s": record.get("train_s"),
        "median_env_steps_per_s": fps[len(fps) // 2] if fps else None,
        "devices": arm_devices(record),
        "commits": list(dict.fromkeys(c.get("commit") for c in record["calls"])),
        "calls": record["calls"],
    }


def check_parity_arms(records: dict[str, dict], iterations: int) -> None:
    """The three arms fit together: finished ``iterations``, the same settings but seed and preset, fast / eager
    knobs as their presets, the same estimator schedule, the same seed for fast and eager, another for eager_seed2.

    Raises:
        ParityInputError: naming the first problem.
    """
    for role, rec in records.items():
        if rec["completed_iterations"] < iterations:
            raise ParityInputError(
                f"arm {rec.get('name')} ({role}) has {rec['completed_iterations']} of {iterations} iterations; "
                "run its 'arm' command again to resume"
            )
        want = "fast" if role == "fast" else "eager"
        if rec["spec"].get("arm") != want or rec.get("knobs") != PRESETS[want]:
            raise ParityInputError(
                f"arm {rec.get('name')} ({role}) ran with knobs {rec.get('knobs')}, not the {want} preset's"
            )
    fast, eager, eager2 = records["fast"], records["eager"], records["eager_seed2"]
    for key in ("num_envs", "terrain", "variant", "epochs", "mini_batches", "chunk"):
        values = {role: rec["spec"].get(key) for role, rec in records.items()}
        if len(set(map(str, values.values()))) != 1:
            raise ParityInputError(f"the arms differ in {key}: {values}")
    schedules = {role: rec.get("estimator_schedule") for role, rec in records.items()}
    if len({json.dumps(s, sort_keys=True) for s in schedules.values()}) != 1:
        raise ParityInputError(f"the arms trained different estimator schedules: {schedules}")
    if fast["spec"]["seed"] != eager["spec"]["seed"]:
        raise ParityInputError(f"fast seed {fast['spec']['seed']} != eager seed {eager['spec']['seed']}")
    if eager2["spec"]["seed"] == eager["spec"]["seed"]:
        raise ParityInputError(f"the second eager arm must use another seed than {eager['spec']['seed']}")


# --- compare -----------------------------------------------------------------------------------------------------


def _default_out(devices: list[str], kind: str) -> Path:
    from sim.runtime import provenance

    slug = "-".join(dict.fromkeys(device_slug(d) for d in devices)) or "unknown"
    return RESULTS / f"{provenance()['date'][:10]}_{slug}_{kind}.json"


def plot_parity(curves: dict[str, dict[str, Curve]], result: dict, window: int, path: Path) -> None:
    """One panel per metric: each arm's curve (thin) and its moving average over ``window`` iterations (thick)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tags = list(result["metrics"])
    cols = 3
    rows = max(1, -(-len(tags) // cols))
    fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 3.4 * rows), squeeze=False)
    colors = {"eager": "tab:blue", "fast": "tab:red", "eager_seed2": "tab:gray"}
    for ax, tag in zip(axes.flat, tags):
        for arm, color in colors.items():
            c = curves[arm].get(tag)
            if not c:
                continue
            xs = sorted(c)
            ys = [c[x] for x in xs]
            ax.plot(xs, ys, color=color, alpha=0.25, linewidth=0.6)
            smooth = [
                sum(ys[max(0, i - window + 1) : i + 1]) / len(ys[max(0, i - window + 1) : i + 1])
                for i in range(len(ys))
            ]
            ax.plot(xs, smooth, color=color, linewidth=1.6, label=arm)
        m = result["metrics"][tag]
        verdict = "pass" if m["pass"] else "FAIL"
        detail = f"D {m['difference_rms']:.3g} <= tol {m['tolerance']:.3g}" if "tolerance" in m else m.get("reason", "")
        ax.set_title(f"{tag} [{verdict}]\n{detail}", fontsize=8)
        ax.set_xlabel("iteration", fontsize=7)
        if tag.startswith(ESTIMATOR_LOSS_PREFIX) and all(
            v > 0 for arm in curves for v in curves[arm].get(tag, {}).values()
        ):
            ax.set_yscale("log")
        ax.legend(fontsize=6)
    for ax in list(axes.flat)[len(tags) :]:
        ax.axis("off")
    fig.suptitle(f"learning parity: {result['verdict']}", fontsize=11)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def write_merged_csv(curves: dict[str, dict[str, Curve]], tags: list[str], path: Path) -> None:
    merged = {f"{arm}:{tag}": curves[arm][tag] for arm in curves for tag in tags if curves[arm].get(tag)}
    write_curves_csv(merged, path)


def run_compare(args: argparse.Namespace) -> int:
    from sim.runtime import provenance

    roles = {"fast": args.fast, "eager": args.eager, "eager_seed2": args.eager_seed2}
    loaded = {role: load_arm(args.work_dir / name) for role, name in roles.items()}
    records = {role: rec for role, (rec, _) in loaded.items()}
    curves = {role: c for role, (_, c) in loaded.items()}
    iterations = args.iterations or min(rec["spec"].get("iterations") or 0 for rec in records.values())
    check_parity_arms(records, iterations)
    shift = {role: -1 for role, rec in records.items() if (rec.get("knobs") or {}).get("estimator_overlap") != "off"}
    verdict = judge_parity(curves, iterations, args.window, args.k, args.floor_rel, loss_shift=shift)
    devices = list(dict.fromkeys(d for rec in records.values() for d in arm_devices(rec)))
    out = args.out or _default_out(devices, "parity")
    resumed = {role: resume_points(rec) for role, rec in records.items()}
    resumes_match = len({tuple(r) for r in resumed.values()}) == 1
    spec = records["eager"]["spec"]
    result = {
        "benchmark": "learning_parity",
        "verdict": verdict["verdict"],
        **provenance(),
        "argv": args.command,
        "device": " + ".join(devices),
        "num_envs": spec["num_envs"],
        "terrain": spec["terrain"],
        "variant": spec["variant"],
        "iterations": iterations,
        "window": args.window,
        "k": args.k,
        "floor_rel": args.floor_rel,
        "statistic": (
            f"per metric: means over windows of {args.window} iterations; D = RMS over windows of |fast - eager| (same "
            f"seed), S = RMS of |eager seed 2 - eager|; pass if D <= {args.k:g} * S + {args.floor_rel:g} * RMS(eager)"
        ),
        "estimator_loss_shift": shift,
        "resume_points": resumed,
        "resume_points_match": resumes_match,
        "tolerances": verdict["tolerances"],
        "differences": verdict["differences"],
        "spreads": verdict["spreads"],
        "failed": verdict["failed"],
        "skipped": verdict["skipped"],
        "metrics": verdict["metrics"],
        "arms": {role: _summary_of_arm(records[role], curves[role]) for role in roles},
        "png": out.with_suffix(".png").name,
        "curves_csv": out.with_name(out.stem + "_curves.csv").name,
    }
    write_json(out, result)
    plot_parity(curves, verdict, args.window, out.with_suffix(".png"))
    write_merged_csv(curves, list(verdict["metrics"]), out.with_name(out.stem + "_curves.csv"))
    for tag, m in verdict["metrics"].items():
        shown = (
            f"D {m['difference_rms']:.4g}, S {m['spread_rms']:.4g}, tolerance {m['tolerance']:.4g}"
            if "tolerance" in m
            else m.get("reason", "")
        )
        print(f"[parity] {'pass' if m['pass'] else 'FAIL'} {tag}: {shown}")
    if not resumes_match:
        print(f"[parity] warning: the arms were resumed at different iterations {resumed}; rerun with --until")
    print(f"[parity] verdict {verdict['verdict']}: {out}")
    return 0 if verdict["verdict"] == "pass" else 3


# --- schedule A/B ------------------------------------------------------------------------------------------------


def schedule_metrics(curves: dict[str, Curve]) -> list[str]:
    """What the A/B compares: terrain level, mean reward, and the fresh-data estimator losses (the logged training
    losses where an arm has none)."""
    fresh = sorted(t for t in curves if t.startswith(FRESH_PREFIX))
    losses = fresh or sorted(t for t in curves if t.startswith(ESTIMATOR_LOSS_PREFIX))
    return [t for t in ("Curriculum/terrain_level", "Train/mean_reward") if t in curves] + losses


def judge_schedule(arms: dict[str, dict[str, Curve]], window_frac: float, tie: float) -> dict:
    """Values of every arm at equal training time (see the module docstring) and the recommendation.

    Raises:
        ParityInputError: an arm without timing or terrain-level curves, fewer than 2 arms.
    """
    if len(arms) < 2:
        raise ParityInputError(f"the A/B needs at least 2 arms, got {len(arms)}")
    times = {name: cumulative_train_time(c) for name, c in arms.items()}
    for name, t in times.items():
        if not t:
            raise ParityInputError(f"arm {name}: no {' / '.join(TIME_TAGS)} in its curves")
    t_star = min(max(t.values()) for t in times.values())
    span = window_frac * t_star
    metrics = schedule_metrics(next(iter(arms.values())))
    table = {}
    for name, c in arms.items():
        table[name] = {
            "iterations_at_t": sum(1 for v in times[name].values() if v <= t_star),
            "values": {tag: value_at_time(c.get(tag, {}), times[name], t_star, span) for tag in metrics},
        }
    level = "Curriculum/terrain_level"
    if any(table[n]["values"].get(level) is None for n in table):
        raise ParityInputError(f"every arm needs {level} near t* = {t_star:.0f} s (a generated terrain)")
    ranking = sorted(table, key=lambda n: -table[n]["values"][level])
    best = table[ranking[0]]["values"][level]
    total = FRESH_PREFIX + "total"
    close = [n for n in ranking if best - table[n]["values"][level] <= tie]
    if len(close) > 1 and all(table[n]["values"].get(total) is not None for n in close):
        recommended = min(close, key=lambda n: table[n]["values"][total])
    else:
        recommended = ranking[0]
    return {"t_star_s": t_star, "window_s": span, "metrics": metrics, "arms": table, "ranking": ranking,
            "recommended": recommended, "tied_with_best": close}  # fmt: skip


def plot_schedule(arms: dict[str, dict[str, Curve]], result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tags = result["metrics"]
    cols = 3
    rows = max(1, -(-len(tags) // cols))
    fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 3.4 * rows), squeeze=False)
    for ax, tag in zip(axes.flat, tags):
        for name, c in arms.items():
            t = cumulative_train_time(c)
            xs = [it for it in sorted(c.get(tag, {})) if it in t]
            ax.plot([t[x] / 60 for x in xs], [c[tag][x] for x in xs], linewidth=1.0, label=name)
        ax.axvline(result["t_star_s"] / 60, color="k", linewidth=0.6, linestyle="--")
        ax.set_title(tag, fontsize=8)
        ax.set_xlabel("training time (min)", fontsize=7)
        ax.legend(fontsize=6)
    for ax in list(axes.flat)[len(tags) :]:
        ax.axis("off")
    fig.suptitle(f"estimator schedule A/B at equal training time (recommended: {result['recommended']})", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def run_schedule(args: argparse.Namespace) -> int:
    from sim.runtime import provenance

    names = args.names
    if not names and args.work_dir.is_dir():
        names = sorted(p.name for p in args.work_dir.iterdir() if (p / "arm.json").is_file())
    if not names:
        raise ParityInputError(f"{args.work_dir}: no arm folders (run '{PROG} arm ... --train-minutes M' first)")
    loaded = {name: load_arm(args.work_dir / name) for name in names}
    records = {n: r for n, (r, _) in loaded.items()}
    devices = list(dict.fromkeys(d for rec in records.values() for d in arm_devices(rec)))
    if len(devices) > 1 and not args.allow_mixed_devices:
        raise ParityInputError(f"the arms ran on different devices ({'; '.join(devices)}): their times do not compare")
    for key in ("arm", "seed", "num_envs", "terrain", "variant"):
        values = {n: r["spec"].get(key) for n, r in records.items()}
        if len(set(map(str, values.values()))) != 1:
            raise ParityInputError(f"the A/B arms differ in {key}: {values}")
    tie = args.tie
    if tie is None and args.parity_json is not None:
        parity = read_json(args.parity_json)
        tie = parity.get("k", 3.0) * (parity.get("spreads", {}).get("Curriculum/terrain_level") or 0.0)
    verdict = judge_schedule({n: c for n, (_, c) in loaded.items()}, args.window_frac, tie or 0.0)
    out = args.out or _default_out(devices, "estimator_schedule")
    result = {
        "benchmark": "estimator_schedule_ab",
        **provenance(),
        "argv": args.command,
        "device": " + ".join(devices),
        "num_envs": records[names[0]]["spec"]["num_envs"],
        "terrain": records[names[0]]["spec"]["terrain"],
        "variant": records[names[0]]["spec"]["variant"],
        "preset": records[names[0]]["spec"]["arm"],
        "window_frac": args.window_frac,
        "tie_terrain_levels": tie or 0.0,
        "rule": (
            "values at equal training time t* (the shortest arm's): means over the iterations ending in the last "
            f"{args.window_frac:g} of t*; recommended: the highest Curriculum/terrain_level, candidates within the tie "
            f"ranked by the lowest {FRESH_PREFIX}total (the loss on each new rollout before its update)"
        ),
        **verdict,
        "candidates": {n: _summary_of_arm(records[n], loaded[n][1]) for n in names},
        "png": out.with_suffix(".png").name,
    }
    write_json(out, result)
    plot_schedule({n: c for n, (_, c) in loaded.items()}, verdict, out.with_suffix(".png"))
    for n in verdict["ranking"]:
        vals = ", ".join(
            f"{t.split('/', 1)[1]} {v:.4g}" for t, v in verdict["arms"][n]["values"].items() if v is not None
        )
        print(f"[schedule] {n}: {verdict['arms'][n]['iterations_at_t']} iterations by t*, {vals}")
    print(f"[schedule] recommended {verdict['recommended']} at t* = {verdict['t_star_s']:.0f} s: {out}")
    return 0


# --- command line ------------------------------------------------------------------------------------------------


def build_parser() -> OneLineArgumentParser:
    p = OneLineArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="mode", required=True, parser_class=OneLineArgumentParser)

    a = sub.add_parser("arm", help="train (or resume) one arm in --work-dir/<name>")
    a.add_argument("--arm", choices=tuple(PRESETS), required=True, help="the acceleration preset the arm trains with")
    a.add_argument("--seed", type=int, default=0)
    a.add_argument("--iterations", type=int, default=300, help="iterations of a parity arm (default 300)")
    a.add_argument(
        "--train-minutes",
        type=float,
        default=None,
        help="A/B arm: train until this much training time (collection + learning) instead of --iterations",
    )
    a.add_argument("--num-envs", type=int, default=4096)
    a.add_argument("--terrain", default="default", help="terrain preset of scripts/train.py (default 'default')")
    a.add_argument("--variant", default="kivi")
    a.add_argument("--device", default=None, help="cpu, cuda or cuda:N (default: cuda if available)")
    a.add_argument("--estimator-epochs", type=int, default=None, help="A/B: the candidate's epochs")
    a.add_argument("--estimator-mini-batches", type=int, default=None, help="A/B: the candidate's mini-batches")
    a.add_argument("--chunk", type=int, default=50, help="iterations per chunk (checkpoint, resume point; default 50)")
    a.add_argument(
        "--max-minutes", type=float, default=None, help="this call's budget: stop after the last chunk that fits"
    )
    a.add_argument(
        "--until",
        type=int,
        default=None,
        help="parity arm: this call stops at this iteration (a multiple of --chunk), so that every arm is resumed "
        "at the same iterations",
    )
    a.add_argument(
        "--fresh-loss",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="log the estimator loss on each new rollout before its update (default: on with --train-minutes)",
    )
    a.add_argument("--name", default=None, help="arm folder name (default <arm>_s<seed>[_e<E>m<M>])")
    a.add_argument("--work-dir", type=Path, default=DEFAULT_WORK_DIR)

    c = sub.add_parser("compare", help="the parity verdict of three finished arms")
    c.add_argument("--work-dir", type=Path, default=DEFAULT_WORK_DIR)
    c.add_argument("--fast", default="fast_s0", help="arm folder of the fast arm (default fast_s0)")
    c.add_argument("--eager", default="eager_s0", help="arm folder of the eager arm, same seed (default eager_s0)")
    c.add_argument("--eager-seed2", default="eager_s1", help="arm folder of the second eager seed (default eager_s1)")
    c.add_argument("--iterations", type=int, default=None, help="iterations compared (default: the arms' target)")
    c.add_argument("--window", type=int, default=25, help="iterations per window (default 25)")
    c.add_argument("--k", type=float, default=3.0, help="tolerance in seed-to-seed spreads (default 3)")
    c.add_argument("--floor-rel", type=float, default=0.02, help="tolerance floor, share of the metric's scale")
    c.add_argument(
        "--out", type=Path, default=None, help="JSON (default benchmarks/results/<date>_<device>_parity.json)"
    )

    s = sub.add_parser("schedule", help="the estimator-schedule A/B of finished arms at equal training time")
    s.add_argument("--work-dir", type=Path, default=ROOT / "runs" / "schedule_ab")
    s.add_argument("--names", nargs="+", default=None, help="arm folders (default: every arm in --work-dir)")
    s.add_argument("--window-frac", type=float, default=0.1, help="share of t* averaged over (default 0.1)")
    s.add_argument("--tie", type=float, default=None, help="terrain levels within which candidates tie")
    s.add_argument("--parity-json", type=Path, default=None, help="take the tie from a parity JSON: k x its spread")
    s.add_argument("--allow-mixed-devices", action="store_true", help="compare arms timed on different devices")
    s.add_argument("--out", type=Path, default=None, help="JSON (default <date>_<device>_estimator_schedule.json)")
    return p


def check_args(args: argparse.Namespace) -> None:
    """Value checks the parser cannot do.

    Raises:
        ParityInputError: naming the flag.
    """
    positive = {"arm": ("iterations", "num_envs", "chunk", "until"), "compare": ("window",), "schedule": ()}[args.mode]
    for name in positive:
        if getattr(args, name) is not None and getattr(args, name) <= 0:
            raise ParityInputError(f"--{name.replace('_', '-')} must be > 0, got {getattr(args, name)}")
    for name in ("max_minutes", "train_minutes", "k"):
        value = getattr(args, name, None)
        if value is not None and not value > 0:
            raise ParityInputError(f"--{name.replace('_', '-')} must be > 0, got {value}")
    for name in ("estimator_epochs", "estimator_mini_batches"):
        value = getattr(args, name, None)
        if value is not None and value <= 0:
            raise ParityInputError(f"--{name.replace('_', '-')} must be > 0, got {value}")
    if args.mode == "compare" and not args.floor_rel >= 0:
        raise ParityInputError(f"--floor-rel must be >= 0, got {args.floor_rel}")
    if args.mode == "schedule" and not 0 < args.window_frac <= 1:
        raise ParityInputError(f"--window-frac must be in (0, 1], got {args.window_frac}")
    if args.mode == "arm" and args.until is not None and args.until % args.chunk:
        raise ParityInputError(f"--until {args.until} must be a multiple of --chunk {args.chunk}")
    if args.mode == "arm" and args.fresh_loss is None:
        args.fresh_loss = args.train_minutes is not None


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    args.command = [f"scripts/{PROG}", *(sys.argv[1:] if argv is None else list(argv))]  # the exact command line
    try:
        check_args(args)
        if args.mode == "arm":
            from sim.runtime import quiet_warp

            quiet_warp()
            return run_arm(args)
        if args.mode == "compare":
            return run_compare(args)
        return run_schedule(args)
    except ParityInputError as err:
        print(f"{PROG}: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())

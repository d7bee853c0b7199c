"""Distributed (one process per GPU) training, tested on the CPU with the gloo backend and 2 processes.

- ``scripts/train.py --distributed`` under torchrun on the Newton env (blind on the small generated terrain, and
  kivi with depth on the plane): finishes; ranks start from different parameters (seed + rank) and end with
  bitwise-identical actor/estimator/critic parameters and normalisers, equal to rank 0's checkpoint; the terrain
  is identical; only rank 0 saves checkpoints and writes TensorBoard; ``Curriculum/*`` is the mean over ranks.
- The runner alone (synthetic env, ``torch.multiprocessing``): same agreement, and a negative control that turns
  off the estimator's gradient all-reduce (its parameters then diverge while the policy's still agree).
- ``learning.distributed`` helpers: backend/device selection, ``all_reduce_mean``, argument checks of train.py.
"""

from __future__ import annotations

import importlib.util
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from learning.distributed import (
    DistInfo,
    all_reduce_mean,
    backend_for,
    device_for_rank,
    dist_info,
    state_digest,
    tensor_digest,
)

ROOT = Path(__file__).resolve().parents[1]
TRAIN = ROOT / "scripts" / "train.py"
TORCHRUN_TIMEOUT_S = 240
DIGESTS = ("policy_params", "estimator_params", "critic_params", "actor_state", "critic_state")


# --- helpers ---------------------------------------------------------------------------------------------------
def _clean_env() -> dict:
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("RANK", "LOCAL_RANK", "WORLD_SIZE", "LOCAL_WORLD_SIZE", "MASTER_ADDR", "MASTER_PORT")
    }
    env.update(OMP_WAIT_POLICY="PASSIVE", PYTHONUNBUFFERED="1", OMP_NUM_THREADS="1")
    return env


def _torchrun_train(tmp_path: Path, nproc: int, *train_args: str) -> tuple[subprocess.CompletedProcess, float]:
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        f"--nproc-per-node={nproc}",
        str(TRAIN),
        "--distributed",
        "--device",
        "cpu",
        "--log-dir",
        str(tmp_path / "logs"),
        "--sync-report",
        str(tmp_path / "sync"),
        *train_args,
    ]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, env=_clean_env(), capture_output=True, text=True, timeout=TORCHRUN_TIMEOUT_S)
    elapsed = time.perf_counter() - t0
    assert proc.returncode == 0, f"torchrun failed ({proc.returncode}):\n{proc.stdout[-4000:]}\n{proc.stderr[-6000:]}"
    return proc, elapsed


def _reports(sync_dir: Path, world: int) -> list[dict]:
    reports = [json.loads((sync_dir / f"rank{r}.json").read_text()) for r in range(world)]
    assert [r["rank"] for r in reports] == list(range(world))
    return reports


def _tb_scalars(event_file: Path) -> dict[str, list[float]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(event_file), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [e.value for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def _check_agreement(reports: list[dict], ckpt: Path) -> None:
    r0, r1 = reports[0], reports[1]
    # Per-rank seeds -> different initial parameters before rank 0's broadcast ...
    assert r0["initial"]["policy_params"] != r1["initial"]["policy_params"]
    assert r0["initial"]["estimator_params"] != r1["initial"]["estimator_params"]
    # ... and bitwise-identical parameters and normalisers (PPO + estimator) after training.
    for key in DIGESTS:
        assert r0["final"][key] == r1["final"][key], key
    assert r0["final"]["param_sum"] == r1["final"]["param_sum"]
    assert r0["final"] != r0["initial"]  # it trained
    assert r0["learning_rate"] == r1["learning_rate"]
    # Rank 0's checkpoint holds exactly the parameters rank 1 ended with.
    saved = torch.load(ckpt, weights_only=False, map_location="cpu")
    assert state_digest(saved["actor_state_dict"]) == r1["final"]["actor_state"]
    assert state_digest(saved["critic_state_dict"]) == r1["final"]["critic_state"]


def _check_rank0_only_writes(reports: list[dict], log_dir: Path, expected_ckpts: list[str]) -> list[Path]:
    r0, r1 = reports
    assert r0["has_writer"] and not r1["has_writer"]
    # (rsl-rl saves every save_interval iterations and at the end, so a name may be saved twice)
    assert sorted({Path(p).name for p in r0["saved_checkpoints"]}) == sorted(expected_ckpts)
    assert r1["saved_checkpoints"] == []
    assert sorted(p.name for p in log_dir.glob("model_*.pt")) == sorted(expected_ckpts)
    assert not [p for p in log_dir.iterdir() if ".tmp" in p.name]
    events = sorted(log_dir.glob("events.out.tfevents.*"))
    assert len(events) == 1, events
    # TensorBoard event files are named ...<host>.<pid>.<n>: the writer is rank 0's process.
    assert events[0].name.split(".")[-2] == str(r0["pid"]) != str(r1["pid"])
    return events


# --- end-to-end: scripts/train.py --distributed under torchrun --------------------------------------------------
def test_train_distributed_blind_gloo(tmp_path):
    """2 processes, gloo, blind variant on the small generated terrain (curriculum on), 2 iterations."""
    proc, elapsed = _torchrun_train(
        tmp_path, 2, "--num-envs", "4", "--max-iterations", "2", "--terrain", "small", "--variant", "blind"
    )
    print(f"torchrun 2 x blind: {elapsed:.1f} s")
    out = proc.stdout + proc.stderr
    assert "backend=gloo" in out and "[train rank 1/2] done: 2 iterations completed" in out
    reports = _reports(tmp_path / "sync", 2)
    r0, r1 = reports
    assert (r0["world_size"], r0["backend"], r0["device"]) == (2, "gloo", "cpu")
    assert (r0["sim_seed"], r1["sim_seed"]) == (0, 1)
    assert r0["completed_iterations"] == r1["completed_iterations"] == 2
    # Identical terrain (base seed on every rank), and it is a generated one.
    assert r0["terrain_digest"] == r1["terrain_digest"] != "flat"

    log_dir = tmp_path / "logs" / "blind"
    _check_agreement(reports, log_dir / "model_1.pt")
    events = _check_rank0_only_writes(reports, log_dir, ["model_0.pt", "model_1.pt"])

    # Curriculum/*: the same reduced means on both ranks = the mean of the ranks' own means; rank 0 logged them.
    loc0, loc1, red = r0["curriculum_local"], r1["curriculum_local"], r0["curriculum_reduced"]
    assert "Curriculum/terrain_level" in red and red == r1["curriculum_reduced"]
    assert set(loc0) == set(loc1) == set(red)
    for key, value in red.items():
        assert value == pytest.approx((loc0[key] + loc1[key]) / 2, abs=1e-6), key
    scalars = _tb_scalars(events[0])
    for key, value in red.items():
        assert scalars[key][-1] == pytest.approx(value, abs=1e-5), key
    assert "Perf/total_fps" in scalars


def test_train_distributed_kivi_depth_gloo(tmp_path):
    """2 processes, gloo, full kivi variant (depth camera, memory estimator) on the plane, 1 iteration; with a
    time budget (the stopping decision is rank 0's clock, broadcast to every rank)."""
    _, elapsed = _torchrun_train(
        tmp_path,
        2,
        "--num-envs",
        "2",
        "--max-iterations",
        "1",
        "--terrain",
        "flat",
        "--variant",
        "kivi",
        "--max-minutes",
        "30",
    )
    print(f"torchrun 2 x kivi: {elapsed:.1f} s")
    reports = _reports(tmp_path / "sync", 2)
    assert reports[0]["terrain_digest"] == reports[1]["terrain_digest"] == "flat"
    log_dir = tmp_path / "logs" / "kivi"
    _check_agreement(reports, log_dir / "model_0.pt")
    _check_rank0_only_writes(reports, log_dir, ["model_0.pt"])


# --- the runner alone: synthetic env, 2 processes via torch.multiprocessing --------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _synthetic_worker(rank: int, world: int, port: int, out_dir: str, reduce_estimator: bool) -> None:
    os.environ.update(
        MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(world)
    )
    torch.set_num_threads(1)
    torch.manual_seed(rank)
    import torch.distributed as dist
    from synthetic_vec_env import SyntheticVecEnv

    from learning import make_runner
    from learning.distributed import all_reduce_mean, state_digest, tensor_digest

    env = SyntheticVecEnv(num_envs=8, depth_hw=(48, 64), max_episode_length=16, seed=rank)
    runner = make_runner(
        env, "kivi", log_dir=os.path.join(out_dir, "run"), save_interval=100, estimator_train={"num_learning_epochs": 2}
    )
    assert dist.is_initialized() and dist.get_backend() == "gloo"
    assert runner.cfg["multi_gpu"] == {"global_rank": rank, "local_rank": rank, "world_size": world}
    assert runner.alg.est_trainer.world_size == world
    if not reduce_estimator:
        runner.alg.est_trainer.world_size = 1  # negative control: estimator gradients stay local

    def digests() -> dict:
        named = dict(runner.alg._raw_actor.named_parameters())
        return {
            "policy": tensor_digest((n, p) for n, p in named.items() if not n.startswith("estimator.")),
            "estimator": tensor_digest((n, p) for n, p in named.items() if n.startswith("estimator.")),
            "critic": tensor_digest(runner.alg._raw_critic.named_parameters()),
            "actor_state": state_digest(runner.alg._raw_actor.state_dict()),
        }

    initial = digests()
    runner.learn(2)
    reduced = all_reduce_mean({"a": float(rank), "b": float("nan") if rank == 0 else 5.0, f"only{rank}": 1.0})
    report = {
        "initial": initial,
        "final": digests(),
        "reduced": reduced,
        "saved": [os.path.basename(p) for p in runner.saved_checkpoints],
    }
    with open(os.path.join(out_dir, f"rank{rank}.json"), "w") as f:
        json.dump(report, f)
    dist.barrier()
    dist.destroy_process_group()


def _spawn_synthetic(tmp_path: Path, reduce_estimator: bool) -> list[dict]:
    import torch.multiprocessing as mp

    mp.start_processes(
        _synthetic_worker,
        args=(2, _free_port(), str(tmp_path), reduce_estimator),
        nprocs=2,
        join=True,
        start_method="spawn",
    )
    return [json.loads((tmp_path / f"rank{r}.json").read_text()) for r in range(2)]


def test_runner_distributed_synthetic_estimator_reduction(tmp_path):
    r0, r1 = _spawn_synthetic(tmp_path / "on", reduce_estimator=True)
    assert r0["initial"]["policy"] != r1["initial"]["policy"]
    assert r0["final"] == r1["final"]  # policy, estimator, critic, normalisers
    assert r0["saved"] == ["model_0.pt", "model_1.pt"] and r1["saved"] == []  # it 0 (save_interval) + final
    # all_reduce_mean: mean over the ranks that have a (non-NaN) value; the key union on every rank.
    assert r0["reduced"] == r1["reduced"] == {"a": 0.5, "b": 5.0, "only0": 1.0, "only1": 1.0}

    # Negative control: without the estimator's all-reduce its parameters diverge (the ranks see different data),
    # while PPO's own reduction still keeps the policy and critic in agreement.
    c0, c1 = _spawn_synthetic(tmp_path / "off", reduce_estimator=False)
    assert c0["final"]["estimator"] != c1["final"]["estimator"]
    assert c0["final"]["policy"] == c1["final"]["policy"] and c0["final"]["critic"] == c1["final"]["critic"]


# --- helpers and argument checks (single process) -----------------------------------------------------------
def test_backend_and_device_selection():
    assert backend_for("cpu") == "gloo" and backend_for("cuda:1") == "nccl"
    assert device_for_rank("cpu", 3) == "cpu"
    if torch.cuda.is_available():
        assert device_for_rank(None, 0) == "cuda:0" and device_for_rank("cuda", 0) == "cuda:0"
    else:
        assert device_for_rank(None, 1) == "cpu"
        with pytest.raises(ValueError):
            device_for_rank("cuda", 0)
    assert dist_info({}) == DistInfo(0, 0, 1)
    assert dist_info({"RANK": "3", "LOCAL_RANK": "1", "WORLD_SIZE": "4"}) == DistInfo(3, 1, 4)
    with pytest.raises(ValueError):
        dist_info({"RANK": "4", "LOCAL_RANK": "0", "WORLD_SIZE": "4"})
    # No process group: identity (as floats).
    assert all_reduce_mean({"x": torch.tensor(2.0), "y": 1}) == {"x": 2.0, "y": 1.0}
    a = {"w": torch.arange(6.0).reshape(2, 3), "s": torch.tensor(1)}
    assert state_digest(a) == state_digest(dict(reversed(list(a.items()))))
    assert tensor_digest([("w", torch.zeros(2, 3))]) != tensor_digest([("w", torch.zeros(3, 2))])


def _load_train_module():
    spec = importlib.util.spec_from_file_location("kivi_train_script", TRAIN)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_train_args_distributed_checks(monkeypatch):
    train = _load_train_module()
    for k in ("RANK", "LOCAL_RANK", "WORLD_SIZE"):
        monkeypatch.delenv(k, raising=False)
    args = train.parse_args(["--device", "cpu"])
    assert not args.distributed and train.resolve_distributed(args) == DistInfo()
    with pytest.raises(SystemExit, match="torchrun"):
        train.resolve_distributed(train.parse_args(["--distributed", "--device", "cpu"]))
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "1")
    monkeypatch.setenv("LOCAL_RANK", "1")
    with pytest.raises(SystemExit, match="without --distributed"):
        train.resolve_distributed(train.parse_args(["--device", "cpu"]))
    args = train.parse_args(["--distributed", "--device", "cpu"])
    assert train.resolve_distributed(args) == DistInfo(1, 1, 2) and args.device == "cpu"

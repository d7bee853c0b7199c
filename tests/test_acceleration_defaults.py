"""The acceleration preset (learning/acceleration/config.py): fast on CUDA, eager on the CPU and with --eager, an
explicit knob over the preset, what cannot run turned off or refused, and the run's config / checkpoint recording
the resolved knobs (scripts/train.py, CPU, 4 envs)."""

from __future__ import annotations

import argparse

import pytest
import torch

from learning.acceleration.config import (
    PRESETS,
    AccelerationCfg,
    acceleration_from_args,
    knobs_of_train_cfg,
    resolve_acceleration,
)
from learning.runner_cfg import add_estimator_train_args, make_train_cfg
from tests.conftest import load_script

ALL_ON = {"estimator_cuda_graph": True, "estimator_overlap": "priority", "ppo_cuda_graph": True, "act_cuda_graph": True}
ALL_OFF = {"estimator_cuda_graph": False, "estimator_overlap": "off", "ppo_cuda_graph": False, "act_cuda_graph": False}


def _parse(*flags: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_estimator_train_args(parser)
    return parser.parse_args(list(flags))


def test_presets_are_all_or_nothing():
    assert PRESETS["fast"] == ALL_ON and PRESETS["eager"] == ALL_OFF


@pytest.mark.parametrize(
    ("device", "preset"), [("cpu", "eager"), ("cuda", "fast"), ("cuda:1", "fast")]
)  # resolution needs no GPU: it reads the device string
def test_the_default_follows_the_device(device, preset):
    cfg = acceleration_from_args(_parse(), device)
    assert cfg.preset == preset and cfg.knobs() == PRESETS[preset] and cfg.matches_preset()
    assert set(cfg.sources.values()) - {"preset"} == {cfg.sources["preset"]}
    assert ("CUDA default" in cfg.sources["preset"]) == (preset == "fast")


def test_eager_turns_everything_off_on_cuda():
    cfg = acceleration_from_args(_parse("--eager"), "cuda")
    assert cfg.preset == "eager" and cfg.knobs() == ALL_OFF and cfg.sources["preset"] == "--eager"
    assert acceleration_from_args(_parse("--acceleration", "eager"), "cuda").knobs() == ALL_OFF
    with pytest.raises(SystemExit):  # one of the two
        _parse("--eager", "--acceleration", "fast")


def test_an_explicit_knob_overrides_the_preset():
    cfg = acceleration_from_args(_parse("--no-act-cuda-graph", "--estimator-overlap", "plain"), "cuda")
    assert cfg.preset == "fast" and not cfg.matches_preset()
    assert cfg.knobs() == {**ALL_ON, "act_cuda_graph": False, "estimator_overlap": "plain"}
    assert cfg.sources["act_cuda_graph"] == "flag" and cfg.sources["estimator_cuda_graph"] == "preset"
    assert "act graph off (flag)" in cfg.summary() and "estimator graph on," in cfg.summary()
    on_cpu = acceleration_from_args(_parse("--ppo-cuda-graph", "--estimator-overlap"), "cpu")  # bare flag: plain
    assert on_cpu.knobs() == {**ALL_OFF, "ppo_cuda_graph": True, "estimator_overlap": "plain"}
    off = acceleration_from_args(_parse("--acceleration", "fast", "--estimator-overlap", "off"), "cpu")
    assert off.estimator_overlap == "off" and off.estimator_train_fields() == {
        "cuda_graph": True,
        "overlap": False,
        "overlap_priority": False,
    }


def test_what_cannot_run_is_turned_off_or_refused():
    dist = resolve_acceleration("cuda", distributed=True)
    assert dist.knobs() == ALL_OFF  # the parity check covers one process
    assert dist.sources["ppo_cuda_graph"].startswith("turned off by --distributed")
    assert resolve_acceleration("cuda", overrides={"act_cuda_graph": True}, distributed=True).act_cuda_graph
    with pytest.raises(ValueError, match="--ppo-cuda-graph runs in one process only"):
        resolve_acceleration("cuda", overrides={"ppo_cuda_graph": True}, distributed=True)
    assert (
        resolve_acceleration("cuda", overrides={"estimator_overlap": "off"}, distributed=True).estimator_overlap
        == "off"
    )
    compiled = acceleration_from_args(_parse("--estimator-compile"), "cuda")
    assert compiled.estimator_cuda_graph is False and compiled.sources["estimator_cuda_graph"].endswith("compile")
    with pytest.raises(ValueError, match="exclusive"):
        acceleration_from_args(_parse("--estimator-compile", "--estimator-cuda-graph"), "cuda")
    with pytest.raises(ValueError, match="unknown acceleration preset 'turbo'"):
        resolve_acceleration("cuda", "turbo")
    with pytest.raises(ValueError, match="unknown acceleration knob"):
        resolve_acceleration("cuda", overrides={"warp_graph": True})
    with pytest.raises(ValueError, match="estimator_overlap must be one of"):
        resolve_acceleration("cuda", overrides={"estimator_overlap": "sometimes"})


def test_the_train_config_records_the_knobs():
    fast = resolve_acceleration("cuda", overrides={"act_cuda_graph": False})
    cfg = make_train_cfg("kivi", acceleration=fast, estimator_train={"num_learning_epochs": 2})
    est, alg = cfg["algorithm"]["estimator_cfg"], cfg["algorithm"]
    assert (est["cuda_graph"], est["overlap"], est["overlap_priority"]) == (True, True, True)
    assert (alg["cuda_graph_update"], alg["cuda_graph_act"]) == (True, False) and est["num_learning_epochs"] == 2
    assert cfg["acceleration"] == fast.to_dict() and AccelerationCfg.from_dict(cfg["acceleration"]) == fast
    assert knobs_of_train_cfg(cfg) == fast.knobs()
    with pytest.raises(ValueError, match="cuda_graph_act given beside acceleration"):
        make_train_cfg("kivi", acceleration=fast, algorithm_overrides={"cuda_graph_act": True})
    # Without an AccelerationCfg (library calls): the knobs read back from the config, no preset.
    plain = make_train_cfg("kivi", estimator_train={"overlap": True})
    assert plain["acceleration"]["preset"] is None and plain["acceleration"]["estimator_overlap"] == "plain"
    assert knobs_of_train_cfg(make_train_cfg("kivi")) == ALL_OFF


def test_the_estimator_schedule_is_the_same_under_both_presets():
    """The schedule is a method setting (EstimatorTrainCfg), not part of a preset: the parity compares one method."""
    fast = make_train_cfg("kivi", acceleration=resolve_acceleration("cuda"))["algorithm"]["estimator_cfg"]
    eager = make_train_cfg("kivi", acceleration=resolve_acceleration("cuda", "eager"))["algorithm"]["estimator_cfg"]
    schedule = ("num_learning_epochs", "num_mini_batches")
    assert [fast[k] for k in schedule] == [eager[k] for k in schedule] == [1, 4]
    assert {k for k in fast if fast[k] != eager[k]} == {"cuda_graph", "overlap", "overlap_priority"}


def test_train_script_resolves_fast_on_cuda_without_flags(monkeypatch, capsys):
    """scripts/train.py's own resolution with no flag on a CUDA device (the device checks stubbed: no GPU here);
    the line printed at the start names the preset, each knob and the estimator schedule."""
    train = load_script("train")
    monkeypatch.setattr(train, "resolve_device", lambda device: "cuda")
    monkeypatch.setattr(train, "device_problem", lambda device: None)
    args = train.resolve_defaults(train.parse_args([]))
    assert args.acceleration_cfg.preset == "fast" and args.acceleration_cfg.knobs() == ALL_ON
    line = train.speed_summary(args)
    assert line.startswith("acceleration fast (the CUDA default): estimator graph on, estimator overlap priority")
    assert "estimator schedule 1 epoch x 4 mini-batches" in line
    eager = train.resolve_defaults(train.parse_args(["--eager"]))
    assert eager.acceleration_cfg.knobs() == ALL_OFF
    with pytest.raises(SystemExit, match="--estimator-cuda-graph runs in one process only"):
        train.parse_args(["--distributed", "--estimator-cuda-graph"])
    distributed = train.resolve_defaults(train.parse_args(["--distributed"]))
    assert distributed.acceleration_cfg.knobs() == ALL_OFF


def test_benchmark_script_resolves_like_train():
    bench = load_script("benchmark")
    args = bench.build_parser().parse_args(["--no-ppo-cuda-graph"])
    cfg = bench.acceleration_from_args(args, "cuda")
    assert cfg.knobs() == {**ALL_ON, "ppo_cuda_graph": False}


def test_a_checkpoint_says_how_it_was_trained(tmp_path, capsys):
    """A tiny CPU run with the fast preset and one knob overridden: the start line, and the checkpoint's config
    records the preset, the knobs with their sources and the estimator schedule, and runs with them."""
    train = load_script("train")
    argv = [
        "--device",
        "cpu",
        "--num-envs",
        "4",
        "--terrain",
        "small",
        "--variant",
        "blind",
        "--log-dir",
        str(tmp_path),
    ]
    argv += ["--max-iterations", "1", "--acceleration", "fast", "--estimator-overlap", "off", "--estimator-epochs", "2"]
    assert train.main(argv) == 0
    out = capsys.readouterr().out
    assert (
        "[train] acceleration fast (--acceleration fast): estimator graph on, estimator overlap off (flag), "
        "PPO graph on, act graph on; estimator schedule 2 epochs x 4 mini-batches" in out
    )
    (ckpt,) = (tmp_path / "blind").glob("model_*.pt")
    config = torch.load(ckpt, weights_only=True)["kivi"]["config"]
    record = config["acceleration"]
    assert record["preset"] == "fast" and record["sources"]["estimator_overlap"] == "flag"
    assert {k: record[k] for k in ALL_ON} == {**ALL_ON, "estimator_overlap": "off"} == knobs_of_train_cfg(config)
    assert config["algorithm"]["estimator_cfg"]["num_learning_epochs"] == 2

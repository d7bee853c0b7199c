"""The task configuration is defined once (``sim/task.py``, ``learning/variants.py``): every script's parser has the
shared simulation flags with the same type, choices, default and help, the variant choices come from the registry,
every terrain preset builds its config, unknown names are refused in one line, and ``--help`` loads no Warp module."""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from learning.variants import add_variant_arg, variant_names
from sim import task
from sim.newton_env.config import SimCfg, TerrainSceneCfg
from terrains.config import TerrainCfg
from tests.conftest import load_script

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = ("train", "play", "benchmark", "evaluate", "benchmark_scaling")
COLLISION = (
    "collision",
    "collision_interval",
    "contact_gap",
    "foot_contact_gap",
    "speculative_gap_max",
    "leg_collider",
)
SOLVER = tuple(f.field for f in task.sim_flags(collision=False, solver=True))


@pytest.fixture(scope="module")
def parsers() -> dict[str, argparse.ArgumentParser]:
    """Each script's parser (evaluate.py: each subcommand's), from its ``build_parser``."""
    out = {}
    for name in SCRIPTS:
        parser = load_script(name).build_parser()
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if subs:
            out.update({f"{name} {cmd}": sp for cmd, sp in subs[0].choices.items()})
        else:
            out[name] = parser
    return out


def _actions(parser) -> dict[str, argparse.Action]:
    return {a.dest: a for a in parser._actions}


def _spec(action: argparse.Action) -> tuple:
    return (tuple(action.option_strings), action.type, action.choices, action.default, action.help)


def _reference(**kwargs) -> dict[str, argparse.Action]:
    p = argparse.ArgumentParser()
    task.add_sim_args(p, **kwargs)
    return _actions(p)


def test_scripts_share_the_sim_flags(parsers):
    ref = _reference(solver=True)
    expected = {  # which shared flag groups each script declares
        "train": COLLISION,
        "play": COLLISION,
        "benchmark": COLLISION + SOLVER,
        "evaluate power": (),
        "evaluate scenarios": (),
        "benchmark_scaling": (),
    }
    assert set(parsers) == set(expected)
    for name, parser in parsers.items():
        actions = _actions(parser)
        for dest in ("device", "seed"):
            assert _spec(actions[dest]) == _spec(ref[dest]), (name, dest)
        assert actions["num_envs"].type is int and "SimCfg.num_envs" in actions["num_envs"].help, name
        for dest in COLLISION + SOLVER:
            if dest in expected[name]:
                assert _spec(actions[dest]) == _spec(ref[dest]), (name, dest)
            else:
                assert dest not in actions, (name, dest)


def test_flag_help_names_the_field_and_its_dataclass_default():
    ref = _reference(solver=True)
    defaults = {f.name: f.default for f in dataclasses.fields(SimCfg)}
    for spec in task.sim_flags(collision=True, solver=True):
        action = ref[spec.field]
        assert action.default is None, "not given: the dataclass default"
        assert f"SimCfg.{spec.field}; default " in action.help, action.help
        default = defaults[spec.field]
        if isinstance(default, bool):
            assert f"default {'on' if default else 'off'})" in action.help
        elif default is not None:
            shown = f"{default:g}" if isinstance(default, float) else str(default)
            assert f"default {shown})" in action.help, action.help
    assert f"default {SimCfg.seed})" in ref["seed"].help and ref["seed"].default == SimCfg.seed
    assert ref["collision"].choices == task.COLLISIONS and ref["leg_collider"].choices == task.LEG_COLLIDERS
    assert f"{SimCfg(collision='mujoco').contact_gap:g} with MuJoCo-Warp's" in ref["contact_gap"].help


def test_no_script_redeclares_the_shared_flags():
    for name in SCRIPTS:
        src = (ROOT / "scripts" / f"{name}.py").read_text()
        for dest in ("device", "num_envs", "seed", "terrain", "variant", *COLLISION, *SOLVER, "headless"):
            flag = "--" + dest.replace("_", "-")
            assert not re.search(rf'add_argument\(\s*"{flag}"', src), (name, flag)
        assert "VARIANTS = (" not in src and "TERRAINS = (" not in src, name


def test_overrides_reach_the_sim_cfg():
    p = argparse.ArgumentParser()
    task.add_sim_args(p, num_envs=3, solver=True)
    args = p.parse_args(
        ["--device", "cpu", "--collision-interval", "2", "--contact-reduction", "off", "--leg-collider", "pipeline"]
    )
    assert task.sim_overrides(args) == {"collision_interval": 2, "contact_reduction": False, "leg_collider": "pipeline"}
    cfg = task.make_sim_cfg(args, seed=7)
    assert (cfg.num_envs, cfg.device, cfg.seed, cfg.collision_interval) == (3, "cpu", 7, 2)
    assert cfg.foot_contact_gap == pytest.approx(0.015) and cfg.contact_reduction is False
    assert task.make_sim_cfg(p.parse_args(["--device", "cpu"])) == SimCfg(num_envs=3), (
        "no flag given: SimCfg's defaults"
    )
    assert task.sim_overrides(argparse.Namespace(num_envs=1)) == {}, "a namespace without the flags"
    for argv, message in (
        (["--num-envs", "0"], "--num-envs must be > 0, got 0"),
        (["--seed", "-1"], "--seed must be >= 0, got -1"),
        (["--collision-interval", "0"], "--collision-interval must be > 0, got 0"),
        (["--foot-contact-gap", "nan"], "--foot-contact-gap must be >= 0 (m), got nan"),
    ):
        assert task.sim_args_problem(p.parse_args(argv)) == message
    assert task.sim_args_problem(p.parse_args([])) is None


def test_variant_choices_come_from_the_registry(parsers):
    for name in ("train", "benchmark", "benchmark_scaling"):
        assert list(_actions(parsers[name])["variant"].choices) == variant_names(), name
    play = _actions(parsers["play"])["variant"]
    assert play.choices is None and all(v in play.help for v in variant_names())  # play.py checks it itself
    for name in ("evaluate power", "evaluate scenarios"):
        assert all(v in _actions(parsers[name])["variants"].help for v in variant_names())
    p = argparse.ArgumentParser()
    add_variant_arg(p)
    assert p.parse_args([]).variant == "kivi"


@pytest.mark.parametrize("name", list(task.TERRAIN_PRESETS))
def test_every_terrain_preset_builds_a_config(name):
    generator, scene = task.terrain_preset(name, seed=3)
    assert isinstance(scene, TerrainSceneCfg)
    if name == "flat":
        assert generator is None and scene.kind == "flat"
        return
    assert isinstance(generator, TerrainCfg) and scene.kind == "generated" and scene.generator is generator
    assert generator.seed == 3
    rows, cols, tile = {"default": (10, 20, 8.0), "small": (2, 6, 4.0)}[name]
    assert (generator.num_rows, generator.num_cols, generator.tile_size) == (rows, cols, tile)
    assert f"{rows} x {cols} tiles of {tile:g} m" in task.TERRAIN_PRESETS[name].doc
    assert task.terrain_preset(name, num_rows=1)[0].num_rows == 1


def test_terrain_presets_of_the_scripts(parsers):
    assert list(_actions(parsers["train"])["terrain"].choices) == task.terrain_names()
    assert list(_actions(parsers["benchmark_scaling"])["terrain"].choices) == task.terrain_names()
    assert list(_actions(parsers["benchmark"])["terrain"].choices) == ["flat", "default"]
    play = load_script("play")
    assert play.terrain_choices()[:3] == task.terrain_names()
    assert play.make_terrain("flat", 0, 1.0, 0.5) == (None, False)


def _one_line_refusal(fn, capsys) -> str:
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        fn()
    err = capsys.readouterr().err
    text = err if e.value.code == 2 else str(e.value.code)
    lines = [ln for ln in text.splitlines() if ln.strip()]
    assert e.value.code not in (0, None) and len(lines) == 1 and "Traceback" not in text, text
    return lines[0]


def test_unknown_preset_or_variant_is_one_line(capsys, tmp_path):
    with pytest.raises(KeyError, match=r"unknown terrain 'moon'; choose one of default, small, flat"):
        task.terrain_preset("moon")
    assert task.terrain_problem("moon") == "--terrain: unknown terrain 'moon'; choose one of default, small, flat"
    train, bench, scaling = (load_script(n) for n in ("train", "benchmark", "benchmark_scaling"))
    for script, fn, fragment in (
        ("train.py", lambda: train.parse_args(["--terrain", "moon"]), "argument --terrain: invalid choice: 'moon'"),
        ("train.py", lambda: train.parse_args(["--variant", "zebra"]), "argument --variant: invalid choice: 'zebra'"),
        ("benchmark.py", lambda: bench.main(["--variant", "zebra"]), "argument --variant: invalid choice: 'zebra'"),
        ("benchmark.py", lambda: bench.main(["--terrain", "small"]), "argument --terrain: invalid choice: 'small'"),
        ("benchmark.py", lambda: bench.main(["--num-envs", "0"]), "--num-envs must be > 0, got 0"),
        (
            "benchmark_scaling.py",
            lambda: scaling.parse_args(["--variant", "zebra"]),
            "argument --variant: invalid choice: 'zebra'",
        ),
        ("benchmark_scaling.py", lambda: scaling.parse_args(["--device", "cuda:1"]), "is not cpu or cuda"),
    ):
        line = _one_line_refusal(fn, capsys)
        assert line.startswith(script) and fragment in line, line
    assert "--headless" not in train.build_parser().format_help()


_PROBE = r"""
import json, runpy, sys
import sim.task  # the config module alone imports no Warp
after_task = "warp" in sys.modules
import warp
import warp._src.context as context

loaded = []
original = context.Module.load
def load(self, *a, **kw):
    loaded.append(self.name)
    return original(self, *a, **kw)
context.Module.load = load
codes = {}
for argv in json.loads(sys.argv[1]):
    sys.argv = list(argv)
    try:
        runpy.run_path(argv[0], run_name="__main__")
    except SystemExit as e:
        codes[" ".join(argv)] = e.code
print(json.dumps({"warp_after_task": after_task, "loaded": loaded, "codes": codes}))
"""


def test_help_and_config_import_load_no_warp_module():
    runs = [[f"scripts/{n}.py", "--help"] for n in SCRIPTS] + [["scripts/evaluate.py", "power", "--help"]]
    proc = subprocess.run(
        [sys.executable, "-c", _PROBE, json.dumps(runs)], cwd=ROOT, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    assert result["warp_after_task"] is False, "importing sim.task imported Warp"
    assert result["loaded"] == [], f"--help loaded Warp modules {result['loaded']}"
    assert all(code in (0, None) for code in result["codes"].values()) and len(result["codes"]) == len(runs), result
    assert "Module " not in proc.stdout + proc.stderr  # Warp's "Module ... load on device" lines

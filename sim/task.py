"""The task configuration the scripts share: terrain presets by name and the simulation flags, declared once.

``scripts/train.py``, ``play.py``, ``benchmark.py``, ``evaluate.py`` and ``benchmark_scaling.py`` build their
command lines from here (mjlab-style: the dataclasses are the single source; a flag's help names the config field it
sets and takes its default from the dataclass), so a flag has the same name, type, choices and help everywhere:

```python
from sim.task import add_sim_args, make_sim_cfg, terrain_preset

add_sim_args(parser, num_envs=16)  # --device --num-envs --seed --terrain --collision ... --leg-collider
args = parser.parse_args()
generator, scene = terrain_preset(args.terrain, seed=args.seed)  # (TerrainCfg | None, TerrainSceneCfg)
cfg = EnvCfg(sim=make_sim_cfg(args), terrain=scene)
```

Importing this module is cheap: it imports neither Warp nor the env (the config classes are imported when a
function needs them), and nothing here compiles or loads a Warp module. The variant flag is
``learning.variants.add_variant_arg`` (the variant registry lives there).
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

# --- terrain presets ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TerrainPreset:
    """A named terrain: ``generator`` holds the ``terrains.TerrainCfg`` fields that differ from its defaults
    (``None``: flat ground, a plane, no heightfield)."""

    doc: str
    generator: dict | None = None

    @property
    def flat(self) -> bool:
        return self.generator is None


TERRAIN_PRESETS: dict[str, TerrainPreset] = {
    # The paper's training terrain: TerrainCfg's defaults, 10 difficulty rows x 20 type columns of 8 m tiles
    # (5 m flat border), 80 x 160 m of tiles.
    "default": TerrainPreset("10 x 20 tiles of 8 m (the paper's curriculum terrain; GPU default)", {}),
    # CPU smoke size: 2 rows x 6 columns of 4 m tiles, 1 m border.
    "small": TerrainPreset(
        "2 x 6 tiles of 4 m (CPU default)", {"num_rows": 2, "num_cols": 6, "tile_size": 4.0, "border_size": 1.0}
    ),
    # A plane (TerrainSceneCfg(kind="flat")): no heightfield, no curriculum.
    "flat": TerrainPreset("a plane"),
}
"""Terrain presets by name (``--terrain``); :func:`terrain_preset` builds one."""


def terrain_names() -> list[str]:
    return list(TERRAIN_PRESETS)


def terrain_problem(name: str, allowed: Sequence[str] | None = None) -> str | None:
    """``None`` if ``name`` is one of ``allowed`` (default: the presets), else the one-line message."""
    allowed = terrain_names() if allowed is None else list(allowed)
    if name in allowed:
        return None
    return f"--terrain: unknown terrain '{name}'; choose one of {', '.join(allowed)}"


def terrain_preset(name: str, seed: int = 0, **generator_overrides):
    """``(terrains.TerrainCfg or None, TerrainSceneCfg)`` of preset ``name``: the generator config (None for flat
    ground) with ``seed`` and ``generator_overrides`` (``TerrainCfg`` fields, e.g. ``num_rows``) applied, and the
    scene config the env takes.

    Raises:
        KeyError: unknown preset (the message lists the known ones).
    """
    from sim.newton_env.config import TerrainSceneCfg
    from terrains.config import TerrainCfg

    problem = terrain_problem(name)
    if problem:
        raise KeyError(problem)
    preset = TERRAIN_PRESETS[name]
    if preset.flat:
        return None, TerrainSceneCfg(kind="flat")
    generator = TerrainCfg(**{**preset.generator, "seed": seed, **generator_overrides})
    return generator, TerrainSceneCfg(kind="generated", generator=generator)


def _terrain_help(names: Sequence[str], default_help: str | None) -> str:
    presets = [f"{n}: {TERRAIN_PRESETS[n].doc}" for n in names if n in TERRAIN_PRESETS]
    others = [n for n in names if n not in TERRAIN_PRESETS]
    text = "terrain preset (sim.task.TERRAIN_PRESETS): " + "; ".join(presets)
    text += f"; or {', '.join(others)}" if others else ""
    return text + (f" (default: {default_help})" if default_help else "")


# --- simulation flags -----------------------------------------------------------------------------------------------

COLLISIONS = ("mujoco", "newton")
LEG_COLLIDERS = ("analytic", "pipeline")


@dataclass(frozen=True)
class SimFlag:
    """One ``SimCfg`` field on the command line. ``default_doc``: how the default reads in the help when the
    field's dataclass default is ``None`` (derived in ``SimCfg.__post_init__``)."""

    field: str
    doc: str
    type: type = float
    choices: tuple[str, ...] | None = None
    default_doc: str | None = None
    on_off: bool = False  # a bool field given as on|off

    @property
    def flag(self) -> str:
        return "--" + self.field.replace("_", "-")


def _collision_flags() -> tuple[SimFlag, ...]:
    from sim.newton_env.config import SimCfg

    newton, mujoco = SimCfg(collision="newton").contact_gap, SimCfg(collision="mujoco").contact_gap
    return (
        SimFlag("collision", "collision detection: MuJoCo-Warp's own or Newton's CollisionPipeline", str, COLLISIONS),
        SimFlag("collision_interval", "substeps per Newton collision pass (1: every substep)", int),
        SimFlag(
            "contact_gap",
            "contact gap of every shape but the feet, m",
            default_doc=f"{newton:g} with Newton's collisions, {mujoco:g} with MuJoCo-Warp's",
        ),
        SimFlag(
            "foot_contact_gap",
            "the foot spheres' contact gap, m",
            default_doc="the contact gap + 0.01 x (collision interval - 1)",
        ),
        SimFlag(
            "speculative_gap_max",
            "Newton's speculative contacts: each shape's gap widened by its speed until the next collision pass, "
            "at most this much, m",
            default_doc="off",
        ),
        SimFlag(
            "leg_collider",
            "who collides the feet and shanks with a heightfield: a closed-form kernel (analytic) or Newton's "
            "per-triangle GJK (pipeline)",
            str,
            LEG_COLLIDERS,
        ),
    )


def _solver_flags() -> tuple[SimFlag, ...]:
    return (
        SimFlag("solver_iterations", "MuJoCo-Warp's Newton-solver iteration cap", int),
        SimFlag("ls_iterations", "MuJoCo-Warp's line-search iteration cap", int),
        SimFlag(
            "contact_reduction", "Newton's per-pair heightfield contact reduction", str, ("on", "off"), on_off=True
        ),
    )


def sim_flags(collision: bool = True, solver: bool = False) -> tuple[SimFlag, ...]:
    """The ``SimCfg`` flags :func:`add_sim_args` declares with these options."""
    return (_collision_flags() if collision else ()) + (_solver_flags() if solver else ())


def _field_default(name: str):
    from sim.newton_env.config import SimCfg

    return {f.name: f.default for f in dataclasses.fields(SimCfg)}[name]


def _flag_help(spec: SimFlag) -> str:
    default = _field_default(spec.field)
    if default is None:
        shown = spec.default_doc
    elif spec.on_off:
        shown = "on" if default else "off"
    else:
        shown = f"{default:g}" if isinstance(default, float) else str(default)
    return f"{spec.doc} (SimCfg.{spec.field}; default {shown})"


DEVICE_HELP = "cpu, cuda or cuda:N (SimCfg.device; default: cuda if available)"


def add_sim_args(
    parser: argparse.ArgumentParser,
    *,
    num_envs: int | None = None,
    num_envs_help: str | None = None,
    terrains: Sequence[str] | None = None,
    terrain: str | None = "default",
    terrain_help: str | None = None,
    check_terrain: bool = True,
    collision: bool = True,
    solver: bool = False,
) -> None:
    """Declare the shared simulation flags on ``parser``:

    - ``--device`` (``SimCfg.device``; default None: cuda if available), ``--num-envs`` (``SimCfg.num_envs``; default
      ``num_envs``, described by ``num_envs_help`` when the script decides it later), ``--seed`` (``SimCfg.seed``,
      default 0);
    - ``--terrain`` unless ``terrains`` is ``()``: one of ``terrains`` (default: every preset), default ``terrain``
      (``terrain_help`` says how a ``None`` default is resolved); ``check_terrain=False``: no ``choices``, the script
      checks the name (:func:`terrain_problem`) itself;
    - ``collision``: ``--collision --collision-interval --contact-gap --foot-contact-gap --speculative-gap-max
      --leg-collider``; ``solver``: ``--solver-iterations --ls-iterations --contact-reduction``. Their defaults are
      ``None``: the ``SimCfg`` default, named in the help (:func:`sim_overrides` passes only the flags given).
    """
    from sim.newton_env.config import SimCfg

    parser.add_argument("--device", default=None, help=DEVICE_HELP)
    shown = num_envs_help or (str(num_envs) if num_envs is not None else f"SimCfg's, {SimCfg.num_envs}")
    parser.add_argument(
        "--num-envs", type=int, default=num_envs, help=f"parallel envs (SimCfg.num_envs; default {shown})"
    )
    parser.add_argument("--seed", type=int, default=SimCfg.seed, help=f"seed (SimCfg.seed; default {SimCfg.seed})")
    names = terrain_names() if terrains is None else list(terrains)
    if names:
        parser.add_argument(
            "--terrain",
            choices=names if check_terrain else None,
            default=terrain,
            help=_terrain_help(names, terrain_help or terrain),
        )
    for spec in sim_flags(collision, solver):
        parser.add_argument(spec.flag, type=spec.type, choices=spec.choices, default=None, help=_flag_help(spec))


def sim_overrides(args: argparse.Namespace) -> dict:
    """``SimCfg`` keyword arguments of the simulation flags given on the command line (``None``: not given, the
    field keeps its default); a namespace without some of the flags leaves those to ``SimCfg`` too."""
    out = {}
    for spec in sim_flags(collision=True, solver=True):
        value = getattr(args, spec.field, None)
        if value is None:
            continue
        out[spec.field] = value == "on" if spec.on_off else value
    return out


def make_sim_cfg(args: argparse.Namespace, seed: int | None = None):
    """``SimCfg`` of ``args``: ``--num-envs``, ``--device``, ``--seed`` (or ``seed``) and :func:`sim_overrides`."""
    from sim.newton_env.config import SimCfg

    return SimCfg(
        num_envs=args.num_envs, device=args.device, seed=args.seed if seed is None else seed, **sim_overrides(args)
    )


def sim_args_problem(args: argparse.Namespace) -> str | None:
    """The first bad value among the simulation flags of ``args`` as one line (``None``: all fine): ``--num-envs``
    > 0, ``--seed`` >= 0, ``--collision-interval`` > 0, the gaps >= 0 (not NaN)."""
    num_envs = getattr(args, "num_envs", None)
    if num_envs is not None and num_envs <= 0:
        return f"--num-envs must be > 0, got {num_envs}"
    seed = getattr(args, "seed", None)
    if seed is not None and seed < 0:
        return f"--seed must be >= 0, got {seed}"
    interval = getattr(args, "collision_interval", None)
    if interval is not None and interval <= 0:
        return f"--collision-interval must be > 0, got {interval}"
    for name in ("contact_gap", "foot_contact_gap", "speculative_gap_max"):
        value = getattr(args, name, None)
        if value is not None and not value >= 0:
            return f"--{name.replace('_', '-')} must be >= 0 (m), got {value}"
    return None

"""Which performance options of this package a run uses, decided in one place: :class:`AccelerationCfg`.

Two presets (``AccelerationCfg.preset``):

- ``fast``: every option of this package: the estimator's gradient step as one captured CUDA graph
  (``EstimatorTrainCfg.cuda_graph``), the estimator update in the background of the next rollout with the rollout
  on a high-priority CUDA stream (``EstimatorTrainCfg.overlap`` + ``overlap_priority``), PPO's mini-batch step as
  one captured graph (``KiViPPO cuda_graph_update``) and the rollout's policy step as one captured graph
  (``KiViPPO cuda_graph_act``). The default on a CUDA device.
- ``eager``: none of them, the plain paths of ``learning/kivi_ppo.py`` and ``learning/estimator/``. The default on
  the CPU (a CUDA graph cannot be captured there) and what ``--eager`` selects.

A preset decides performance machinery only, never the method: the estimator's schedule
(``EstimatorTrainCfg.num_learning_epochs`` / ``num_mini_batches``), its precision and its compile scope are the
same under both, so ``scripts/benchmark_parity.py`` compares ``fast`` with ``eager`` on one method. On the CPU,
``fast`` runs the same static-buffer paths without capturing anything (what the CPU tests exercise).

Each knob can be set on its own and then overrides the preset (``--estimator-cuda-graph`` /
``--no-estimator-cuda-graph``, ``--estimator-overlap plain|priority|off``, ``--ppo-cuda-graph`` /
``--no-ppo-cuda-graph``, ``--act-cuda-graph`` / ``--no-act-cuda-graph``). A preset leaves off what cannot run with
the other settings or that the parity check (``scripts/benchmark_parity.py``, one process) does not cover: every
knob under ``--distributed`` (``--act-cuda-graph`` may be set there explicitly; the other three need one process),
the estimator graph under ``--estimator-compile``; set explicitly, the combinations that cannot run are refused.

Importing this module is cheap (no torch, no Warp).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field

KNOBS = ("estimator_cuda_graph", "estimator_overlap", "ppo_cuda_graph", "act_cuda_graph")
"""The performance knobs a preset sets, in the order they are printed."""

OVERLAP_MODES = ("off", "plain", "priority")
"""Values of ``AccelerationCfg.estimator_overlap``: no overlap, overlap with the rollout on the default streams,
overlap with the rollout on a high-priority CUDA stream."""

PRESETS: dict[str, dict[str, bool | str]] = {
    "fast": {
        "estimator_cuda_graph": True,
        "estimator_overlap": "priority",
        "ppo_cuda_graph": True,
        "act_cuda_graph": True,
    },
    "eager": {
        "estimator_cuda_graph": False,
        "estimator_overlap": "off",
        "ppo_cuda_graph": False,
        "act_cuda_graph": False,
    },
}
"""The knob values of each preset."""

SINGLE_PROCESS_KNOBS = ("estimator_cuda_graph", "estimator_overlap", "ppo_cuda_graph")
"""Knobs that need one process (no gradient all-reduce inside a graph or beside a background update)."""

ESTIMATOR_FIELDS = ("cuda_graph", "overlap", "overlap_priority")
"""``EstimatorTrainCfg`` fields an :class:`AccelerationCfg` sets."""

ALGORITHM_FIELDS = ("cuda_graph_update", "cuda_graph_act")
"""``KiViPPO`` keyword arguments (``cfg["algorithm"]``) an :class:`AccelerationCfg` sets."""


def knob_flag(knob: str) -> str:
    """The command-line flag of ``knob``, e.g. ``--ppo-cuda-graph``."""
    return "--" + knob.replace("_", "-")


def default_preset(device: str) -> str:
    """``"fast"`` on a CUDA device, ``"eager"`` anywhere else."""
    return "fast" if str(device).startswith("cuda") else "eager"


@dataclass
class AccelerationCfg:
    """The resolved performance knobs of a run and where each value came from.

    Attributes:
        preset: ``"fast"`` or ``"eager"`` (:data:`PRESETS`).
        estimator_cuda_graph: ``EstimatorTrainCfg.cuda_graph``.
        estimator_overlap: ``"off"``, ``"plain"`` or ``"priority"`` (``EstimatorTrainCfg.overlap`` and
            ``overlap_priority``).
        ppo_cuda_graph: ``KiViPPO cuda_graph_update``.
        act_cuda_graph: ``KiViPPO cuda_graph_act``.
        sources: ``"preset"`` -> why this preset (e.g. ``"the CUDA default"``, ``"--eager"``), and per knob
            ``"preset"``, ``"flag"`` or why the preset's value was turned off (e.g. ``"turned off by --distributed:
            several processes"``).
    """

    preset: str = "eager"
    estimator_cuda_graph: bool = False
    estimator_overlap: str = "off"
    ppo_cuda_graph: bool = False
    act_cuda_graph: bool = False
    sources: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.preset not in PRESETS:
            raise ValueError(f"unknown acceleration preset {self.preset!r}; choose one of {', '.join(PRESETS)}")
        if self.estimator_overlap not in OVERLAP_MODES:
            raise ValueError(
                f"AccelerationCfg.estimator_overlap must be one of {', '.join(OVERLAP_MODES)}, "
                f"got {self.estimator_overlap!r}"
            )
        for knob in ("estimator_cuda_graph", "ppo_cuda_graph", "act_cuda_graph"):
            if not isinstance(getattr(self, knob), bool):
                raise ValueError(f"AccelerationCfg.{knob} must be a bool, got {getattr(self, knob)!r}")

    @classmethod
    def from_preset(cls, name: str, why: str | None = None) -> AccelerationCfg:
        """The knobs of preset ``name``, each sourced ``"preset"`` (``why``: the preset's own source)."""
        if name not in PRESETS:
            raise ValueError(f"unknown acceleration preset {name!r}; choose one of {', '.join(PRESETS)}")
        sources = {"preset": why or name, **dict.fromkeys(KNOBS, "preset")}
        return cls(preset=name, **PRESETS[name], sources=sources)  # type: ignore[arg-type]

    @classmethod
    def from_dict(cls, d: dict) -> AccelerationCfg:
        """Inverse of :meth:`to_dict` (e.g. a checkpoint's ``config["acceleration"]``).

        Raises:
            ValueError: an unknown key or a bad value.
        """
        known = {"preset", "sources", *KNOBS}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"AccelerationCfg: unknown field(s) {unknown}")
        return cls(**{k: (dict(v) if k == "sources" else v) for k, v in d.items()})

    def knobs(self) -> dict[str, bool | str]:
        """``{knob: value}`` in :data:`KNOBS` order."""
        return {k: getattr(self, k) for k in KNOBS}

    def matches_preset(self) -> bool:
        """Whether every knob has its preset's value (nothing overridden or turned off)."""
        return self.knobs() == PRESETS[self.preset]

    def estimator_train_fields(self) -> dict[str, bool]:
        """The ``EstimatorTrainCfg`` fields of these knobs (``cuda_graph``, ``overlap``, ``overlap_priority``)."""
        return {
            "cuda_graph": self.estimator_cuda_graph,
            "overlap": self.estimator_overlap != "off",
            "overlap_priority": self.estimator_overlap == "priority",
        }

    def algorithm_fields(self) -> dict[str, bool]:
        """The ``KiViPPO`` keyword arguments of these knobs (``cuda_graph_update``, ``cuda_graph_act``)."""
        return {"cuda_graph_update": self.ppo_cuda_graph, "cuda_graph_act": self.act_cuda_graph}

    def to_dict(self) -> dict:
        """Plain values (what a run's config and checkpoint record)."""
        return {"preset": self.preset, **self.knobs(), "sources": dict(self.sources)}

    def summary(self) -> str:
        """One line, e.g. ``fast (the CUDA default): estimator graph on, estimator overlap priority, ...``; a knob
        whose value does not come from the preset names its source."""
        names = {
            "estimator_cuda_graph": "estimator graph",
            "estimator_overlap": "estimator overlap",
            "ppo_cuda_graph": "PPO graph",
            "act_cuda_graph": "act graph",
        }
        parts = []
        for knob, value in self.knobs().items():
            shown = value if isinstance(value, str) else ("on" if value else "off")
            source = self.sources.get(knob, "preset")
            parts.append(f"{names[knob]} {shown}" + ("" if source == "preset" else f" ({source})"))
        why = self.sources.get("preset")
        return f"{self.preset}" + (f" ({why})" if why and why != self.preset else "") + ": " + ", ".join(parts)


def knobs_of_train_cfg(cfg: dict) -> dict[str, bool | str]:
    """The knob values a runner config (``make_train_cfg``'s dict, e.g. a checkpoint's ``config``) actually
    runs with, read from its algorithm and estimator fields (whatever set them)."""
    alg = cfg["algorithm"]
    est = alg.get("estimator_cfg") or {}
    overlap = "off" if not est.get("overlap", False) else ("priority" if est.get("overlap_priority") else "plain")
    return {
        "estimator_cuda_graph": bool(est.get("cuda_graph", False)),
        "estimator_overlap": overlap,
        "ppo_cuda_graph": bool(alg.get("cuda_graph_update", False)),
        "act_cuda_graph": bool(alg.get("cuda_graph_act", False)),
    }


def _is_on(value: bool | str | None) -> bool:
    return value not in (None, False, "off")


def single_process_conflict(overrides: dict[str, bool | str | None], distributed: bool) -> str | None:
    """The one-line problem when a knob set on in ``overrides`` needs one process and ``distributed`` is on."""
    if not distributed:
        return None
    for knob in SINGLE_PROCESS_KNOBS:
        if _is_on(overrides.get(knob)):
            return f"{knob_flag(knob)} runs in one process only; drop it or --distributed"
    return None


def resolve_acceleration(
    device: str,
    preset: str | None = None,
    overrides: dict[str, bool | str | None] | None = None,
    *,
    distributed: bool = False,
    estimator_compile: bool = False,
    preset_source: str | None = None,
) -> AccelerationCfg:
    """The knobs of a run on ``device``: preset ``preset`` (None: :func:`default_preset`), then ``overrides`` (knob
    -> value; ``None``: not given). Preset values are turned off when ``distributed`` (all four: three need one
    process, and the parity check covers one process) and the estimator graph when ``estimator_compile``
    (``EstimatorTrainCfg.compile_scope`` set).

    Args:
        preset_source: how the preset was chosen, for :attr:`AccelerationCfg.sources` (e.g. ``"--eager"``).

    Raises:
        ValueError: one line: an unknown preset or knob, a bad value, a knob set on that cannot run with
            ``distributed`` or ``estimator_compile``.
    """
    overrides = {k: v for k, v in (overrides or {}).items() if v is not None}
    unknown = sorted(set(overrides) - set(KNOBS))
    if unknown:
        raise ValueError(f"unknown acceleration knob(s) {unknown}; known: {', '.join(KNOBS)}")
    if preset is None:
        preset = default_preset(device)
        why = "the CUDA default" if preset == "fast" else "the CPU default: CUDA graphs need a CUDA device"
    else:
        why = preset_source or f"--acceleration {preset}"
    cfg = AccelerationCfg.from_preset(preset, why)
    problem = single_process_conflict(overrides, distributed)
    if problem:
        raise ValueError(problem)
    if estimator_compile and _is_on(overrides.get("estimator_cuda_graph")):
        raise ValueError("--estimator-cuda-graph and --estimator-compile are exclusive; drop one")
    if distributed:
        for knob in KNOBS:
            if _is_on(getattr(cfg, knob)):
                setattr(cfg, knob, "off" if knob == "estimator_overlap" else False)
                cfg.sources[knob] = (
                    "turned off by --distributed: several processes"
                    if knob in SINGLE_PROCESS_KNOBS
                    else "turned off by --distributed: the parity check covers one process"
                )
    if estimator_compile and cfg.estimator_cuda_graph:
        cfg.estimator_cuda_graph = False
        cfg.sources["estimator_cuda_graph"] = "turned off by --estimator-compile"
    for knob, value in overrides.items():
        setattr(cfg, knob, value)
        cfg.sources[knob] = "flag"
    cfg.__post_init__()  # the overrides' values
    return cfg


# --- command line ---------------------------------------------------------------------------------------------------


def add_acceleration_args(parser: argparse.ArgumentParser) -> None:
    """Declare ``--acceleration fast|eager`` / ``--eager`` (one of them) and the four knob flags, each unset by
    default (``None``: the preset decides)."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument(
        "--acceleration",
        choices=tuple(PRESETS),
        default=None,
        help="performance preset (learning.acceleration.config.AccelerationCfg): fast = every CUDA graph and the "
        "overlapped estimator update, eager = none; default fast on CUDA, eager on the CPU. A knob flag below "
        "overrides the preset; the estimator schedule (--estimator-epochs/--estimator-mini-batches) is the same "
        "under both",
    )
    group.add_argument(
        "--eager",
        dest="acceleration",
        action="store_const",
        const="eager",
        help="the plain, uncaptured, synchronous training path (--acceleration eager), e.g. for debugging",
    )
    parser.add_argument(
        "--estimator-cuda-graph",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="run each estimator gradient step through static buffers as one captured CUDA graph "
        "(EstimatorTrainCfg.cuda_graph; one process, not with --estimator-compile; default: the preset)",
    )
    parser.add_argument(
        "--ppo-cuda-graph",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="run each PPO mini-batch step through static buffers as one captured CUDA graph, with the adaptive "
        "learning rate on the device (KiViPPO cuda_graph_update; one process; default: the preset)",
    )
    parser.add_argument(
        "--act-cuda-graph",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="run the rollout's policy step (acting estimator, actor, critic, action sample) as one captured CUDA "
        "graph (KiViPPO cuda_graph_act; default: the preset)",
    )
    parser.add_argument(
        "--estimator-overlap",
        nargs="?",
        const="plain",
        default=None,
        choices=OVERLAP_MODES,
        help="run the estimator update in the background during the next rollout; the policy acts with estimator "
        "weights one update behind (EstimatorTrainCfg.overlap; one process only); plain (the value without an "
        "argument): the rollout on the default streams, priority: on a high-priority CUDA stream "
        "(EstimatorTrainCfg.overlap_priority), off: no overlap; default: the preset",
    )


def acceleration_overrides(args: argparse.Namespace) -> dict[str, bool | str]:
    """The knobs given on the command line (unset ones left out)."""
    return {k: getattr(args, k) for k in KNOBS if getattr(args, k, None) is not None}


def acceleration_from_args(args: argparse.Namespace, device: str, distributed: bool = False) -> AccelerationCfg:
    """:func:`resolve_acceleration` of the flags of :func:`add_acceleration_args` (and ``--estimator-compile``).

    Raises:
        ValueError: as :func:`resolve_acceleration`.
    """
    preset = getattr(args, "acceleration", None)
    return resolve_acceleration(
        device,
        preset,
        acceleration_overrides(args),
        distributed=distributed,
        estimator_compile=bool(getattr(args, "estimator_compile", None)),
        preset_source=None if preset is None else ("--eager" if preset == "eager" else f"--acceleration {preset}"),
    )

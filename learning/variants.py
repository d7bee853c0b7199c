"""Named variants (same code, different :class:`EstimatorCfg`) and the obs_groups each one needs."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from learning.estimator.config import DEFAULT_ESTIMATOR_GROUPS, EstimatorCfg

VARIANTS: dict[str, Callable[[], EstimatorCfg]] = {
    # Separate kinesthetic (history MLP) and visuospatial (depth + memory transformer) pathways.
    "kivi": lambda: EstimatorCfg(),
    # PIE-like: e_hat, z and o_hat_{t+1} from the fused visual-proprioceptive representation.
    "no_kin": lambda: EstimatorCfg(fused_kinesthetic=True),
    # Standard transformer over [proprio, 16 visual] tokens, no memory tokens (stateless).
    "no_memory": lambda: EstimatorCfg(memory="none"),
    # Standard transformer followed by a GRU (GRU hidden state is the recurrent state).
    "gru": lambda: EstimatorCfg(memory="gru"),
    # HIMLoco-style proprioceptive-only: history -> v_hat (3) + latent (16); actor input 45 + 3 + 16 = 64.
    "blind": lambda: EstimatorCfg(use_vision=False, memory="none", explicit_dim=3, latent_dim=16),
}

DEFAULT_VARIANT = "kivi"


def variant_names() -> list[str]:
    return list(VARIANTS)


def variant_problem(name: str) -> str | None:
    """``None`` if ``name`` is a variant, else the one-line message naming the known ones."""
    if name in VARIANTS:
        return None
    return f"unknown variant '{name}'; known variants: {', '.join(variant_names())}"


def add_variant_arg(parser, default: str | None = DEFAULT_VARIANT, help: str | None = None, check: bool = True) -> None:
    """Declare ``--variant`` on ``parser`` with the registry's names: ``choices`` (``check=False``: any string, the
    script checks it with :func:`variant_problem`), ``default`` (None: ``help`` says how the script picks one)."""
    names = variant_names()
    text = help if help is not None else f"default {default}"
    parser.add_argument(
        "--variant",
        choices=names if check else None,
        default=default,
        help=f"variant (learning.variants.VARIANTS): {', '.join(names)}; {text}",
    )


def get_variant(name: str, overrides: dict | None = None) -> EstimatorCfg:
    """The :class:`EstimatorCfg` of variant ``name`` with optional field ``overrides``.

    Raises:
        KeyError: unknown variant or unknown override field.
    """
    if name not in VARIANTS:
        raise KeyError(f"unknown variant '{name}'; known variants: {variant_names()}")
    cfg = VARIANTS[name]()
    if overrides:
        known = {f.name for f in dataclasses.fields(EstimatorCfg)}
        unknown = set(overrides) - known
        if unknown:
            raise KeyError(f"variant '{name}': unknown estimator override(s) {sorted(unknown)}")
        cfg = dataclasses.replace(cfg, **overrides)
    return cfg


def obs_groups_for(
    name: str,
    actor_groups: tuple[str, ...] = ("policy",),
    critic_groups: tuple[str, ...] = ("critic",),
    estimator_overrides: dict | None = None,
) -> dict[str, list[str]]:
    """rsl-rl ``obs_groups`` for variant ``name``: actor/critic sets plus the estimator sets it reads."""
    cfg = get_variant(name, estimator_overrides)
    groups = {"actor": list(actor_groups), "critic": list(critic_groups)}
    for set_name in cfg.required_sets:
        groups[set_name] = [DEFAULT_ESTIMATOR_GROUPS[set_name]]
    return groups

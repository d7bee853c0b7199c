"""Checkpoint resolution and loading for evaluation.

``--checkpoint`` values (repeatable):

- ``variant=path``: a checkpoint file for that variant (the file's own metadata must name the same variant);
- ``path`` to a file: its variant is read from the checkpoint metadata (``checkpoint["kivi"]["variant"]``);
- ``path`` to a directory: searched recursively for ``model_<iter>.pt``; per folder the highest iteration wins,
  its variant comes from its metadata (first found per variant, newest file first).

Variants asked for without a checkpoint are reported as ``not trained``; nothing is invented for them.

Files are read by :func:`learning.checkpoint.load_checkpoint` (``torch.load(weights_only=True)``: loading cannot run
code); ``trust=True`` (or :func:`learning.checkpoint.trusted_checkpoints`, the scripts' ``--trust-checkpoint``)
loads with full pickle. Every refusal is an :class:`EvalInputError` with a one-line message.
"""

from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass
from pathlib import Path

from learning.checkpoint import CheckpointError, checkpoint_iteration, load_checkpoint


class EvalInputError(ValueError):
    """A bad command-line input (missing path, unknown variant, checkpoint of another variant)."""


def known_variants() -> list[str]:
    from learning.variants import variant_names

    return variant_names()


def parse_variants(text: str | None) -> list[str]:
    """``"kivi,gru"`` -> ``["kivi", "gru"]`` (None/"all": every known variant); unknown names raise."""
    known = known_variants()
    if text is None or text.strip() in ("", "all"):
        return list(known)
    names = [v.strip() for v in text.split(",") if v.strip()]
    for v in names:
        if v not in known:
            raise EvalInputError(f"unknown variant '{v}'; known variants: {', '.join(known)}")
    return list(dict.fromkeys(names))


def _load(path: Path, trust: bool | None) -> dict:
    try:
        return load_checkpoint(path, "cpu", trust=trust)
    except CheckpointError as exc:
        raise EvalInputError(str(exc)) from None


def _meta(ckpt: dict, path: Path) -> dict:
    meta = ckpt.get("kivi")
    if not isinstance(meta, dict) or "variant" not in meta:
        raise EvalInputError(f"checkpoint {path} has no 'kivi' metadata (not saved by KiViRunner)")
    known = known_variants()
    if meta["variant"] not in known:
        raise EvalInputError(
            f"checkpoint {path} is of an unknown variant {meta['variant']!r}; known variants: {', '.join(known)}"
        )
    return meta


def read_meta(path: Path, trust: bool | None = None) -> dict:
    """The ``kivi`` metadata of a checkpoint file (raises EvalInputError if unreadable, refused by the safe loader,
    not a KiVi checkpoint or of an unknown variant)."""
    return _meta(_load(Path(path), trust), Path(path))


def _iteration(path: Path) -> int:
    n = checkpoint_iteration(path)
    return -1 if n is None else n


def discover(directory: Path, trust: bool | None = None) -> dict[str, Path]:
    """``{variant: newest checkpoint}`` found under ``directory`` (see module docstring); only files named exactly
    ``model_<iter>.pt`` count (never the ``.tmp.<pid>`` file of an interrupted save)."""
    per_folder: dict[Path, Path] = {}
    for p in directory.rglob("model_*.pt"):
        if checkpoint_iteration(p) is None or not p.is_file():
            continue
        best = per_folder.get(p.parent)
        if best is None or _iteration(p) > _iteration(best):
            per_folder[p.parent] = p
    found: dict[str, Path] = {}
    for p in sorted(per_folder.values(), key=lambda q: q.stat().st_mtime, reverse=True):
        variant = read_meta(p, trust)["variant"]
        found.setdefault(variant, p)
    return found


def resolve_checkpoints(
    specs: list[str] | None, variants: list[str], trust: bool | None = None
) -> dict[str, Path | None]:
    """Map every requested variant to a checkpoint path or None (= not trained).

    Raises:
        EvalInputError: a path that does not exist, an unknown variant name, or a checkpoint whose metadata
            names another variant than the one it was given for.
    """
    known = known_variants()
    explicit: dict[str, Path] = {}
    discovered: dict[str, Path] = {}
    for spec in specs or []:
        name, sep, rest = spec.partition("=")
        if sep and not Path(spec).exists():
            name, path = name.strip(), Path(rest.strip())
            if name not in known:
                raise EvalInputError(
                    f"--checkpoint {spec}: unknown variant '{name}'; known variants: {', '.join(known)}"
                )
            if not path.is_file():
                raise EvalInputError(f"--checkpoint {spec}: checkpoint file {path} does not exist")
            got = read_meta(path, trust)["variant"]
            if got != name:
                raise EvalInputError(f"--checkpoint {spec}: {path} is a checkpoint of variant '{got}', not '{name}'")
            explicit[name] = path
            continue
        path = Path(spec)
        if not path.exists():
            raise EvalInputError(f"--checkpoint {spec}: path {path} does not exist")
        if path.is_dir():
            for v, p in discover(path, trust).items():
                discovered.setdefault(v, p)
        else:
            explicit.setdefault(read_meta(path, trust)["variant"], path)
    out: dict[str, Path | None] = {}
    for v in variants:
        out[v] = explicit.get(v, discovered.get(v))
    return out


@dataclass
class LoadedPolicy:
    """An inference policy of one variant: ``actions = policy(obs)``, then ``policy.reset(dones)``."""

    variant: str
    path: Path
    policy: object
    runner: object
    iteration: int

    def __call__(self, obs):
        return self.policy(obs)

    def reset(self, dones=None) -> None:
        fn = getattr(self.policy, "reset", None)
        if callable(fn):
            fn(dones)


def load_policy(env, variant: str, path: Path, device: str | None = None, trust: bool | None = None) -> LoadedPolicy:
    """Build a runner for ``variant`` on ``env`` from the checkpoint's own training config and load it.

    The env state (curriculum) stored in the checkpoint is NOT restored (evaluation uses its own terrain).
    Raises EvalInputError on an unreadable / unsafe file or a variant / observation-shape mismatch.
    """
    from learning import make_runner

    path = Path(path)
    if not path.is_file():
        raise EvalInputError(f"checkpoint file {path} does not exist")
    ckpt = _load(path, trust)
    meta = _meta(ckpt, path)
    if meta.get("variant") != variant:
        raise EvalInputError(f"checkpoint {path} is of variant '{meta.get('variant')}', not '{variant}'")
    dev = device or str(env.device)
    train_cfg = meta.get("config")
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # rsl-rl prints the model architectures
            runner = make_runner(env, variant, log_dir=None, device=dev, train_cfg=train_cfg)
            runner.load(str(path), map_location=dev, load_env_state_dict=False, trust=trust)
    except (CheckpointError, KeyError, TypeError) as exc:
        raise EvalInputError(f"checkpoint {path} does not fit the evaluation env: {exc}") from None
    policy = runner.get_inference_policy(device=dev)
    return LoadedPolicy(variant=variant, path=path, policy=policy, runner=runner, iteration=int(ckpt.get("iter", -1)))

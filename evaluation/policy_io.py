"""Checkpoint resolution and loading for evaluation.

Where checkpoints come from (``scripts/evaluate.py``):

- ``--checkpoints DIR`` (repeatable) or ``--checkpoint DIR``: a folder, searched recursively for ``*.pt`` files
  (``checkpoints/kivi.pt``, ``logs/gru/model_1500.pt``, ...; never the ``*.pt.tmp.<pid>`` file of an interrupted
  save). Every one of them must be a KiVi checkpoint; its variant is the one its metadata names
  (``checkpoint["kivi"]["variant"]``), whatever the file is called. Where a variant has several, the one with the
  highest stored iteration (``checkpoint["iter"]``, the completed iterations) is taken and the others are named;
  two of the same variant at the same highest iteration are refused (say which with ``variant=path``).
- ``--checkpoint variant=path``: that file for that variant; its metadata must name the same variant (a
  checkpoint of another variant is refused). It wins over any folder.
- ``--checkpoint path`` to a file: its variant is read from the metadata.

Variants asked for without a checkpoint are reported as ``not trained``; nothing is invented for them.

Files are read by :func:`learning.checkpoint.load_checkpoint` (``torch.load(weights_only=True)``: loading cannot run
code); ``trust=True`` (or :func:`learning.checkpoint.trusted_checkpoints`, the scripts' ``--trust-checkpoint``)
loads with full pickle. Every refusal is an :class:`EvalInputError` with a one-line message.
"""

from __future__ import annotations

import contextlib
import copy
import io
from dataclasses import dataclass, field
from pathlib import Path

from learning.checkpoint import CheckpointError, UnsafeCheckpointError, checkpoint_iteration, load_checkpoint


class EvalInputError(ValueError):
    """A bad command-line input (missing path, unknown variant, checkpoint of another variant)."""


def known_variants() -> list[str]:
    from learning.variants import variant_names

    return variant_names()


def uses_vision(variant: str) -> bool:
    """Whether ``variant`` has a camera (its estimator reads depth); ``blind`` does not."""
    from learning.variants import get_variant

    return bool(get_variant(variant).use_vision)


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


class UnsafeCheckpointInput(EvalInputError):
    """A checkpoint the safe loader refused (``--trust-checkpoint`` would load it)."""


def _load(path: Path, trust: bool | None) -> dict:
    try:
        return load_checkpoint(path, "cpu", trust=trust)
    except UnsafeCheckpointError as exc:
        raise UnsafeCheckpointInput(str(exc)) from None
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


@dataclass(frozen=True)
class FoundCheckpoint:
    """A KiVi checkpoint file: its variant and stored iteration (completed iterations; -1 if it stores none)."""

    path: Path
    variant: str
    iteration: int


@dataclass
class Selection:
    """The checkpoint chosen for a variant, how it was chosen, and the other candidates of that variant."""

    variant: str
    path: Path
    iteration: int
    source: str
    """``"variant=path"``, ``"file"`` or ``"folder DIR"``."""
    others: list[FoundCheckpoint] = field(default_factory=list)

    def describe(self) -> str:
        """One line: the file, its iteration, and (from a folder with several) the rule and the others."""
        text = f"{self.path} (iteration {self.iteration}; {self.source})"
        if self.others:
            names = ", ".join(f"{o.path} ({o.iteration})" for o in self.others[:3])
            more = f" and {len(self.others) - 3} more" if len(self.others) > 3 else ""
            n = len(self.others) + 1
            text += f"; the highest iteration of {n} {self.variant} checkpoints, not taken: {names}{more}"
        return text


def _stored_iteration(ckpt: dict, path: Path) -> int:
    it = ckpt.get("iter")
    if isinstance(it, int) and not isinstance(it, bool):
        return it
    n = checkpoint_iteration(path)
    return -1 if n is None else n


def read_checkpoint_info(path: Path, trust: bool | None = None) -> FoundCheckpoint:
    """Variant and stored iteration of a checkpoint file (raises EvalInputError like :func:`read_meta`)."""
    path = Path(path)
    ckpt = _load(path, trust)
    return FoundCheckpoint(path, _meta(ckpt, path)["variant"], _stored_iteration(ckpt, path))


def find_checkpoints(directory: Path, trust: bool | None = None) -> list[FoundCheckpoint]:
    """Every ``*.pt`` file under ``directory`` (recursive, sorted by path), read for its variant and iteration.

    Raises:
        EvalInputError: a file that is not a (safely loadable) KiVi checkpoint; the message names it.
    """
    found = []
    for p in sorted(Path(directory).rglob("*.pt")):
        if not p.is_file():
            continue
        try:
            found.append(read_checkpoint_info(p, trust))
        except UnsafeCheckpointInput:
            raise
        except EvalInputError as exc:
            raise EvalInputError(
                f"{exc} (every *.pt file under a checkpoint folder must be a KiVi checkpoint; move it, or name the "
                f"files with --checkpoint variant=path)"
            ) from None
    return found


def pick_per_variant(found: list[FoundCheckpoint], where: str) -> dict[str, Selection | EvalInputError]:
    """Per variant, the candidate of the highest stored iteration; a tie at the highest iteration gives an
    :class:`EvalInputError` (raised only if that variant is asked for)."""
    by_variant: dict[str, list[FoundCheckpoint]] = {}
    for f in found:
        by_variant.setdefault(f.variant, []).append(f)
    out: dict[str, Selection | EvalInputError] = {}
    for v, items in by_variant.items():
        items = sorted(items, key=lambda f: (-f.iteration, str(f.path)))
        best = items[0]
        tied = [f for f in items if f.iteration == best.iteration]
        if len(tied) > 1:
            out[v] = EvalInputError(
                f"{where}: {len(tied)} checkpoints of variant '{v}' at the same highest iteration {best.iteration} "
                f"({', '.join(str(f.path) for f in tied)}); keep one, or choose with --checkpoint {v}=PATH"
            )
            continue
        out[v] = Selection(v, best.path, best.iteration, where, others=items[1:])
    return out


def discover(directory: Path, trust: bool | None = None) -> dict[str, Path]:
    """``{variant: checkpoint}`` found under ``directory`` (see the module docstring: every ``*.pt`` file, the
    highest stored iteration per variant; never the ``.tmp.<pid>`` file of an interrupted save).

    Raises:
        EvalInputError: a file that is not a KiVi checkpoint, or two of one variant at the same highest iteration.
    """
    picked = pick_per_variant(find_checkpoints(directory, trust), f"checkpoint folder {directory}")
    out = {}
    for v, sel in picked.items():
        if isinstance(sel, EvalInputError):
            raise sel
        out[v] = sel.path
    return out


def _add_explicit(explicit: dict[str, Selection], sel: Selection, spec: str) -> None:
    old = explicit.get(sel.variant)
    if old is not None and old.path.resolve() != sel.path.resolve():
        raise EvalInputError(
            f"--checkpoint {spec}: variant '{sel.variant}' is given twice ({old.path} and {sel.path}); give one"
        )
    explicit[sel.variant] = sel


def select_checkpoints(
    specs: list[str] | None,
    variants: list[str],
    folders: list[str | Path] | None = None,
    trust: bool | None = None,
) -> dict[str, Selection | None]:
    """Map every requested variant to its :class:`Selection` or None (= not trained).

    ``specs``: ``--checkpoint`` values (``variant=path``, a file or a folder); ``folders``: ``--checkpoints``
    values. All folders together are one pool of candidates (highest stored iteration per variant); an explicit
    ``variant=path`` or file wins over them.

    Raises:
        EvalInputError: a path that does not exist, a ``--checkpoints`` value that is not a folder or holds no
            checkpoint, an unknown variant name, a checkpoint whose metadata names another variant than the one
            it was given for, a file that is not a KiVi checkpoint, or a tie (see :func:`pick_per_variant`).
    """
    known = known_variants()
    explicit: dict[str, Selection] = {}
    pool: list[FoundCheckpoint] = []
    pool_dirs: list[str] = []
    for folder in folders or []:
        path = Path(folder)
        if not path.exists():
            raise EvalInputError(f"--checkpoints {folder}: folder {path} does not exist")
        if not path.is_dir():
            raise EvalInputError(f"--checkpoints {folder}: {path} is not a folder (a file goes to --checkpoint)")
        found = find_checkpoints(path, trust)
        if not found:
            raise EvalInputError(f"--checkpoints {folder}: no checkpoint (*.pt) under {path}")
        pool += found
        pool_dirs.append(str(path))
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
            info = read_checkpoint_info(path, trust)
            if info.variant != name:
                raise EvalInputError(
                    f"--checkpoint {spec}: {path} is a checkpoint of variant '{info.variant}', not '{name}'"
                )
            _add_explicit(explicit, Selection(name, path, info.iteration, "variant=path"), spec)
            continue
        path = Path(spec)
        if not path.exists():
            raise EvalInputError(f"--checkpoint {spec}: path {path} does not exist")
        if path.is_dir():
            pool += find_checkpoints(path, trust)
            pool_dirs.append(str(path))
        else:
            info = read_checkpoint_info(path, trust)
            _add_explicit(explicit, Selection(info.variant, path, info.iteration, "file"), spec)
    where = "folder " + ", ".join(pool_dirs) if pool_dirs else "folder"
    unique = {f.path.resolve(): f for f in pool}  # the same file reached through two folders counts once
    picked = pick_per_variant(list(unique.values()), where)
    out: dict[str, Selection | None] = {}
    for v in variants:
        if v in explicit:
            out[v] = explicit[v]
            continue
        sel = picked.get(v)
        if isinstance(sel, EvalInputError):
            raise sel
        out[v] = sel
    return out


def resolve_checkpoints(
    specs: list[str] | None, variants: list[str], trust: bool | None = None
) -> dict[str, Path | None]:
    """``{variant: checkpoint path or None}`` of ``--checkpoint`` values (:func:`select_checkpoints` without
    ``--checkpoints`` folders).

    Raises:
        EvalInputError: see :func:`select_checkpoints`.
    """
    return {v: (s.path if s is not None else None) for v, s in select_checkpoints(specs, variants, None, trust).items()}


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


def inference_cfg(train_cfg: dict | None) -> dict | None:
    """A checkpoint's training config without the training-speed machinery (CUDA graphs of the PPO and estimator
    updates and of the rollout's policy step, the overlapped estimator update): acting needs none of it, and
    building it would allocate static buffers, a learner copy and CUDA streams for nothing. The model and the
    normalisers are unchanged."""
    if not isinstance(train_cfg, dict):
        return train_cfg
    cfg = copy.deepcopy(train_cfg)
    algorithm = cfg.get("algorithm")
    if isinstance(algorithm, dict):
        for key in ("cuda_graph_update", "cuda_graph_act"):
            if key in algorithm:
                algorithm[key] = False
        est = algorithm.get("estimator_cfg")
        if isinstance(est, dict):
            for key in ("cuda_graph", "overlap", "overlap_priority"):
                if key in est:
                    est[key] = False
    return cfg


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
    train_cfg = inference_cfg(meta.get("config"))
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # rsl-rl prints the model architectures
            runner = make_runner(env, variant, log_dir=None, device=dev, train_cfg=train_cfg)
            runner.load(str(path), map_location=dev, load_env_state_dict=False, trust=trust)
    except (CheckpointError, KeyError, TypeError) as exc:
        raise EvalInputError(f"checkpoint {path} does not fit the evaluation env: {exc}") from None
    policy = runner.get_inference_policy(device=dev)
    return LoadedPolicy(variant=variant, path=path, policy=policy, runner=runner, iteration=int(ckpt.get("iter", -1)))
